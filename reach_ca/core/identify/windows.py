"""`model_check`: does the vehicle's level model, with its disturbance set W, hold the logged flight?

Windows of `horizon` seconds slide over the usable segments (every `stride` s). From each window's
start the level model (core.dynamics.levels: the attitude level linearised about the trim of
the start's velocity, in the heading frame of the start's yaw)
is flown on the logged inputs held per sample (exact zero-order-hold discretisation), with the
disturbance's centre w_hat added, from the logged state. The tube around that nominal path is the
disturbance's reachable set S(t) = int_0^t Phi(t - s) E (W - w_hat) ds, its support the tube's own
(core.tubes.disturbance_term.disturbance_support, open loop: the log's inputs are the ones
flown). A window is covered when the logged velocity and (where the position is valid over the
whole window) the logged position stay in the tube at every sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.levels import bias_index, disturbance_input, heading_rotation, level_model
from reach_ca.core.dynamics.models import LinearModel, Vehicle, discretise
from reach_ca.core.identify.fit import thrust_direction
from reach_ca.core.identify.identify import LogRefused
from reach_ca.core.identify.series import FlightSeries, segments
from reach_ca.core.tubes.disturbance_term import TubeDisturbance, disturbance_geometry, disturbance_support

__all__ = ["WindowCheck", "ModelCheck", "model_check", "sphere_directions", "noise_sigma", "Flown", "fly_window",
           "level_residuals"]

# Gauss-Legendre nodes per sample of the disturbance's quadrature (exact for integrands of degree
# 5 on each sample; the tests bound the error against adaptive quadrature).
_NODES = 3

def sphere_directions(count: int = 98) -> np.ndarray:
    """(count + 6, 3) unit vectors: a Fibonacci lattice on the sphere plus the six axis directions."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5.0**0.5) * i
    fib = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    return np.vstack([fib, np.eye(3), -np.eye(3)])


@dataclass(frozen=True)
class WindowCheck:
    """One window: start (s, the log's clock) in `source`; velocity and position errors (max over
    the window of |logged - nominal|, m/s and m; position nan where not valid); ratio_v, ratio_p:
    the largest l'e / rho(l) over the window's samples and the directions (<= 1: inside the
    tube); inside: velocity inside and position inside where valid."""

    source: str
    start: float
    v_error: float
    p_error: float
    ratio_v: float
    ratio_p: float
    inside: bool


@dataclass(frozen=True, eq=False)
class ModelCheck:
    """The windows of every log and what they add up to (`coverage`: the share inside)."""

    horizon: float
    windows: tuple
    noise: tuple = ()

    @property
    def coverage(self) -> float:
        return float(np.mean([w.inside for w in self.windows])) if self.windows else 0.0

    def percentiles(self, name: str, qs=(50, 90, 99, 100)) -> dict:
        vals = np.array([getattr(w, name) for w in self.windows], dtype=float)
        vals = vals[np.isfinite(vals)]
        return {q: float(np.percentile(vals, q)) if vals.size else float("nan") for q in qs}

    def worst(self, count: int = 5) -> list:
        return sorted(self.windows, key=lambda w: -max(w.ratio_v, np.nan_to_num(w.ratio_p)))[:count]


def _tilt_in(series: FlightSeries, rot: np.ndarray, s: slice, setpoint: bool) -> np.ndarray:
    """Roll and pitch (K, 2) of the logged (or setpoint) thrust direction seen in the heading frame
    of the window's start, `rot` = Rz(-psi0): the yaw-held model's angles, so a vehicle that yaws
    during the window is flown with the thrust directions it had (b = (c phi s theta, -s phi,
    c phi c theta), the trim's convention)."""
    b = thrust_direction(series.setpoint[s] if setpoint else series.attitude[s]) @ rot.T
    return np.column_stack([np.arcsin(np.clip(-b[:, 1], -1.0, 1.0)), np.arctan2(b[:, 0], b[:, 2])])


def _inputs(series: FlightSeries, vehicle: Vehicle, s: slice, rot: np.ndarray) -> np.ndarray:
    """The logged inputs (K, 3) in the level's units and frame."""
    if vehicle.input_level == "acceleration":
        if series.accel_setpoint is None:
            raise LogRefused(f"{series.source}: no acceleration setpoint to fly the acceleration level on")
        return series.accel_setpoint[s]
    thrust = series.thrust[s] * (vehicle.controller.max_thrust if series.thrust_unit == "normalised" else 1.0)
    return np.column_stack([thrust - vehicle.hover_thrust, _tilt_in(series, rot, s, True)])


def _initial(series: FlightSeries, vehicle: Vehicle, model: LinearModel, i: int, rot: np.ndarray) -> np.ndarray:
    """The level state at sample i from the log (heading frame `rot` = Rz(-psi))."""
    x = np.zeros(model.n)
    x[0:3], x[3:6] = rot @ series.position[i], rot @ series.velocity[i]
    if vehicle.input_level == "acceleration":
        scale = vehicle.controller.max_thrust if series.thrust_unit == "normalised" else 1.0
        b = thrust_direction(series.attitude[i:i + 1])[0]
        x[6:9] = series.thrust[i] * scale / vehicle.mass * b - np.array([0.0, 0.0, vehicle.g])
        return x
    j = min(i + 1, len(series) - 1)
    tilt = _tilt_in(series, rot, slice(j - 1, j + 1), False)
    x[6:8] = tilt[0] if j == i + 1 else tilt[1]
    if "phi_rate" in model.state_names:
        x[8:10] = (tilt[1] - tilt[0]) / series.dt
    x[bias_index(model)] = 1.0
    return x


def noise_sigma(series: FlightSeries) -> tuple[float, float]:
    """(position m, velocity m/s) standard deviations of the log's white noise, from the usable
    samples: x_i - (x_{i-1} + x_{i+1}) / 2 has variance 1.5 sigma^2 for white noise (motion adds
    only its curvature, dt^2 / 4 times the second derivative: small at log rates)."""
    use = series.usable[1:-1] & series.usable[:-2] & series.usable[2:]
    out = []
    for x, ok in ((series.position, use & series.position_valid[1:-1]), (series.velocity, use)):
        r = x[1:-1] - 0.5 * (x[:-2] + x[2:])
        out.append(float(np.sqrt(np.mean(r[ok] ** 2) / 1.5)) if ok.any() else 0.0)
    return out[0], out[1]


@dataclass(frozen=True)
class _Allowance:
    """What the tube carries besides the disturbance: the logged start's noise flown through the
    model and the logged sample's own noise, chi-square-scaled (chi) standard deviations (m, m/s)."""

    position: float
    velocity: float
    chi: float


def _trim_velocity(vehicle: Vehicle, w: Disturbance, rot: np.ndarray, v_h: np.ndarray) -> tuple:
    """The attitude level's operating point for a start at velocity v_h (heading frame): the
    airspeed v - w_air, with the wind w_air = w_hat / D that the disturbance's centre is through
    drag (per axis with drag), each component to 0.5 m/s so windows share models. Linearising
    about the ground speed in wind would put the trim attitude degrees from the one flown."""
    drag = np.asarray(vehicle.drag)
    wind = np.divide(w.center, drag, out=np.zeros(3), where=drag > 0)
    wind[2] = 0.0             # a vertical steady part is a thrust bias far more often than a vertical wind
    air = v_h - rot @ wind
    return tuple(float(x) for x in np.round(air * 2.0) / 2.0 + 0.0)


@dataclass(frozen=True, eq=False)
class Flown:
    """The level model flown from one window's start: model, rot = Rz(-psi0) (world to the
    window's frame), ev, ep (K + 1, 3) the logged minus the nominal velocity and position in that
    frame (m/s, m)."""

    model: LinearModel
    rot: np.ndarray
    ev: np.ndarray
    ep: np.ndarray


def fly_window(series: FlightSeries, vehicle: Vehicle, i0: int, steps: int) -> Flown:
    """The vehicle's level model with its disturbance centre, flown `steps` samples from sample
    i0 on the logged inputs (module docstring)."""
    level, w = vehicle.input_level, vehicle.disturbance
    psi = 0.0 if level == "acceleration" else float(series.attitude[i0, 2])
    rot = heading_rotation(psi).T
    v_h = rot @ series.velocity[i0]
    model = level_model(vehicle, _trim_velocity(vehicle, w, rot, v_h) if level == "attitude" else (0.0, 0.0, 0.0))
    phi, gam = _discrete(model, float(series.dt))
    s = slice(i0, i0 + steps + 1)
    forced = _inputs(series, vehicle, s, rot)[:steps] @ gam.T + _disturbance_gain(model, series.dt) @ (rot @ w.center)
    x = np.empty((steps + 1, model.n))
    x[0] = _initial(series, vehicle, model, i0, rot)
    for k in range(steps):
        x[k + 1] = phi @ x[k] + forced[k]
    return Flown(model, rot, series.velocity[s] @ rot.T - x[:, 3:6], series.position[s] @ rot.T - x[:, 0:3])


def level_residuals(series_list: list[FlightSeries], vehicle: Vehicle, durations=(1.0, 2.0, 5.0),
                    stride: float = 0.2) -> dict:
    """What the level model leaves, per window length: {duration s: (K, 3) world m/s^2}, the
    constant disturbance that would explain the velocity error after `duration` from each start
    (every `stride` s in the usable segments), and, where the position is valid, the position
    error. A constant w moves the velocity by w (1 - e^(-D d)) / D and the position by
    w (d - (1 - e^(-D d)) / D) / D in d seconds under the drag D (per axis; w alone where D = 0):
    the error divided by that factor is the w the tube needs there."""
    longest = max(durations)
    drag = np.asarray(vehicle.drag)
    out = {d: [] for d in durations}
    for series in series_list:
        steps = int(round(longest / series.dt))
        every = max(int(round(stride / series.dt)), 1)
        for seg in segments(series, longest + series.dt):
            for i0 in range(seg.start, seg.stop - steps, every):
                f = fly_window(series, vehicle, i0, steps)
                pos_ok = bool(np.all(series.position_valid[i0:i0 + steps + 1]))
                for d in durations:
                    k = int(round(d / series.dt))
                    fv, fp = _constant_response(drag, k * series.dt)
                    out[d].append(f.rot.T @ f.ev[k] / fv)
                    if pos_ok:
                        out[d].append(f.rot.T @ f.ep[k] / fp)
    return {d: np.asarray(v).reshape(-1, 3) for d, v in out.items()}


def _constant_response(drag: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """(velocity, position) (3,) per unit of a constant acceleration after d s under drag D."""
    safe = np.where(drag > 1e-9, drag, 1.0)
    vel = np.where(drag > 1e-9, (1.0 - np.exp(-safe * d)) / safe, d)
    pos = np.where(drag > 1e-9, (d - vel) / safe, 0.5 * d * d)
    return vel, pos


def _window(series: FlightSeries, vehicle: Vehicle, i0: int, steps: int, dirs: np.ndarray,
            check_position: bool, noise: _Allowance) -> WindowCheck:
    f = fly_window(series, vehicle, i0, steps)
    ev, ep = f.ev, f.ep
    dist = TubeDisturbance(disturbance_input(f.model), np.zeros(3), vehicle.disturbance.rotated(f.rot).shape)
    dg = disturbance_geometry(f.model, dist, float(series.dt), steps, 0.0, _NODES)
    powers = dg.spread_geometry.phi                                # Phi(k dt), k = 0..steps (open loop)
    rv = _ratio(dg, 3, dirs, ev, powers[:, 3:6, :], noise, noise.velocity)
    pv = _ratio(dg, 0, dirs, ep, powers[:, 0:3, :], noise, noise.position) if check_position else float("nan")
    inside = rv <= 1.0 + 1e-9 and (not check_position or pv <= 1.0 + 1e-9)
    return WindowCheck(series.source, float(series.t[i0]), float(np.max(np.linalg.norm(ev, axis=1))),
                       float(np.max(np.linalg.norm(ep, axis=1))) if check_position else float("nan"), rv, pv, inside)


def _noise_support(rows: np.ndarray, dirs_k: np.ndarray, noise: _Allowance, own: float) -> np.ndarray:
    """The allowance's support (K, P) along dirs_k (K, P, 3) at samples 1..K: chi (||P0^(1/2)
    Phi_k' C' l|| + own ||l||), P0 = diag(sigma_p^2 I, sigma_v^2 I) on (p, v). rows (K, 3, n)."""
    sig = np.array([noise.position] * 3 + [noise.velocity] * 3)
    flown = np.einsum("kan,kpa->kpn", rows[:, :, 0:6], dirs_k) * sig
    return noise.chi * (np.linalg.norm(flown, axis=-1) + own * np.linalg.norm(dirs_k, axis=-1))


def _lift(dirs: np.ndarray, first: int, n: int) -> np.ndarray:
    """Directions (..., 3) on the states first..first+2 as directions (..., n) of the state."""
    out = np.zeros(dirs.shape[:-1] + (n,))
    out[..., first:first + 3] = dirs
    return out


def _ratio(dg, first: int, dirs, err, rows, noise: _Allowance, own: float) -> float:
    """max over samples and directions of l'e / rho(l): along the fixed directions and the
    error's own, on the states first..first+2 (0 position, 3 velocity). rho: the disturbance's
    support (core.tubes.disturbance_term, W's centre flown with the nominal, so 0 here) plus the
    noise allowance. rows (steps + 1, 3, n): the checked rows of Phi(k dt)."""
    steps = err.shape[0] - 1
    n = rows.shape[-1]
    tiny = 1e-12
    ks = np.arange(1, steps + 1)
    zero = np.zeros(3)
    fixed_dirs = np.broadcast_to(dirs, (steps,) + dirs.shape)
    rho = disturbance_support(dg, zero, _lift(dirs, first, n), ks) + _noise_support(rows[1:], fixed_dirs, noise, own)
    fixed = np.max((err[1:] @ dirs.T) / np.maximum(rho, tiny))
    norm = np.linalg.norm(err[1:], axis=1)
    unit = err[1:] / np.maximum(norm, tiny)[:, None]
    rho_own = (disturbance_support(dg, zero, _lift(unit[:, None, :], first, n), ks)[:, 0]
               + _noise_support(rows[1:], unit[:, None, :], noise, own)[:, 0])
    return float(max(fixed, np.max(norm / np.maximum(rho_own, tiny))))


@lru_cache(maxsize=128)
def _discrete(model: LinearModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    return discretise(model, dt)


@lru_cache(maxsize=64)
def _disturbance_gain_cached(model: LinearModel, dt: float) -> np.ndarray:
    e = np.zeros((model.n, 3))
    e[3:6] = np.eye(3)
    return LinearModel(model.A, e).input_gain(dt)


def _disturbance_gain(model: LinearModel, dt: float) -> np.ndarray:
    """int_0^dt Phi(s) E ds (n, 3), exact (Van Loan): the held centre's effect over one step."""
    return _disturbance_gain_cached(model, float(dt))


def model_check(series_list: list[FlightSeries], vehicle: Vehicle, horizon: float = 5.0, stride: float = 1.0,
                directions: int = 98, noise: tuple | None = None, noise_quantile: float = 0.99) -> ModelCheck:
    """Every window of `horizon` s every `stride` s in the usable segments (module docstring).
    noise: (position m, velocity m/s) standard deviations of the logged estimate, or None to
    measure them per log (noise_sigma); the tube carries them at the chi-square `noise_quantile`
    of three degrees of freedom. LogRefused when no segment is as long as the horizon."""
    if vehicle.input_level not in ("attitude", "acceleration"):
        raise InvalidInput(f"model-check: the vehicle's input_level is {vehicle.input_level!r}; expected attitude or "
                           "acceleration (the levels a flight log's setpoints are at)")
    dirs = sphere_directions(directions)
    out, noises = [], []
    for series in series_list:
        steps = int(round(horizon / series.dt))
        every = max(int(round(stride / series.dt)), 1)
        sig = noise_sigma(series) if noise is None else noise
        allowance = _Allowance(float(sig[0]), float(sig[1]), float(np.sqrt(chi2.ppf(noise_quantile, 3))))
        noises.append(sig)
        for seg in segments(series, horizon + series.dt):
            for i0 in range(seg.start, seg.stop - steps, every):
                check_p = bool(np.all(series.position_valid[i0:i0 + steps + 1]))
                out.append(_window(series, vehicle, i0, steps, dirs, check_p, allowance))
    if not out:
        names = ", ".join(s.source or "log" for s in series_list)
        raise LogRefused(f"{names}: no usable segment of {horizon:g} s (airborne, no dropout or estimator reset); "
                         "expected a longer flight or a shorter --horizon")
    return ModelCheck(float(horizon), tuple(out), tuple(noises))
