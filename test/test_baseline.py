"""The constant-velocity DAIDALUS-like baseline (core.sim.baseline), against brute force: the
predicted miss of every candidate heading by dense sampling of the two straight lines."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.sim.baseline import BaselineSettings, fly_baseline, resolve
from reach_ca.core.sim.closed_loop import FlightSettings
from reach_ca.core.sim.cost import avoidance_cost

ROOT = Path(__file__).resolve().parents[1]


def brute_miss(p, v, intruders, lookahead):
    tau = np.linspace(0.0, lookahead, 4001)[:, None]
    return min(np.linalg.norm(it[0:3] + it[3:6] * tau - (p + v * tau), axis=1).min() for it in intruders)


def heading_of(v):
    return np.arctan2(v[1], v[0])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_the_first_conflict_turns_right_by_the_smallest_free_step(seed):
    """An intruder roughly ahead: the direct course is in conflict, the chosen heading is the
    smallest right turn (clockwise) whose sampled miss clears the well-clear radius, and every
    smaller right turn's does not."""
    rng = np.random.default_rng(seed)
    s = BaselineSettings()
    p, goal, speed, sep = np.array([0.0, 0.0, 20.0]), np.array([100.0, 0.0, 20.0]), 5.0, 5.0
    intruder = np.r_[rng.uniform(25, 45), rng.uniform(-2, 2), 20.0, -rng.uniform(3, 8), rng.uniform(-0.5, 0.5), 0.0]
    res = resolve(p, goal, speed, intruder[None], sep, s)
    assert res.conflict and res.free
    assert res.turn > 0 and heading_of(res.velocity) == pytest.approx(-res.turn, abs=1e-9)   # right of +x: y < 0
    assert brute_miss(p, res.velocity, [intruder], s.lookahead) >= s.well_clear * sep - 1e-3
    for turn in np.deg2rad(np.arange(0.0, np.rad2deg(res.turn) - 1e-6, s.turn_step_deg)):
        v = speed * np.array([np.cos(-turn), np.sin(-turn), 0.0])
        assert brute_miss(p, v, [intruder], s.lookahead) < s.well_clear * sep + 1e-3


def test_no_conflict_flies_direct_and_a_held_left_side_turns_left():
    p, goal = np.array([0.0, 0.0, 20.0]), np.array([100.0, 0.0, 20.0])
    far = np.array([[0.0, 200.0, 20.0, 0.0, 1.0, 0.0]])
    res = resolve(p, goal, 5.0, far, 5.0)
    assert not res.conflict and res.turn == 0.0 and res.velocity == pytest.approx([5.0, 0.0, 0.0])
    ahead = np.array([[40.0, 0.0, 20.0, -5.0, 0.0, 0.0]])
    left = resolve(p, goal, 5.0, ahead, 5.0, side=-1)
    assert left.conflict and left.turn < 0 and left.velocity[1] > 0
    with pytest.raises(InvalidInput, match="well_clear"):
        BaselineSettings(well_clear=0.0)


@pytest.mark.slow
def test_the_baseline_flies_the_realistic_head_on_clear_and_home():
    """In the core loop, the same MPC inside Ubar steered by the baseline: the separation kept,
    the goal reached in time, the turn to the right of the course."""
    scenario = load_scenario(ROOT / "config" / "scenarios" / "realistic_head_on.yaml")
    log = fly_baseline(scenario, FlightSettings(duration=25.0))
    from reach_ca.core.sim.closed_loop import fly
    nominal = fly(scenario, FlightSettings(avoid=False, duration=25.0))
    c = avoidance_cost(log.times, log.ego, log.intruders, nominal.times, nominal.ego, scenario.goal,
                       scenario.settings.separation)
    assert c.closest >= scenario.settings.separation and c.in_time
    course = scenario.goal - log.ego[0]
    right = np.cross(course, [0.0, 0.0, 1.0])
    lateral = (log.ego - log.ego[0]) @ (right / np.linalg.norm(right))
    assert lateral.max() > 1.0 and lateral.min() > -0.5
