"""Dryden turbulence: the gusts the simulated air adds to a steady wind (MIL-HDBK-1797 forms).

The gust velocity (u, v, w) m/s is given in the mean-wind frame: x along the horizontal mean
wind (calm air: along the ego's horizontal velocity through the air, else world x), z up (ENU),
y = z x x. It is a stationary Gaussian process with the handbook's one-sided power spectral
densities in the temporal frequency omega (rad/s), seen by a vehicle crossing the frozen field at
the airspeed V (Taylor's hypothesis):

    Phi_u(omega) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u omega / V)^2)
    Phi_v(omega) = sigma_v^2 (2 L_v / (pi V)) (1 + 12 (L_v omega / V)^2) / (1 + 4 (L_v omega / V)^2)^2
    Phi_w: as Phi_v with sigma_w, L_w

so that the integral of Phi over omega in [0, inf) is sigma^2. Realised as the shaping filters

    H_u(s) = sigma_u sqrt(2 T_u) / (1 + T_u s),            T_u = L_u / V
    H_v(s) = sigma_v sqrt(2 T_v) (1 + 2 sqrt(3) T_v s) / (1 + 2 T_v s)^2,   T_v = L_v / V

driven by unit white noise (autocovariance delta(tau)). The filters (five states) are
discretised exactly at the physics step h (Van Loan: x_{k+1} = e^{A h} x_k + w_k, w_k ~ N(0,
Q_h) with Q_h the integral of the noise over the step), so the sampled gusts have exactly the
continuous process's autocovariance at the sample times, whatever h; the first state is drawn
from the stationary covariance, so the process is stationary from t = 0.

Parameters (Dryden): either the handbook's low-altitude form (h < 1000 ft), from sigma_w and the
altitude h (clamped to the form's 10 to 1000 ft):

    L_w = h / 2,  L_u = 2 L_v = h / (0.177 + 0.000823 h)^1.2  (h and L in ft)
    sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4

or, when a scale is given (a stated simplification): isotropic turbulence of intensity sigma on
every axis and integral scale L (L_u = L, L_v = L_w = L / 2, the isotropic relation in the
handbook's convention). V is taken constant over a flight (the ego's airspeed at its start,
at least MIN_AIRSPEED): the filters stay linear and time-invariant, so exact to discretise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from reach_ca.core.base.errors import InvalidInput

__all__ = ["Dryden", "GustField", "low_altitude", "isotropic", "dryden_for", "realise", "FEET",
           "MIN_AIRSPEED", "ALTITUDE_RANGE"]

FEET = 0.3048                            # m per ft
ALTITUDE_RANGE = (10 * FEET, 1000 * FEET)  # m: where the low-altitude form holds
MIN_AIRSPEED = 1.0                       # m/s: the slowest crossing of the frozen field assumed


def _low_altitude_factor(altitude: float) -> float:
    h = min(max(float(altitude), ALTITUDE_RANGE[0]), ALTITUDE_RANGE[1]) / FEET
    return 0.177 + 0.000823 * h


@dataclass(frozen=True)
class Dryden:
    """Dryden turbulence: sigma (3,) m/s, the intensities sigma_u, sigma_v, sigma_w; lengths (3,)
    m, the scales L_u, L_v, L_w (MIL-HDBK-1797's convention, see the module docstring); airspeed
    V (m/s) at which the vehicle crosses the frozen field; heading (rad, ENU) of the mean-wind
    frame's x axis in the world."""

    sigma: tuple
    lengths: tuple
    airspeed: float
    heading: float = 0.0

    def __post_init__(self):
        sig = np.asarray(self.sigma, dtype=float)
        lengths = np.asarray(self.lengths, dtype=float)
        if sig.shape != (3,) or not np.all(np.isfinite(sig)) or np.any(sig < 0):
            raise InvalidInput(f"Dryden sigma: expected three finite intensities >= 0 (m/s), got {self.sigma!r}")
        if lengths.shape != (3,) or not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            raise InvalidInput(f"Dryden lengths: expected three finite scales > 0 (m), got {self.lengths!r}")
        if not (math.isfinite(self.airspeed) and self.airspeed > 0):
            raise InvalidInput(f"Dryden airspeed: expected a finite speed > 0 (m/s), got {self.airspeed!r}")
        object.__setattr__(self, "sigma", tuple(float(s) for s in sig))
        object.__setattr__(self, "lengths", tuple(float(x) for x in lengths))

    @property
    def time_constants(self) -> np.ndarray:
        """(3,) s: T = L / V per axis."""
        return np.asarray(self.lengths) / self.airspeed

    def psd(self, omega) -> np.ndarray:
        """(n, 3) the one-sided PSDs (m/s)^2 / (rad/s) of u, v, w at omega (n,) rad/s."""
        x = np.asarray(omega, dtype=float)[:, None] * self.time_constants[None, :]
        s2, t = np.asarray(self.sigma) ** 2, self.time_constants
        out = s2 * 2 * t / math.pi / (1 + 4 * x**2) * (1 + 12 * x**2) / (1 + 4 * x**2)
        out[:, 0] = s2[0] * 2 * t[0] / math.pi / (1 + x[:, 0] ** 2)
        return out

    def autocovariance(self, tau) -> np.ndarray:
        """(n, 3) the autocovariances (m/s)^2 of u, v, w at lags tau (n,) s (closed form:
        sigma^2 e^{-r} for u; sigma^2 (1 - r / 4) e^{-r / 2} for v and w, r = |tau| / T_u or
        |tau| / T_v)."""
        tau = np.abs(np.asarray(tau, dtype=float))[:, None]
        r = tau / self.time_constants[None, :]
        s2 = np.asarray(self.sigma) ** 2
        out = s2 * (1 - r / 4) * np.exp(-r / 2)
        out[:, 0] = s2[0] * np.exp(-r[:, 0])
        return out

    def filters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A (5, 5), B (5, 3), C (3, 5)): the three shaping filters side by side, state
        (u; v, v'; w, w') in controllable form, input unit white noise per axis."""
        tu, tv, tw = self.time_constants
        su, sv, sw = self.sigma
        a = np.zeros((5, 5))
        b = np.zeros((5, 3))
        c = np.zeros((3, 5))
        a[0, 0], b[0, 0], c[0, 0] = -1 / tu, 1.0, su * math.sqrt(2 * tu) / tu
        for axis, (t, s) in enumerate(((tv, sv), (tw, sw)), start=1):
            i = 2 * axis - 1
            p = 1 / (2 * t)                 # the double pole of (1 + 2 T s)^2 = 4 T^2 (s + p)^2
            a[i, i + 1], a[i + 1, i], a[i + 1, i + 1] = 1.0, -p * p, -2 * p
            b[i + 1, axis] = 1.0
            k = s * math.sqrt(2 * t) * p * p
            c[axis, i], c[axis, i + 1] = k, k * 2 * math.sqrt(3) * t
        return a, b, c

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Phi (5, 5), L (5, 5), C (3, 5), P (5, 5)) for a step of dt s: x' = Phi x + L n with n
        standard normal is the exact sampled filter (L L' = Q_dt by Van Loan's method); P the
        stationary state covariance (A P + P A' + B B' = 0, also P = Phi P Phi' + Q_dt)."""
        if not (math.isfinite(dt) and dt > 0):
            raise InvalidInput(f"gust step: expected a time step > 0 (s), got {dt!r}")
        a, b, c = self.filters()
        n = a.shape[0]
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n], m[:n, n:], m[n:, n:] = -a, b @ b.T, a.T
        e = expm(m * dt)
        phi = e[n:, n:].T
        q = phi @ e[:n, n:]
        q = 0.5 * (q + q.T)
        w, v = np.linalg.eigh(q)
        chol = v * np.sqrt(np.clip(w, 0.0, None))       # L L' = Q (Q is only positive semidefinite)
        p = solve_continuous_lyapunov(a, -b @ b.T)
        return phi, chol, c, 0.5 * (p + p.T)

    def rotation(self) -> np.ndarray:
        """(3, 3): the mean-wind frame's axes in the world (columns x, y, z)."""
        ch, sh = math.cos(self.heading), math.sin(self.heading)
        return np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])


def low_altitude(sigma_w: float, altitude: float, airspeed: float, heading: float = 0.0) -> Dryden:
    """MIL-HDBK-1797's low-altitude Dryden turbulence at `altitude` (m above ground, clamped to
    ALTITUDE_RANGE) with vertical intensity sigma_w (m/s) (module docstring)."""
    f = _low_altitude_factor(altitude)
    h = min(max(float(altitude), ALTITUDE_RANGE[0]), ALTITUDE_RANGE[1])
    lu = h / f**1.2
    ratio = 1.0 / f**0.4
    return Dryden((sigma_w * ratio, sigma_w * ratio, sigma_w), (lu, lu / 2, h / 2), airspeed, heading)


def isotropic(sigma: float, scale: float, airspeed: float, heading: float = 0.0) -> Dryden:
    """Isotropic Dryden turbulence: intensity sigma (m/s) on every axis, integral scale `scale`
    (m): L_u = scale, L_v = L_w = scale / 2 (the stated simplification of the module docstring)."""
    return Dryden((sigma, sigma, sigma), (scale, scale / 2, scale / 2), airspeed, heading)


def dryden_for(gusts, wind, altitude: float, ego_velocity) -> Dryden:
    """The Dryden model of a scenario's `simulation.gusts` (core.scenarios.scenario.GustSettings:
    sigma m/s, scale m or None, airspeed m/s or None, altitude m or None) in the steady `wind`
    (3,) m/s, the ego starting at `altitude` (m, the gusts' own altitude first) with
    `ego_velocity` (3,) m/s: the mean-wind frame from the wind (calm: the ego's airspeed
    direction), V the gusts' airspeed or |ego_velocity - wind| (at least MIN_AIRSPEED)."""
    wind = np.asarray(wind, dtype=float)
    air = np.asarray(ego_velocity, dtype=float) - wind
    along = wind[:2] if np.linalg.norm(wind[:2]) > 1e-9 else air[:2]
    heading = math.atan2(along[1], along[0]) if np.linalg.norm(along) > 1e-9 else 0.0
    speed = gusts.airspeed if gusts.airspeed is not None else max(float(np.linalg.norm(air)), MIN_AIRSPEED)
    if gusts.scale is not None:
        return isotropic(gusts.sigma, gusts.scale, speed, heading)
    return low_altitude(gusts.sigma, gusts.altitude if gusts.altitude is not None else altitude, speed, heading)


class GustField:
    """One seeded realisation of `model`: `gust` (3,) m/s in the world now, `step(dt)` advances
    it by dt s (the exact discretisation, cached per dt). The generator is its own
    (numpy default_rng(seed)), so the gusts do not depend on what else draws noise: the core loop
    and the sim node fly the same gusts for the same seed."""

    def __init__(self, model: Dryden, seed: int):
        self.model = model
        self.rng = np.random.default_rng(int(seed))
        self._steps: dict = {}
        self._c_world = model.rotation() @ model.filters()[2]
        _, _, _, p = model.discrete(1.0)
        self.state = _stationary_draw(p, self.rng, 1)[0]

    def gust(self) -> np.ndarray:
        return self._c_world @ self.state

    def step(self, dt: float) -> None:
        key = round(float(dt), 12)
        if key not in self._steps:
            phi, chol, _, _ = self.model.discrete(dt)
            self._steps[key] = (phi, chol)
        phi, chol = self._steps[key]
        self.state = phi @ self.state + chol @ self.rng.standard_normal(phi.shape[0])


def _stationary_draw(p: np.ndarray, rng: np.random.Generator, count: int) -> np.ndarray:
    w, v = np.linalg.eigh(p)
    return rng.standard_normal((count, p.shape[0])) @ (v * np.sqrt(np.clip(w, 0.0, None))).T


def realise(model: Dryden, dt: float, steps: int, seed: int, count: int = 1) -> np.ndarray:
    """(count, steps + 1, 3) m/s: `count` independent realisations of the gusts in the mean-wind
    frame (u, v, w), sampled every dt s from the stationary start (the same recursion as
    GustField, batched; for the tests and the figures)."""
    phi, chol, c, p = model.discrete(dt)
    rng = np.random.default_rng(int(seed))
    x = _stationary_draw(p, rng, count)
    out = np.empty((count, steps + 1, 3))
    out[:, 0] = x @ c.T
    for k in range(steps):
        x = x @ phi.T + rng.standard_normal(x.shape) @ chol.T
        out[:, k + 1] = x @ c.T
    return out
