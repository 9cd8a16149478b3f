"""The work a plan shares instead of redoing (core.verify.verify_many, the full-bound report held
in TubeCheck, the intruders' set parts, the disturbance's drift gains, the term classes): each
shared answer against the one computed on its own."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.linalg import expm

from reach_ca.core.design.verify import Verification, verify_many, verify_separation
from reach_ca.core.online.alerts import full_bound_report
from reach_ca.core.online.plan import CHECK_EXACT_BELOW
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.sim.closed_loop import avoider_for
from reach_ca.core.tubes import reach
from reach_ca.core.tubes.disturbance_term import TubeDisturbance, centre_drift
from reach_ca.core.tubes.reach import ReachTube

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


@pytest.fixture(scope="module")
def planned():
    """An avoider and its first plan of two_intruders (two tracks, a designed tube)."""
    sc = load_scenario(SCENARIOS / "two_intruders.yaml")
    av = avoider_for(sc)
    av.update_ego(sc.ego)
    for tr in sc.design_tracks:
        av.update_track(tr)
    plan = av.plan(0.0)
    assert plan.source == "designed" and len(plan.intruder_tubes) == 2
    return av, plan


def _same(a, b):
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_allclose(a.margins, b.margins, atol=1e-9, rtol=0)
    assert a.worst_intruder == b.worst_intruder and a.worst_time == b.worst_time


def test_one_search_for_two_tubes_reports_what_each_search_alone_reports(planned):
    av, plan = planned
    s = av.settings
    its, initial = list(plan.intruder_tubes), plan.ego_tube.initial
    bound = ReachTube(av.model, initial, av.designer.bound_tube(), s.design.nodes, av.designer.disturbance)
    together = verify_many([Verification(plan.ego_tube, its, exact_below=CHECK_EXACT_BELOW),
                            Verification(bound, its, overlap_starts=False, exact_below=0.0)],
                           s.design.separation, s.verify_samples)
    alone = [verify_separation(plan.ego_tube, its, s.design.separation, s.verify_samples,
                               exact_below=CHECK_EXACT_BELOW),
             verify_separation(bound, its, s.design.separation, s.verify_samples, overlap_starts=False,
                               exact_below=0.0)]
    for a, b in zip(together, alone):
        _same(a, b)
    assert together[1].worst_margin < 0 < together[0].worst_margin + 1e-6, "the full bound must meet an intruder"


def test_the_alerts_use_the_full_bound_report_of_the_tube_check_and_it_is_the_fresh_one(planned):
    av, plan = planned
    s = av.settings
    held = plan.check.full_bound
    assert held is not None and held[0] is plan.ego_tube.initial
    fresh = full_bound_report(None, plan.ego_tube.initial, plan.intruder_tubes, s.design.separation, s.verify_samples,
                              lambda: ReachTube(av.model, plan.ego_tube.initial, av.designer.bound_tube(),
                                                s.design.nodes, av.designer.disturbance))
    used = full_bound_report(plan.check, plan.ego_tube.initial, plan.intruder_tubes, s.design.separation,
                             s.verify_samples, lambda: pytest.fail("the held report must be used"))
    assert used is held[2]
    _same(used, fresh)
    # Other intruder tubes (a new prediction of the same tracks) are not the ones it was checked against.
    other = tuple(replace(it) for it in plan.intruder_tubes)
    again = full_bound_report(plan.check, plan.ego_tube.initial, other, s.design.separation, s.verify_samples,
                              lambda: ReachTube(av.model, plan.ego_tube.initial, av.designer.bound_tube(),
                                                s.design.nodes, av.designer.disturbance))
    assert again is not held[2]
    _same(again, fresh)


def test_an_intruders_set_parts_are_its_stacked_sets(planned):
    _, plan = planned
    it = plan.intruder_tubes[0]
    ks = np.arange(0, 21)
    c, q, w = it.stacked_sets(0.1, ks)
    c2, init, classes, w2 = it.sum_parts(0.1, ks)
    assert it.sum_parts(0.1, ks)[0] is c2, "kept per (phase, ks)"
    np.testing.assert_array_equal(c, c2)
    np.testing.assert_array_equal(q[:, 0], init)
    np.testing.assert_array_equal(q[:, 1:], np.broadcast_to(classes, q[:, 1:].shape))
    np.testing.assert_array_equal(w, w2)


def test_centre_drift_is_the_largest_drift_of_the_nominal_under_w_hat():
    sc = load_scenario(SCENARIOS / "realistic_head_on.yaml")
    model = sc.model
    e = np.zeros((model.n, 3))
    e[3:6] = np.eye(3)
    dist = TubeDisturbance(e, np.array([0.4, -0.3, 0.1]), 0.2 * np.eye(3))
    dt, steps = 0.2, 25
    drift = []
    for k in range(1, steps + 1):                    # int_0^t Phi(t - s) E ds by an exponential per time
        aug = np.zeros((model.n + 3,) * 2)
        aug[:model.n, :model.n], aug[:model.n, model.n:] = model.A, e
        drift.append(np.linalg.norm(model.C @ expm(aug * k * dt)[:model.n, model.n:] @ dist.center))
    assert centre_drift(model, dist, dt, steps) == pytest.approx(max(drift), rel=1e-9)
    assert centre_drift(model, replace(dist, center=2 * dist.center), dt, steps) == pytest.approx(2 * max(drift),
                                                                                                  rel=1e-9)


def _greedy(flat, left, count):
    """The classes opened one by one (the definition)."""
    label, first = np.zeros(count, dtype=int), []
    while left.size:
        same = np.max(np.abs(flat[left] - flat[left[0]]), axis=1) <= 1e-12
        label[left[same]] = len(first)
        first.append(int(left[0]))
        left = left[~same]
    return first, label


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(1, 6), st.integers(0, 2 ** 31 - 1))
def test_term_classes_in_one_comparison_are_the_classes_opened_one_by_one(count, kinds, seed):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(kinds, 9))
    # Copies of a few shapes, some moved by less than the tolerance, some by more, some in between.
    flat = base[rng.integers(0, kinds, count)] + rng.choice([0.0, 1e-13, 6e-13, 1e-11], size=(count, 1))
    left = np.flatnonzero(rng.random(count) > 0.15)
    first, label = reach._classes(flat, left, count)
    want_first, want_label = _greedy(flat, left, count)
    assert [int(f) for f in first] == want_first
    np.testing.assert_array_equal(label, want_label)
