"""Ellipsoids and sums of ellipsoids, described by their support functions.

E(c, M) = { x : (x - c)' M^+ (x - c) <= 1, x - c in range(M) },  M symmetric PSD (degenerate allowed:
a point is E(c, 0)). Its support function is rho(l | E) = l'c + sqrt(l' M l).

A reachable set of a linear system with ellipsoidal initial and input sets is a Minkowski sum of
(possibly infinitely many) ellipsoids; after quadrature it is a weighted finite sum. `EllipsoidSum`
holds that form exactly, so support values, their gradients (support points) and separations are
exact for the quadrature, and nothing is lost to an outer ellipsoid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.base.checks import as_psd, as_vector
from reach_ca.core.base.errors import InvalidInput

__all__ = ["Ellipsoid", "EllipsoidSum", "tight_external_ellipsoid"]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _directions(directions, dim: int) -> tuple[np.ndarray, bool]:
    """Directions as a (k, dim) array, and whether a single (dim,) vector was given."""
    arr = np.asarray(directions, dtype=float)
    single = arr.ndim == 1
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InvalidInput(f"directions: expected shape ({dim},) or (k, {dim}), got {np.shape(directions)}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput("directions: expected finite numbers")
    return arr, single


def _split_norm(ls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(|l|, l / |l|) row-wise: rho is positively homogeneous, and evaluating it on unit
    directions keeps l'Ml from overflowing for large but representable values."""
    norm = np.linalg.norm(ls, axis=1)
    return norm, ls / np.where(norm > 0, norm, 1.0)[:, None]


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """E(center, shape): center (n,), shape (n, n) symmetric PSD, in the units of the space."""

    center: np.ndarray
    shape: np.ndarray

    def __post_init__(self):
        c = as_vector(self.center, "Ellipsoid center")
        m = as_psd(self.shape, "Ellipsoid shape", c.shape[0])
        object.__setattr__(self, "center", _frozen(c))
        object.__setattr__(self, "shape", _frozen(m))

    @property
    def dim(self) -> int:
        return self.center.shape[0]

    def support(self, directions) -> np.ndarray | float:
        """rho(l | E) for l of shape (n,) (returns a float) or (k, n) (returns (k,))."""
        ls, single = _directions(directions, self.dim)
        norm, unit = _split_norm(ls)
        quad = np.einsum("ki,ij,kj->k", unit, self.shape, unit)
        val = norm * (unit @ self.center + np.sqrt(np.maximum(quad, 0.0)))
        return float(val[0]) if single else val

    def contains(self, points, tol: float = 1e-9) -> np.ndarray | bool:
        """Whether each point (n,) or (k, n) lies in the set, up to `tol` in the support sense."""
        pts, single = _directions(points, self.dim)
        d = pts - self.center
        # x in E iff l'(x - c) <= sqrt(l'Ml) for all l; with the pseudo-inverse this is exact
        # for degenerate shapes too (a point outside range(M) fails the projection test).
        w, v = np.linalg.eigh(self.shape)
        big = w > 1e-12 * max(w[-1], 1e-300)
        coords = d @ v
        inside_range = np.all(np.abs(coords[:, ~big]) <= tol, axis=1)
        quad = np.sum(coords[:, big] ** 2 / w[big], axis=1)
        ok = inside_range & (quad <= 1.0 + tol)
        return bool(ok[0]) if single else ok

    def project(self, rows) -> "Ellipsoid":
        """The image C E = E(C c, C M C') under the linear map C (p, n)."""
        c = np.asarray(rows, dtype=float)
        return Ellipsoid(c @ self.center, c @ self.shape @ c.T)

    def scaled(self, factor: float) -> "Ellipsoid":
        """E(c, factor^2 M): the set stretched about its centre by `factor` >= 0."""
        return Ellipsoid(self.center, factor**2 * self.shape)

    def as_sum(self) -> "EllipsoidSum":
        return EllipsoidSum(self.center, self.shape[None], np.ones(1))

    def boundary_2d(self, samples: int = 64) -> np.ndarray:
        """Points (samples, 2) on the boundary of a 2-D ellipsoid, for plots."""
        if self.dim != 2:
            raise InvalidInput(f"boundary_2d: expected a 2-D ellipsoid, got dimension {self.dim}")
        th = np.linspace(0.0, 2 * np.pi, samples)
        w, v = np.linalg.eigh(self.shape)
        circle = np.stack([np.cos(th), np.sin(th)], axis=1)
        return self.center + circle * np.sqrt(np.maximum(w, 0.0)) @ v.T


@dataclass(frozen=True, eq=False)
class EllipsoidSum:
    """The Minkowski sum  center + sum_p weights_p * E(0, shapes_p).

    center (n,); shapes (P, n, n) symmetric PSD; weights (P,) >= 0 (a weight w scales the set
    E(0, Q) by w, i.e. contributes w * sqrt(l'Q l) to the support function). Weights carry the
    quadrature weights and the designed a_k, so one object holds a whole reachable set.
    """

    center: np.ndarray
    shapes: np.ndarray
    weights: np.ndarray

    def __post_init__(self):
        c = as_vector(self.center, "EllipsoidSum center")
        d = c.shape[0]
        q = np.asarray(self.shapes, dtype=float)
        if q.ndim == 2:
            q = q[None]
        if q.ndim != 3 or q.shape[1:] != (d, d):
            raise InvalidInput(f"EllipsoidSum shapes: expected shape (P, {d}, {d}), got {np.shape(self.shapes)}")
        w = np.asarray(self.weights, dtype=float).reshape(-1)
        if w.shape[0] != q.shape[0]:
            raise InvalidInput(f"EllipsoidSum: {q.shape[0]} shapes but {w.shape[0]} weights")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(q))) or np.any(w < 0):
            raise InvalidInput("EllipsoidSum: expected finite shapes and finite weights >= 0")
        scale = np.maximum(np.abs(q).max(axis=(1, 2)), 1e-300)
        if np.any(np.abs(q - q.transpose(0, 2, 1)).max(axis=(1, 2)) > 1e-9 * scale):
            raise InvalidInput("EllipsoidSum shapes: expected symmetric matrices")
        if q.shape[0] and np.any(np.linalg.eigvalsh(q)[:, 0] < -1e-9 * scale):
            raise InvalidInput("EllipsoidSum shapes: expected positive semidefinite matrices")
        q = 0.5 * (q + q.transpose(0, 2, 1))
        object.__setattr__(self, "center", _frozen(c))
        object.__setattr__(self, "shapes", _frozen(q))
        object.__setattr__(self, "weights", _frozen(w))

    @property
    def dim(self) -> int:
        return self.center.shape[0]

    def support(self, directions) -> np.ndarray | float:
        """rho(l | S) = l'c + sum_p w_p sqrt(l'Q_p l), for l (n,) or (k, n)."""
        ls, single = _directions(directions, self.dim)
        norm, unit = _split_norm(ls)
        quad = np.einsum("ki,pij,kj->kp", unit, self.shapes, unit)
        val = norm * (unit @ self.center + np.sqrt(np.maximum(quad, 0.0)) @ self.weights)
        return float(val[0]) if single else val

    def support_point(self, directions) -> np.ndarray:
        """A maximiser x(l) of l'x over the set (the gradient of rho), shape (k, n) or (n,)."""
        ls, single = _directions(directions, self.dim)
        ql = np.einsum("pij,kj->kpi", self.shapes, ls)
        norms = np.sqrt(np.maximum(np.einsum("kpi,ki->kp", ql, ls), 0.0))
        safe = np.where(norms > 0, norms, 1.0)
        pts = self.center + np.einsum("kpi,kp->ki", ql, self.weights / safe * (norms > 0))
        return pts[0] if single else pts

    def project(self, rows) -> "EllipsoidSum":
        c = np.asarray(rows, dtype=float)
        return EllipsoidSum(c @ self.center, np.einsum("ai,pij,bj->pab", c, self.shapes, c), self.weights)

    def __add__(self, other: "EllipsoidSum") -> "EllipsoidSum":
        return EllipsoidSum(
            self.center + other.center,
            np.concatenate([self.shapes, other.shapes]),
            np.concatenate([self.weights, other.weights]),
        )

    def __neg__(self) -> "EllipsoidSum":
        return EllipsoidSum(-self.center, self.shapes, self.weights)

    def outline_2d(self, samples: int = 96) -> np.ndarray:
        """The exact boundary (samples, 2) of a 2-D sum: support points over a circle of directions."""
        if self.dim != 2:
            raise InvalidInput(f"outline_2d: expected a 2-D set, got dimension {self.dim}")
        th = np.linspace(0.0, 2 * np.pi, samples)
        return self.support_point(np.stack([np.cos(th), np.sin(th)], axis=1))


def tight_external_ellipsoid(summands: EllipsoidSum, direction) -> Ellipsoid:
    """The external ellipsoid of the sum that touches it along `direction` (Kurzhanski-Varaiya).

    For S = c + sum_j E(0, Q_j) (weights folded in as w_j^2 Q_j), with p_j = sqrt(l'Q_j l) the
    ellipsoid E(c, (sum_j p_j)(sum_j Q_j / p_j)) contains S and rho(l|E) = rho(l|S). Summands with
    p_j = 0 along l are degenerate there; they get the smallest positive p_j so the result stays an
    outer bound (it then touches up to that rounding).
    """
    l = as_vector(direction, "direction", summands.dim)
    q = summands.shapes * (summands.weights**2)[:, None, None]
    p = np.sqrt(np.maximum(np.einsum("i,pij,j->p", l, q, l), 0.0))
    keep = np.any(q != 0, axis=(1, 2))
    q, p = q[keep], p[keep]
    if q.shape[0] == 0:
        return Ellipsoid(summands.center, np.zeros((summands.dim, summands.dim)))
    floor = p[p > 0].min() * 1e-6 if np.any(p > 0) else 1.0
    p = np.maximum(p, floor)
    shape = p.sum() * np.einsum("pij,p->ij", q, 1.0 / p)
    return Ellipsoid(summands.center, 0.5 * (shape + shape.T))
