"""The avoider's disturbance inputs: the commands flown and the ego estimates go to the wind
estimator (core.online.wind), whose disturbance set W becomes the next plan's (docs/math.md
sections 15 and 16); the plan carries W, the wind estimate and the metres W adds."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.online.wind import WindEstimator
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.tubes.disturbance_term import widths
from reach_ca.core.tubes.tracks import EgoEstimate

__all__ = ["DisturbanceInputs", "predicted_acceleration"]


class DisturbanceInputs:
    """What RecedingHorizonAvoider (core.online.receding) takes for the disturbance, as a mixin:
    the inputs flown, the ego estimates for the estimator, and W. It expects `wind` (a
    WindEstimator, None without a vehicle), `disturbance` (the W of the next plan), `settings`,
    `model` and `designer` on self."""

    wind: WindEstimator | None
    disturbance: Disturbance

    def set_disturbance(self, w: Disturbance) -> None:
        """The acceleration disturbance W (world axes, core.dynamics.disturbance) every plan from
        the next one on carries (until called: the vehicle file's), e.g. an estimator's update."""
        if not isinstance(w, Disturbance):
            raise InvalidInput(f"set_disturbance: expected a Disturbance, got {type(w).__name__}")
        self.disturbance = w

    def disturbance_widths(self) -> tuple[float | None, float | None]:
        """(with the plan's feedback, open loop) metres W's spread adds to the 5 s tube half-width
        (core.tubes.disturbance_term.widths); (None, None) without a disturbance."""
        d = self.settings.design
        return widths(self.model, self.designer.disturbance, d.dt, d.steps, d.nodes)

    def record_command(self, stamp: float, u) -> None:
        """The input u (3,) (the level's units) flown from `stamp` (s) on: the estimator's input."""
        if self.wind is not None:
            self.wind.record_command(stamp, u)

    def update_wind(self, estimate: EgoEstimate) -> None:
        """Update the estimator; numbers it cannot take restart it (its status says so)."""
        if self.wind is None:
            return
        try:
            self.wind.update(estimate)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self.wind = WindEstimator(self.wind.vehicle, self.wind.settings)
            self.wind.estimate = replace(self.wind.estimate, message=f"restarted: the update failed ({exc})")

    def before_plan(self, settings) -> None:
        """W for this plan from the estimator, when the settings (AvoiderSettings) use it, it has
        converged and the vehicle file states a disturbance; otherwise W stays what it was (the
        vehicle file's, or `set_disturbance`'s). A vehicle file without one declares its model
        exact (the paper's): the estimate then trims and is reported, but puts nothing in the
        tube (the estimate's own uncertainty alone asked the paper's 6e-5 N m torque bound for
        more than it has, and refused every plan)."""
        if (self.wind is not None and settings.estimate_wind and self.wind.estimate.converged
                and not self.wind.vehicle.disturbance.is_zero):
            self.set_disturbance(self.wind.disturbance_set())

    @property
    def wind_offset(self) -> np.ndarray:
        """(3,) the level's units: what follow_wind added to the bound's centre (zero elsewhere)."""
        return getattr(self, "_wind_offset", np.zeros(3))

    def follow_wind(self) -> None:
        """Acceleration level (world-frame inputs): centre the bound on the input that flies the
        requested centre's velocity in the estimated disturbance, the requested centre minus
        d_hat (v' = a - D v + d holds D v for a = D v - d), once converged; moved only when d_hat
        has left the offset applied by more than `center_step` on an axis (a cooperating avoider
        renews its commitment then, the reason says why)."""
        est = self.wind.estimate
        target = -est.disturbance if est.converged else np.zeros(3)
        applied = self.wind_offset
        if np.max(np.abs(target - applied)) <= self.wind.settings.center_step:
            return
        base = self.ubar.center - applied
        self._wind_offset = target.copy()
        self.retrim_reason = "the disturbance estimate moved the cruise input"
        self._use(self.model, Ellipsoid(base + target, self.ubar.shape))

    def disturbance_of_plan(self) -> dict:
        """The Plan fields: the W it was made with, the wind estimate at that time, and why the
        trim is not the airspeed's (`trim_note`, set by the operating point; '' when it is)."""
        return {"disturbance": self.disturbance, "wind": None if self.wind is None else self.wind.estimate,
                "trim_note": getattr(self, "trim_note", "")}


def predicted_acceleration(plan) -> np.ndarray:
    """(3,) m/s^2 world: the steady acceleration a controller flying `plan` (core.online.plan.Plan)
    predicts with: the converged wind estimate's d_hat when the plan's settings use the estimate
    (also for a vehicle whose tube carries no W: its controller still holds ground speed against
    the wind), else the centre of the plan's W."""
    wind, s = plan.wind, plan.settings
    if wind is not None and wind.converged and (s is None or s.estimate_wind):
        return np.asarray(wind.disturbance, dtype=float)
    return plan.disturbance.center
