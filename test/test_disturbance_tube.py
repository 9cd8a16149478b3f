"""The disturbance's term in the ego tube (core.tubes.disturbance_term) against computations that
do not use it.

References, none from reach_ca.core.tubes:
- brute force: trajectories of x' = A x + B u + E w (open loop) and of the rigid-tube closed loop
  x' = A x + B (v + K (x - z)) + E w, z' = A z + B v + E w_hat (z(0) = x(0)), each with the
  exact zero-order-hold step of scipy's expm on a sub-grid, w(t) piecewise constant and random
  in W, v in the sets: every sampled l'x(t) stays below the tube's support; and the extreme
  choice (per sub-interval the w and v that maximise l'x(t)) comes within the sub-grid's loss;
- the sqrt integral with scipy.integrate.quad (adaptive), the w_hat term with quad of Phi E;
- the error set's invariance: the linear error system under random w stays inside Ee(t), and
  u = v + K e stays inside Ubar for v in the tightened sets.
Model: the small quadrotor's attitude level at 5 m/s (drag, the trim's constant state).
"""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm

from reach_ca.core.design.feedback import FeedbackSettings, tube_disturbance
from reach_ca.core.dynamics.levels import control_bound, disturbance_input, level_model
from reach_ca.core.dynamics.models import FlightController, InnerLoop, Vehicle
from reach_ca.core.sets.ellipsoid import Ellipsoid, EllipsoidSum
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.tubes.disturbance_term import disturbance_width, tightening
from reach_ca.core.tubes.reach import ReachTube

DT, STEPS, SUB = 0.2, 10, 8
VEL = np.array([5.0, 0.0, 0.0])
W_HAT = np.array([0.2, -0.1, 0.05])
W_SHAPE = np.diag([0.5, 0.4, 0.3]) ** 2


def vehicle():
    return Vehicle(1.0, np.diag([0.01, 0.01, 0.018]), input_level="attitude", drag=(0.4, 0.4, 0.2),
                   inner_loop=InnerLoop(tau=(0.23, 0.23)), controller=FlightController(max_thrust=25.0))


def setup(feedback: bool):
    v = vehicle()
    model = level_model(v, VEL)
    ubar = control_bound(v, [0.0, 0.0, 0.0], [3.0, 0.2094, 0.2094], VEL)
    dist = tube_disturbance(model, ubar.shape, W_HAT, W_SHAPE, FeedbackSettings(mode="on" if feedback else "off"))
    x0 = np.zeros(model.n)
    x0[3:6], x0[-1] = VEL, 1.0
    cov = np.diag([0.05] * 3 + [0.02] * 3 + [0.005] * 2 + [0.0])
    rng = np.random.default_rng(3)
    centers = ubar.center + rng.uniform(-0.3, 0.3, (STEPS, 3)) * np.sqrt(np.diag(ubar.shape))
    controls = ControlTube(DT, centers, rng.uniform(0.1, 0.5, STEPS), ubar.shape)
    tube = ReachTube(model, Ellipsoid(x0, cov), controls, 8, dist)
    return model, ubar, dist, tube


def factor(m):
    w, v = np.linalg.eigh(m)
    return v * np.sqrt(np.maximum(w, 0.0))


def zoh(a, inputs, h):
    """Exact step maps over h of x' = a x + sum_j b_j u_j: (Phi, [G_j])."""
    n = a.shape[0]
    b = np.hstack(inputs)
    aug = np.zeros((n + b.shape[1],) * 2)
    aug[:n, :n], aug[:n, n:] = a, b
    big = expm(aug * h)
    out, at = [], n
    for bj in inputs:
        out.append(big[:n, at:at + bj.shape[1]])
        at += bj.shape[1]
    return big[:n, :n], out


def fly(model, dist, tube, rng, count, extreme_l=None, t_end=None):
    """Positions l'x(t_end) of `count` flights (rows: flights), w random piecewise constant in W on
    the sub-grid, v random in the sets; with extreme_l (n,), one flight per call choosing v and w
    to maximise l'x(t_end) (t_end on the sub-grid). Returns x(t_end) (count, n)."""
    a, b, e = model.A, model.B, dist.E
    k_gain = dist.gain
    h = DT / SUB
    n_sub = int(round(t_end / h))
    ctl = tube.controls
    lq, lw = factor(ctl.shape), factor(dist.shape)
    x = np.tile(tube.initial.center, (count, 1))
    if extreme_l is not None:
        m0, lt = tube.initial.shape, expm(a.T * t_end) @ extreme_l
        x = x + (m0 @ lt) / np.sqrt(lt @ m0 @ lt)
    else:
        d = rng.normal(size=(count, model.n))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        x = x + d @ factor(tube.initial.shape).T
    phi, (gb, ge) = zoh(a, [b, e], h)
    if k_gain is not None:
        ak = a + b @ k_gain
        phik, (_, gek) = zoh(ak, [b, e], h)
    z = x.copy()
    for j in range(n_sub):
        k = min(j // SUB, ctl.steps - 1)
        left = t_end - (j + 1) * h
        if extreme_l is None:
            uv = rng.normal(size=(count, 3))
            uv /= np.linalg.norm(uv, axis=1, keepdims=True)
            v = ctl.centers[k] + np.sqrt(ctl.alpha[k]) * rng.uniform(0.5, 1.0, (count, 1)) * uv @ lq.T
            uw = rng.normal(size=(count, 3))
            uw /= np.linalg.norm(uw, axis=1, keepdims=True)
            w = W_HAT + uw @ lw.T
        else:
            gv = (expm(a * left) @ gb).T @ extreme_l
            v = ctl.centers[k] + ctl.alpha[k] * ctl.shape @ gv / np.sqrt(ctl.alpha[k] * gv @ ctl.shape @ gv)
            v = v[None]
            lag = expm((a if k_gain is None else ak) * left) @ (ge if k_gain is None else gek)
            gw = lag.T @ extreme_l
            w = (W_HAT + dist.shape @ gw / np.sqrt(gw @ dist.shape @ gw))[None]
        if k_gain is None:
            x = x @ phi.T + v @ gb.T + w @ ge.T
        else:
            # error e = x - z under the feedback, nominal z under v and w_hat: x = z + e.
            e_err = x - z
            z = z @ phi.T + v @ gb.T + W_HAT @ ge.T
            e_err = e_err @ phik.T + (w - W_HAT) @ gek.T
            x = z + e_err
    return x


@pytest.mark.parametrize("feedback", [False, True])
def test_support_bounds_and_is_reached_by_disturbed_flights(feedback):
    model, _, dist, tube = setup(feedback)
    rng = np.random.default_rng(0)
    t_end = 1.4
    flights = fly(model, dist, tube, rng, 400, t_end=t_end)
    dirs = rng.normal(size=(12, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ls = dirs @ model.C
    rho = tube.support(ls, t_end)
    assert np.all(flights @ ls.T <= rho + 1e-9)
    for l, r in zip(ls[:4], rho[:4]):
        best = fly(model, dist, tube, rng, 1, extreme_l=l, t_end=t_end)[0] @ l
        assert best <= r + 1e-9
        assert r - best <= 2e-3 * max(1.0, abs(r)), (r, best)


@pytest.mark.parametrize("feedback", [False, True])
def test_disturbance_term_against_adaptive_quadrature(feedback):
    model, _, dist, tube = setup(feedback)
    calm = ReachTube(model, tube.initial, tube.controls, 8)
    a_d = model.A if dist.gain is None else model.A + model.B @ dist.gain
    lw = factor(dist.shape)
    rng = np.random.default_rng(1)
    for t in (0.2, 0.7, 1.33, 2.0):
        l = rng.normal(size=3) @ model.C
        spread = quad(lambda s, l=l: np.linalg.norm(lw.T @ dist.E.T @ expm(a_d.T * s) @ l), 0.0, t,
                      epsabs=1e-11, limit=200)[0]
        mean = sum(quad(lambda s, i=i, l=l: (l @ expm(model.A * s) @ dist.E)[i], 0.0, t, epsabs=1e-12)[0] * W_HAT[i]
                   for i in range(3))
        term = tube.support(l, t) - calm.support(l, t)
        assert term == pytest.approx(mean + spread, rel=1e-6, abs=1e-9)


def test_sets_carry_the_same_term_as_the_support():
    model, _, dist, tube = setup(True)
    rng = np.random.default_rng(2)
    ks = np.arange(0, STEPS)
    for phase in (0.0, 0.07):
        c, q, w = tube.stacked_sets(phase, ks, model.C)
        for t in (1, 5, 9):
            ell = rng.normal(size=3)
            s = EllipsoidSum(c[t], q[t], w[t])
            assert s.support(ell) == pytest.approx(tube.support(ell @ model.C, ks[t] * DT + phase), rel=1e-9)
        assert np.allclose(c[4], model.C @ tube.center(4 * DT + phase))


def test_error_set_invariance_and_tightening():
    """The closed loop's error under random w stays inside Ee(t), and u = v + K e stays in Ubar for
    v in E(c, (1 - beta_k)^2 Mbar)."""
    model, ubar, dist, tube = setup(True)
    beta = tightening(model, dist, ubar.shape, DT, STEPS, 8)
    assert np.all(np.diff(beta) >= -1e-12) and 0 < beta[-1] < 1
    err = ReachTube(model, Ellipsoid(np.zeros(model.n), np.zeros((model.n, model.n))),
                    ControlTube(DT, np.zeros((STEPS, 3)), np.zeros(STEPS), ubar.shape), 8,
                    type(dist)(dist.E, np.zeros(3), dist.shape, dist.gain))
    rng = np.random.default_rng(4)
    ak = model.A + model.B @ dist.gain
    h = DT / SUB
    phik, (gek,) = zoh(ak, [dist.E], h)
    e = np.zeros((300, model.n))
    lfac = np.linalg.cholesky(ubar.shape)
    lw = factor(dist.shape)
    dirs = rng.normal(size=(20, model.n))
    rho = err.support(dirs, (np.arange(STEPS * SUB) + 1) * h)           # (times, directions), one batch
    for j in range(STEPS * SUB):
        uw = rng.normal(size=(len(e), 3))
        uw /= np.linalg.norm(uw, axis=1, keepdims=True)
        e = e @ phik.T + (uw @ lw.T) @ gek.T
        k = j // SUB
        assert np.all(e @ dirs.T <= rho[j] + 1e-9)
        # the tightening: ||L^-1 K e|| <= beta_k, so any v in the tightened set keeps u in Ubar.
        ke = np.linalg.solve(lfac, dist.gain @ e.T).T
        assert np.max(np.linalg.norm(ke, axis=1)) <= beta[k] + 1e-9
        v_dir = rng.normal(size=(len(e), 3))
        v_dir /= np.linalg.norm(v_dir, axis=1, keepdims=True)
        u = ubar.center + (1 - beta[k]) * v_dir @ lfac.T + ke @ lfac.T
        assert np.all(np.linalg.norm(np.linalg.solve(lfac, (u - ubar.center).T), axis=0) <= 1 + 1e-9)


def test_feedback_bounds_the_width_open_loop_does_not():
    model, ubar, dist, _ = setup(True)
    wide = [disturbance_width(model, dist.open_loop(), DT, 25, 8, at=t) for t in (2.0, 5.0)]
    held = [disturbance_width(model, dist, DT, 25, 8, at=t) for t in (2.0, 5.0)]
    assert wide[1] > 3 * wide[0] * 0.9          # open loop grows about like t^2 (drag slows it)
    assert held[1] < 1.5 * held[0] and held[1] < wide[1] / 4
    assert np.allclose(disturbance_input(model)[3:6], np.eye(3))
