"""The acceleration a vehicle's model does not explain, as a set: W = E(center, shape).

Real air pushes a multirotor with accelerations its level's linear model leaves out (wind through
drag, gusts, a thrust or attitude bias, unmodelled aerodynamics). The model carries them as an
additive acceleration w(t) on the velocity states, x' = A x + B u + E w, with w(t) in W at every
time (docs/math.md, "Disturbances and ancillary feedback"). W's centre is the steady part (in
flight, the estimator's wind and bias); its shape bounds what is left at a stated quantile.

Vehicle files hold it in world axes (x, y, z), where flight logs measure it:

    disturbance:
      bias: [0.0, 0.0, 0.0]     # m/s^2, the steady part (optional, default 0)
      bound: [0.4, 0.4, 0.3]    # m/s^2, semi-axes per world axis (one number for all three), or
      # shape: [[...], [...], [...]]   a full (3, 3) shape matrix in (m/s^2)^2 instead of bound
      quantile: 0.99            # the share of logged windows the bound covers (where it came from)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.base.checks import as_psd, as_vector, check_keys
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.sets.ellipsoid import Ellipsoid

__all__ = ["Disturbance"]


@dataclass(frozen=True, eq=False)
class Disturbance:
    """W = E(center, shape) for the acceleration disturbance w, world axes unless `rotated`.

    center (3,) m/s^2; shape (3, 3) (m/s^2)^2 symmetric PSD (zero: no disturbance beyond the
    centre); quantile in (0, 1], or None when the bound was not measured (stated, not fitted).
    """

    center: np.ndarray
    shape: np.ndarray
    quantile: float | None = None

    def __post_init__(self):
        c = as_vector(self.center, "disturbance center (m/s^2)", 3)
        m = as_psd(self.shape, "disturbance shape ((m/s^2)^2)", 3)
        for arr in (c, m):
            arr.setflags(write=False)
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "shape", m)
        if self.quantile is not None:
            q = float(self.quantile)
            if not 0.0 < q <= 1.0:
                raise InvalidInput(f"disturbance quantile: expected a number in (0, 1], got {self.quantile!r}")
            object.__setattr__(self, "quantile", q)

    @classmethod
    def none(cls) -> "Disturbance":
        """No disturbance: the model is taken as exact (the package's calm default)."""
        return cls(np.zeros(3), np.zeros((3, 3)))

    @classmethod
    def from_bound(cls, bound, bias=(0.0, 0.0, 0.0), quantile: float | None = None) -> "Disturbance":
        """An axis-aligned W: semi-axes `bound` (one number or (3,), m/s^2) about `bias` (3,)."""
        try:
            b = np.array(np.broadcast_to(np.asarray(bound, dtype=float), (3,)))
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"disturbance bound: expected one number or three (x, y, z) m/s^2, got {bound!r}") from exc
        if b.shape != (3,) or not np.all(np.isfinite(b)) or np.any(b < 0):
            raise InvalidInput(f"disturbance bound: expected one number or three (x, y, z) >= 0 m/s^2, got {bound!r}")
        return cls(np.asarray(bias, dtype=float), np.diag(b ** 2), quantile)

    @classmethod
    def from_dict(cls, data: dict | None) -> "Disturbance":
        """From a vehicle file's `disturbance` mapping (module docstring); None or {} is none()."""
        if not data:
            return cls.none()
        if not isinstance(data, dict):
            raise InvalidInput(f"vehicle.disturbance: expected a mapping, got {type(data).__name__}")
        check_keys(data, {"bias", "bound", "shape", "quantile"}, "vehicle.disturbance")
        if "bound" in data and "shape" in data:
            raise InvalidInput("vehicle.disturbance: give either bound (semi-axes, m/s^2) or shape (3x3), not both")
        bias = data.get("bias", (0.0, 0.0, 0.0))
        quantile = data.get("quantile")
        if "shape" in data:
            return cls(np.asarray(bias, dtype=float), np.asarray(data["shape"], dtype=float), quantile)
        return cls.from_bound(data.get("bound", 0.0), bias, quantile)

    def to_dict(self) -> dict:
        """The vehicle file form (bound when the shape is diagonal, else shape)."""
        out: dict = {"bias": [float(x) for x in self.center]}
        if np.allclose(self.shape, np.diag(np.diag(self.shape))):
            out["bound"] = [float(x) for x in np.sqrt(np.diag(self.shape))]
        else:
            out["shape"] = [[float(x) for x in row] for row in self.shape]
        if self.quantile is not None:
            out["quantile"] = self.quantile
        return out

    @property
    def is_zero(self) -> bool:
        """Whether W is the single point 0 (nothing for the tube to carry)."""
        return not np.any(self.center) and not np.any(self.shape)

    @property
    def semi_axes(self) -> np.ndarray:
        """(3,) m/s^2: the square roots of the shape's eigenvalues, largest last."""
        return np.sqrt(np.maximum(np.linalg.eigvalsh(self.shape), 0.0))

    def ellipsoid(self) -> Ellipsoid:
        return Ellipsoid(self.center, self.shape)

    def rotated(self, rotation) -> "Disturbance":
        """W in another frame: x_new = R x (R (3, 3), e.g. the heading frame's Rz(-psi))."""
        r = np.asarray(rotation, dtype=float)
        return Disturbance(r @ self.center, r @ self.shape @ r.T, self.quantile)

    def centred_at(self, center) -> "Disturbance":
        """The same bound about another steady part (m/s^2, same frame): the estimator's."""
        return Disturbance(np.asarray(center, dtype=float), self.shape, self.quantile)

    def widened(self, extra_shape) -> "Disturbance":
        """W plus the ellipsoid E(0, extra_shape) (3, 3), as an outer ellipsoid: the Minkowski sum
        of two ellipsoids is not one, and (1 + 1/p) Q + (1 + p) P contains it for every p > 0;
        p = sqrt(tr P / tr Q) gives the smallest trace (Kurzhanski and Valyi). The estimator adds
        its estimate's uncertainty this way."""
        extra = as_psd(extra_shape, "disturbance extra shape ((m/s^2)^2)", 3)
        tq, tp = float(np.trace(self.shape)), float(np.trace(extra))
        if tp <= 0.0 or tq <= 0.0:
            return Disturbance(self.center, self.shape + extra, self.quantile)
        p = np.sqrt(tp / tq)
        return Disturbance(self.center, (1.0 + 1.0 / p) * self.shape + (1.0 + p) * extra, self.quantile)
