"""Which recorded tracks the replay feeds before each recorded odometry (commands.replay
`_feed_tracks`): the ones the recorded plan on that odometry had, no more. DDS does not order two
topics, so a live avoider's first plan may come before the first track and fly the full bound;
its replay must then not be handed that track and design instead. No ROS here: the recorded
messages and the player are stand-ins with the fields the feed reads."""

from types import SimpleNamespace

from reach_ca.commands.replay import _feed_tracks, _Recorded
from reach_ca.commands.replay_report import ReplayReport

NS = 1_000_000_000


def _track(track_id: str, t: float):
    sec, frac = divmod(int(round(t * NS)), NS)
    return SimpleNamespace(child_frame_id=track_id, header=SimpleNamespace(stamp=SimpleNamespace(sec=sec,
                                                                                                 nanosec=frac)))


class _Player:
    def __init__(self):
        self.fed = []

    def feed(self, topic, msg):
        assert topic == "/intruders"
        self.fed.append((msg.child_frame_id, round((msg.header.stamp.sec * NS + msg.header.stamp.nanosec) / NS, 3)))


def _recorded(used: dict, tracks: list):
    return _Recorded(None, [], [], [], [], [(k, tr) for k, tr in enumerate(tracks)], used, set())


def _fed(recorded, t: float) -> list:
    player = _Player()
    _feed_tracks(player, recorded, int(round(t * NS)), ReplayReport("bag", "scenario", 1e-3, {}))
    return player.fed


def test_a_plan_made_before_the_first_track_is_replayed_without_it():
    """The recorded plan on the odometry of t = 1.0 named no track (it flew the bound: the track of
    1.0 had not reached the avoider); the plan on 1.1 used intruder_1 of 1.1. The replay feeds
    nothing before 1.0, then both tracks before 1.1."""
    tracks = [_track("intruder_1", 1.0), _track("intruder_1", 1.1), _track("intruder_1", 1.2)]
    recorded = _recorded({1 * NS: ({}, set()), int(1.1 * NS): ({"intruder_1": int(1.1 * NS)}, set())}, tracks)
    assert _fed(recorded, 1.0) == []
    assert _fed(recorded, 1.1) == [("intruder_1", 1.0), ("intruder_1", 1.1)]
    assert [tr.child_frame_id for _, tr in recorded.tracks] == ["intruder_1"]      # 1.2 is still to come


def test_a_used_track_newer_than_the_odometry_and_a_dropped_one_are_fed_as_recorded():
    """A plan that used intruder_1 of 2.1 on the odometry of 2.0 (that track arrived first) gets it;
    intruder_2, which the plan dropped (out of range), is fed up to the odometry's stamp; intruder_3,
    named neither way, had not arrived and is not fed."""
    tracks = [_track("intruder_1", 2.0), _track("intruder_1", 2.1), _track("intruder_2", 2.0),
              _track("intruder_2", 2.1), _track("intruder_3", 1.9)]
    recorded = _recorded({2 * NS: ({"intruder_1": int(2.1 * NS)}, {"intruder_2"})}, tracks)
    assert sorted(_fed(recorded, 2.0)) == [("intruder_1", 2.0), ("intruder_1", 2.1), ("intruder_2", 2.0)]


def test_an_odometry_without_a_recorded_design_gets_every_track_up_to_its_stamp():
    """No designed or bound status on that odometry (say it flew the previous tube): every track
    stamped at or before it is fed, as before."""
    tracks = [_track("intruder_1", 3.0), _track("intruder_2", 2.9), _track("intruder_1", 3.1)]
    recorded = _recorded({}, tracks)
    assert sorted(_fed(recorded, 3.0)) == [("intruder_1", 3.0), ("intruder_2", 2.9)]
