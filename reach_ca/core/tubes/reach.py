"""Support functions of reachable sets of x' = A x + B u (docs/math.md section 4).

For the initial set X0 = E(c0, M0) and controls u(s) in U_i = E(q_i, a_i^2 Mbar) on step i,
i.e. s in [(i-1) dt, i dt):

  rho(l | R(t)) = l'Phi(t) c0 + sqrt(l'Phi(t) M0 Phi(t)'l)
                + sum_i [ l' (int_step Phi(t-s) B ds) q_i + a_i int_step sqrt(l'Phi(t-s) B Mbar B'Phi(t-s)'l) ds ]

The first integral is exact (Van Loan); the second has no closed form and is Gauss-Legendre
quadrature with `nodes` points per step (error bounded against adaptive quadrature in the tests).
The expression is affine in (q, a): `affine_support` returns the coefficients, which both the
convex program and the evaluation of a given tube use, so there is one formula in one place.

Times are handled on a "phase grid": t = k dt + phase, k = 0..N, for a fixed phase in [0, dt).
Steps completed before t contribute terms that depend only on k - i, so the matrices for a phase
are computed once (`grid_geometry`, cached; core.tubes.geometry) and serve every k, every direction
and every update.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.tubes.disturbance_term import TubeDisturbance, disturbance_geometry, disturbance_support
# The phase grid lives in core.tubes.geometry; it is named here too, where its users look for it.
from reach_ca.core.tubes.geometry import DEFAULT_NODES, GridGeometry, grid_geometry
from reach_ca.core.sets.ellipsoid import Ellipsoid, EllipsoidSum
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import LinearModel

__all__ = ["GridGeometry", "grid_geometry", "affine_support", "grid_centers", "grid_sums", "grid_sum_parts", "ReachTube",
           "DEFAULT_NODES", "TubeDisturbance"]

@dataclass(frozen=True, eq=False)
class AffineSupport:
    """rho(l_tp | R(t_k)) = const[t,p] + sum_i mean[t,p,i,:] . q_i + sum_i spread[t,p,i] a_i.

    Shapes: const (T, P), mean (T, P, steps, m), spread (T, P, steps); `ks` (T,) the time indices.
    """

    ks: np.ndarray
    const: np.ndarray
    mean: np.ndarray
    spread: np.ndarray

    def evaluate(self, controls: ControlTube) -> np.ndarray:
        """The support values (T, P) for a given control tube."""
        return self.evaluate_at(controls.centers, controls.a)

    def evaluate_at(self, centers: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The support values (T, P) for centres q (steps, m) and sizes a (steps,) in [0, 1]."""
        return self.const + np.einsum("tpim,im->tp", self.mean, centers) + self.spread @ a


def affine_support(geom: GridGeometry, initial: Ellipsoid, ubar_shape: np.ndarray,
                   directions: np.ndarray, ks: np.ndarray, disturbance: TubeDisturbance | None = None
                   ) -> AffineSupport:
    """Coefficients of the support function at times t_k (k in `ks`) along `directions`.

    directions (T, P, n) in state space (T = len(ks)); ubar_shape (m, m) = Mbar. The result is
    exact in q and a; the spread terms carry the quadrature. `disturbance`: the tube's W (and
    feedback), whose term (core.tubes.disturbance_term) is a constant in (q, a), in `const`.
    """
    ls = np.asarray(directions, dtype=float)
    ks = np.asarray(ks, dtype=int)
    steps, m = geom.steps, geom.model.m
    if ls.ndim != 3 or ls.shape[0] != ks.shape[0] or ls.shape[2] != geom.model.n:
        raise InvalidInput(f"affine_support: expected directions (T={len(ks)}, P, {geom.model.n}), got {ls.shape}")
    if ks.size and (ks.min() < 0 or ks.max() > steps):
        raise InvalidInput(f"affine_support: time indices must lie in 0..{steps}, got {ks.min()}..{ks.max()}")
    t_count, p_count, n = ls.shape
    flat = ls.reshape(-1, n)                                         # (T P, n)
    lphi = np.einsum("tpi,tij->tpj", ls, geom.phi[ks])
    const = lphi @ initial.center + np.sqrt(np.maximum(
        np.sum((lphi @ _psd_sqrt(initial.shape)) ** 2, axis=-1), 0.0))

    fac = _support_factors(geom, ubar_shape)
    ones = np.ones(m)
    # l' Phi(d dt) Gamma for every lag d, then placed at step i = k - 1 - d.
    per_lag = (flat @ fac.gain).reshape(t_count, p_count, steps, m)
    at, done = _lag_gather(ks, steps, p_count, m)
    mean = np.take(per_lag, at) * done[..., None]
    # ||L' B' Phi(tau)' l|| at every node (sqrt(l' Phi B Mbar B' Phi' l)), summed with the weights.
    nodes = geom.node_gain.shape[1]
    lfb = (flat @ fac.node).reshape(-1, m)
    nrm = np.sqrt((lfb * lfb) @ ones).reshape(t_count, p_count, steps, nodes)
    spread_lag = nrm @ geom.node_weight                              # (T, P, steps)
    at, _ = _lag_gather(ks, steps, p_count, 1)
    spread = np.take(spread_lag, at[..., 0]) * done

    if geom.phase > 0:
        cur = ks < steps                                             # step k+1 is in progress
        idx = np.clip(ks, 0, steps - 1)
        tt = np.arange(len(ks))
        mean[tt, :, idx, :] += (ls @ geom.partial_gain) * cur[:, None, None]
        lpb = (flat @ fac.partial).reshape(-1, m)
        pn = np.sqrt((lpb * lpb) @ ones).reshape(t_count, p_count, -1) @ geom.partial_weight
        spread[tt, :, idx] += pn * cur[:, None]
    if disturbance is not None:
        const = const + disturbance_support(_dgeom(geom, disturbance), disturbance.center, ls, ks)
    return AffineSupport(ks, const, mean, spread)


def _dgeom(geom: GridGeometry, disturbance: TubeDisturbance):
    """The disturbance's data on `geom`'s phase grid (cached in core.tubes.disturbance_term)."""
    return disturbance_geometry(geom.model, disturbance, geom.dt, geom.steps, geom.phase, len(geom.node_weight))


_GATHER: dict = {}


def _lag_gather(ks: np.ndarray, steps: int, p_count: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Where step i's term sits in a per-lag array (T, P, steps, width) at time index k (lag
    d = k - 1 - i): flat indices (T, P, steps, width) and done (T, 1, steps), 1 where step i has
    ended by time k. Depends on the time indices and sizes only, so kept."""
    key = (ks.tobytes(), steps, p_count, width)
    entry = _GATHER.get(key)
    if entry is None:
        if len(_GATHER) > 128:
            _GATHER.clear()
        lag = ks[:, None] - 1 - np.arange(steps)[None, :]                # (T, steps)
        lagc = np.clip(lag, 0, steps - 1)
        t, p, w = np.ix_(np.arange(len(ks)), np.arange(p_count), np.arange(width))
        at = ((t * p_count + p)[:, :, None, :] * steps + lagc[:, None, :, None]) * width + w[:, :, None, :]
        entry = _GATHER[key] = (at, (lag >= 0)[:, None, :].astype(float))
        for arr in entry:
            arr.setflags(write=False)
    return entry


@dataclass(frozen=True, eq=False)
class _SupportFactors:
    """A geometry's gains laid out for one product per direction batch: gain (n, steps m) =
    [Phi(d dt + phase) Gamma]_d side by side; node (n, steps nodes m) and partial (n, nodes m):
    Phi(tau) B L at every quadrature node, L L' = Mbar (so ||l' Phi(tau) B L|| is the spread
    integrand)."""

    gain: np.ndarray
    node: np.ndarray
    partial: np.ndarray


_FACTORS: dict = {}


def _support_factors(geom: GridGeometry, ubar_shape: np.ndarray) -> _SupportFactors:
    """The _SupportFactors of `geom` and Mbar: fixed, so computed once and kept."""
    key = (id(geom), np.asarray(ubar_shape, dtype=float).tobytes())
    entry = _FACTORS.get(key)
    if entry is None:
        if len(_FACTORS) > 128:
            _FACTORS.clear()
        n = geom.model.n
        fac = _psd_sqrt(ubar_shape)
        out = _SupportFactors(np.ascontiguousarray(geom.gain.transpose(1, 0, 2).reshape(n, -1)),
                              np.ascontiguousarray((geom.node_gain @ fac).transpose(2, 0, 1, 3).reshape(n, -1)),
                              np.ascontiguousarray((geom.partial_node_gain @ fac).transpose(1, 0, 2).reshape(n, -1)))
        for arr in (out.gain, out.node, out.partial):
            arr.setflags(write=False)
        entry = _FACTORS[key] = (geom, out)   # holding the geometry keeps its id from reuse
    return entry[1]


class ReachTube:
    """The reachable tube of `model` from `initial` (Ellipsoid, state space) under `controls`.

    Defined on [0, controls.horizon] (s). `support` is exact for the linear model (up to the
    stated quadrature) at any time, not only at the grid points. `disturbance`: the acceleration
    disturbance W (and the ancillary feedback) the vehicle flies in, whose term every support and
    set of the tube includes (core.tubes.disturbance_term); None: the calm model.
    """

    def __init__(self, model: LinearModel, initial: Ellipsoid, controls: ControlTube,
                 nodes: int = DEFAULT_NODES, disturbance: TubeDisturbance | None = None):
        if initial.dim != model.n:
            raise InvalidInput(f"ReachTube: initial set has dimension {initial.dim}, model has {model.n} states")
        if controls.m != model.m:
            raise InvalidInput(f"ReachTube: controls have {controls.m} inputs, model has {model.m}")
        if disturbance is not None and disturbance.E.shape[0] != model.n:
            raise InvalidInput(f"ReachTube: the disturbance's E has {disturbance.E.shape[0]} rows, model has {model.n}")
        self.model, self.initial, self.controls, self.nodes = model, initial, controls, int(nodes)
        # The disturbance W (and the ancillary feedback) the tube carries: None for the calm model.
        self.disturbance = disturbance

    @property
    def horizon(self) -> float:
        return self.controls.horizon

    def _split(self, t: float) -> tuple[int, float]:
        t = float(t)
        if not (0.0 <= t <= self.horizon * (1 + 1e-12)):
            raise InvalidInput(f"ReachTube: time {t} s outside the tube's [0, {self.horizon}] s")
        dt = self.controls.dt
        k = int(np.floor(t / dt + 1e-9))
        phase = t - k * dt
        if phase < 1e-9 * dt:
            phase = 0.0
        return min(k, self.controls.steps), phase

    def geometry(self, phase: float) -> GridGeometry:
        return grid_geometry(self.model, self.controls.dt, self.controls.steps, phase, self.nodes)

    def support(self, directions, t):
        """rho(l | R(t)) (m for position rows) for l of shape (n,) or (k, n) and t a time (s) or
        an array of times (T,): a float, (k,), (T,) or (T, k) respectively. Times on the same
        phase of the step grid share one batched evaluation."""
        ls = np.asarray(directions, dtype=float)
        single = ls.ndim == 1
        ls = np.atleast_2d(ls)
        if ls.ndim != 2 or ls.shape[1] != self.model.n:
            raise InvalidInput(f"ReachTube.support: expected directions of length {self.model.n}, got {ls.shape}")
        scalar_time = np.ndim(t) == 0
        times = np.atleast_1d(np.asarray(t, dtype=float))
        if times.ndim != 1:
            raise InvalidInput(f"ReachTube.support: expected a time or a 1-D array of times, got shape {times.shape}")
        split = [self._split(tt) for tt in times]
        ks = np.array([k for k, _ in split], dtype=int)
        phases = np.array([ph for _, ph in split])
        out = np.empty((len(times), len(ls)))
        for phase in np.unique(phases):
            at = np.flatnonzero(phases == phase)
            aff = affine_support(self.geometry(float(phase)), self.initial, self.controls.shape,
                                 np.broadcast_to(ls, (len(at),) + ls.shape), ks[at], self.disturbance)
            out[at] = aff.evaluate(self.controls)
        if scalar_time:
            return float(out[0, 0]) if single else out[0]
        return out[:, 0] if single else out

    def center(self, t: float) -> np.ndarray:
        """The centre of R(t) (n,): the state under the nominal controls from c0."""
        k, phase = self._split(t)
        geom = self.geometry(phase)
        out = grid_centers(geom, self.initial, self.controls, None, [k])[0]
        if self.disturbance is not None:
            out = out + _dgeom(geom, self.disturbance).mean_gain[k] @ self.disturbance.center
        return out

    def set_at(self, t: float, rows=None) -> EllipsoidSum:
        """R(t) as an exact (for the quadrature) weighted sum of ellipsoids, optionally projected
        by `rows` (p, n), e.g. model.C for the position set."""
        k, phase = self._split(t)
        return self.sets_on_grid(phase, np.array([k]), rows)[0]

    def sets_on_grid(self, phase: float, ks: np.ndarray, rows=None) -> list[EllipsoidSum]:
        """[R(k dt + phase) for k in ks], each projected by `rows` (p, n) when given."""
        c, q, w = self.stacked_sets(phase, ks, rows)
        return [EllipsoidSum(c[t], q[t], w[t]) for t in range(len(c))]

    def stacked_sets(self, phase: float, ks, rows=None):
        """R(k dt + phase) for k in ks as stacked arrays: centers (T, p), shapes (T, P, p, p),
        weights (T, P), projected by `rows` (p, n) (default: the identity). Steps not yet started
        at a time carry weight 0, so every time has the same P and batches stay rectangular."""
        return grid_sums(self.geometry(phase), self.initial, self.controls, rows, ks, self.disturbance)

    def sum_parts(self, phase: float, ks, rows=None):
        """The sets of `stacked_sets` in parts (see grid_sum_parts): centers (T, p), init
        (T, p, p), input-term shapes (C, p, p) shared by every time, weights (T, 1 + C)."""
        return grid_sum_parts(self.geometry(phase), self.initial, self.controls, rows, ks, self.disturbance)


def grid_centers(geom: GridGeometry, initial: Ellipsoid, controls: ControlTube, rows, ks) -> np.ndarray:
    """The centres (T, p) of R(t_k), k in ks, projected by `rows` (p, n) (default: identity)."""
    ks = np.asarray(ks, dtype=int)
    c_rows = np.eye(geom.model.n) if rows is None else np.asarray(rows, dtype=float)
    free, forced = _center_maps(geom, c_rows, ks)
    return ((free @ initial.center) + forced @ controls.centers.ravel()).reshape(len(ks), -1)


_CENTER_MAPS: dict = {}


def _center_maps(geom: GridGeometry, rows: np.ndarray, ks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The centres at times k in ks as maps: free (T p, n) = rows Phi(t_k) on the initial centre and
    forced (T p, N m) on the nominal controls (row-major q), the steps ended by t_k through their
    gains and the step in progress through the partial gain. Fixed per geometry, rows and times:
    kept."""
    key = (id(geom), rows.tobytes(), rows.shape, ks.tobytes())
    entry = _CENTER_MAPS.get(key)
    if entry is None:
        if len(_CENTER_MAPS) > 128:
            _CENTER_MAPS.clear()
        steps, m, p = geom.steps, geom.model.m, rows.shape[0]
        lag = ks[:, None] - 1 - np.arange(steps)[None, :]
        done = (lag >= 0)[:, :, None, None]
        forced = np.einsum("pn,tinm->tpim", rows, geom.gain[np.clip(lag, 0, steps - 1)] * done)   # (T, p, N, m)
        if geom.phase > 0:
            cur = np.flatnonzero(ks < steps)
            forced[cur, :, ks[cur], :] += rows @ geom.partial_gain
        free = np.einsum("pn,tnr->tpr", rows, geom.phi[ks]).reshape(-1, geom.model.n)
        entry = _CENTER_MAPS[key] = (geom, free, forced.reshape(len(ks) * p, steps * m))
        for arr in entry[1:]:
            arr.setflags(write=False)
    return entry[1], entry[2]


_TERMS: dict = {}


@dataclass(frozen=True, eq=False)
class _Terms:
    """The input terms of a phase grid's sets, merged where their shapes are proportional.

    Term d (lag terms: step lag x node, row-major, then the nodes of the step in progress) has
    the shape C Phi(tau_d) B Mbar B' Phi(tau_d)' C' = k_d U_c(d) with U_c a unit-norm shape, so
    sum_d w_d sqrt(l' Q_d l) = sum_c (sum_{d in c} w_d sqrt(k_d)) sqrt(l' U_c l) exactly. A
    constant-velocity intruder under an isotropic bound has one class for all its terms; a general
    model has as many classes as terms. shapes (C, p, p): the U_c; merge (D, C): sqrt(k_d) at
    (d, c(d)), so class weights are term weights @ merge."""

    shapes: np.ndarray
    merge: np.ndarray


def _terms(geom: GridGeometry, shape: np.ndarray, rows: np.ndarray) -> _Terms:
    """The merged input terms for this geometry, Mbar and rows: fixed, so computed once and kept
    (geometries are cached too)."""
    key = (id(geom), shape.tobytes(), rows.tobytes(), rows.shape)
    entry = _TERMS.get(key)
    if entry is None:
        if len(_TERMS) > 256:
            _TERMS.clear()
        fac = _psd_sqrt(shape)
        lag = np.einsum("pn,dgnm,mr->dgpr", rows, geom.node_gain, fac).reshape(-1, rows.shape[0], fac.shape[1])
        part = np.einsum("pn,gnm,mr->gpr", rows, geom.partial_node_gain, fac)
        factors = np.concatenate([lag, part])
        each = np.einsum("dpr,dqr->dpq", factors, factors)                 # (D, p, p)
        scale = np.linalg.norm(each.reshape(len(each), -1), axis=1)
        unit = each / np.where(scale > 0, scale, 1.0)[:, None, None]
        flat = unit.reshape(len(unit), -1)
        # Each term joins the first class (in order of creation) whose shape is its own, and a
        # term matching none opens one: the first term not yet placed opens the next class and
        # takes every remaining term with its shape, one comparison per class (a constant-velocity
        # intruder has one class, whatever the number of terms). A zero term (merge weight 0)
        # joins class 0.
        first, label = _classes(flat, np.flatnonzero(scale > 0), len(each))
        reps = [unit[d] for d in first] or [np.zeros(each.shape[1:])]
        merge = np.zeros((len(each), len(reps)))
        merge[np.arange(len(each)), label] = np.sqrt(scale)
        terms = _Terms(np.stack(reps), merge)
        terms.shapes.setflags(write=False)
        terms.merge.setflags(write=False)
        entry = _TERMS[key] = (geom, terms)   # holding the geometry keeps its id from reuse
    return entry[1]


def _classes(flat: np.ndarray, left: np.ndarray, count: int) -> tuple[list, np.ndarray]:
    """The classes of `_terms`: (first term of each class, label (count,) of every term) for the
    unit shapes `flat` (count, p p) of the terms `left`, each joining the first class opened
    before it whose shape is its own (to 1e-12), a term matching none opening one. The pairwise
    comparison is one array operation; where "the first term my shape matches" is not a class
    opener itself (closeness not transitive at the tolerance), the classes are opened one by one."""
    label = np.zeros(count, dtype=int)
    if 0 < left.size <= 512:          # (L, L, p p) comparisons: at most ~19 MB
        fl = flat[left]
        close = np.max(np.abs(fl[:, None, :] - fl[None, :, :]), axis=2) <= 1e-12     # (L, L)
        opener = np.argmax(close, axis=0)                     # the first term each one's shape matches
        if np.all(opener[opener] == opener):
            heads = np.flatnonzero(opener == np.arange(left.size))
            label[left] = np.searchsorted(heads, opener)
            return list(left[heads]), label
    first = []
    while left.size:
        same = np.max(np.abs(flat[left] - flat[left[0]]), axis=1) <= 1e-12
        label[left[same]] = len(first)
        first.append(left[0])
        left = left[~same]
    return first, label


def grid_sums(geom: GridGeometry, initial: Ellipsoid, controls: ControlTube, rows, ks, disturbance=None):
    """The sets R(t_k), k in ks, as stacked EllipsoidSum arrays (see ReachTube.stacked_sets):
    the initial set's image, then the input terms with proportional shapes merged (`_Terms`)."""
    centers, init, classes, weights = grid_sum_parts(geom, initial, controls, rows, ks, disturbance)
    shapes = np.concatenate([init[:, None], np.broadcast_to(classes, (len(init),) + classes.shape)], axis=1)
    return centers, shapes, weights


def grid_sum_parts(geom: GridGeometry, initial: Ellipsoid, controls: ControlTube, rows, ks,
                   disturbance: TubeDisturbance | None = None):
    """R(t_k), k in ks, in parts: centers (T, p), the initial set's image init (T, p, p), the
    merged input-term shapes (C, p, p), the same at every time of the phase grid, and weights
    (T, 1 + C): column 0 for init, then one per class (0 for steps not yet started). With a
    `disturbance`, its quadrature terms are more classes (merged alike) and w_hat's response
    moves the centres: the same sets as the support of `affine_support` with it."""
    ks = np.asarray(ks, dtype=int)
    n, steps = geom.model.n, geom.steps
    c_rows = np.eye(n) if rows is None else np.asarray(rows, dtype=float)
    cphi = np.einsum("pn,tnr->tpr", c_rows, geom.phi[ks])
    init = np.einsum("tpn,nr,tqr->tpq", cphi, initial.shape, cphi)
    terms = _terms(geom, controls.shape, c_rows)
    # Term (lag d, node g) at time k is step i = k - 1 - d, once that step has ended.
    step = ks[:, None] - 1 - np.arange(steps)[None, :]                  # (T, lag d)
    a_lag = np.where(step >= 0, controls.a[np.clip(step, 0, steps - 1)], 0.0)
    w_lag = (a_lag[:, :, None] * geom.node_weight[None, None, :]).reshape(len(ks), -1)
    if geom.phase > 0:
        cur = ks < steps                                                # step k + 1 is in progress
        w_part = (cur * controls.a[np.clip(ks, 0, steps - 1)])[:, None] * geom.partial_weight[None, :]
    else:
        w_part = np.zeros((len(ks), geom.partial_weight.shape[0]))
    weights = np.concatenate([w_lag, w_part], axis=1) @ terms.merge       # (T, C)
    centers = grid_centers(geom, initial, controls, c_rows, ks)
    shapes = terms.shapes
    if disturbance is not None:
        dg = _dgeom(geom, disturbance)
        dterms = _terms(dg.spread_geometry, disturbance.shape, c_rows)
        dweights = np.where(dg.lag[None, :] < ks[:, None], dg.weight[None, :], 0.0) @ dterms.merge
        centers = centers + np.einsum("pn,tnr,r->tp", c_rows, dg.mean_gain[ks], disturbance.center)
        shapes, weights = np.concatenate([shapes, dterms.shapes]), np.concatenate([weights, dweights], axis=1)
    return centers, init, shapes, np.concatenate([np.ones((len(ks), 1)), weights], axis=1)


_SQRT_CACHE: dict = {}


def _psd_sqrt(m: np.ndarray) -> np.ndarray:
    """F (n, n) with F F' = m for m PSD (n, n). Kept by the matrix's numbers: an update asks for
    the same few (the ego's and each intruder's initial shape, Mbar) several times; read-only."""
    m = np.asarray(m, dtype=float)
    key = (m.tobytes(), m.shape)
    fac = _SQRT_CACHE.get(key)
    if fac is None:
        if len(_SQRT_CACHE) > 256:
            _SQRT_CACHE.clear()
        w, v = np.linalg.eigh(m)
        fac = _SQRT_CACHE[key] = v * np.sqrt(np.maximum(w, 0.0))
        fac.setflags(write=False)
    return fac
