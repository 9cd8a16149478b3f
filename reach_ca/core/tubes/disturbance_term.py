"""The disturbance's part of a reachable tube (docs/math.md, "Disturbances and ancillary feedback").

With x' = A x + B u + E w, w(t) in W = E(w_hat, Q), the support of the tube gains

  rho_W(l, t) = l' (int_0^t Phi(s) E ds) w_hat  +  int_0^t sqrt(l' Phi_d(s) E Q E' Phi_d(s)' l) ds

whatever the inputs: a constant in the program's (q, a). The first term is the nominal's response
to w_hat, in closed form (Van Loan, as the inputs' mean term). The second bounds what the rest of
W does: open loop Phi_d = Phi (it grows like t^2); with the ancillary feedback u = v + K (x - z)
it is the support of the error set Ee(t), Phi_d(s) = expm((A + B K) s), bounded when A + B K is
stable. It is discretised exactly like the inputs' spread: Gauss-Legendre with the same nodes per
step, on the same phase grid, so the one data structure (`DisturbanceGeometry`, cached per phase
like core.tubes.geometry's) serves the program's rows, the tube's support and its sets.

`tightening` gives beta_k, the most of the normalised input the feedback can use on step k
(max over e in Ee(t) of ||Mbar^(-1/2) K e||, an upper bound summed over the quadrature's
summands, each closed form); the designed sets must leave it free: U_k in E(c, (1 - beta_k)^2 Mbar).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import LinearModel
from reach_ca.core.tubes.geometry import GridGeometry, grid_geometry

__all__ = ["centre_drift", "TubeDisturbance", "DisturbanceGeometry", "disturbance_geometry", "disturbance_support",
           "tightening", "disturbance_width", "widths", "WIDTH_TIME"]

WIDTH_TIME = 5.0      # s: the time the reported disturbance width is measured at (or the horizon's end)


@dataclass(frozen=True, eq=False)
class TubeDisturbance:
    """What a tube carries of the disturbance. E (n, 3): where w enters the model (the level's
    velocities, core.dynamics.levels.disturbance_input); center (3,) w_hat m/s^2 and shape (3, 3)
    (m/s^2)^2 of W in the tube's frame; gain K (m, n) of the ancillary feedback u = v + K (x - z)
    in the model's input units per state unit, or None (open loop)."""

    E: np.ndarray
    center: np.ndarray
    shape: np.ndarray
    gain: np.ndarray | None = None

    def __post_init__(self):
        e = np.asarray(self.E, dtype=float)
        c = np.asarray(self.center, dtype=float).reshape(-1)
        q = np.asarray(self.shape, dtype=float)
        if e.ndim != 2 or c.shape != (e.shape[1],) or q.shape != (e.shape[1],) * 2:
            raise InvalidInput(f"TubeDisturbance: expected E (n, d), center (d,), shape (d, d); got {e.shape}, "
                               f"{c.shape}, {q.shape}")
        k = None if self.gain is None else np.asarray(self.gain, dtype=float)
        if k is not None and (k.ndim != 2 or k.shape[1] != e.shape[0]):
            raise InvalidInput(f"TubeDisturbance: expected a gain K (m, {e.shape[0]}), got {k.shape}")
        for name, arr in (("E", e), ("center", c), ("shape", q), ("gain", k)):
            if arr is not None:
                arr = np.array(arr)
                arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def feedback(self) -> bool:
        return self.gain is not None

    def open_loop(self) -> "TubeDisturbance":
        """The same W without the feedback (the open-loop figure)."""
        return TubeDisturbance(self.E, self.center, self.shape, None)

    def transformed(self, t: np.ndarray, rot: np.ndarray) -> "TubeDisturbance":
        """In other coordinates x_new = T x, w_new = R w (T (n, n), R (3, 3) orthogonal): E -> T E R',
        W -> R W, K -> K T'."""
        return TubeDisturbance(t @ self.E @ rot.T, rot @ self.center, rot @ self.shape @ rot.T,
                               None if self.gain is None else self.gain @ t.T)


@dataclass(frozen=True, eq=False)
class DisturbanceGeometry:
    """The disturbance's data on one phase grid t_k = k dt + phase, k = 0..steps.

    mean_gain (steps+1, n, 3): int_0^{t_k} Phi(s) E ds (the nominal's response to a constant w).
    factor (n, D 3): Phi_d(tau) E Q^(1/2) at the D = steps nodes + nodes quadrature points (every
    lag's nodes, then those of [0, phase]); lag (D,) the lag of each point (-1 for [0, phase]),
    weight (D,) its quadrature weight (s). The spread at t_k is the sum over points with
    lag < k of weight ||factor' l||."""

    mean_gain: np.ndarray
    factor: np.ndarray
    lag: np.ndarray
    weight: np.ndarray
    spread_geometry: GridGeometry


_MODELS: dict = {}
_DGEOM: dict = {}


def _model(a: np.ndarray, e: np.ndarray) -> LinearModel:
    key = (a.tobytes(), e.tobytes(), a.shape, e.shape)
    out = _MODELS.get(key)
    if out is None:
        if len(_MODELS) > 256:
            _MODELS.clear()
        out = _MODELS[key] = LinearModel(a, e, name="disturbance")
    return out


def _sqrt_psd(m: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(m)
    return v * np.sqrt(np.maximum(w, 0.0))


def disturbance_geometry(model: LinearModel, dist: TubeDisturbance, dt: float, steps: int, phase: float,
                         nodes: int) -> DisturbanceGeometry:
    """The DisturbanceGeometry of `model` and `dist` (cached by their numbers: the model's, E, Q, K;
    the centre w_hat enters only through `mean_gain @ w_hat`, so a new estimate costs nothing)."""
    if dist.E.shape[0] != model.n:
        raise InvalidInput(f"disturbance: E has {dist.E.shape[0]} rows, the model {model.n} states")
    a_d = model.A if dist.gain is None else model.A + model.B @ dist.gain
    key = (model.A.tobytes(), model.B.tobytes(), a_d.tobytes(), dist.E.tobytes(), dist.shape.tobytes(),
           model.n, float(dt), int(steps), float(phase), int(nodes))
    entry = _DGEOM.get(key)
    if entry is None:
        if len(_DGEOM) > 512:
            _DGEOM.clear()
        mean_geom = grid_geometry(_model(model.A, dist.E), dt, steps, phase, nodes)
        cum = np.concatenate([np.zeros((1,) + mean_geom.gain.shape[1:]), np.cumsum(mean_geom.gain, axis=0)])
        # t_k = k dt + phase: the k completed steps (lags 0..k-1) and [0, phase] of the one under way.
        mean_gain = cum + mean_geom.partial_gain[None]
        geom = grid_geometry(_model(a_d, dist.E), dt, steps, phase, nodes)
        half = _sqrt_psd(dist.shape)
        pts = np.concatenate([geom.node_gain.reshape((-1,) + geom.node_gain.shape[2:]), geom.partial_node_gain])
        factor = np.ascontiguousarray((pts @ half).transpose(1, 0, 2).reshape(model.n, -1))
        lag = np.concatenate([np.repeat(np.arange(steps), nodes), np.full(nodes, -1)])
        weight = np.concatenate([np.tile(geom.node_weight, steps), geom.partial_weight])
        entry = _DGEOM[key] = DisturbanceGeometry(mean_gain, factor, lag, weight, geom)
        for arr in (mean_gain, factor, lag, weight):
            arr.setflags(write=False)
    return entry


def _time_weights(dg: DisturbanceGeometry, ks: np.ndarray) -> np.ndarray:
    """(T, D): each quadrature point's weight at time index k (0 for lags not yet reached)."""
    return np.where(dg.lag[None, :] < ks[:, None], dg.weight[None, :], 0.0)


def disturbance_support(dg: DisturbanceGeometry, center: np.ndarray, directions: np.ndarray,
                        ks: np.ndarray) -> np.ndarray:
    """rho_W(l, t_k) (T, P) for directions (T, P, n), one set per time, or (P, n), the same set at
    every time, at time indices ks (T,) (module docstring)."""
    ls = np.asarray(directions, dtype=float)
    ks = np.asarray(ks, dtype=int)
    if ls.ndim == 2:
        # One set for all times: the weighted norms at the quadrature points once, summed per lag
        # and accumulated over the lags (the points with lag < k, the [0, phase] ones at lag -1).
        mean = (dg.mean_gain[ks] @ np.asarray(center, dtype=float)) @ ls.T
        proj = (ls @ dg.factor).reshape(ls.shape[0], -1, 3)
        vals = np.sqrt(np.einsum("pdr,pdr->dp", proj, proj)) * dg.weight[:, None]       # (D, P)
        steps = dg.mean_gain.shape[0] - 1
        per_lag = np.zeros((steps + 1, ls.shape[0]))
        np.add.at(per_lag, dg.lag + 1, vals)
        return mean + np.cumsum(per_lag, axis=0)[ks]
    t_count, p_count, n = ls.shape
    mean = np.einsum("tpn,tn->tp", ls, dg.mean_gain[ks] @ np.asarray(center, dtype=float))
    proj = (ls.reshape(-1, n) @ dg.factor).reshape(t_count, p_count, -1, 3)
    norms = np.sqrt(np.einsum("tpdr,tpdr->tpd", proj, proj))
    return mean + np.einsum("tpd,td->tp", norms, _time_weights(dg, ks))


def tightening(model: LinearModel, dist: TubeDisturbance, ubar_shape: np.ndarray, dt: float, steps: int,
               nodes: int) -> np.ndarray:
    """beta (steps,): on step k, max over t in it and e in Ee(t) of ||L^-1 K e|| (L L' = Mbar), as
    the sum over the quadrature's summands of each one's exact maximum (the spectral norm of
    w_g L^-1 K Phi_K(tau_g) E Q^(1/2)): an upper bound. Ee(t)'s support never shrinks (its
    integrand does not depend on t), so the step's end is its largest. Zeros without feedback."""
    if dist.gain is None:
        return np.zeros(int(steps))
    shape = np.asarray(ubar_shape, dtype=float)
    key = (model.A.tobytes(), model.B.tobytes(), dist.E.tobytes(), dist.shape.tobytes(), dist.gain.tobytes(),
           shape.tobytes(), float(dt), int(steps), int(nodes))
    if key not in _BETA:      # a new estimate of w_hat changes nothing here: kept (read-only)
        if len(_BETA) > 128:
            _BETA.clear()
        _BETA[key] = _tightening(model, dist, shape, dt, steps, nodes)
        _BETA[key].setflags(write=False)
    return _BETA[key]


_BETA: dict = {}


def _tightening(model: LinearModel, dist: TubeDisturbance, ubar_shape: np.ndarray, dt: float, steps: int,
                nodes: int) -> np.ndarray:
    dg = disturbance_geometry(model, dist, dt, steps, 0.0, nodes)
    lfac = np.linalg.cholesky(np.asarray(ubar_shape, dtype=float))
    mk = np.linalg.solve(lfac, dist.gain)                                   # (m, n)
    pts = dg.factor.reshape(model.n, -1, dist.E.shape[1]).transpose(1, 0, 2)  # (D, n, 3)
    each = np.linalg.norm(mk[None] @ pts, ord=2, axis=(-2, -1)) * dg.weight     # (D,)
    per_lag = np.bincount(dg.lag[dg.lag >= 0], weights=each[dg.lag >= 0], minlength=int(steps))
    return np.cumsum(per_lag)


def _sphere(count: int) -> np.ndarray:
    """`count` unit vectors spread over the sphere (Fibonacci lattice), (count, 3)."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def disturbance_width(model: LinearModel, dist: TubeDisturbance, dt: float, steps: int, nodes: int,
                      at: float = WIDTH_TIME, directions: int = 400) -> float:
    """The metres W's spread (not its centre, which moves the tube and does not widen it) adds to
    the position tube's half-width at time `at` (s; the horizon's end when shorter): the largest
    spread over `directions` position directions at the grid time nearest `at`."""
    k = int(np.clip(np.rint(min(at, steps * dt) / dt), 0, steps))
    dg = disturbance_geometry(model, dist, dt, steps, 0.0, nodes)
    ls = (_sphere(directions) @ model.C)[None]
    return float(np.max(disturbance_support(dg, np.zeros(dist.E.shape[1]), ls, np.array([k]))))


_WIDTHS: dict = {}


def widths(model: LinearModel, dist: TubeDisturbance | None, dt: float, steps: int, nodes: int
           ) -> tuple[float | None, float | None]:
    """(disturbance_width of `dist`, of its open-loop form), kept by the numbers they depend on
    (not w_hat); (None, None) for no disturbance."""
    if dist is None:
        return None, None
    key = (model.A.tobytes(), model.B.tobytes(), dist.E.tobytes(), dist.shape.tobytes(),
           None if dist.gain is None else dist.gain.tobytes(), float(dt), int(steps), int(nodes))
    if key not in _WIDTHS:
        if len(_WIDTHS) > 128:
            _WIDTHS.clear()
        _WIDTHS[key] = tuple(disturbance_width(model, d, dt, steps, nodes) for d in (dist, dist.open_loop()))
    return _WIDTHS[key]


def centre_drift(model: LinearModel, dist: TubeDisturbance, dt: float, steps: int) -> float:
    """max over t_k = k dt (k <= steps) of ||C int_0^t_k Phi(t_k - s) E ds w_hat|| (m): how far W's
    centre moves the nominal's positions from a tube that leaves W out (a committed tube as the
    commitment message carries it)."""
    gains = _drift_gains(model, dist.E, float(dt), int(steps))
    if not len(gains):
        return 0.0
    return float(np.max(np.linalg.norm(gains @ dist.center, axis=1)))


_DRIFT: dict = {}


def _drift_gains(model: LinearModel, e: np.ndarray, dt: float, steps: int) -> np.ndarray:
    """(steps, p, 3): C int_0^{k dt} Phi(s) E ds for k = 1..steps, the map from w_hat to the
    nominal's position drift: the configuration's numbers alone (not w_hat), so kept."""
    key = (model.A.tobytes(), tuple(model.position), e.tobytes(), model.n, e.shape[1], dt, steps)
    out = _DRIFT.get(key)
    if out is None:
        if len(_DRIFT) > 128:
            _DRIFT.clear()
        n, c = model.n, model.C
        aug = np.zeros((n + e.shape[1],) * 2)
        aug[:n, :n], aug[:n, n:] = model.A, e
        step = expm(aug * dt)
        power, gains = np.eye(aug.shape[0]), []
        for _ in range(steps):
            power = step @ power
            gains.append(c @ power[:n, n:])
        out = np.array(gains).reshape(steps, c.shape[0], e.shape[1])
        out.setflags(write=False)
        _DRIFT[key] = out
    return out
