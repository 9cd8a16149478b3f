"""The thrust and drag fit in turbulence: the filter error method (maximum likelihood with a
Kalman filter on a disturbance state).

Why not least squares on increments (fit.fit_translation's `least-squares`): in gusts the force
the drag makes is D (v - w_air(t)) with w_air unknown, so the equation's error D w_gust(t) is
coloured (Dryden: correlation times of seconds to tens of seconds) and the logged velocity and
thrust answer it through the flight controller's feedback. The regressors are then correlated
with the error and least squares is biased (the closed-loop identification problem: drag and
thrust scale both come out low, by half at 1.5 m/s gusts). The standard answer, for aircraft in
turbulence the filter error method (Jategaonkar, Flight Vehicle System Identification, ch. 5;
Ljung's direct prediction-error method with a noise model), puts the disturbance in the model:

  v' = a F - D v + d + w_v,    d' = w_d,     y_k = v(t_k) + e_k          (per world axis)

with F = T b_j the logged thrust along the logged thrust direction (a the thrust scale times
the direction gain), d the unknown steady-plus-gust acceleration (a random walk of intensity
q_d), w_v white acceleration (q_v), e the velocity estimate's noise (variance r); z has -g too.
The steady-state Kalman filter's one-step innovations eps_k(theta) are white when the model is
right, whatever the feedback, so maximising their likelihood, sum log S + eps^2 / S, is
consistent in closed loop. For given (D, q_d, q_v, r) the filter is linear and time-invariant
and eps is affine in a and in each segment's initial state, which are solved for by linear least
squares; the four remain for a bounded quasi-Newton search. The steady acceleration c is the
mean of the filter's d over the samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.signal import lfilter, ss2tf

from reach_ca.core.base.errors import InvalidInput

__all__ = ["AxisFit", "fit_axis", "BETA_MAX", "R_MIN"]

# The disturbance state is the slow part of what the model leaves (wind, gusts of seconds and
# longer): its rate beta at most 1/s. Faster unexplained acceleration is the white w_v, which
# the filter cannot carry from one sample to the next: without the bound, on a log whose thrust
# steps the model times imperfectly (a motor lag of a fraction of a sample), the likelihood
# prefers a fast d that follows every step and the thrust gain collapses (rotorpy: half).
BETA_MAX = 1.0
# The velocity estimate's noise variance is at least (1 mm/s)^2: a simulator's exact velocity
# would otherwise make every innovation a one-sample difference.
R_MIN = 1e-6


@dataclass(frozen=True)
class AxisFit:
    """One world axis: gain a (m/s^2 per unit of F), drag D (1/s), steady acceleration c (m/s^2,
    the mean of the filtered d), q_d ((m/s^2)^2/s), q_v ((m/s^2)^2 s), r ((m/s)^2), the
    innovations' rms (m/s) and the samples used."""

    gain: float
    drag: float
    bias: float
    q_d: float
    q_v: float
    r: float
    beta: float
    rms: float
    samples: int


_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def _discrete(drag: float, q_d: float, q_v: float, beta: float, dt: float):
    """(Phi (2, 2), Gamma (2,) per unit acceleration input, Q (2, 2)) of x = (v, d) over dt: Phi
    and Gamma in closed form, Q = int_0^dt Phi(s) diag(q_v, q_d) Phi(s)' ds by 8-point
    Gauss-Legendre (its integrand is a sum of exponentials over 0.01 to 0.1 s: exact to rounding).
    Elementwise arithmetic only: these 2 x 2 operations run thousands of times per fit."""
    def entries(t):
        e1, e2 = np.exp(-drag * t), np.exp(-beta * t)
        gap = drag - beta
        m = (e2 - e1) / gap if abs(gap) > 1e-9 else t * e1
        return e1, e2, m
    e1, e2, m = entries(dt)
    phi = np.array([[e1, m], [0.0, e2]])
    s_n = 0.5 * dt * (_GL_X + 1.0)
    w_n = 0.5 * dt * _GL_W
    n1, n2, nm = entries(s_n)
    q = np.array([[np.sum(w_n * (q_v * n1 * n1 + q_d * nm * nm)), np.sum(w_n * q_d * nm * n2)],
                  [0.0, np.sum(w_n * q_d * n2 * n2)]])
    q[1, 0] = q[0, 1]
    gam = np.array([(1.0 - e1) / drag if drag > 1e-9 else dt, 0.0])
    return phi, gam, q


def _inv2(m: np.ndarray) -> np.ndarray:
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return np.array([[m[1, 1], -m[0, 1]], [-m[1, 0], m[0, 0]]]) / det


def _riccati(phi: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """The filter's steady prior covariance P (2, 2) for y = x[0] + e, var(e) = r: the discrete
    algebraic Riccati equation by the structured doubling algorithm (quadratic convergence)."""
    a, g, h = phi.T.copy(), np.array([[1.0 / r, 0.0], [0.0, 0.0]]), q.copy()
    eye = np.eye(2)
    for _ in range(60):
        w = _inv2(eye + g @ h)
        a_w = a @ w
        h_new = h + a.T @ h @ w @ a
        g = g + a_w @ g @ a.T
        a = a_w @ a
        done = np.max(np.abs(h_new - h)) <= 1e-13 * max(np.max(np.abs(h_new)), 1e-300)
        h = h_new
        if done:
            break
    return 0.5 * (h + h.T)


@dataclass(frozen=True)
class _Filter:
    """The steady-state innovation filter: x^_{k+1} = Ac x^_k + L y_k + Gamma u_k, eps_k = y_k - x^_k[0]."""

    ac: np.ndarray
    gain: np.ndarray
    gamma: np.ndarray
    s: float


def _filter(theta, dt: float) -> _Filter:
    drag, q_d, q_v, r, beta = float(theta[0]), *np.exp(theta[1:5])
    phi, gam, q = _discrete(drag, q_d, q_v, beta, dt)
    h = np.array([[1.0, 0.0]])
    p = _riccati(phi, q, r)
    s = float(p[0, 0] + r)
    lk = phi @ p[:, 0] / s
    return _Filter(phi - np.outer(lk, h[0]), lk, gam, s)


def _response(f: _Filter, inputs: np.ndarray, out: np.ndarray) -> np.ndarray:
    """out' x^ (N,) for x^ driven by inputs (N, 2) (the state's input columns) from x^_0 = 0."""
    res = np.zeros(len(inputs))
    for j in range(2):
        b_col = np.zeros((2, 1))
        b_col[j, 0] = 1.0
        num, den = ss2tf(f.ac, b_col, out[None, :], np.zeros((1, 1)))
        res += lfilter(num[0], den, inputs[:, j])
    return res


def _free(f: _Filter, n: int, out: np.ndarray) -> np.ndarray:
    """out' Ac^k e_i (N, 2): the response to each initial state (the impulse response one step on)."""
    impulse = np.zeros(n + 1)
    impulse[0] = 1.0
    cols = np.zeros((n, 2))
    for j in range(2):
        b_col = np.zeros((2, 1))
        b_col[j, 0] = 1.0
        num, den = ss2tf(f.ac, b_col, out[None, :], np.zeros((1, 1)))
        cols[:, j] = lfilter(num[0], den, impulse)[1:]
    return cols


def _design(f: _Filter, pieces, out: np.ndarray):
    """For each piece (y, F, g): the part of out' x^ that does not depend on (a, x0), its
    derivative in a, and the free responses."""
    fixed, per_a, free = [], [], []
    for y, force, const in pieces:
        zero = np.zeros(len(y))
        fixed.append(_response(f, np.column_stack([f.gain[0] * y + f.gamma[0] * const, f.gain[1] * y]), out))
        per_a.append(np.column_stack([_response(f, np.column_stack([f.gamma[0] * force, zero]), out),
                                      _response(f, np.column_stack([f.gamma[0] + zero, zero]), out)]))
        free.append(_free(f, len(y), out))
    return fixed, per_a, free


def _solve(f: _Filter, pieces):
    """(eps (N,), (a, c), x0 per piece): the innovations with a, c and the initial states solved for."""
    h = np.array([1.0, 0.0])
    fixed, per_a, free = _design(f, pieces, h)
    n_p = len(pieces)
    rows = sum(len(p[0]) for p in pieces)
    mat, rhs, at = np.zeros((rows, 2 + 2 * n_p)), np.zeros(rows), 0
    for i, (y, _, _) in enumerate(pieces):
        k = len(y)
        mat[at:at + k, 0:2] = per_a[i]
        mat[at:at + k, 2 + 2 * i:4 + 2 * i] = free[i]
        rhs[at:at + k] = y - fixed[i]
        at += k
    # Normal equations by einsum (no threaded BLAS call for a tall thin product done thousands of times).
    sol, *_ = np.linalg.lstsq(np.einsum("ki,kj->ij", mat, mat), np.einsum("ki,k->i", mat, rhs), rcond=None)
    return rhs - np.einsum("ki,i->k", mat, sol), sol[0:2], sol[2:].reshape(n_p, 2)


def _cost(theta, pieces, dt: float) -> float:
    f = _filter(theta, dt)
    eps, _, _ = _solve(f, pieces)
    return float(len(eps) * np.log(f.s) + np.sum(eps**2) / f.s)


def fit_axis(pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray]], dt: float, drag0: float = 0.3,
             r0: float = 1e-3) -> AxisFit:
    """The filter error fit of one axis over `pieces` [(velocity y (N,), F (N,), known
    acceleration (N,))], each a segment with its own initial state (module docstring)."""
    pieces = [(np.asarray(y, float), np.asarray(f, float), np.asarray(c, float)) for y, f, c in pieces if len(y) > 10]
    if not pieces:
        raise InvalidInput("thrust and drag fit: no segment longer than 10 samples")
    start = np.array([max(drag0, 0.05), np.log(1e-2), np.log(1e-2), np.log(max(r0, 1e-8)), np.log(0.1)])
    bounds = [(0.0, 10.0), (np.log(1e-8), np.log(1e3)), (np.log(1e-8), np.log(1e3)), (np.log(R_MIN), np.log(1.0)),
              (np.log(1e-4), np.log(BETA_MAX))]
    sol = minimize(_cost, start, args=(pieces, dt), method="L-BFGS-B", bounds=bounds)
    f = _filter(sol.x, dt)
    eps, lin, x0 = _solve(f, pieces)
    return AxisFit(float(lin[0]), float(sol.x[0]), _mean_disturbance(f, pieces, lin, x0),
                   *map(float, np.exp(sol.x[1:4])), float(np.exp(sol.x[4])), float(np.sqrt(np.mean(eps**2))), len(eps))


def _mean_disturbance(f: _Filter, pieces, lin: np.ndarray, x0: np.ndarray) -> float:
    """c plus the mean over the samples of the filter's d (its predicted disturbance state)."""
    out = np.array([0.0, 1.0])
    fixed, per_a, free = _design(f, pieces, out)
    vals = [fixed[i] + per_a[i] @ lin + free[i] @ x0[i] for i in range(len(pieces))]
    return float(lin[1] + np.mean(np.concatenate(vals)))
