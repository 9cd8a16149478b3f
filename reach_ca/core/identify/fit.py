"""The fits of identification: the inner loop, the thrust and drag, the acceleration loop.

Inner loop (per axis, roll and pitch, or per world axis for the acceleration level): the logged
response y to the logged setpoint r, fitted by output error, the model simulated from the
segment's first samples over the whole segment and its squared distance to the log minimised
(scipy least_squares). Output error, not least squares on the derivative: the derivative of a
logged angle is noise-dominated at log rates, and an equation-error fit on it is biased towards a
faster, weaker loop. The model: y' = (k r + c - y) / tau (order 1) or
y'' = omega_n^2 (k r + c - y) - 2 zeta omega_n y' (order 2), the offset c absorbing a trim or
mounting bias (reported, not part of the level models), discretised exactly for a held setpoint.

Thrust and drag, on velocity increments over h (default 0.2 s; increments, not derivatives, for
noise): with b = R e3 the thrust direction from the logged attitude and T the logged thrust,
  dvz = s int(T b_z) - g h - D_z int(vz) + c_z h
  dvj = kappa_j s int(T b_j) - D_j int(vj) + c_j h      (j = x, y; world axes)
per axis. s is the thrust scale (1/kg for thrust in N: the mass the thrust
accelerates is 1 / s; m/s^2 per unit for normalised thrust), kappa the thrust-direction gain (1
when the logged attitude is the thrust's direction), D the drag, c the steady acceleration the
model leaves (wind through drag, a bias). Fitted by the filter error method (core.identify.
filter_error: the equation's error as a disturbance state of a Kalman filter, its innovations'
likelihood maximised) or by linear least squares on the increments (the default), which is
exact in steady air but biased low when gusts push through the drag: the velocity and the
thrust answer the gust through the flight controller, so the regressors are correlated with the
equation's error. Neither is right everywhere (measured in docs/levels.md): the filter error
method needs the model's structure to hold at the log's rate (on rotorpy's blade-element
vertical forces it is worse than least squares).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import cont2discrete, lfilter, lfiltic

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.quadrotor import rotation_from_euler_zyx
from reach_ca.core.identify.filter_error import fit_axis
from reach_ca.core.identify.series import FlightSeries

__all__ = ["LoopFit", "TranslationFit", "fit_loop", "fit_translation", "thrust_direction", "increments",
           "simulate_loop"]


@dataclass(frozen=True)
class LoopFit:
    """One axis's inner loop. order 1: tau (s); order 2: omega_n (rad/s), zeta; both: gain k and
    offset c (units of the response), rms (response units) of the fit's error over `samples`
    samples, and `rms_hold`: the error of the best constant (how much the fit explains)."""

    axis: str
    order: int
    tau: float
    gain: float
    offset: float
    omega_n: float
    zeta: float
    rms: float
    rms_hold: float
    samples: int

    @property
    def explained(self) -> float:
        """1 - (rms / rms_hold)^2: the share of the response's variance the fit explains."""
        return 1.0 - (self.rms / self.rms_hold) ** 2 if self.rms_hold > 0 else 0.0


def _transfer(order: int, p: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the unit-gain loop held over dt: p = (log tau,) or (log omega_n, log zeta)."""
    if order == 1:
        num, den = [1.0], [float(np.exp(p[0])), 1.0]
    else:
        wn, z = float(np.exp(p[0])), float(np.exp(p[1]))
        num, den = [wn * wn], [1.0, 2.0 * z * wn, wn * wn]
    b, a, _ = cont2discrete((num, den), dt, method="zoh")
    return np.asarray(b, dtype=float).reshape(-1), np.asarray(a, dtype=float).reshape(-1)


def simulate_loop(order: int, p, gain: float, offset: float, reference, start, dt: float) -> np.ndarray:
    """The loop's response to `reference` (N,) held per sample, from the first `order` samples of
    `start` (N,) (the logged response): (N - order,) values for samples order..N-1."""
    b, a = _transfer(order, np.asarray(p, dtype=float), dt)
    u = gain * np.asarray(reference, dtype=float) + offset
    y0 = np.asarray(start, dtype=float)[:order]
    zi = lfiltic(b, a, y0[::-1], u[:order][::-1])
    return lfilter(b, a, u[order:], zi=zi)[0]


def fit_loop(axis: str, order: int, pieces: list[tuple[np.ndarray, np.ndarray]], dt: float,
             tau0: float = 0.2) -> LoopFit:
    """The output-error fit of one axis over `pieces` [(reference (N,), response (N,))], each a
    segment simulated from its own start (module docstring)."""
    if order not in (1, 2):
        raise InvalidInput(f"inner-loop order: expected 1 or 2, got {order!r}")
    pieces = [(np.asarray(r, float), np.asarray(y, float)) for r, y in pieces if len(r) > order + 2]
    if not pieces:
        raise InvalidInput(f"inner-loop fit of {axis}: no segment long enough")

    def residual(x):
        p, k, c = x[:order], x[order], x[order + 1]
        return np.concatenate([simulate_loop(order, p, k, c, r, y, dt) - y[order:] for r, y in pieces])

    start = [np.log(tau0)] if order == 1 else [np.log(1.0 / tau0 * 2.0), np.log(0.9)]
    lower = [np.log(2 * dt / 10)] * order + [0.05, -np.inf]
    upper = [np.log(20.0)] * order + [20.0, np.inf]
    if order == 2:
        lower[0], upper[0] = np.log(0.1), np.log(np.pi / dt)
        lower[1], upper[1] = np.log(0.05), np.log(20.0)
    sol = least_squares(residual, np.array(start + [1.0, 0.0]), bounds=(lower, upper), x_scale="jac")
    res = residual(sol.x)
    ys = np.concatenate([y[order:] for _, y in pieces])
    rms, hold = float(np.sqrt(np.mean(res**2))), float(np.std(ys))
    k, c = float(sol.x[order]), float(sol.x[order + 1])
    if order == 1:
        tau = float(np.exp(sol.x[0]))
        return LoopFit(axis, 1, tau, k, c, 1.0 / tau, 1.0, rms, hold, len(ys))
    wn, z = float(np.exp(sol.x[0])), float(np.exp(sol.x[1]))
    return LoopFit(axis, 2, 2.0 * z / wn, k, c, wn, z, rms, hold, len(ys))


def thrust_direction(attitude) -> np.ndarray:
    """b = R e3 (N, 3), world ENU, from roll, pitch, yaw (N, 3) rad."""
    return rotation_from_euler_zyx(attitude[:, 0], attitude[:, 1], attitude[:, 2])[:, :, 2]


def increments(values: np.ndarray, integrand: np.ndarray, h: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Over every span of h samples of one segment: the change of `values` (K, k) and the trapezoid
    integral of `integrand` (K, m); K = N - h."""
    cum = np.concatenate([np.zeros((1, integrand.shape[1])),
                          np.cumsum(0.5 * dt * (integrand[1:] + integrand[:-1]), axis=0)])
    return values[h:] - values[:-h], cum[h:] - cum[:-h]


@dataclass(frozen=True)
class TranslationFit:
    """Thrust scale s, thrust-direction gain kappa (x, y) (-), drag D (3,) 1/s and steady
    acceleration c (3,) m/s^2 per world axis (module docstring); rms (3,) m/s^2 of the unexplained
    mean acceleration over the fit's increments of h_s seconds; samples: increments used."""

    thrust_scale: float
    direction_gain: tuple
    drag: tuple
    bias: tuple
    rms: tuple
    h_s: float
    samples: int

    @property
    def kappa(self) -> float:
        return float(np.mean(self.direction_gain))

    def predicted_change(self, f_int: np.ndarray, v_int: np.ndarray, h_s: float, g: float) -> np.ndarray:
        """The velocity change (K, 3) the fit predicts from int(T b) (K, 3) and int(v) (K, 3) over
        spans of h_s seconds."""
        gain = self.thrust_scale * np.array([self.direction_gain[0], self.direction_gain[1], 1.0])
        return (gain * f_int - np.asarray(self.drag) * v_int + (np.asarray(self.bias) - [0.0, 0.0, g]) * h_s)


def _translation_data(series: FlightSeries, pieces: list[slice], h: int):
    dv, fi, vi = [], [], []
    b = thrust_direction(series.attitude)
    for s in pieces:
        if s.stop - s.start <= h:
            continue
        d, integ = increments(series.velocity[s], np.hstack([series.thrust[s, None] * b[s], series.velocity[s]]),
                              h, series.dt)
        dv.append(d)
        fi.append(integ[:, 0:3])
        vi.append(integ[:, 3:6])
    if not dv:
        raise InvalidInput("thrust and drag fit: no segment longer than the increment")
    return np.vstack(dv), np.vstack(fi), np.vstack(vi)


def fit_translation(series: FlightSeries, pieces: list[slice], g: float = 9.81, h_s: float = 0.2,
                    method: str = "least-squares") -> TranslationFit:
    """The thrust scale, direction gain, drag and steady acceleration on `pieces` (module
    docstring): by the filter error method (core.identify.filter_error: consistent when gusts
    push through the drag and the flight controller answers them) or by least squares on the
    increments (exact in steady air, biased low in gusts). rms: the increments' residual."""
    if method not in ("filter-error", "least-squares"):
        raise InvalidInput(f"thrust and drag fit: expected method filter-error or least-squares, got {method!r}")
    h = max(int(round(h_s / series.dt)), 1)
    dv, fi, vi = _translation_data(series, pieces, h)
    hs = h * series.dt
    ones = np.full(len(dv), hs)
    coef = [_least_squares(dv[:, j] + (g * hs if j == 2 else 0.0), fi[:, j], vi[:, j], ones) for j in (2, 0, 1)]
    if method == "filter-error":
        coef = _filter_error(series, pieces, g, drags=[c[1] for c in coef])
    (sz, dz, cz), (gx, dx, cx), (gy, dy, cy) = coef
    if not np.isfinite(sz) or sz <= 0:
        raise InvalidInput(f"thrust and drag fit: the thrust does not explain the vertical motion (scale {sz:.3g}); "
                           "expected a log whose thrust command moves the vehicle up and down")
    rms = []
    for j, (a, d, c) in zip((0, 1, 2), ((gx, dx, cx), (gy, dy, cy), (sz, dz, cz))):
        y = dv[:, j] + (g * hs if j == 2 else 0.0)
        rms.append(float(np.sqrt(np.mean((y - a * fi[:, j] + d * vi[:, j] - c * ones) ** 2))) / hs)
    return TranslationFit(float(sz), (float(gx / sz), float(gy / sz)), (float(dx), float(dy), float(dz)),
                          (float(cx), float(cy), float(cz)), tuple(rms), hs, len(dv))


def _least_squares(y, f_int, v_int, ones) -> tuple[float, float, float]:
    beta, *_ = np.linalg.lstsq(np.column_stack([f_int, -v_int, ones]), y, rcond=None)
    return float(beta[0]), float(beta[1]), float(beta[2])


def _filter_error(series: FlightSeries, pieces: list[slice], g: float, drags) -> list[tuple[float, float, float]]:
    """(gain, drag, steady acceleration) per axis z, x, y by the filter error method, each search
    started from the least-squares drag."""
    force = series.thrust[:, None] * thrust_direction(series.attitude)
    out = []
    for j, drag0 in zip((2, 0, 1), drags):
        data = [(series.velocity[s, j], force[s, j], np.full(s.stop - s.start, -g if j == 2 else 0.0))
                for s in pieces]
        fit = fit_axis(data, series.dt, drag0=drag0)
        out.append((fit.gain, fit.drag, fit.bias))
    return out
