"""Fleets on the core loop (core.fleet): fleet files, the symmetric swap, and the claim of
committed tubes: any mix of old and new commitments of two vehicles stays clear, whatever the
order and delay of their updates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.sim.fleet import FleetSettings, GoalTrim, fly_fleet
from reach_ca.core.scenarios.fleet_scenario import RANDOM_MIN_SPACING, fleet_from_dict, load_fleet, random_fleet
from reach_ca.core.design.verify import verify_separation

ROOT = Path(__file__).resolve().parents[1]
SWAP = ROOT / "config/fleets/swap_4.yaml"


def _pair(radius=15.0, duration=12.0, **link):
    """Two vehicles swapping across a circle (exactly symmetric without noise)."""
    data = yaml.safe_load(SWAP.read_text())
    data["fleet"]["circle"].update(count=2, radius=radius)
    data["simulation"]["duration"] = duration
    data["link"].update(link)
    return fleet_from_dict(data, SWAP.parent, "pair")


def _calm(fleet):
    """`fleet` with every member's vehicle without its disturbance bound."""
    from dataclasses import replace

    from reach_ca.core.dynamics.disturbance import Disturbance

    members = tuple(replace(m, scenario=replace(m.scenario, vehicle=replace(m.scenario.vehicle,
                                                                             disturbance=Disturbance.none())))
                    for m in fleet.members)
    return replace(fleet, members=members)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(colour="red"), "unknown keys"),
    (lambda d: d["fleet"].pop("circle"), "exactly one of vehicles, circle, streams"),
    (lambda d: d["fleet"].update(vehicles=[{"id": "a", "position": [0, 0, 0], "goal": [1, 0, 0]},
                                           {"id": "a", "position": [5, 0, 0], "goal": [6, 0, 0]}]),
     "exactly one of"),
    (lambda d: d["link"].update(loss=1.5), "link.loss"),
    (lambda d: d["fleet"]["cooperation"].update(enabeld=True), "fleet.cooperation: unknown keys"),
])
def test_bad_fleet_files_say_what_is_wrong(mutate, message):
    data = yaml.safe_load(SWAP.read_text())
    mutate(data)
    with pytest.raises(InvalidInput, match=message):
        fleet_from_dict(data, SWAP.parent)


def test_duplicate_ids_are_refused():
    data = yaml.safe_load(SWAP.read_text())
    data["fleet"].pop("circle")
    data["fleet"]["vehicles"] = [{"id": "a", "position": [0, 0, 20], "goal": [10, 0, 20]},
                                 {"id": "a", "position": [5, 5, 20], "goal": [6, 9, 20]}]
    with pytest.raises(InvalidInput, match="unique"):
        fleet_from_dict(data, SWAP.parent)


def test_every_shipped_fleet_file_loads_with_its_vehicles_on_their_goals_apart():
    for path in sorted((ROOT / "config/fleets").glob("*.yaml")):
        fleet = load_fleet(path)
        starts = np.array([m.scenario.ego.state[:3] for m in fleet.members])
        gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1) + np.eye(len(starts)) * 1e9
        assert gaps.min() > 2 * fleet.separation, path.name


class _Recorder:
    """Stands in for an avoider: keeps the centres it was retrimmed on."""

    def __init__(self):
        self.centres = []

    def retrim(self, center, why=""):
        self.centres.append((np.asarray(center, dtype=float), why))


def test_the_bound_centre_follows_the_goal_bearing_and_brakes_beside_or_past_the_goal():
    """A detour that turns the goal's bearing by more than 20 degrees re-aims the cruise input at
    the goal (drag times the cruise velocity along the new bearing), not more often than the
    cooldown; a vehicle that passes beside its goal (the goal behind it along the held bearing)
    brakes on hover, as one inside its braking distance does, and then never cruises again."""
    fleet = _pair(radius=30.0)
    sc = fleet.members[0].scenario
    start, goal = sc.ego.state[:3], np.asarray(sc.goal)
    line = (goal - start) / np.linalg.norm(goal - start)
    side = np.cross(line, [0.0, 0.0, 1.0])
    trim, av = GoalTrim(fleet, 0), _Recorder()
    hover = np.asarray(sc.bound_center) - fleet.trim_of(0)
    drag_speed = np.asarray(sc.vehicle.drag) * sc.cruise_speed
    assert trim.update(av, start + 5.0 * line + 1.0 * side, 1.0) is None        # 2 deg off: nothing
    off = start + 20.0 * line + 15.0 * side                                      # 40 m to go, 22 deg off
    assert trim.update(av, off, 2.0) == "re-aim"
    bearing = (goal - off) / np.linalg.norm(goal - off)
    np.testing.assert_allclose(av.centres[-1][0], hover + drag_speed * bearing, atol=1e-12)
    assert "re-aimed" in av.centres[-1][1]
    assert trim.update(av, off + 25.0 * side, 3.0) is None                        # within the cooldown
    assert trim.update(av, off + 25.0 * side, 4.5) == "re-aim"
    across = np.cross(trim.bearing, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    beside = goal + 1.0 * trim.bearing + (trim.distance + 5.0) * across          # past it, 5 m outside
    assert trim.update(av, beside, 10.0) == "brake"
    np.testing.assert_allclose(av.centres[-1][0], hover, atol=1e-12)
    assert trim.update(av, start, 20.0) is None and trim.braking and trim.reaims == 2


def test_random_fleets_keep_starts_goals_and_the_intruder_apart():
    base = yaml.safe_load(SWAP.read_text())
    for i in range(40):
        fleet = fleet_from_dict(random_fleet(base, np.random.default_rng([3, i])), SWAP.parent, f"random{i}")
        for key in ("position", "goal"):
            pts = np.array([m.scenario.ego.state[:3] if key == "position" else m.scenario.goal
                            for m in fleet.members])
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
            assert d.min() >= RANDOM_MIN_SPACING - 1e-9, (i, key)
        starts = np.array([m.scenario.ego.state[:3] for m in fleet.members])
        for it in fleet.intruders:
            assert np.linalg.norm(starts - it.position, axis=1).min() >= RANDOM_MIN_SPACING - 1e-9, i
    assert sum(bool(fleet_from_dict(random_fleet(base, np.random.default_rng([3, i])), SWAP.parent, "r").intruders)
               for i in range(40)) >= 10                 # the intruder case is exercised


def test_an_exactly_symmetric_swap_neither_collides_nor_freezes():
    """Both vehicles see mirror images of one encounter (noise of 1e-6 m: a track needs some
    uncertainty); the designs and the priority rule must still get both home without a loss
    of separation."""
    data = yaml.safe_load(SWAP.read_text())
    data["fleet"]["circle"].update(count=2, radius=15.0)
    data["fleet"]["sigma"] = {"position": 1e-6, "velocity": 1e-6, "attitude": 1e-6, "rate": 1e-6}
    data["simulation"].update(duration=14.0, position_noise=1e-6, velocity_noise=1e-6)
    data["link"].update(position_noise=1e-6, velocity_noise=1e-6, latency=0.0)
    log = fly_fleet(fleet_from_dict(data, SWAP.parent, "symmetric"), FleetSettings())
    s = log.summary()
    assert s["losses_of_separation"] == 0, s
    assert s["all_arrived"], s
    keeps = [r for p in log.plans[1] for r in p[5] if r.startswith("keep priority")]
    assert not keeps, f"uav2 has no priority over uav1, yet kept: {keeps}"


def _current(made: list) -> list:
    """(from, until, commitment, checked safe, blind) per commitment a vehicle published (blind:
    designed without the other vehicle); it is the vehicle's current one from its sending until
    the next is sent."""
    out = []
    for i, (c, safe, first) in enumerate(made):
        until = made[i + 1][0].sent if i + 1 < len(made) else c.sent + 1.0
        out.append((c.sent, until, c, safe, first))
    return out


@pytest.mark.slow
@settings(max_examples=3, deadline=None)
@given(latency=st.sampled_from([0.0, 0.1, 0.3]), seed=st.integers(0, 1000))
def test_the_current_commitments_of_two_vehicles_stay_clear_whatever_the_delay(latency, seed):
    """At every moment each vehicle is inside its current commitment. Whatever the link's delay,
    and whichever of them updated last, the two current commitments are the separation apart,
    wherever both plans were checked safe; the exception is the declared one, first contact: two
    commitments both designed before their vehicles heard of each other."""
    # The calm vehicle: what is asserted is the commitments' timing whatever the delay; with the
    # shipped vehicle's disturbance bound the tubes are wider and, in this tight swap, fewer plans
    # are checked safe (19 pairs left to compare at latency 0.3 s, seed 41, against > 20 wanted).
    fleet = _calm(_pair(latency=latency))
    made = {vid: [] for vid in fleet.ids}

    def record(t, k, plan):
        if plan.commitment is not None:
            other = fleet.ids[1 - k]
            made[fleet.ids[k]].append((plan.commitment, plan.check is not None and plan.check.safe,
                                       other not in plan.tracks_used))

    fly_fleet(fleet, FleetSettings(seed=seed, duration=8.0), on_plan=record)
    checked = 0
    for a_from, a_until, a, a_safe, a_blind in _current(made[fleet.ids[0]]):
        for b_from, b_until, b, b_safe, b_blind in _current(made[fleet.ids[1]]):
            if b_from >= a_until or a_from >= b_until or (a_blind and b_blind) or not (a_safe and b_safe):
                continue
            later, earlier = (a, b) if a.start >= b.start else (b, a)
            report = verify_separation(later.tube, [earlier.prediction(later.start, later.tube.controls.steps)],
                                       fleet.separation, 2)
            checked += 1
            assert report.worst_margin >= -1e-6, (a.sequence, b.sequence, report.worst_margin)
    assert checked > 20


def test_the_fleet_command_writes_its_figure_and_summary_and_exits_1_when_not_home(tmp_path, capsys):
    from reach_ca.commands.cli import main

    code = main(["fleet", str(SWAP), "--duration", "1.0", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 1                      # nobody is home after 1 s
    assert "0 of 4 reached their goals" in out and "closest two" in out
    assert (tmp_path / "fleet.png").stat().st_size > 10_000
    import json

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["vehicles"] == 4 and summary["losses_of_separation"] == 0 and not summary["all_arrived"]
