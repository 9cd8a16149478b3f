"""The controller's side of the ancillary feedback (core.online.ancillary): z integrated from the
tube's start matches the nominal model simulated independently, the command is v + K (x - z)
inside Ubar while the error is in its set, and a correction beyond the tightening is scaled back
to it and declared; the core loop's pilot flies it."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from reach_ca.core.online.ancillary import FeedbackTracker
from reach_ca.core.online.mpc import MPCCommand
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.sim.closed_loop import avoider_for

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


@pytest.fixture(scope="module")
def feedback():
    sc = load_scenario(SCENARIOS / "realistic_head_on.yaml")
    av = avoider_for(sc, measure_model=False)
    av.set_disturbance(av.disturbance.centred_at([0.3, -0.2, 0.1]))
    av.update_ego(sc.ego)
    for tr in sc.tracks:
        av.update_track(tr)
    plan = av.plan(0.0)
    assert plan.feedback is not None and plan.feedback.start == plan.start
    return plan.feedback


def test_z_is_the_nominal_model_from_the_tubes_start(feedback):
    f = feedback
    tr = FeedbackTracker(f)
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.02, 0.15, 12))
    vs = f.ubar_center + rng.uniform(-0.2, 0.2, (12, 3)) * np.sqrt(np.diag(f.ubar_shape))
    z, t0 = f.z0.copy(), f.start
    for t, v in zip(times, vs):      # v: the set input held over [t0, t]
        sol = solve_ivp(lambda _t, x, u=v: f.A @ x + f.B @ u + f.E @ f.w_hat, (t0, t), z, rtol=1e-10, atol=1e-12)
        z, t0 = sol.y[:, -1], t
        assert np.allclose(tr.advance(t, v), z, atol=1e-7)


def test_the_command_is_v_plus_k_e_inside_ubar_or_declared(feedback):
    f = feedback
    tr = FeedbackTracker(f)
    tr.advance(0.5, f.ubar_center)
    lfac = np.linalg.cholesky(f.ubar_shape)
    v = f.ubar_center + (1 - f.beta[2]) * lfac @ np.array([0.6, 0.0, 0.8])      # on the tightened boundary
    small = tr.z.copy()
    small[0:3] += [0.05, -0.03, 0.02]
    cmd = tr.apply(MPCCommand(v, 2, "tracking", "", source="solved", reason="r"), small, 0.5)
    assert np.allclose(cmd.u, v + f.gain @ (small - tr.z)) and cmd.source == "solved"
    assert np.linalg.norm(np.linalg.solve(lfac, cmd.u - f.ubar_center)) <= 1 + 1e-9
    far = tr.z.copy()
    far[0:3] += [30.0, 0.0, 0.0]
    cmd = tr.apply(MPCCommand(v, 2, "tracking", "", source="solved", reason="r"), far, 0.5)
    assert cmd.source == "feedback_clipped" and "scaled back" in cmd.reason
    assert np.linalg.norm(np.linalg.solve(lfac, cmd.u - f.ubar_center)) <= 1 + 1e-9
