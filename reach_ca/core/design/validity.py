"""Where the linear model holds: the model error, measured, never assumed (docs/math.md section 11).

The model error e of a configuration (vehicle, input level, bound Ubar, dt, horizon) is the largest
distance by which the nonlinear vehicle (`airframe`, with its flight controller) leaves the linear
position tube when it flies inputs on the boundary of the *full* bound Ubar from the boundary of a
typical initial set, at each operating speed of its envelope. Every designed tube lies inside
that bound tube (U_k inside Ubar), so e bounds what the linear model misses for any design.

Policy (`Validity`): e at most `tolerance` -> the separation is inflated by e (a tube then only
counts as clear when the linear margin covers what the model misses); e above it -> the
configuration is refused (`ModelInvalid`), never called safe.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from reach_ca.core.base.checks import as_positive, mapping_for
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput, ReachCaError
from reach_ca.core.tubes.intruder import confidence_scale
from reach_ca.core.dynamics.levels import bias_index, control_bound, level_model, level_state, trim_attitude
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.design.feedback import FeedbackSettings, tube_disturbance
from reach_ca.core.design.nonlinear_check import check_nonlinear
from reach_ca.core.tubes.disturbance_term import tightening
from reach_ca.core.tubes.reach import ReachTube

__all__ = ["Validity", "ModelError", "ModelInvalid", "measure_model_error", "DEFAULT_SIGMAS"]

# One-sigma estimate errors of the typical initial set: position m, velocity m/s, attitude rad,
# body rate rad/s (what an onboard EKF gives outdoors; the scenario's or node's own are used
# where they are known).
DEFAULT_SIGMAS = (0.1, 0.05, 0.01, 0.01)


class ModelInvalid(ReachCaError):
    """The measured model error exceeds its tolerance: no tube of this configuration is safe."""


@dataclass(frozen=True)
class Validity:
    """tolerance (m): the largest model error that may be absorbed by inflating the separation.
    speeds (m/s): the operating speeds (along the heading) the error is measured at. samples:
    nonlinear flights per speed. wind (3,) m/s: a steady wind in the sim's flights (the linear
    model knows none; its cost shows in e). inflate: add e to the separation (False: only
    report it; a tube is then 'safe' only when its verified margin covers e on its own).
    sigmas: one-sigma (position m, velocity m/s, attitude rad, rate rad/s) of the estimate the
    flights start from (the initial set is its 99.7 percent ellipsoid): the smaller the initial
    set, the less of the model's error it hides, so use what the odometry will carry."""

    tolerance: float = 0.5
    speeds: tuple = (0.0,)
    samples: int = 16
    wind: tuple = (0.0, 0.0, 0.0)
    inflate: bool = True
    sigmas: tuple = DEFAULT_SIGMAS

    def __post_init__(self):
        as_positive(self.tolerance, "validity.tolerance", allow_zero=True)
        sp = tuple(float(v) for v in np.atleast_1d(np.asarray(self.speeds, dtype=float)))
        if not sp or any(not np.isfinite(v) or v < 0 for v in sp):
            raise InvalidInput(f"validity.speeds: expected speeds >= 0 in m/s, got {self.speeds!r}")
        object.__setattr__(self, "speeds", sp)
        if int(self.samples) < 2:
            raise InvalidInput(f"validity.samples: expected an integer >= 2, got {self.samples!r}")
        object.__setattr__(self, "samples", int(self.samples))
        w = np.asarray(self.wind, dtype=float).reshape(-1)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise InvalidInput(f"validity.wind: expected three numbers in m/s, got {self.wind!r}")
        object.__setattr__(self, "wind", tuple(float(x) for x in w))
        sig = np.asarray(self.sigmas, dtype=float).reshape(-1)
        if sig.shape != (4,) or not np.all(np.isfinite(sig)) or np.any(sig < 0):
            raise InvalidInput(f"validity.sigmas: expected four numbers >= 0 (position m, velocity m/s, attitude rad, "
                               f"rate rad/s), got {self.sigmas!r}")
        object.__setattr__(self, "sigmas", tuple(float(x) for x in sig))

    @classmethod
    def from_dict(cls, data: dict | None) -> "Validity":
        return cls(**mapping_for(cls, data, "validity"))


@dataclass(frozen=True)
class ModelError:
    """The measurement: value (m) = max over speeds of per_speed (speed m/s -> error m)."""

    value: float
    per_speed: dict = field(default_factory=dict)
    tolerance: float = 0.5

    @property
    def within_tolerance(self) -> bool:
        return self.value <= self.tolerance

    def describe(self) -> str:
        at = ", ".join(f"{e:.3f} m at {v:g} m/s" for v, e in self.per_speed.items())
        return f"model error {self.value:.3f} m ({at}; tolerance {self.tolerance:g} m)"

    def require(self) -> "ModelError":
        """Self when within tolerance; else ModelInvalid with the numbers."""
        if not self.within_tolerance:
            raise ModelInvalid(f"{self.describe()}: the linear model does not hold for this vehicle, level and "
                               "bound; reduce the control bound or the horizon, or fix the vehicle file")
        return self


def measure_model_error(vehicle: Vehicle, center, semi_axes, dt: float, steps: int, validity: Validity = Validity(),
                        nodes: int = 8, feedback: FeedbackSettings = FeedbackSettings()) -> ModelError:
    """The model error of the configuration (module docstring).

    center, semi_axes: the scenario's control_bound (level units; the attitude level's centre is
    an offset from the trim). The flights start from the 99.7 percent ellipsoid of
    validity.sigmas in the level's state space, at each of validity.speeds along the heading.
    With the vehicle's disturbance W the tube carries it (and the ancillary feedback of
    `feedback`, its sets the tightened bound) and the flights fly in it with that feedback
    (core.design.nonlinear_check): the error measured is what the model misses beyond W.
    """
    per = {}
    sig = np.asarray(validity.sigmas, dtype=float)
    hover_sig = np.array([sig[0]] * 3 + [sig[1]] * 3 + [sig[2]] * 2 + [sig[3]] * 2)
    for speed in validity.speeds:
        vel = np.array([speed, 0.0, 0.0])
        model = level_model(vehicle, vel)
        ubar = control_bound(vehicle, center, semi_axes, vel)
        x10 = np.concatenate([np.zeros(3), vel, trim_attitude(vehicle, vel), np.zeros(2)])
        x, cov = level_state(vehicle, model, x10, np.diag(hover_sig**2))
        initial = Ellipsoid(x, confidence_scale(0.997, model.n - (bias_index(model) is not None)) ** 2 * cov)
        td = tube_disturbance(model, ubar.shape, vehicle.disturbance.center, vehicle.disturbance.shape, feedback)
        beta = np.zeros(steps) if td is None else tightening(model, td, ubar.shape, dt, steps, nodes)
        if np.any(beta >= 1.0):
            raise ModelInvalid(f"the ancillary feedback needs {beta.max():.2f} of the control bound at {speed:g} m/s "
                               "(beta >= 1): expected a smaller disturbance bound or a larger control bound")
        bound = ControlTube(dt, np.tile(ubar.center, (steps, 1)), (1.0 - beta) ** 2, ubar.shape)
        tube = ReachTube(model, initial, bound, nodes, td)
        per[speed] = check_nonlinear(vehicle, tube, validity.samples, wind=validity.wind).max_excursion
    return ModelError(max(per.values()), per, validity.tolerance)


def inflated(settings, error: ModelError, validity: Validity):
    """DesignSettings with the separation inflated by the model error (when `validity.inflate`);
    ModelInvalid when the error is beyond its tolerance."""
    error.require()
    if not validity.inflate or error.value <= 0:
        return settings
    return replace(settings, separation=settings.separation + error.value)
