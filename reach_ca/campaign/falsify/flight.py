"""One falsification evaluation flown: the campaign's nominal and mitigated flights of a Case
(space.py), with its wind, track delay, drop rate and intruder manoeuvres, measured into the
campaign's row and the search's objective; the scenario file that reproduces it.

objective (m) = the mitigated smallest distance minus the separation when the avoider reported
safe at every plan (all_plans_safe); any other encounter (a plan at WARN or ERROR) is counted apart:
its objective is max(margin, 0) + separation, so the search is pushed toward losses the avoider
did not see coming, and a declared loss is never a failure found.

`weakening` (weaken.py, `reach-ca falsify --weaken` only) flies a deliberately weakened avoider,
to test the search; the objective keeps the scenario's separation.
"""

from __future__ import annotations

import time
import traceback

import numpy as np

from reach_ca.campaign.flight import (
    _PlanRecord, _base_of, _ClearWatch, _distance_columns, _flight_settings, _nominal_intruders, _plan_columns,
    _spec_row, alert_columns,
)
from reach_ca.campaign.sampling import _placeholders, place_intruders, scenario_dict
from reach_ca.campaign.settings import CampaignSettings
from reach_ca.campaign.falsify.space import Case
from reach_ca.core.scenarios.scenario import scenario_from_dict
from reach_ca.campaign.falsify.weaken import NONE, Weakening, weakened_design, weakened_scenario_dict
from reach_ca.core.sim.closed_loop import avoider_for, fly

# Evaluation k of search seed S is the campaign row (S, INDEX_BASE + k): never a campaign
# encounter's index, so the rows of a search and of a campaign merge without colliding.
INDEX_BASE = 1_000_000_000


def search_avoider(scenario, settings: CampaignSettings, weakening: Weakening = NONE):
    """The avoider an evaluation flies: the campaign's, its separation scaled by a weakening."""
    kw = {"verify_samples": settings.verify_samples, "deadline": settings.deadline, "max_solves": settings.max_solves}
    design = weakened_design(scenario, weakening)
    if design is not None:
        kw["design"] = design
    return avoider_for(scenario, **kw)


def objective_of(row: dict) -> float:
    """The search's objective of a flown row (the module docstring)."""
    margin = float(row["mitigated_margin"])
    if int(row["all_plans_safe"]):
        return margin
    return max(margin, 0.0) + float(row["separation"])


class _Manoeuvres:
    """Step hook: at the first tick give every intruder its manoeuvre, then ask `then`."""

    def __init__(self, manoeuvres, then=None):
        self.manoeuvres, self.then, self.done = manoeuvres, then, False

    def __call__(self, world, t) -> bool:
        if not self.done:
            for it, m in zip(world.intruders, self.manoeuvres):
                it.manoeuvre_start, it.manoeuvre_accel = float(m.start), np.asarray(m.accel, float)
            self.done = True
        return bool(self.then(world, t)) if self.then is not None else False


def case_dict(case: Case, intruders: list, b, duration: float, settings: CampaignSettings) -> dict:
    """The scenario mapping of a case: the campaign's (its wind and gusts from the spec), the
    gusts on the case's own seed."""
    d = scenario_dict(case.spec, intruders, b.data, duration, settings)
    d["simulation"]["wind"] = [float(w) for w in case.wind]
    if "gusts" in d["simulation"]:
        d["simulation"]["gusts"]["seed"] = int(case.gust_seed)
    return d


def flight_record(case: Case, b, settings: CampaignSettings, duration: float, not_before: float,
                  weakening: Weakening = NONE) -> dict:
    """What a written scenario file needs besides itself to be flown again exactly (a weakening's
    prediction factor is in the file's intruders already: recorded, not applied again)."""
    return {"weaken": {"separation": weakening.separation, "prediction": weakening.prediction},
            "physics_dt": b.dt, "rate": settings.rate, "plan_every": settings.plan_every, "duration": duration,
            "track_delay": case.track_delay, "drop": case.drop, "verify_samples": settings.verify_samples,
            "max_solves": settings.max_solves, "deadline": settings.deadline,
            "clear_margin": settings.clear_margin, "clear_time": settings.clear_time, "not_before": not_before,
            "manoeuvres": [{"start": m.start, "accel": list(m.accel)} for m in case.manoeuvres]}


def fly_case(case: Case, settings: CampaignSettings, base, weakening: Weakening = NONE) -> dict:
    """Both flights of a feasible case: the campaign row's columns, plus 'logs' (the flights,
    for figures) and 'scenario_dict' / 'flight' (the file that reproduces the mitigated one)."""
    from dataclasses import replace
    b = _base_of(settings, base)
    faults = {"drop": case.drop, "track_delay": case.track_delay}
    t0 = time.perf_counter()
    probe = scenario_from_dict(case_dict(case, _placeholders(len(case.spec.intruders)), b, b.duration, settings),
                               b.directory, source="probe")
    nominal = fly(probe, replace(_flight_settings(case.spec, b, settings), **faults))
    intruders = place_intruders(case.spec, nominal.times, nominal.ego)
    nom_intr = _nominal_intruders(intruders, nominal.times, b.dt, case.manoeuvres)
    nominal_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    duration = b.duration + settings.extra
    d = weakened_scenario_dict(case_dict(case, intruders, b, duration, settings), weakening)
    scenario = scenario_from_dict(d, b.directory, source=d["name"])
    avoider = search_avoider(scenario, settings, weakening)
    plans = _PlanRecord()
    not_before = max(it.cpa_time for it in case.spec.intruders)
    watch = _Manoeuvres(case.manoeuvres, _ClearWatch(b.separation, not_before, settings))
    log = fly(scenario, replace(_flight_settings(case.spec, b, settings, avoid=True, duration=duration), **faults),
              avoider=avoider, on_step=watch, on_plan=plans)
    mitigated_s = time.perf_counter() - t0
    out = _distance_columns(intruders, _Logged(nominal.times, nominal.ego, nom_intr),
                            _Logged(log.times, log.ego, log.intruders, log.stopped), b.separation)
    out.update(_plan_columns(plans, out["mitigated_closest_time"]))
    out.update(alert_columns(plans, log.times, log.ego, log.intruders, [it["id"] for it in intruders], b.separation))
    out.update(nominal_time_s=nominal_s, mitigated_time_s=mitigated_s)
    out["logs"] = {"nominal": (nominal.times, nominal.ego, nom_intr), "log": log, "plans": plans}
    out["scenario_dict"] = d
    out["flight"] = flight_record(case, b, settings, duration, not_before, weakening)
    return out


class _Logged:
    """The slice of a flight _distance_columns reads."""

    def __init__(self, times, ego, intr, ended_early: bool = False):
        self.times, self.ego, self.intr, self.ended_early = times, ego, intr, ended_early


def evaluate(case: Case, settings: CampaignSettings, base, keep: bool = False, weakening: Weakening = NONE) -> dict:
    """One evaluation's row: the campaign's columns (CSV_COLUMNS) and `objective`, `feasible`;
    an infeasible case is not flown (objective None). keep: also the logs and the scenario
    mapping (fly_case). weakening: a weakened avoider (weaken.py).
    The flight's own exceptions become the row's `error`."""
    t_wall = time.perf_counter()
    row = _spec_row(case.spec)
    row.update(feasible=int(case.feasible), objective=None, error="")
    if case.feasible:
        try:
            flown = fly_case(case, settings, base, weakening)
            row.update(flown)
            row["objective"] = objective_of(row)
        except Exception as exc:  # noqa: BLE001 - a crash is a finding, reported in the row
            row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
            row["traceback"] = traceback.format_exc()
    if not keep:
        for k in ("logs", "scenario_dict", "flight"):
            row.pop(k, None)
    row["wall_time_s"] = time.perf_counter() - t_wall
    return row


def replay_file(path) -> dict:
    """Fly a scenario file written by the search again on the core loop exactly as it was
    flown (its `falsify.case.flight` record: physics step, rate, faults, manoeuvres, the early
    end) and measure it: {'mitigated_min_distance', 'mitigated_margin', 'all_plans_safe',
    'objective', 'log', 'plans'}."""
    import yaml
    from pathlib import Path

    from reach_ca.core.sim.closed_loop import FlightSettings
    from reach_ca.campaign.falsify.space import Manoeuvre

    path = Path(path)
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    rec = data["falsify"]["case"]["flight"]
    scenario = scenario_from_dict(data, path.parent, source=str(path))
    cs = CampaignSettings(clear_margin=float(rec["clear_margin"]), clear_time=float(rec["clear_time"]),
                          verify_samples=int(rec["verify_samples"]), deadline=rec["deadline"],
                          max_solves=int(rec["max_solves"]))
    weak = rec.get("weaken") or {}
    avoider = search_avoider(scenario, cs, Weakening(separation=float(weak.get("separation", 1.0))))
    sep = float(scenario.settings.separation)
    manoeuvres = [Manoeuvre(float(m["start"]), tuple(m["accel"])) for m in rec["manoeuvres"]]
    plans = _PlanRecord()
    fs = FlightSettings(duration=float(rec["duration"]), physics_dt=float(rec["physics_dt"]), rate=float(rec["rate"]),
                        plan_every=int(rec["plan_every"]), seed=int(scenario.simulation.seed), avoid=True,
                        drop=float(rec["drop"]), track_delay=float(rec["track_delay"]))
    log = fly(scenario, fs, avoider=avoider, on_step=_Manoeuvres(manoeuvres, _ClearWatch(sep, rec["not_before"], cs)),
              on_plan=plans)
    from reach_ca.campaign.flight import _min_over
    dmin = _min_over(log.times, log.ego, log.intruders)[0]
    cols = _plan_columns(plans, 0.0)
    row = {"mitigated_margin": dmin - sep, "all_plans_safe": cols["all_plans_safe"], "separation": sep}
    return {"mitigated_min_distance": dmin, "mitigated_margin": dmin - sep, "all_plans_safe": cols["all_plans_safe"],
            "objective": objective_of(row), "log": log, "plans": plans}
