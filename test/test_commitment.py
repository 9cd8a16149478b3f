"""Committed tubes (core.commitment, core.cooperation): nesting is exact on the support function,
the measured excess is the support difference, and the cooperation rules fire as documented."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
import pytest
from hypothesis import given, settings, strategies as st

from reach_ca.core.online.commitment import (Commitment, cone_targets, nest_values, nesting_excess, nesting_gap, padded,
                                      sphere_directions)
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.online.cooperation import CooperationSettings, CooperativeAvoider, priority_key
from reach_ca.core.design.designer import DesignSettings
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.levels import control_bound, level_model
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.online.receding import AvoiderSettings
from reach_ca.core.tubes.tracks import EgoEstimate, Track

ROOT = Path(__file__).resolve().parents[1]
QUAD = Vehicle.from_dict(yaml.safe_load((ROOT / "config/vehicles/small_quad.yaml").read_text()))
VEHICLE = replace(QUAD, input_level="acceleration")
MODEL = level_model(VEHICLE)
UBAR = control_bound(VEHICLE, (1.0, 0.0, 0.0), (1.2, 1.2, 0.8))
DT, STEPS = 0.2, 10


def _tube(rng, initial=None) -> ReachTube:
    L = np.linalg.cholesky(UBAR.shape)
    z = rng.normal(size=(STEPS, 3))
    z *= rng.uniform(0, 0.6, size=(STEPS, 1)) / np.linalg.norm(z, axis=1, keepdims=True)
    a = rng.uniform(0.05, 0.4, size=STEPS)
    tube = ControlTube(DT, UBAR.center + z @ L.T, a**2, UBAR.shape)
    if initial is None:
        initial = Ellipsoid(np.r_[rng.normal(size=6), np.zeros(3)], np.diag([0.2] * 3 + [0.05] * 3 + [0.01] * 3))
    return ReachTube(MODEL, initial, tube, 6)


def _commitment(tube: ReachTube, start=1.0, seq=1, sent=1.0) -> Commitment:
    return Commitment("uav2", seq, start, tube, UBAR, True, 0.5, 0.0, sent)


def _nested(rng, tube: ControlTube, k: int, steps: int) -> ControlTube:
    """A random tube of `steps` steps whose first sets lie inside tube's sets from step k on."""
    L = np.linalg.cholesky(UBAR.shape)
    a_old, z_old = cone_targets(_commitment(ReachTube(MODEL, Ellipsoid(np.zeros(9), np.eye(9) * 1e-4), tube)),
                                1.0 + k * DT, steps, UBAR)
    shrink = rng.uniform(0, 1, size=steps)
    a = a_old * shrink
    move = rng.normal(size=(steps, 3))
    move *= ((a_old - a) * rng.uniform(0, 1, size=steps) / np.linalg.norm(move, axis=1))[:, None]
    z = z_old + move
    z *= np.minimum(1.0, (1 - a) / np.maximum(np.linalg.norm(z, axis=1), 1e-12))[:, None]
    return ControlTube(DT, UBAR.center + z @ L.T, a**2, UBAR.shape)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(1, 6))
def test_a_nested_tube_from_the_committed_state_stays_inside_on_every_direction(seed, k):
    """Sets inside the committed ones, flown from the committed set itself: the new tube's
    support never exceeds the commitment's on the overlap (random directions and times)."""
    rng = np.random.default_rng(seed)
    old = _tube(rng)
    new_controls = _nested(rng, old.controls, k, STEPS)
    assert nesting_gap(new_controls, 1.0 + k * DT, _commitment(old), UBAR) <= 1e-9
    # The committed tube's own state set at k dt, as the inner ellipsoid it contains: its initial
    # set pushed k steps ahead under the committed centres (a subset of R(k dt)).
    from reach_ca.core.tubes.reach import grid_geometry
    g = grid_geometry(MODEL, DT, STEPS, 0.0, 6)
    c0 = g.phi[k] @ old.initial.center + sum(g.gain[k - 1 - i] @ old.controls.centers[i] for i in range(k))
    start_set = Ellipsoid(c0, g.phi[k] @ old.initial.shape @ g.phi[k].T)
    new = ReachTube(MODEL, start_set, new_controls, 6)
    dirs = rng.normal(size=(40, 3))
    lifted = (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)) @ MODEL.C
    taus = rng.uniform(0, (STEPS - k) * DT, size=15)
    assert np.all(new.support(lifted, taus) <= old.support(lifted, taus + k * DT) + 1e-9)
    assert nesting_excess(_commitment(old), 1.0 + k * DT, start_set, STEPS) <= 1e-9


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(0, 6))
def test_the_excess_is_the_support_difference_of_the_two_tubes(seed, k):
    """nesting_excess against a direct evaluation of both tubes' support functions."""
    rng = np.random.default_rng(seed)
    old = _tube(rng)
    com = _commitment(old)
    fresh_initial = Ellipsoid(old.center(k * DT) + rng.normal(size=9) * 0.3, np.diag(rng.uniform(0.01, 0.3, 9)))
    c = old.controls
    rest = ControlTube(DT, c.centers[k:], c.alpha[k:], c.shape)
    fresh = ReachTube(MODEL, fresh_initial, rest, 6)
    lifted = sphere_directions(128) @ MODEL.C
    taus = np.arange(STEPS - k + 1) * DT
    want = np.max(fresh.support(lifted, taus) - old.support(lifted, taus + k * DT))
    assert nesting_excess(com, 1.0 + k * DT, fresh_initial, STEPS) == pytest.approx(want, abs=1e-9)


def test_off_the_grid_the_cones_refuse_and_the_excess_is_infinite():
    com = _commitment(_tube(np.random.default_rng(1)))
    with pytest.raises(InvalidInput, match="off its grid"):
        cone_targets(com, 1.0 + 0.5 * DT, STEPS, UBAR)
    assert nesting_excess(com, 1.0 + 0.5 * DT, com.tube.initial, STEPS) == np.inf


def test_padding_contains_the_ball_in_every_direction():
    rng = np.random.default_rng(2)
    initial = _tube(rng).initial
    grown = padded(initial, MODEL.C, 0.7)
    d = sphere_directions(200)
    lifted = d @ MODEL.C
    assert np.all(grown.support(lifted) >= initial.support(lifted) + 0.7 - 1e-9)


def test_the_prediction_reads_the_commitment_then_the_full_bound():
    old = _tube(np.random.default_rng(3))
    pred = _commitment(old).prediction(1.0 + 3 * DT, STEPS)
    c = pred.tube.controls
    assert pred.offset == pytest.approx(3 * DT)
    assert c.steps >= 3 + STEPS
    np.testing.assert_allclose(c.centers[:STEPS], old.controls.centers)
    np.testing.assert_allclose(c.alpha[STEPS:], 1.0)
    np.testing.assert_allclose(c.centers[STEPS:], np.tile(UBAR.center, (c.steps - STEPS, 1)))


def test_priority_compares_numbers_as_numbers():
    assert sorted(["uav10", "uav2", "uav1"], key=priority_key) == ["uav1", "uav2", "uav10"]


# -- the cooperating avoider ---------------------------------------------------------------

def _avoider(vid="uav1", **coop) -> CooperativeAvoider:
    design = DesignSettings(dt=DT, steps=STEPS, separation=3.0, refine_iterations=1, nodes=6)
    settings = AvoiderSettings(design=design, track_timeout=5.0, odom_timeout=5.0)
    return CooperativeAvoider.for_vehicle(VEHICLE, (1.0, 0.0, 0.0), (1.2, 1.2, 0.8), settings,
                                          CooperationSettings(vid, **coop))


def _estimate(t, x, v):
    return EgoEstimate(t, np.r_[x, v, 0.0, 0.0, 0.0, 0.0], np.diag([0.01] * 3 + [0.0025] * 3 + [1e-4] * 4), 0.0)


def _track(vid, t, x, v):
    return Track(vid, t, np.asarray(x, float), np.asarray(v, float), np.diag([0.01] * 3 + [0.0025] * 3),
                 "constant_velocity", 1.0, 1.0)


def test_first_plan_is_first_contact_then_plans_nest_in_the_commitment():
    av = _avoider()
    av.update_ego(_estimate(0.0, [0, 0, 20], [2.5, 0, 0]))
    av.update_track(_track("uav2", 0.0, [40, 1, 20], [-2.5, 0, 0]))
    first = av.plan(0.0)
    assert first.commitment is not None and first.commitment.renewed and "first contact" in first.rules
    av.update_ego(_estimate(DT, [2.5 * DT, 0, 20], [2.5, 0, 0]))
    av.update_track(_track("uav2", DT, [40 - 2.5 * DT, 1, 20], [-2.5, 0, 0]))
    second = av.plan(DT)
    assert any(r.startswith("nested") for r in second.rules), second.rules
    assert not second.commitment.renewed
    assert nesting_gap(second.tube, second.start, first.commitment, av.ubar) <= 1e-6


def test_a_peer_whose_commitments_stop_is_predicted_from_its_track_and_declared():
    peer = _avoider("uav2")
    peer.update_ego(_estimate(0.0, [40, 1, 20], [-2.5, 0, 0]))
    peer.update_track(_track("uav1", 0.0, [0, 0, 20], [2.5, 0, 0]))
    commitment = peer.plan(0.0).commitment
    av = _avoider("uav1", link_timeout=1.0)
    av.update_commitment(commitment)
    for t in (0.0, 2.0):
        av.update_ego(_estimate(t, [2.5 * t, 0, 20], [2.5, 0, 0]))
        av.update_track(_track("uav2", t, [40 - 2.5 * t, 1, 20], [-2.5, 0, 0]))
        plan = av.plan(t)
    assert any(r.startswith("link lost: uav2") for r in plan.rules), plan.rules
    assert av.live(2.0) == {}


def test_older_commitments_are_ignored_and_a_heartbeat_refreshes():
    av = _avoider()
    old = _tube(np.random.default_rng(4))
    assert av.update_commitment(_commitment(old, seq=2, sent=1.0))
    assert not av.update_commitment(_commitment(old, seq=1, sent=2.0))
    assert av.update_commitment(replace(av.commitments["uav2"], sent=3.0))
    assert av.commitments["uav2"].sent == 3.0 and av.commitments["uav2"].sequence == 2
    assert not av.update_commitment(Commitment("uav1", 9, 0.0, old, UBAR))   # its own


def test_a_moved_bound_renews_the_commitment():
    av = _avoider()
    av.update_ego(_estimate(0.0, [0, 0, 20], [2.5, 0, 0]))
    av.update_track(_track("uav2", 0.0, [40, 1, 20], [-2.5, 0, 0]))
    av.plan(0.0)
    av.retrim(np.zeros(3))
    av.update_ego(_estimate(DT, [2.5 * DT, 0, 20], [2.5, 0, 0]))
    plan = av.plan(DT)
    assert plan.commitment.renewed and any("the control bound moved" in r for r in plan.rules), plan.rules
    with pytest.raises(InvalidInput, match="retrim"):
        av.retrim([0.0, np.nan, 0.0])


def test_the_attitude_level_cannot_commit():
    design = DesignSettings(dt=DT, steps=STEPS, separation=3.0)
    with pytest.raises(InvalidInput, match="re-linearises"):
        CooperativeAvoider.for_vehicle(replace(QUAD, input_level="attitude"), (0, 0, 0), (3.0, 0.2, 0.2),
                                       AvoiderSettings(design=design), CooperationSettings("uav1"))


def test_nest_values_hold_the_program_to_the_targets():
    a_old, z_old = np.array([0.5, 1.0]), np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(nest_values(a_old, z_old), [0.5, -0.1, 0, 0, 1.0, 0, 0, 0])


def test_after_a_failed_design_the_vehicle_flies_on_in_its_commitment_and_says_so():
    """A cooperating vehicle whose design fails flies its commitment on (what its peers pad for),
    shifted to the plan's start, with a heartbeat (the same commitment, sent now) and the committed
    plan's verdict; not the newest tube that passed its check, which may be older than the
    commitment: here the first plan's, while the commitment is the second's (unsafe, committed)."""
    from reach_ca.core.base.errors import SolverFailure

    av = _avoider()
    av.update_ego(_estimate(0.0, [0, 0, 20], [2.5, 0, 0]))
    av.update_track(_track("uav9", 0.0, [40, 1, 20], [-2.5, 0, 0]))
    first = av.plan(0.0)
    assert first.check.safe and first.commitment is not None
    # A non-cooperative intruder suddenly 3 m ahead: no tube keeps 3 m; the vehicle renews (yield)
    # and commits that unsafe design.
    av.update_ego(_estimate(DT, [2.5 * DT, 0, 20], [2.5, 0, 0]))
    av.update_track(_track("uav9", DT, [2.5 * DT + 3.0, 0.2, 20], [-2.5, 0, 0]))
    second = av.plan(DT)
    assert second.commitment is not None and not second.check.safe, (second.source, second.rules)
    committed = second.commitment

    def failed(*args, **kwargs):
        raise SolverFailure("forced")
    av.designer.design = failed
    av.update_ego(_estimate(2 * DT, [5 * DT, 0, 20], [2.5, 0, 0]))
    third = av.plan(2 * DT)
    assert third.source == "previous" and third.start == pytest.approx(2 * DT), third.message
    shifted = committed.tube.controls.shifted(1, Ellipsoid(av.ubar.center, np.zeros_like(av.ubar.shape)))
    np.testing.assert_allclose(third.tube.centers, shifted.centers)
    np.testing.assert_allclose(third.tube.alpha, shifted.alpha)
    assert third.commitment is not None and third.commitment.sequence == committed.sequence
    assert third.commitment.sent == pytest.approx(2 * DT) and av.own is third.commitment
    assert third.level == "ERROR" and third.check is second.check and "commitment" in third.message
    assert any(r.startswith("hold: ") for r in third.rules), third.rules
