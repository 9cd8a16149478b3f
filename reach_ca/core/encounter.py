"""A whole offline design of one scenario: predict, design, verify (what `reach-ca design` runs)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .designer import ControlSetDesigner, Design
from .intruder import IntruderTube, predict
from .nonlinear_check import NonlinearCheck, check_nonlinear
from .reach import ReachTube
from .scenario import Scenario
from .verify import SeparationReport, verify_separation

__all__ = ["DesignReport", "design", "predict_intruders"]


@dataclass(frozen=True, eq=False)
class DesignReport:
    """Everything one design produced.

    status: 'safe' when the independent verifier finds the designed tubes at least `separation`
    apart over all of [0, T], else 'unsafe' (whatever the solver said). verified_margin: the
    verifier's worst margin (m). margin_before: the same with Ubar held (the encounter undesigned).
    q (N, m) nominal controls (dF N, tau_x N m, tau_y N m), alpha (N,). timings (s).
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

    @property
    def status(self) -> str:
        return "safe" if self.after.safe else "unsafe"

    @property
    def verified_margin(self) -> float:
        return self.after.worst_margin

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
            "q_units": ["N (dF from hover)", "N m", "N m"],
            "objective_fixed_directions": d.objective_fixed,
            "objective": d.objective,
            "refinement_gain": d.refinement_gain,
            "solves": d.solutions,
            "direction_starts": d.starts,
            "nonlinear_max_excursion_m": None if self.nonlinear is None else self.nonlinear.max_excursion,
            "timings_s": dict(self.timings),
        }


def predict_intruders(scenario: Scenario, start: float = 0.0) -> list[IntruderTube]:
    ps = scenario.prediction_settings()
    s = scenario.settings
    return [predict(t, start, s.dt, s.steps, ps) for t in scenario.tracks]


def design(scenario: Scenario, nonlinear_samples: int = 16, samples_per_step: int = 8) -> DesignReport:
    """Design the control sets of `scenario` and verify them (see DesignReport)."""
    t0 = time.perf_counter()
    intruders = predict_intruders(scenario)
    t_pred = time.perf_counter()
    designer = ControlSetDesigner(scenario.model, scenario.control_bound, scenario.settings)
    t_build = time.perf_counter()
    result = designer.design(scenario.ego_initial, intruders)
    t_design = time.perf_counter()
    sep = scenario.settings.separation
    ego = ReachTube(scenario.model, scenario.ego_initial, result.controls, scenario.settings.nodes)
    bound = ReachTube(scenario.model, scenario.ego_initial, designer.bound_tube(), scenario.settings.nodes)
    after = verify_separation(ego, intruders, sep, samples_per_step)
    t_verify = time.perf_counter()
    before = verify_separation(bound, intruders, sep, samples_per_step)
    nl = check_nonlinear(scenario.vehicle, ego, nonlinear_samples) if nonlinear_samples > 0 else None
    t_nl = time.perf_counter()
    timings = {
        "predict": t_pred - t0,
        "build": t_build - t_pred,
        "design": t_design - t_build,
        "solve": result.solve_time,
        "refine": result.refine_time,
        "verify": t_verify - t_design,
        "nonlinear": t_nl - t_verify,
        "total": t_nl - t0,
    }
    return DesignReport(scenario, result, ego, bound, tuple(intruders), before, after, nl, timings)
