"""The MPC's promise (core.online.mpc): `ControlSetMPC.command` returns an input inside U_k, and
inside U_k+1 too when the hold crosses into it, whatever its solver returned: a solution it calls
optimal_inaccurate that lies outside the sets, no solution (infeasible), a raised SolverFailure. A
solved input inside the sets is flown as the solver gave it; `source` says which happened.

Tolerance: TOL = 1e-9 in normalised units w = L^-1 (u - c) (Mbar = L L^T), i.e. a billionth of
Ubar's size: U_k = E(q_k, alpha_k Mbar) is the ball of radius sqrt(alpha_k) about L^-1 (q_k - c),
and an input counts as inside when its distance to that centre is at most the radius plus TOL.
"""

from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from reach_ca.core.base.errors import SolverFailure
from reach_ca.core.dynamics.levels import level_model
from reach_ca.core.online.mpc import INSIDE_TOLERANCE, ControlSetMPC, project_onto_balls
from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.tubes.control_tube import ControlTube

TOL = 1e-9
STEPS = 6
SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "realistic_head_on.yaml"
MODES = ("real", "inaccurate", "infeasible", "error")


@pytest.fixture(scope="module")
def controller() -> ControlSetMPC:
    sc = load_scenario(SCENARIO)
    return ControlSetMPC(level_model(sc.vehicle), sc.control_bound, sc.settings.dt)


def _excess(mpc: ControlSetMPC, tube: ControlTube, k: int, u: np.ndarray) -> float:
    """How far u lies outside U_k (normalised units; <= 0 inside)."""
    w = np.linalg.solve(np.linalg.cholesky(tube.shape), u - mpc.ubar.center)
    zc = np.linalg.solve(np.linalg.cholesky(tube.shape), tube.centers[k] - mpc.ubar.center)
    return float(np.linalg.norm(w - zc) - tube.a[k])


@st.composite
def situations(draw):
    """A random tube (centres anywhere within twice Ubar, scales 0..1), a time in it and a hold of
    a quarter to a whole step (both in steps), a state and a goal, and how the solver is made to
    answer."""
    floats = st.floats(-1.0, 1.0, allow_nan=False)
    z = np.array(draw(st.lists(st.lists(floats, min_size=3, max_size=3), min_size=STEPS, max_size=STEPS)))
    a = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=STEPS, max_size=STEPS)))
    t = draw(st.floats(0.0, float(STEPS)))
    hold = draw(st.sampled_from((0.25, 0.5, 1.0)))
    state = np.array(draw(st.lists(st.floats(-5.0, 5.0), min_size=6, max_size=6)))
    goal = np.array(draw(st.lists(st.floats(-30.0, 30.0), min_size=3, max_size=3)))
    push = draw(st.floats(1e-6, 0.5))
    return 2.0 * z, a, t, hold, state, goal, draw(st.sampled_from(MODES)), push


def _tube(mpc: ControlSetMPC, z: np.ndarray, a: np.ndarray) -> ControlTube:
    centers = mpc.ubar.center + z @ np.linalg.cholesky(mpc.ubar.shape).T
    return ControlTube(mpc.dt, centers, a ** 2, mpc.ubar.shape)


def _forced(mpc: ControlSetMPC, mode: str, push: float, seen: dict):
    """A stand-in for mpc.qp.solve: the real solve, then the answer `mode` asks for. 'real'
    keeps it; 'inaccurate' reports optimal_inaccurate with w_0 moved `push` outside U_k0;
    'infeasible' reports infeasible with no solution; 'error' raises SolverFailure."""
    real = mpc.qp.solve

    def solve(x0, drift, reference, zc, a, next_ball):
        if mode == "error":
            raise SolverFailure("forced by the test")
        status, w, seconds = real(x0, drift, reference, zc, a, next_ball)
        if mode == "infeasible":
            status, w = "infeasible", None
        elif mode == "inaccurate" and w is not None:
            w = np.array(w)
            z0, r = zc[0], float(a[0])
            away = w[0] - z0 if np.linalg.norm(w[0] - z0) > 1e-9 else np.array([1.0, 0.0, 0.0])
            w[0] = z0 + (r + push) * away / np.linalg.norm(away)
            status = "optimal_inaccurate"
        seen["w0"] = None if w is None else np.array(w[0])
        seen["status"] = status
        return status, w, seconds

    return solve


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(situations())
def test_every_command_is_inside_its_sets_whatever_the_solver_returned(controller, situation):
    z, a, t, hold, state, goal, mode, push = situation
    mpc = controller
    t, hold = t * mpc.dt, hold * mpc.dt
    tube = _tube(mpc, z, a)
    x0 = np.zeros(mpc.model.n)
    x0[:6] = state
    seen = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mpc.qp, "solve", _forced(mpc, mode, push, seen))
        cmd = mpc.command(x0, goal, tube, 0.0, t, hold)
    k0, k_end = tube.index_at(t), tube.index_at(t + hold - 1e-9)
    ks = sorted({k0, k_end})
    meet = len(ks) == 1 or project_onto_balls(
        np.zeros(3), [(np.linalg.solve(mpc.L, tube.centers[k] - mpc.ubar.center), tube.a[k]) for k in ks]) is not None
    assert np.all(np.isfinite(cmd.u))
    if meet:
        assert max(_excess(mpc, tube, k, cmd.u) for k in ks) <= TOL, (mode, cmd.source, cmd.reason)
    else:
        # No input is in both; the later set holds the rest of the hold.
        assert cmd.source == "fallback" and "do not meet" in cmd.reason
        assert _excess(mpc, tube, k_end, cmd.u) <= TOL
    if mode in ("infeasible", "error"):
        assert cmd.source == "fallback" and cmd.status == "nominal", cmd
        assert ("SolverError" in cmd.reason or "solver error" in cmd.reason) if mode == "error" \
            else "infeasible" in cmd.reason, cmd.reason
    elif mode == "inaccurate" and meet and seen["w0"] is not None:
        assert cmd.source == "projected" and "optimal_inaccurate" in cmd.reason, cmd
    if cmd.source == "solved":
        assert np.array_equal(cmd.u, mpc.ubar.center + mpc.L @ seen["w0"]), "a solved input must be flown as given"


def test_a_solved_command_is_left_as_the_solver_gave_it(controller):
    """Inside sets that do not bind, the solver's own input is flown, to the last bit."""
    mpc = controller
    tube = ControlTube.constant(mpc.ubar, mpc.dt, STEPS)
    seen = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mpc.qp, "solve", _forced(mpc, "real", 0.0, seen))
        x0 = np.zeros(mpc.model.n)
        cmd = mpc.command(x0, np.array([3.0, 1.0, 0.5]), tube, 0.0, 0.2 * mpc.dt, 0.5 * mpc.dt)
    assert seen["status"] == "optimal"
    assert cmd.source == "solved" and cmd.status == "tracking", cmd
    assert np.array_equal(cmd.u, mpc.ubar.center + mpc.L @ seen["w0"])
    assert np.linalg.norm(seen["w0"]) > 1e-3, "the goal must ask for an input off the centre: nothing was tested"


def test_an_inaccurate_solution_outside_one_set_is_projected_onto_it_exactly(controller):
    """Within one step (no crossing) the projection is the nearest point of the ball, along the ray
    from its centre."""
    mpc = controller
    z = np.tile([0.2, -0.1, 0.05], (STEPS, 1))
    tube = _tube(mpc, z, np.full(STEPS, 0.3))
    seen = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mpc.qp, "solve", _forced(mpc, "inaccurate", 0.2, seen))
        cmd = mpc.command(np.zeros(mpc.model.n), np.array([20.0, 5.0, 0.0]), tube, 0.0, 0.2 * mpc.dt, 0.5 * mpc.dt)
    zc = z[0]
    expected = zc + 0.3 * (seen["w0"] - zc) / np.linalg.norm(seen["w0"] - zc)
    assert cmd.source == "projected"
    np.testing.assert_allclose(np.linalg.solve(mpc.L, cmd.u - mpc.ubar.center), expected, atol=1e-12)
    assert "outside U_0" in cmd.reason and cmd.set_index == 0


def test_sets_that_do_not_meet_fly_the_later_centre_and_say_so(controller):
    mpc = controller
    z = np.array([[0.6, 0.0, 0.0], [-0.6, 0.0, 0.0]] * (STEPS // 2))
    tube = _tube(mpc, z, np.full(STEPS, 0.2))
    cmd = mpc.command(np.zeros(mpc.model.n), np.zeros(3), tube, 0.0, 0.75 * mpc.dt, 0.5 * mpc.dt)   # across dt
    assert cmd.source == "fallback" and "U_0 and U_1 do not meet" in cmd.reason, cmd
    np.testing.assert_array_equal(cmd.u, tube.centers[1])


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-2.0, 2.0), min_size=9, max_size=9), st.floats(0.05, 1.5), st.floats(0.05, 1.5))
def test_the_projection_onto_two_balls_is_the_nearest_point_of_their_intersection(numbers, r1, r2):
    """Against a small convex solve of the same projection (to the solver's accuracy)."""
    p, c1, c2 = (np.array(numbers[i:i + 3]) for i in (0, 3, 6))
    got = project_onto_balls(p, [(c1, r1), (c2, r2)])
    x = cp.Variable(3)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x - p)), [cp.norm(x - c1) <= r1, cp.norm(x - c2) <= r2])
    prob.solve(solver=cp.CLARABEL)
    if np.linalg.norm(c1 - c2) > r1 + r2 + 1e-9:
        assert got is None
        return
    if got is None:
        assert np.linalg.norm(c1 - c2) > r1 + r2 - 1e-9      # touching, to rounding
        return
    assert np.linalg.norm(got - c1) <= r1 + INSIDE_TOLERANCE and np.linalg.norm(got - c2) <= r2 + INSIDE_TOLERANCE
    assert prob.status == cp.OPTIMAL
    assert np.linalg.norm(got - p) <= np.linalg.norm(x.value - p) + 1e-6


def _terms(mpc: ControlSetMPC, goal):
    """(discrete Phi, Gamma, state weights, terminal P) of the MPC's cost, from the model."""
    from scipy.linalg import solve_discrete_are

    from reach_ca.core.dynamics.models import discretise
    phi, gamma = discretise(mpc.model, mpc.dt)
    q = mpc._state_weights(mpc.model)
    p_term = solve_discrete_are(phi, gamma @ mpc.L, np.diag(q), mpc.settings.effort_weight * np.eye(mpc.model.m))
    return phi, gamma, q, 0.5 * (p_term + p_term.T)


def _reference_w(mpc: ControlSetMPC, x0, goal, zc, a, next_ball, drift) -> np.ndarray:
    """The MPC's program written out with the states as variables (CVXPY, Clarabel): the
    independent formulation the condensed one must agree with."""
    n, m, h = mpc.model.n, mpc.model.m, mpc.settings.horizon
    phi, gamma, q, p_term = _terms(mpc, goal)
    w, x = cp.Variable((h, m)), cp.Variable((h + 1, n))
    u = mpc.ubar.center + w @ mpc.L.T
    err = x[1:] - mpc._reference(x0, goal)
    cost = (cp.sum_squares(err @ np.diag(np.sqrt(q))) + mpc.settings.effort_weight * cp.sum_squares(w)
            + cp.quad_form(err[h - 1], p_term))
    cons = [x[0] == x0, x[1:] == x[:-1] @ phi.T + u @ gamma.T + np.tile(drift, (h, 1)),
            cp.norm(w - zc, 2, axis=1) <= a, cp.norm(w[0] - next_ball[0], 2) <= next_ball[1]]
    cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL, canon_backend=cp.SCIPY_CANON_BACKEND)
    return np.array(w.value)


def _flown_cost(mpc: ControlSetMPC, x0, goal, drift, w) -> float:
    """The cost of inputs w (h, m) by flying the discrete model step by step."""
    phi, gamma, q, p_term = _terms(mpc, goal)
    ref, x, cost = mpc._reference(x0, goal), np.array(x0, dtype=float), 0.0
    for i in range(mpc.settings.horizon):
        x = phi @ x + gamma @ (mpc.ubar.center + mpc.L @ w[i]) + drift
        e = x - ref[i]
        cost += e @ (q * e) + mpc.settings.effort_weight * w[i] @ w[i]
    return float(cost + e @ p_term @ e)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(situations())
def test_the_condensed_program_has_the_optimum_of_the_program_with_states(controller, situation):
    """The command's program (states eliminated) against the program with the states as
    variables: inside every set, and a cost (flown step by step) no larger, to the solvers'
    accuracy, wherever both solve."""
    z, a, t, hold, state, goal, _, _ = situation
    mpc = controller
    h = mpc.settings.horizon
    x0 = np.zeros(mpc.model.n)
    x0[:6] = state
    zc, scales = np.resize(z, (h, 3)), np.resize(a, h)
    scales[0] = max(scales[0], 0.05)
    drift = mpc._drift_gain @ np.array([0.3, -0.2, 0.1])
    next_ball = (zc[0] + 0.5 * scales[0] * np.array([1.0, 0.0, 0.0]), scales[0])
    status, w, _ = mpc.qp.solve(x0, drift, mpc._reference(x0, goal), zc, scales, next_ball)
    assert status == "optimal", status
    ref = _reference_w(mpc, x0, goal, zc, scales, next_ball, drift)
    assert np.all(np.linalg.norm(w - zc, axis=1) <= scales + 1e-7)
    assert np.linalg.norm(w[0] - next_ball[0]) <= next_ball[1] + 1e-7
    mine, theirs = _flown_cost(mpc, x0, goal, drift, w), _flown_cost(mpc, x0, goal, drift, ref)
    assert mine <= theirs + 1e-6 * (1.0 + abs(theirs)), (mine, theirs)
    np.testing.assert_allclose(w[0], ref[0], atol=1e-3)
