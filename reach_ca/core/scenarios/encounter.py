"""A whole offline design of one scenario: predict, design, verify (what `reach-ca design` runs).

Validity is part of the verdict (core.validity): the model error under the full bound is measured
first; beyond the scenario's tolerance nothing is called safe; within it the separation of the
design is inflated by it; and the designed tube's own nonlinear excursion must be covered by its
verified margin. The scenario's static constraints (geofence, altitude limits, obstacles) are
rows of the same program and checked by the same independent verification (core.static).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from reach_ca.core.design.designer import ControlSetDesigner, Design
from reach_ca.core.design.feedback import frame_disturbance
from reach_ca.core.tubes.intruder import IntruderTube, predict
from reach_ca.core.dynamics.levels import input_units
from reach_ca.core.design.nonlinear_check import NonlinearCheck, check_nonlinear
from reach_ca.core.tubes.disturbance_term import tightening, widths
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.scenarios.scenario import Scenario
from reach_ca.core.design.static import StaticReport, verify_static
from reach_ca.core.design.validity import ModelError, measure_model_error
from reach_ca.core.design.verify import SeparationReport, verify_separation

STATUSES = ("safe", "unsafe", "model_error")

__all__ = ["DesignReport", "design", "predict_intruders"]


@dataclass(frozen=True, eq=False)
class DesignReport:
    """Everything one design produced.

    status (STATUSES): 'safe' when the independent verifier finds the designed tubes at least
    `separation` apart over all of [0, T] *and* that margin covers the designed tube's measured
    model error (its nonlinear excursion) *and* the model error under the full bound is within
    the scenario's tolerance; 'model_error' when the linear tubes are clear but the model does
    not hold well enough to say so; else 'unsafe' (whatever the solver said). verified_margin:
    the verifier's worst margin (m) against the plain separation. margin_before: the same with
    Ubar held (the encounter undesigned). model_error: the full-bound measurement; the design
    used separation + model_error.value when it was within tolerance (design_separation).
    q (N, m) nominal controls in the level's units, alpha (N,). timings (s). static: the
    independent check of the designed tube against the static constraints (None without any;
    a face or obstacle it finds violated makes the status 'unsafe' like an intruder).
    """

    scenario: Scenario
    design: Design
    ego_tube: ReachTube
    bound_tube: ReachTube
    intruders: tuple
    before: SeparationReport
    after: SeparationReport
    nonlinear: NonlinearCheck | None
    timings: dict
    model_error: ModelError | None = None
    design_separation: float | None = None
    static: StaticReport | None = None

    @property
    def status(self) -> str:
        if not self.after.safe or (self.static is not None and not self.static.safe):
            return "unsafe"
        if self.model_error is not None and not self.model_error.within_tolerance:
            return "model_error"
        excursion = 0.0 if self.nonlinear is None else self.nonlinear.max_excursion
        return "safe" if self.after.worst_margin >= excursion else "model_error"

    @property
    def status_reason(self) -> str:
        """One line: why the status is what it is."""
        sep = self.scenario.settings.separation
        if self.status == "unsafe":
            parts = [] if self.after.safe else [f"the best design comes closer than {sep:g} m to an intruder tube"]
            if self.static is not None and not self.static.safe:
                parts.append(f"the best design leaves a static constraint: {self.static.worst_name} by "
                             f"{-self.static.worst_margin:.3f} m at t = {self.static.worst_time:.2f} s")
            return "; ".join(parts)
        exc = 0.0 if self.nonlinear is None else self.nonlinear.max_excursion
        if self.model_error is not None and not self.model_error.within_tolerance:
            return f"{self.model_error.describe()}: the linear model does not hold for this bound"
        if self.status == "model_error":
            return (f"the verified margin {self.after.worst_margin:+.3f} m does not cover the model error "
                    f"{exc:.3f} m of the designed tube (nonlinear flights outside the linear tube)")
        return (f"the designed tube keeps >= {sep:g} m with margin {self.after.worst_margin:+.3f} m, covering "
                f"the model error {exc:.3f} m")

    @property
    def verified_margin(self) -> float:
        return self.after.worst_margin

    @property
    def alerts(self) -> dict:
        """The graded alert level of every intruder for this design (core.alerts, default
        settings): {track id: Assessment}, from the full-bound and the designed tubes' checks."""
        from reach_ca.core.online.alerts import assess
        return assess([it.track_id for it in self.intruders], self.before, self.after,
                      float(self.design.controls.alpha.mean()))

    @property
    def margin_before(self) -> float:
        return self.before.worst_margin

    @property
    def q(self) -> np.ndarray:
        return self.design.controls.centers

    @property
    def alpha(self) -> np.ndarray:
        return self.design.controls.alpha

    def to_dict(self) -> dict:
        """The stable JSON form (keys documented in README.md, "reach-ca design --json")."""
        d, s = self.design, self.scenario
        worst_id = self.intruders[self.after.worst_intruder].track_id
        return {**self._fields(d, s, worst_id), **self._disturbance_fields()}

    def _disturbance_fields(self) -> dict:
        """With a disturbance W (only then: a calm vehicle's JSON is as it was): the metres W adds
        to the 5 s tube half-width with the ancillary feedback and open loop, and the largest share
        of the bound the feedback takes (core.tubes.disturbance_term)."""
        td, tube = self.ego_tube.disturbance, self.ego_tube
        if td is None:
            return {}
        ctl = tube.controls
        fb, ol = widths(tube.model, td, ctl.dt, ctl.steps, tube.nodes)
        beta = tightening(tube.model, td, ctl.shape, ctl.dt, ctl.steps, tube.nodes)
        return {"disturbance_width_m": fb if td.feedback else ol, "disturbance_width_open_loop_m": ol,
                "feedback": td.feedback, "feedback_beta_max": float(beta.max())}

    def _fields(self, d, s, worst_id) -> dict:
        return {
            "scenario": s.name,
            "status": self.status,
            "verified_margin_m": self.after.worst_margin,
            "worst_time_s": self.after.worst_time,
            "worst_intruder": worst_id,
            "margin_before_m": self.before.worst_margin,
            "separation_m": s.settings.separation,
            "planned_shortfall_m": d.shortfall,
            "binding": {"time_s": d.binding[0], "intruder": self.intruders[d.binding[1]].track_id},
            "dt_s": s.settings.dt,
            "steps": s.settings.steps,
            "alpha": d.controls.alpha.tolist(),
            "q": d.controls.centers.tolist(),
            "q_units": list(input_units(s.level)),
            "input_level": s.level,
            "input_names": list(s.model.input_names),
            "status_reason": self.status_reason,
            "model_error_m": None if self.model_error is None else self.model_error.value,
            "model_error_tolerance_m": s.validity.tolerance,
            "design_separation_m": self.design_separation,
            "objective_fixed_directions": d.objective_fixed,
            "objective": d.objective,
            "refinement_gain": d.refinement_gain,
            "solves": d.solutions,
            "direction_starts": d.starts,
            "nonlinear_max_excursion_m": None if self.nonlinear is None else self.nonlinear.max_excursion,
            "timings_s": dict(self.timings),
            "alerts": {tid: {"level": a.level, "time_to_loss_s": a.time_to_loss} for tid, a in self.alerts.items()},
            "static_margin_m": None if self.static is None else self.static.worst_margin,
            "static_worst": None if self.static is None else self.static.worst_name,
            "static_worst_time_s": None if self.static is None else self.static.worst_time,
        }


def predict_intruders(scenario: Scenario, start: float = 0.0) -> list[IntruderTube]:
    """The intruders' tubes in the scenario's design frame."""
    ps = scenario.prediction_settings()
    s = scenario.settings
    return [predict(t, start, s.dt, s.steps, ps) for t in scenario.design_tracks]


_MODEL_ERRORS: dict = {}


def model_error_of(scenario: Scenario) -> ModelError:
    """The scenario's model error under its full bound (core.validity), at its validity speeds
    and the ego's own; measured once per vehicle, bound, horizon and validity settings (a
    campaign re-uses it for every encounter of one configuration)."""
    from dataclasses import replace

    s, v = scenario.settings, scenario.validity
    speed = float(np.linalg.norm(scenario.trim_velocity))
    v = replace(v, speeds=tuple(sorted(set(v.speeds) | {round(speed, 6)})))
    key = (scenario.vehicle, scenario.bound_center, scenario.bound_semi_axes, s.dt, s.steps, s.nodes, v, s.feedback)
    if key not in _MODEL_ERRORS:
        _MODEL_ERRORS[key] = measure_model_error(scenario.vehicle, scenario.bound_center, scenario.bound_semi_axes,
                                                 s.dt, s.steps, v, s.nodes, s.feedback)
    return _MODEL_ERRORS[key]


def scenario_disturbance(scenario: Scenario):
    """The vehicle's disturbance W in the scenario's design frame, with the feedback its settings
    ask for (core.design.feedback; None for a calm vehicle)."""
    return frame_disturbance(scenario.model, scenario.control_bound.shape, scenario.vehicle.disturbance,
                             scenario.yaw, scenario.settings.feedback)


def design(scenario: Scenario, nonlinear_samples: int = 16, samples_per_step: int = 8,
           validity: bool = True) -> DesignReport:
    """Design the control sets of `scenario` and verify them (see DesignReport). validity False
    skips the full-bound model-error measurement (the designed tube's nonlinear check still
    counts when nonlinear_samples > 0)."""
    from dataclasses import replace

    t0 = time.perf_counter()
    error = model_error_of(scenario) if validity else None
    settings = scenario.settings
    if error is not None and error.within_tolerance and scenario.validity.inflate and error.value > 0:
        settings = replace(settings, separation=settings.separation + error.value)
    t_model = time.perf_counter()
    intruders = predict_intruders(scenario)
    t_pred = time.perf_counter()
    designer = ControlSetDesigner(scenario.model, scenario.control_bound, settings)
    designer.use_disturbance(scenario_disturbance(scenario))
    t_build = time.perf_counter()
    statics = scenario.design_statics
    result = designer.design(scenario.ego_initial, intruders, statics=statics)
    t_design = time.perf_counter()
    sep = scenario.settings.separation
    ego = designer.ego_tube(scenario.ego_initial, result.controls)
    bound = designer.ego_tube(scenario.ego_initial, designer.bound_tube())
    after = verify_separation(ego, intruders, sep, samples_per_step)
    t_verify = time.perf_counter()
    static = verify_static(ego, statics, samples_per_step)
    before = verify_separation(bound, intruders, sep, samples_per_step)
    nl = check_nonlinear(scenario.vehicle, ego, nonlinear_samples) if nonlinear_samples > 0 else None
    t_nl = time.perf_counter()
    timings = {
        "model_error": t_model - t0,
        "predict": t_pred - t_model,
        "build": t_build - t_pred,
        "design": t_design - t_build,
        "solve": result.solve_time,
        "refine": result.refine_time,
        "verify": t_verify - t_design,
        "nonlinear": t_nl - t_verify,
        "total": t_nl - t0,
    }
    return DesignReport(scenario, result, ego, bound, tuple(intruders), before, after, nl, timings, error,
                        settings.separation, static)
