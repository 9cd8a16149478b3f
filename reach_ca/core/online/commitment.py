"""Committed tubes between cooperating vehicles (docs/math.md section 12).

A cooperating vehicle publishes what it committed to: its linear model, initial set and control
tube from a start time, from which anyone evaluates the exact support function of its reachable
tube. A receiver designs against that tube instead of a constant-velocity guess
(`Commitment.prediction`). The sender keeps every new design near its last commitment:

- controls: on every step the two horizons share, the new set lies inside the committed one,
  E(q', a'^2 Mbar) inside E(q, a^2 Mbar) iff ||L^-1 (q' - q)|| <= a - a' (L L' = Mbar): one
  second-order cone per step (`nesting_rows`, written with `cone_targets`), exact;
- initial set: a fresh estimate is not, in general, inside the committed reachable set (the
  estimate moves with the sensor noise). `nesting_excess` measures how far the new tube's
  position sets can leave the committed ones on the overlap; the sender commits a design only
  when that is within its `allowance` (m), and receivers add one allowance per commitment
  generation they may not have seen yet to the separation.

Steps beyond a commitment's horizon are read as the full bound Ubar: whatever the sender plans
next stays inside it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.tubes.intruder import IntruderTube
from reach_ca.core.design.assembly import Layout, RowBlock, containment_rows
from reach_ca.core.tubes.reach import ReachTube, grid_geometry

__all__ = ["Commitment", "nesting_rows", "cone_targets", "nest_values", "nesting_excess", "nesting_gap", "padded",
           "sphere_directions", "ALIGNMENT"]

ALIGNMENT = 1e-6  # s: a design start this close to a step boundary of the commitment is on its grid


@dataclass(frozen=True, eq=False)
class Commitment:
    """What vehicle `vehicle_id` committed to: `tube` (its ReachTube, positions in the world frame
    through model.C) from time `start` (s), its bound `bound` Ubar (the controls beyond the
    tube's horizon), and its `sequence` number (increasing per vehicle). `renewed`: this tube
    is not nested in the sender's previous commitment (its first one, or one it could not keep:
    receivers treat it as first contact). `allowance` (m): how far a nested successor may leave
    it. `model_error` (m): the sender's measured model error (its true position may leave its
    linear tube by this much). `sent` (s): when it left the sender."""

    vehicle_id: str
    sequence: int
    start: float
    tube: ReachTube
    bound: Ellipsoid
    renewed: bool = True
    allowance: float = 0.0
    model_error: float = 0.0
    sent: float = 0.0

    def __post_init__(self):
        if self.bound.dim != self.tube.model.m:
            raise InvalidInput(f"commitment {self.vehicle_id}: bound has dimension {self.bound.dim}, "
                               f"the model has {self.tube.model.m} inputs")
        if self.allowance < 0 or self.model_error < 0:
            raise InvalidInput(f"commitment {self.vehicle_id}: expected allowance and model_error >= 0, got "
                               f"{self.allowance}, {self.model_error}")

    @property
    def dt(self) -> float:
        return self.tube.controls.dt

    @property
    def end(self) -> float:
        return self.start + self.tube.horizon

    def extended(self, steps: int) -> ControlTube:
        """The committed control tube followed by the full bound, `steps` steps in all."""
        c = self.tube.controls
        more = max(0, int(steps) - c.steps)
        centers = np.vstack([c.centers[:steps], np.tile(self.bound.center, (more, 1))])
        alpha = np.concatenate([c.alpha[:steps], np.ones(more)])
        return ControlTube(c.dt, centers, alpha, c.shape)

    def prediction(self, start: float, steps: int, padding: float = 0.0) -> IntruderTube:
        """The sender's tube as an intruder of a design over [start, start + steps dt] (s), its
        position sets grown by a ball of `padding` (m). A start before the commitment's (a
        receiver's clock behind) reads it from its start. Kept per (start, steps, padding): every
        receiver planning at the same time reads the same tube, and its sets (IntruderTube.sum_parts)
        are then computed once for all of them."""
        if not np.isfinite(start) or padding < 0:
            raise InvalidInput(f"commitment {self.vehicle_id}: expected a finite start and padding >= 0, "
                               f"got {start}, {padding}")
        key = (float(start), int(steps), float(padding))
        memo = self.__dict__.setdefault("_predictions", {})
        if key not in memo:
            if len(memo) >= 8:
                memo.clear()
            memo[key] = self._prediction(start, steps, padding)
        return memo[key]

    def _prediction(self, start: float, steps: int, padding: float) -> IntruderTube:
        offset = max(0.0, float(start) - self.start)
        dt = self.dt
        need = int(np.ceil((offset + steps * dt) / dt - 1e-9)) + 1
        t = self.tube
        initial = padded(t.initial, t.model.C, padding)
        return IntruderTube(self.vehicle_id, ReachTube(t.model, initial, self.extended(need), t.nodes), offset)


def padded(initial: Ellipsoid, C: np.ndarray, radius: float) -> Ellipsoid:
    """An ellipsoid containing initial + a ball of `radius` (m) in the position coordinates C
    (rows of C: unit selectors of the position states). The positions are pure integrators in
    every level's model, so a ball added at the start is the same ball at every later time."""
    if radius <= 0:
        return initial
    sel = np.argmax(np.abs(C), axis=1)
    block = initial.shape[np.ix_(sel, sel)]
    # sqrt(d'Qd + r^2 + 2 r sqrt(lmax)) >= sqrt(d'Qd) + r for every unit d in the position space.
    grow = radius**2 + 2.0 * radius * np.sqrt(max(np.linalg.eigvalsh(block)[-1], 0.0))
    shape = initial.shape.copy()
    shape[sel, sel] += grow
    return Ellipsoid(initial.center, shape)


def _offset_steps(commitment: Commitment, start: float) -> int | None:
    """Whole steps from the commitment's start to `start`, or None off its grid or before it."""
    s = (start - commitment.start) / commitment.dt
    k = int(round(s))
    if k < 0 or abs(s - k) * commitment.dt > ALIGNMENT:
        return None
    return k


def cone_targets(commitment: Commitment | None, start: float, steps: int, ubar: Ellipsoid
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The (a_old (N,), z_old (N, m)) the nesting cones of a design from `start` hold each new
    set to, in the designer's normalised coordinates z = L^-1 (q - cbar). Steps outside the
    commitment get (1, 0): the cone is then the containment in Ubar, which the program holds
    anyway. InvalidInput when `start` is off the commitment's grid."""
    a_old, z_old = np.ones(steps), np.zeros((steps, ubar.dim))
    if commitment is None:
        return a_old, z_old
    k = _offset_steps(commitment, start)
    if k is None:
        raise InvalidInput(f"commitment {commitment.vehicle_id}: a design at t = {start:.4f} s is off its grid "
                           f"(start {commitment.start:.4f} s, dt {commitment.dt} s)")
    c = commitment.tube.controls
    overlap = max(0, min(steps, c.steps - k))
    L = np.linalg.cholesky(ubar.shape)
    a_old[:overlap] = c.a[k:k + overlap]
    z_old[:overlap] = np.linalg.solve(L, (c.centers[k:k + overlap] - ubar.center).T).T
    return a_old, z_old


def nesting_rows(lay: Layout) -> RowBlock:
    """(a_old_k - a_k, z_k - z_old_k) in SOC(m + 1) for every step: the new set inside the
    committed one. The containment rows of the program with parametric right-hand sides 'nest'
    ((k, 1 + m) order: a_old_k, -z_old_k); (1, 0) is the containment in Ubar itself."""
    block = containment_rows(lay)
    return replace(block, slots={"nest": np.arange(block.count)})


def nest_values(a_old: np.ndarray, z_old: np.ndarray) -> np.ndarray:
    """The 'nest' right-hand sides for targets (a_old, z_old)."""
    return np.concatenate([a_old[:, None], -z_old], axis=1).ravel()


def nesting_gap(new: ControlTube, new_start: float, commitment: Commitment, ubar: Ellipsoid) -> float:
    """max_k ||L^-1 (q'_k - q_k)|| + a'_k - a_k over the shared steps (<= 0: every new set inside
    the committed one), -inf when they share none. InvalidInput off the commitment's grid."""
    a_old, z_old = cone_targets(commitment, new_start, new.steps, ubar)
    k = _offset_steps(commitment, new_start)
    overlap = max(0, min(new.steps, commitment.tube.controls.steps - k))
    if overlap == 0:
        return float("-inf")
    L = np.linalg.cholesky(ubar.shape)
    z = np.linalg.solve(L, (new.centers[:overlap] - ubar.center).T).T
    return float(np.max(np.linalg.norm(z - z_old[:overlap], axis=1) + new.a[:overlap] - a_old[:overlap]))


def sphere_directions(count: int) -> np.ndarray:
    """`count` unit vectors spread evenly over the sphere (a Fibonacci lattice), (count, 3)."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def nesting_excess(commitment: Commitment, start: float, initial: Ellipsoid, steps: int,
                   directions: int = 128) -> float:
    """How far (m) the position sets of a tube from `initial` at `start`, with every control set
    inside the committed one, leave the committed tube over their overlap (<= 0: inside).

    With the controls nested, the largest such tube flies the committed sets themselves, so the
    excess is max over times and unit directions d of rho(C'd | R'(tau)) - rho(C'd | R(tau)), R'
    the tube from `initial` under the committed sets left. The terms of those shared sets cancel,
    leaving the two initial sets and the steps already flown (docs/math.md section 12): exact
    for the linear model, evaluated at the grid times of the overlap over `directions`
    directions spread over the sphere (a measurement, as the verifier's, not a bound). inf when
    `start` is off the commitment's grid or past its horizon."""
    k = _offset_steps(commitment, start)
    t = commitment.tube
    c = t.controls
    if k is None or k >= c.steps:
        return float("inf")
    geom = grid_geometry(t.model, c.dt, c.steps, 0.0, t.nodes)
    js = np.arange(min(int(steps), c.steps - k) + 1)
    K = k + js
    lifted = sphere_directions(directions) @ t.model.C                     # (D, n)
    fresh_rows = lifted[None] @ geom.phi[js]                                  # l' Phi(j dt), (T, D, n)
    held_rows = lifted[None] @ geom.phi[K]
    fresh = fresh_rows @ initial.center + _norms(fresh_rows, initial.shape)
    held = held_rows @ t.initial.center + _norms(held_rows, t.initial.shape)
    if k > 0:
        d = K[:, None] - 1 - np.arange(k)[None, :]                            # steps flown before K, (T, k)
        mean = (geom.gain[d] @ c.centers[:k, :, None])[..., 0].sum(axis=1)     # (T, n)
        L = np.linalg.cholesky(c.shape)
        shaped = (geom.node_gain[d] @ L).swapaxes(-1, -2)                      # (T, k, G, m, n)
        node = np.linalg.norm(shaped @ lifted.T, axis=-2)                      # (T, k, G, D)
        spread = np.einsum("tkgd,g,k->td", node, geom.node_weight, c.a[:k], optimize=True)
        held = held + mean @ lifted.T + spread
    return float(np.max(fresh - held))


def _norms(rows: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """sqrt(r' shape r) for every row r of rows (..., n)."""
    return np.sqrt(np.clip(((rows @ shape) * rows).sum(axis=-1), 0.0, None))
