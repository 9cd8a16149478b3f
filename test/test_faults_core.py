"""Fault injection in the closed loop without ROS (docs/faults.md, "Loss, bursts, delays"), each
with its expected behaviour written down. The DDS-level faults (a killed avoider process) are in
the node tests.

All flights are the paper's head-on encounter: nominal closest approach 0.5 m, separation 1 m.
"""

from pathlib import Path

import numpy as np
import pytest

from reach_ca.core.sim.closed_loop import FlightSettings, avoider_for, fly
from reach_ca.core.scenarios.scenario import load_scenario

HEAD_ON = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "head_on.yaml"
SEPARATION = 1.0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(HEAD_ON)


def flight(scenario, on_step=None, **settings):
    # No wall-clock deadline (the core loop's default) keeps these flights independent of the
    # machine's load; the deadline path itself is tested in test_receding.py.
    return fly(scenario, FlightSettings(avoid=True, duration=8.0, **settings),
               avoider=avoider_for(scenario), on_step=on_step)


def published(log):
    return [plan for _, _, plan in log.tubes]


def test_thirty_percent_message_loss_keeps_separation_and_publishing(scenario):
    """Expected: every estimate tick still yields a plan (the avoider plans on its timer with the
    newest estimate it has); a lost ego estimate only makes the tube start earlier; separation is
    kept; an ERROR appears only if a gap exceeds odom_timeout, and then it says so."""
    log = flight(scenario, drop=0.3, seed=3)
    assert log.min_distance >= SEPARATION
    ticks = int(8.0 * scenario.simulation.rate) + 1
    assert len(log.plans) == ticks
    assert sum(1 for p in log.plans if p[1] != "ERROR") >= 0.9 * ticks
    for plan in published(log):
        if plan.level == "ERROR":
            assert "odometry" in plan.message or "UNSAFE" in plan.message


def test_delayed_tracks_grow_the_intruder_tube_and_keep_separation(scenario):
    """Expected: tracks 0.3 s late are predicted forward from their own stamp (tube offset = age,
    never a negative step). Until the first track arrives the avoider knows no intruder and
    publishes the plain bound; the first designs after it may find no safe tube (the ego flew
    unconstrained) and say so (UNSAFE, ERROR) rather than pretend; later designs are verified
    safe, and separation is kept."""
    log = flight(scenario, track_delay=0.3, seed=4)
    assert log.min_distance >= SEPARATION
    plans = published(log)
    assert [p.source for p in plans[:3]] == ["bound"] * 3
    designed = [p for p in plans if p.source == "designed"]
    assert all(p.check.safe for p in designed if p.start > 1.5)
    assert all("UNSAFE" in p.message for p in designed if not p.check.safe)
    offsets = [t.offset for p in designed for t in p.intruder_tubes]
    assert min(offsets) >= 0.3 - 1e-9


def test_manoeuvring_intruder_never_loses_separation_silently(scenario):
    """An intruder that turns toward the ego's escape side at 2 s with 0.05 m/s^2, five times its
    predicted acceleration bound. Expected: re-planning on every track follows it; if separation
    is nevertheless lost, an UNSAFE (ERROR) plan was published before the closest approach."""
    def manoeuvre(world, t):
        if t == 0.0:
            world.intruders[0].manoeuvre_start = 2.0
            world.intruders[0].manoeuvre_accel = np.array([0.0, 0.05, 0.0])
    log = flight(scenario, manoeuvre, seed=5)
    # The fault happened: by the end (8 s) the intruder has drifted 0.5 * 0.05 * 6^2 = 0.9 m sideways.
    drift = abs(log.intruders[0, -1, 1] - log.intruders[0, 0, 1])
    assert drift > 0.8, f"the intruder drifted only {drift:.3f} m: the manoeuvre did not run"
    # Re-planning follows it: every tube from 2 s on is a new design against intruder_1, and once
    # the turn has built up (from 3.5 s: 0.075 m/s sideways, track noise 0.005 m/s) the track each
    # design predicts from carries the sideways velocity the constant-velocity model did not expect.
    later = [p for p in published(log) if p.start >= 2.0]
    assert later and all(p.source == "designed" and p.tracks_used == ("intruder_1",) for p in later), \
        [(p.start, p.source, p.tracks_used) for p in later if p.source != "designed"]
    turned = [p for p in later if p.start >= 3.5]
    assert turned and all(p.intruder_tubes[0].tube.initial.center[4] > 0.04 for p in turned)
    warned = [t for t, level, _, margin, _ in log.plans if level == "ERROR" and t <= log.closest_time]
    assert log.min_distance >= SEPARATION or warned, \
        f"separation lost ({log.min_distance:.3f} m) with no unsafe plan before the closest approach"


def test_track_lost_and_back_under_a_new_id(scenario):
    """The tracker loses the intruder from 1.5 s to 2.1 s and then reports it as `intruder_9`.
    Expected: the old id is predicted forward (its tube growing with its age) until track_timeout
    (1 s), then dropped with reason 'stale'; the new id is designed against from its first track;
    for a while both are (conservative); separation is kept."""
    def lose_and_rename(world, t):
        it = world.intruders[0]
        if 1.5 <= t < 2.1:
            it.visible = False
        elif t >= 2.1 and not it.visible:
            it.visible = True
            it.track_id = "intruder_9"
    log = flight(scenario, lose_and_rename, seed=6)
    assert log.min_distance >= SEPARATION
    plans = published(log)
    stale = [p for p in plans if "intruder_1" in p.tracks_dropped]
    assert stale and "stale" in stale[0].tracks_dropped["intruder_1"]
    assert any(set(p.tracks_used) == {"intruder_1", "intruder_9"} for p in plans)
    after = [p for p in plans if p.start > 3.2]
    assert after and all(p.tracks_used == ("intruder_9",) for p in after if p.source == "designed")
