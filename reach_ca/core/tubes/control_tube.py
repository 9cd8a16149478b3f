"""A tube of control sets: U_k = E(q_k, alpha_k Mbar), held constant on [(k-1) dt, k dt).

Inputs are in the linear model's units (for the hover model: dF in N measured from hover thrust,
tau_x and tau_y in N m). The ROS layer converts dF to absolute thrust at the boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.base.checks import as_matrix, as_positive, as_psd, as_vector
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput

__all__ = ["ControlTube"]


@dataclass(frozen=True, eq=False)
class ControlTube:
    """N piecewise-constant ellipsoidal control sets.

    dt: step length (s). centers: (N, m) nominal controls q_k. alpha: (N,) scale factors in [0, 1]
    (alpha_k = a_k^2). shape: (m, m) Mbar, the shape of the physical bound Ubar = E(cbar, Mbar).
    """

    dt: float
    centers: np.ndarray
    alpha: np.ndarray
    shape: np.ndarray

    def __post_init__(self):
        dt = as_positive(self.dt, "ControlTube dt")
        q = as_matrix(self.centers, "ControlTube centers")
        al = as_vector(self.alpha, "ControlTube alpha", q.shape[0])
        if np.any(al < -1e-12) or np.any(al > 1 + 1e-9):
            raise InvalidInput(f"ControlTube alpha: expected values in [0, 1], got range [{al.min():.3g}, {al.max():.3g}]")
        m = as_psd(self.shape, "ControlTube shape", q.shape[1])
        for arr in (q, al, m):
            arr.setflags(write=False)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "centers", q)
        object.__setattr__(self, "alpha", np.clip(al, 0.0, 1.0))
        object.__setattr__(self, "shape", m)

    @classmethod
    def constant(cls, ubar: Ellipsoid, dt: float, steps: int) -> "ControlTube":
        """The bound Ubar itself held for `steps` steps of `dt` (the tube before design)."""
        steps = int(steps)
        if steps < 1:
            raise InvalidInput(f"ControlTube.constant: expected steps >= 1, got {steps}")
        return cls(dt, np.tile(ubar.center, (steps, 1)), np.ones(steps), ubar.shape)

    @property
    def steps(self) -> int:
        return self.centers.shape[0]

    @property
    def m(self) -> int:
        return self.centers.shape[1]

    @property
    def horizon(self) -> float:
        """N dt (s)."""
        return self.steps * self.dt

    @property
    def a(self) -> np.ndarray:
        """sqrt(alpha): the linear scale of each set, in which the support function is affine."""
        return np.sqrt(self.alpha)

    def set(self, k: int) -> Ellipsoid:
        """U_k for k = 0..N-1 (0-based: the set applied on [k dt, (k+1) dt))."""
        return Ellipsoid(self.centers[k], self.alpha[k] * self.shape)

    def index_at(self, t: float) -> int:
        """The 0-based step whose set applies at time t (s) after the tube's start, clipped to the tube."""
        return int(np.clip(np.floor(t / self.dt + 1e-9), 0, self.steps - 1))

    def half_widths(self) -> np.ndarray:
        """(N, m) half-widths of the axis-aligned box that holds each U_k: sqrt(alpha_k diag(Mbar))."""
        return np.sqrt(np.outer(self.alpha, np.diag(self.shape)))

    def shifted(self, steps: int, fill: Ellipsoid) -> "ControlTube":
        """The tube started `steps` steps later, the freed tail filled with the set `fill`.

        `fill` must be homothetic to Mbar (fill.shape = alpha Mbar for a scalar alpha); the result
        keeps the same Mbar so downstream consumers need no new shape.
        """
        steps = int(np.clip(steps, 0, self.steps))
        ratio = _homothety(fill.shape, self.shape)
        q = np.vstack([self.centers[steps:], np.tile(fill.center, (steps, 1))])
        al = np.concatenate([self.alpha[steps:], np.full(steps, ratio)])
        return ControlTube(self.dt, q, al, self.shape)


def _homothety(shape: np.ndarray, base: np.ndarray) -> float:
    """The scalar c with shape = c * base, or InvalidInput if there is none."""
    c = float(np.trace(shape) / np.trace(base))
    if not np.allclose(shape, c * base, rtol=1e-6, atol=1e-12 * np.abs(base).max()):
        raise InvalidInput("ControlTube.shifted: fill set must have a shape proportional to Mbar")
    return c
