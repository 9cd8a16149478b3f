"""The avoider and the model-error measurement with the disturbance W and the ancillary feedback:
what a plan reports, that its sets leave the feedback its share of the bound, that a W the bound
cannot carry is refused (declared), and that the nonlinear airframe flown in W with the feedback
stays inside the tube that carries them."""

from pathlib import Path

import numpy as np
import pytest

from reach_ca.core.design.feedback import FeedbackSettings, tube_disturbance
from reach_ca.core.design.nonlinear_check import check_nonlinear
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.levels import control_bound, level_model
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.sim.closed_loop import avoider_for
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.tubes.disturbance_term import tightening
from reach_ca.core.tubes.reach import ReachTube

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIOS / "realistic_head_on.yaml")


def first_plan(scenario, w=None):
    av = avoider_for(scenario, measure_model=False)
    if w is not None:
        av.set_disturbance(w)
    av.update_ego(scenario.ego)
    for tr in scenario.tracks:
        av.update_track(tr)
    return av, av.plan(0.0)


def test_the_plan_carries_w_with_the_feedback_and_leaves_it_its_share(scenario):
    assert not scenario.vehicle.disturbance.is_zero            # the shipped vehicle file has a bound
    av, plan = first_plan(scenario)
    assert plan.level == "OK" and plan.check.safe, plan.message
    td = plan.ego_tube.disturbance
    assert td is not None and td.feedback
    assert 0.2 < plan.disturbance_width_m <= 1.0
    assert plan.disturbance_width_open_loop_m > 3.0 * plan.disturbance_width_m
    beta = av.designer.beta
    assert 0.0 < beta.max() < 1.0
    lfac = np.linalg.cholesky(av.ubar.shape)
    z = np.linalg.solve(lfac, (plan.tube.centers - av.ubar.center).T).T
    assert np.all(np.linalg.norm(z, axis=1) + plan.tube.a <= 1.0 - beta + 1e-6)


def test_set_disturbance_replaces_the_vehicle_files(scenario):
    _, calm = first_plan(scenario, Disturbance.none())
    assert calm.ego_tube.disturbance is None and calm.disturbance_width_m is None
    _, windy = first_plan(scenario, Disturbance.from_bound([0.6, 0.6, 0.4], bias=[0.5, 0.0, 0.0]))
    assert np.allclose(windy.ego_tube.disturbance.center, [0.5, 0.0, 0.0])   # heading 0: same axes
    with pytest.raises(ValueError, match="Disturbance"):
        first_plan(scenario)[0].set_disturbance([0.1, 0.1, 0.1])


def test_a_disturbance_beyond_the_bound_is_refused_and_declared(scenario):
    _, plan = first_plan(scenario, Disturbance.from_bound(4.0))
    assert plan.level == "ERROR" and plan.source == "fallback"
    assert "beta >= 1" in plan.message


def test_the_airframe_in_w_with_the_feedback_stays_in_the_tube(scenario):
    """Nonlinear flights in W (w on its boundary every step) with u = v + K (x - z) stay inside
    the tube with W and the feedback, and W does move them (against the same flights calm)."""
    v = scenario.vehicle
    vel = np.array([5.0, 0.0, 0.0])
    model = level_model(v, vel)
    ubar = control_bound(v, [0.0, 0.0, 0.0], [3.0, 0.2094, 0.2094], vel)
    w = v.disturbance
    td = tube_disturbance(model, ubar.shape, w.center, w.shape, FeedbackSettings())
    beta = tightening(model, td, ubar.shape, 0.2, 25, 8)
    x0 = np.zeros(model.n)
    x0[3:6], x0[-1] = vel, 1.0
    x0[7] = ubar.center[2]
    initial = Ellipsoid(x0, np.diag([0.09] * 3 + [0.01] * 3 + [1e-4] * 2 + [0.0]))
    bound = ControlTube(0.2, np.tile(ubar.center, (25, 1)), (1.0 - beta) ** 2, ubar.shape)
    windy = check_nonlinear(v, ReachTube(model, initial, bound, 8, td), samples=8)
    calm = check_nonlinear(v, ReachTube(model, initial, bound, 8), samples=8)
    assert windy.max_excursion <= 0.05
    assert np.max(np.abs(windy.positions - calm.positions)) > 0.1
