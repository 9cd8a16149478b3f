"""The cost of avoiding (core.sim.cost), against computations written here: arc length by dense
resampling, the distance to a path and between moving points by brute-force sampling."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.sim.cost import CostSettings, avoidance_cost, path_distance, segment_min_distance


def straight(t, speed=5.0, stop=None):
    """Flying +x at `speed` from the origin, holding at x = stop."""
    x = speed * t if stop is None else np.minimum(speed * t, stop)
    return np.stack([x, np.zeros_like(t), np.full_like(t, 20.0)], axis=1)


def dense(path, per=50):
    """The piecewise-linear path resampled `per` times per segment."""
    s = np.linspace(0, 1, per, endpoint=False)
    pts = path[:-1, None] + s[None, :, None] * np.diff(path, axis=0)[:, None]
    return np.concatenate([pts.reshape(-1, 3), path[-1:]])


def test_a_sidestep_costs_its_extra_length_delay_and_deviation():
    """Nominal: straight at 5 m/s to a goal 60 m ahead. Flown: the same, with a 4 m sidestep
    (out over 2 s, held 2 s, back over 2 s) that costs no speed along x... and then 1 s late."""
    t = np.arange(0, 20.001, 0.1)
    goal = np.array([60.0, 0.0, 20.0])
    nominal = straight(t, stop=60.0)
    flown = straight(np.maximum(t - 1.0, 0), stop=60.0)          # one second late everywhere
    y = np.interp(t, [0, 3, 5, 7, 9, 20], [0, 0, -4, -4, 0, 0])
    flown[:, 1] = y
    intr = np.stack([np.stack([np.full_like(t, 30.0), np.full_like(t, 3.0), np.full_like(t, 20.0)], 1)])
    c = avoidance_cost(t, flown, intr, t, nominal, goal, 5.0, CostSettings(goal_radius=0.5, allowance=5.0))
    # Independent: the goal times from dense sampling, the lengths by summing the dense path.
    assert c.nominal_goal_time == pytest.approx(11.9, abs=0.11)
    assert c.goal_time == pytest.approx(12.9, abs=0.11)
    assert c.delay == pytest.approx(1.0, abs=1e-9) and c.in_time
    up_to = dense(flown[t <= c.goal_time + 1e-9])
    assert c.path_length == pytest.approx(np.linalg.norm(np.diff(up_to, axis=0), axis=1).sum(), rel=1e-9)
    assert c.extra_path == pytest.approx(c.path_length - c.nominal_path_length)
    assert c.extra_path > 0
    assert c.max_deviation == pytest.approx(4.0, abs=1e-9)
    assert c.away_from_goal == pytest.approx(0.0, abs=1e-9)
    # Off the nominal by more than 1 m: from 3.5 s to 8.5 s (linear ramps of 2 m/s).
    assert c.avoiding_time == pytest.approx(5.0, abs=0.15)
    closest = min(np.linalg.norm(dense(intr[0] - flown, 200), axis=1))
    assert c.closest == pytest.approx(closest, abs=1e-3)
    assert c.closest_ratio == pytest.approx(c.closest / 5.0)


def test_flying_back_and_coming_late_are_seen():
    t = np.arange(0, 30.001, 0.1)
    goal = np.array([50.0, 0.0, 20.0])
    nominal = straight(t, stop=50.0)
    x = np.interp(t, [0, 4, 8, 30], [0.0, 20.0, 8.0, 118.0])          # forward 20 m, back 12 m, then on
    flown = np.stack([np.minimum(x, 50.0), np.zeros_like(t), np.full_like(t, 20.0)], 1)
    far = np.full((1, len(t), 3), 1e3)
    c = avoidance_cost(t, flown, far, t, nominal, goal, 5.0, CostSettings(goal_radius=0.5, allowance=5.0))
    assert c.away_from_goal == pytest.approx(12.0, abs=1e-9)
    assert c.extra_path == pytest.approx(24.0, abs=0.6)
    assert c.delay > 5.0 and c.in_time is False
    never = avoidance_cost(t, flown, far, t[:50], nominal[:50], goal, 5.0)
    assert math.isnan(never.nominal_goal_time) and never.in_time is None


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_path_distance_and_segment_minimum_match_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    path = np.cumsum(rng.normal(size=(6, 3)), axis=0)
    pts = rng.normal(scale=3.0, size=(5, 3))
    brute = np.linalg.norm(pts[:, None] - dense(path, 2000)[None], axis=2).min(axis=1)
    np.testing.assert_allclose(path_distance(pts, path), brute, atol=2e-3)
    rel = np.cumsum(rng.normal(size=(6, 3)), axis=0)
    seg = segment_min_distance(rel)
    for k in range(5):
        fine = dense(rel[k:k + 2], 4000)
        assert seg[k] == pytest.approx(np.linalg.norm(fine, axis=1).min(), abs=2e-3)


def test_a_flight_cut_short_is_charged_the_way_it_still_had_to_go():
    """Nominal: straight to a goal 50 m ahead. Flown: a 4 m sidestep, then hovering at (20, 4)
    until the flight ends. Its path to the goal is what it flew plus the straight 30.3 m left, so
    the extra path is the sidestep's, never the negative 'shorter flight' of a path cut short."""
    t = np.arange(0, 20.001, 0.1)
    goal = np.array([50.0, 0.0, 20.0])
    nominal = straight(t, stop=50.0)
    x = np.interp(t, [0, 4, 20], [0.0, 20.0, 20.0])
    y = np.interp(t, [0, 2, 20], [0.0, 4.0, 4.0])
    flown = np.stack([x, y, np.full_like(t, 20.0)], 1)
    far = np.full((1, len(t), 3), 1e3)
    c = avoidance_cost(t, flown, far, t, nominal, goal, 5.0, CostSettings(goal_radius=1.0))
    assert math.isnan(c.goal_time) and c.in_time is False
    flown_length = np.linalg.norm(np.diff(dense(flown), axis=0), axis=1).sum()
    assert c.path_length == pytest.approx(flown_length + math.hypot(30.0, 4.0), rel=1e-9)
    assert c.nominal_path_length == pytest.approx(49.0, abs=0.51)     # up to its arrival within 1 m
    assert c.extra_path > 0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_an_unfinished_flight_never_comes_out_shorter_than_the_straight_line(seed):
    """Whatever a flight that never reaches the goal does, its path to the goal is at least the
    straight distance from its start (triangle inequality), so against a straight nominal that
    arrives its extra path is at least minus the goal radius."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, 10.001, 0.5)
    goal = np.array([60.0, 0.0, 20.0])
    flown = np.cumsum(np.r_[[[0.0, 0.0, 20.0]], rng.normal(scale=2.0, size=(len(t) - 1, 3))], axis=0)
    flown[:, 0] = np.minimum(flown[:, 0], 50.0)                       # never within 1 m of the goal
    c = avoidance_cost(t, flown, np.full((1, len(t), 3), 1e3), t, straight(t, speed=8.0, stop=60.0), goal, 5.0)
    assert math.isnan(c.goal_time)
    assert c.extra_path >= -1.0 - 1e-9


def test_bad_input_is_refused():
    t = np.arange(3.0)
    with pytest.raises(InvalidInput, match="expected times"):
        avoidance_cost(t, np.zeros((2, 3)), np.zeros((1, 3, 3)), t, np.zeros((3, 3)), np.zeros(3), 5.0)
    with pytest.raises(InvalidInput, match="allowance"):
        CostSettings(allowance=-1.0)
