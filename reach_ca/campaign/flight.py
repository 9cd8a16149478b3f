"""One encounter flown twice on the core's closed loop, nominal and mitigated, and measured:
closest approach over the piecewise-linear path, plans classified, the graded alerts (how far
ahead of a loss of separation each level was shown, how often each was raised), one CSV row."""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, replace

import numpy as np

from reach_ca.core.online.alerts import ALERT_LEVELS
from reach_ca.core.design.nonlinear_check import MAX_PHYSICS_DT
from reach_ca.campaign.sampling import (
    EncounterSpec, MAX_INTRUDERS, _base_dict, _placeholders, cpa_range, place_intruders, sample_encounter,
    scenario_for, scenario_level
)
from reach_ca.campaign.cost import COST_COLUMNS, cost_columns
from reach_ca.campaign.settings import CampaignSettings
from reach_ca.core.sim.baseline import fly_baseline
from reach_ca.core.sim.closed_loop import FlightSettings, avoider_for, fly
from reach_ca.core.sim.cost import CostSettings


def segment_distances(rel: np.ndarray) -> np.ndarray:
    """Per segment of the piecewise-linear path through rel (T, 3), the minimum of |r(t)| on it
    (T - 1,)."""
    a, b = rel[:-1], rel[1:]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(-np.einsum("ij,ij->i", a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    s = np.where(dd > 0, s, 0.0)
    return np.linalg.norm(a + s[:, None] * d, axis=1)


def segment_min_distance(rel: np.ndarray) -> tuple[float, int]:
    """Minimum of |r(t)| over the piecewise-linear path through rel (T, 3) and the index of the
    sample that starts the segment where it is reached."""
    dist = segment_distances(rel)
    if dist.size == 0:
        return float(np.linalg.norm(rel[0])), 0
    k = int(np.argmin(dist))
    return float(dist[k]), k


def _min_over(times: np.ndarray, ego: np.ndarray, intr: np.ndarray) -> tuple[float, float, int]:
    """(min distance, its time, intruder index) over J intruders; intr (J, T, 3)."""
    best = (math.inf, 0.0, 0)
    for j in range(intr.shape[0]):
        d, k = segment_min_distance(intr[j] - ego)
        if d < best[0]:
            best = (d, float(times[k]), j)
    return best


class _ClearWatch:
    """Step hook of the falsifier's mitigated flights and of the campaign's flown to the goal: true
    (end the flight) once every intruder is clear and opening for `clear_time`, not before
    `not_before` s (the last closest approach), and with `goal` (3,) not before the ego has come
    within the cost's goal radius of it (so the cost of avoiding sees when it arrives; the
    flight's duration still bounds it)."""

    def __init__(self, separation: float, not_before: float, settings: CampaignSettings, goal=None):
        self.sep, self.not_before, self.s = separation, not_before, settings
        self.goal = None if goal is None else np.asarray(goal, dtype=float)
        self.arrived = self.goal is None
        self.clear_since = None
        self.last = None

    def __call__(self, world, t) -> bool:
        p = np.array([it.position for it in world.intruders])
        d = np.linalg.norm(p - world.ego_position, axis=1)
        opening = self.last is not None and bool(np.all(d > self.last))
        self.last = d
        if not self.arrived:
            self.arrived = bool(np.linalg.norm(world.ego_position - self.goal) <= CostSettings().goal_radius)
        clear = t >= self.not_before and opening and self.arrived and bool(np.all(d > self.sep + self.s.clear_margin))
        if not clear:
            self.clear_since = None
        elif self.clear_since is None:
            self.clear_since = t
        elif t - self.clear_since >= self.s.clear_time:
            return True
        return False


class _EncounterOver:
    """The mitigated flight's on_plan and on_step: every plan recorded (a _PlanRecord), and the
    flight ended once the encounter is over (docs/campaign.md, "When an encounter is over"): on
    the first tick after a plan at which every intruder is past its closest approach (t at or
    after `not_before`, the last nominal closest time), receding (its true position relative to
    the ego's moves away: r . v_rel > 0) and beyond the horizon's reach (that plan's computed
    alert for its track is 'none': the ego's tube under the full bound Ubar stays at least the
    separation from the track's tube over the whole horizon), and at the latest where the flight
    to the goal would end (`to_goal`, a _ClearWatch with the goal: the ego at its goal and every
    intruder clear), so a flight never lasts longer than before the rule. With `fly_to_goal`
    (CampaignSettings.fly_to_goal) the flight goes on as before the rule, to that end. Either
    way the two ends are recorded (over_time, goal_time, s). With `both` (and fly_to_goal) the
    flight ends only once both have come (campaign.slice: one flight holds both as prefixes)."""

    def __init__(self, not_before: float, to_goal: _ClearWatch, fly_to_goal: bool = False, both: bool = False):
        self.not_before, self.to_goal, self.fly_to_goal, self.both = not_before, to_goal, fly_to_goal, both
        self.plans = _PlanRecord()
        self.seen = 0
        self.over_time = self.goal_time = None

    def on_plan(self, t: float, k: int, p) -> None:
        self.plans(t, k, p)

    def __call__(self, world, t) -> bool:
        if len(self.plans) != self.seen:    # the reach is the last plan's: judged once per plan
            self.seen = len(self.plans)
            if self.over_time is None and self._over(world, t):
                self.over_time = t
        if self.goal_time is None and self.to_goal(world, t):
            self.goal_time = t
        if self.fly_to_goal:
            return self.goal_time is not None and (self.over_time is not None or not self.both)
        return self.over_time is not None or self.goal_time is not None

    def _over(self, world, t) -> bool:
        if t < self.not_before:
            return False
        computed = {a.track_id: a.computed for a in self.plans[-1]["alerts"]}
        if not all(computed.get(it.track_id) == "none" for it in world.intruders):
            return False
        rel = np.array([it.position for it in world.intruders]) - world.ego_position
        vel = np.array([it.velocity for it in world.intruders]) - world.ego[3:6]
        return bool(np.all(np.einsum("ij,ij->i", rel, vel) > 0.0))


class _PlanRecord(list):
    """The flight's on_plan: one dict per plan (t, level, source, margin, solve and update time s,
    message, alerts), the campaign's view of a plan."""

    def __call__(self, t: float, k: int, p) -> None:
        self.append({"t": t, "level": p.level, "source": p.source, "margin": p.verified_margin,
                     "solve": p.design.solve_time if p.design else 0.0, "update": p.update_time,
                     "message": p.message, "alerts": p.alerts})


def _nominal_intruders(intruders: list[dict], times: np.ndarray, dt: float, manoeuvres=None) -> np.ndarray:
    """(J, T, 3) the intruders' positions at `times`, stepped exactly as World.step steps them;
    `manoeuvres` (one per intruder, with `start` s and `accel` (3,) m/s^2; None: none)."""
    from reach_ca.core.sim.world import IntruderState
    out = []
    for j, it in enumerate(intruders):
        extra = {} if manoeuvres is None else {"manoeuvre_start": float(manoeuvres[j].start),
                                                "manoeuvre_accel": np.asarray(manoeuvres[j].accel, float)}
        st = IntruderState(it["id"], np.asarray(it["position"], float), np.asarray(it["velocity"], float), **extra)
        pos = []
        for i in range(len(times)):
            pos.append(st.position.copy())
            st.step(i * dt, dt)
        out.append(pos)
    return np.array(out)


def run_encounter(spec: EncounterSpec, settings: CampaignSettings = CampaignSettings(),
                  base: tuple | None = None, keep_logs: bool = False, both_ends: bool = False) -> dict:
    """Fly one encounter nominal and mitigated; the CSV row (a dict, CSV_COLUMNS), plus 'logs'
    when keep_logs. both_ends (with settings.fly_to_goal): the mitigated flight goes on until the
    encounter is over and the flight to the goal would have ended (campaign.slice)."""
    t_wall = time.perf_counter()
    row = _spec_row(spec)
    try:
        row.update(_fly_encounter(spec, settings, base, keep_logs, both_ends))
        row["error"] = ""
    except Exception as exc:  # noqa: BLE001 - a crash is a finding, reported in the row
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
        row["traceback"] = traceback.format_exc()
    row["wall_time_s"] = time.perf_counter() - t_wall
    return row


@dataclass(frozen=True)
class _Base:
    """What every flight of one campaign configuration shares: the base scenario's mapping and
    directory, the separation (m), the nominal duration (s) and the physics step (s)."""

    data: dict
    directory: object
    separation: float
    duration: float
    dt: float


@dataclass(frozen=True, eq=False)
class _Flown:
    """One flight as the campaign measures it: times (T,) s, ego (T, 3) and intruders (J, T, 3)
    true positions (m), its plans (_PlanRecord dicts), whether it ended early, its wall time (s),
    when the encounter was over and when the flight to the goal would have ended (s; None: not
    within the flight, or not watched)."""

    times: np.ndarray
    ego: np.ndarray
    intr: np.ndarray
    plans: list
    ended_early: bool
    seconds: float
    over_time: float | None = None
    goal_time: float | None = None


def _base_of(settings: CampaignSettings, base) -> _Base:
    base_data, base_dir = base if base is not None else _base_dict(settings.base)
    if settings.objective and settings.objective != "baseline":
        base_data = {**base_data, "design": {**(base_data.get("design") or {}), "objective": settings.objective}}
    dt = settings.physics_dt
    if scenario_level(base_data, base_dir) != "torque":
        dt = min(dt, MAX_PHYSICS_DT)   # the flight controller's loop needs its rate
    return _Base(base_data, base_dir, float(base_data["separation"]), cpa_range(settings)[1] + settings.tail, dt)


def _flight_settings(spec: EncounterSpec, b: _Base, settings: CampaignSettings, **changes) -> FlightSettings:
    """The nominal flight's settings (avoider off, the nominal duration), with `changes`."""
    fs = FlightSettings(duration=b.duration, physics_dt=b.dt, rate=settings.rate, plan_every=settings.plan_every,
                        seed=spec.flight_seed, avoid=False)
    return replace(fs, **changes)


def _fly_nominal(spec: EncounterSpec, b: _Base, settings: CampaignSettings):
    """The nominal flight and the intruders placed against it: (the spec with its intruders
    drawn, the intruders' dicts, the flight as _Flown without plans)."""
    # The ego's path does not depend on the intruders (nothing reads them without the avoider),
    # so fly it once and place the intruders against it.
    t0 = time.perf_counter()
    probe = scenario_for(spec, _placeholders(len(spec.intruders)), b.data, b.directory, b.duration, settings)
    nominal = fly(probe, _flight_settings(spec, b, settings))
    # The intruders, drawn with the start-range rule against the path the ego really flies (the
    # ego, the count and the noise are the same draws as in `spec`).
    spec = sample_encounter(spec.seed, spec.index, b.separation, settings, (nominal.times, nominal.ego))
    intruders = place_intruders(spec, nominal.times, nominal.ego)
    nom_intr = _nominal_intruders(intruders, nominal.times, b.dt)
    flown = _Flown(nominal.times, nominal.ego, nom_intr, [], False, time.perf_counter() - t0)
    return spec, intruders, flown


def _fly_mitigated(spec: EncounterSpec, intruders: list, b: _Base, settings: CampaignSettings, both: bool = False):
    """The mitigated flight (avoider on, ended once the encounter is over, _EncounterOver): (its
    scenario, the flight as _Flown with its plans)."""
    t0 = time.perf_counter()
    scenario = scenario_for(spec, intruders, b.data, b.directory, b.duration + settings.extra, settings)
    avoider = None if settings.objective == "baseline" else \
        avoider_for(scenario, verify_samples=settings.verify_samples, deadline=settings.deadline,
                    max_solves=settings.max_solves)
    not_before = max(it.cpa_time for it in spec.intruders)
    over = _EncounterOver(not_before, _ClearWatch(b.separation, not_before, settings, scenario.goal),
                          settings.fly_to_goal, both)
    flight = _flight_settings(spec, b, settings, avoid=True, duration=b.duration + settings.extra)
    if settings.objective == "baseline":        # the DAIDALUS-like baseline flies instead (core.sim.baseline)
        log = fly_baseline(scenario, flight, on_step=over, on_plan=over.on_plan)
    else:
        log = fly(scenario, flight, avoider=avoider, on_step=over, on_plan=over.on_plan)
    return scenario, _Flown(log.times, log.ego, log.intruders, over.plans, log.stopped, time.perf_counter() - t0,
                            over.over_time, over.goal_time)


def _plan_columns(plans: list, closest_time: float) -> dict:
    """The columns that count and classify the plans of the mitigated flight."""
    unsafe = [p for p in plans if p["level"] == "ERROR" and p["margin"] is not None and p["margin"] < -1e-6]
    in_advance = [p for p in unsafe if p["t"] < closest_time]
    margins = [p["margin"] for p in plans if p["margin"] is not None]
    solves = np.array([p["solve"] for p in plans if p["source"] == "designed"] or [0.0])
    updates = np.array([p["update"] for p in plans] or [0.0])
    levels = [p["level"] for p in plans]
    return {
        "plans": len(plans), "plans_ok": levels.count("OK"), "plans_warn": levels.count("WARN"),
        "plans_error": levels.count("ERROR"), "unsafe_plans": len(unsafe),
        "declared_unsafe_in_advance": int(bool(in_advance)),
        "first_unsafe_time": in_advance[0]["t"] if in_advance else "",
        "first_unsafe_margin": in_advance[0]["margin"] if in_advance else "",
        "worst_verified_margin": min(margins) if margins else "",
        "fallbacks": sum(p["source"] == "fallback" for p in plans),
        "previous_tubes": sum(p["source"] == "previous" for p in plans),
        "all_plans_safe": int(bool(plans) and all(lv == "OK" for lv in levels)),
        "solve_time_mean": float(solves.mean()), "solve_time_max": float(solves.max()),
        "plan_time_mean": float(updates.mean()), "plan_time_max": float(updates.max()),
        "plans_over_0_2s": int(np.count_nonzero(updates > 0.2)),
        "first_unsafe_message": in_advance[0]["message"] if in_advance else "",
        "worst_message": _worst_message(plans),
    }


def _distance_columns(intruders: list, nominal: _Flown, mitigated: _Flown, sep: float) -> dict:
    """The closest approaches of both flights over their piecewise-linear paths."""
    ids = [it["id"] for it in intruders]
    nom_min, nom_t, nom_j = _min_over(nominal.times, nominal.ego, nominal.intr)
    mit_min, mit_t, mit_j = _min_over(mitigated.times, mitigated.ego, mitigated.intr)
    return {
        "relative_speeds": ";".join(f"{it['relative_speed']:.4f}" for it in intruders),
        "start_distances": ";".join(f"{it['start_distance']:.4f}" for it in intruders),
        "nominal_min_distance": nom_min, "nominal_closest_time": nom_t, "nominal_closest_intruder": ids[nom_j],
        "nominal_violation": int(nom_min < sep),
        "mitigated_min_distance": mit_min, "mitigated_closest_time": mit_t, "mitigated_closest_intruder": ids[mit_j],
        "mitigated_violation": int(mit_min < sep), "mitigated_margin": mit_min - sep,
        "separation": sep, "flight_time": float(mitigated.times[-1]), "ended_early": int(mitigated.ended_early),
    }


def _shadow_columns(spec: EncounterSpec, intruders: list, b: _Base, settings: CampaignSettings) -> dict:
    """The nominal flight again, with the avoider planning on it but not flown: the alerts an
    unmitigated encounter raises, against its own losses of separation (nominal_* columns)."""
    t0 = time.perf_counter()
    scenario = scenario_for(spec, intruders, b.data, b.directory, b.duration, settings)
    avoider = avoider_for(scenario, verify_samples=settings.verify_samples, deadline=settings.deadline,
                          max_solves=settings.max_solves)
    shadow = fly(scenario, _flight_settings(spec, b, settings, shadow=True), avoider=avoider)
    plans = [{"t": t, "alerts": a} for t, a in shadow.alerts]
    cols = alert_columns(plans, shadow.times, shadow.ego, shadow.intruders, [it["id"] for it in intruders],
                         b.separation)
    out = {f"nominal_{k}": v for k, v in cols.items()}
    out["shadow_time_s"] = time.perf_counter() - t0
    return out


def _fly_encounter(spec: EncounterSpec, settings: CampaignSettings, base, keep_logs: bool, both_ends: bool = False) -> dict:
    """The measured columns of one encounter (and 'logs' when keep_logs)."""
    b = _base_of(settings, base)
    spec, intruders, nominal = _fly_nominal(spec, b, settings)
    scenario, mitigated = _fly_mitigated(spec, intruders, b, settings, both_ends)
    out = _spec_row(spec)
    out.update(_distance_columns(intruders, nominal, mitigated, b.separation))
    out.update(_plan_columns(mitigated.plans, out["mitigated_closest_time"]))
    if settings.fly_to_goal:
        out.update(cost_columns(mitigated.times, mitigated.ego, mitigated.intr, nominal.times, nominal.ego,
                                scenario.goal, b.separation))
    else:       # not flown to the goal: no goal statistics (blank, not measured on a cut flight)
        out.update(dict.fromkeys(COST_COLUMNS, ""))
    out.update({"nominal_time_s": nominal.seconds, "mitigated_time_s": mitigated.seconds})
    out.update(alert_columns(mitigated.plans, mitigated.times, mitigated.ego, mitigated.intr,
                             [it["id"] for it in intruders], b.separation))
    if settings.shadow_alerts:
        out.update(_shadow_columns(spec, intruders, b, settings))
    if keep_logs:
        out["logs"] = {"nominal": (nominal.times, nominal.ego, nominal.intr),
                       "mitigated": (mitigated.times, mitigated.ego, mitigated.intr),
                       "plans": mitigated.plans, "intruders": intruders, "scenario": scenario,
                       "over_time": mitigated.over_time, "goal_time": mitigated.goal_time}
    return out


ALERT_COLUMNS = (["loss_time", "loss_intruder", "max_alert"]
                 + [f"{lv}_lead_s" for lv in ALERT_LEVELS[1:]] + [f"{lv}_raises" for lv in ALERT_LEVELS[1:]])
# The same for the nominal flight with the avoider in the shadow (CampaignSettings.shadow_alerts;
# blank without), and its wall time.
NOMINAL_ALERT_COLUMNS = [f"nominal_{c}" for c in ALERT_COLUMNS]


def alert_columns(plans: list, times: np.ndarray, ego: np.ndarray, intr: np.ndarray, ids: list, sep: float) -> dict:
    """The alert columns of a mitigated flight (ALERT_COLUMNS). plans: per plan {'t', 'alerts':
    tuple of core.alerts.Alert}; times (T,), ego (T, 3), intr (J, T, 3) the true positions.

    loss_time: the start of the first segment of the piecewise-linear true paths on which the
    distance to an intruder drops below the separation ('' when never: the same test as
    mitigated_violation), loss_intruder its id; <level>_lead_s: how long before that time the lost
    track's shown alert first reached at least that level ('' when it never did before the loss,
    or there was no loss); max_alert: the highest level shown over the flight; <level>_raises:
    how many times a track's shown level rose to at least that level (the nuisance count of an
    encounter that never came near)."""
    if len(times) > 1:
        dist = np.stack([segment_distances(intr[j] - ego) for j in range(intr.shape[0])])    # (J, T - 1)
    else:
        dist = np.linalg.norm(intr - ego[None], axis=2)
    lost = np.flatnonzero(dist.min(axis=0) < sep)
    out = {"loss_time": "", "loss_intruder": ""}
    t_loss = lost_id = None
    if lost.size:
        t_loss = float(times[lost[0]])
        lost_id = ids[int(np.argmin(dist[:, lost[0]]))]
        out.update(loss_time=t_loss, loss_intruder=lost_id)
    first = {}
    raises = dict.fromkeys(ALERT_LEVELS[1:], 0)
    shown: dict = {}
    top = 0
    for p in plans:
        for a in p.get("alerts", ()):
            rank, before = a.rank, shown.get(a.track_id, 0)
            top = max(top, rank)
            for r in range(before + 1, rank + 1):
                raises[ALERT_LEVELS[r]] += 1
            shown[a.track_id] = rank
            if a.track_id == lost_id and p["t"] <= t_loss:
                for r in range(1, rank + 1):
                    first.setdefault(ALERT_LEVELS[r], p["t"])
    out["max_alert"] = ALERT_LEVELS[top]
    for lv in ALERT_LEVELS[1:]:
        out[f"{lv}_lead_s"] = t_loss - first[lv] if lv in first else ""
        out[f"{lv}_raises"] = raises[lv]
    return out


def _worst_message(plans: list) -> str:
    bad = [p for p in plans if p["level"] != "OK"]
    if not bad:
        return ""
    worst = min(bad, key=lambda p: p["margin"] if p["margin"] is not None else -math.inf)
    return f"t={worst['t']:.2f} {worst['level']} {worst['source']}: {worst['message']}"


def _spec_row(spec: EncounterSpec) -> dict:
    row = {"index": spec.index, "seed": spec.seed, "flight_seed": spec.flight_seed,
           "n_intruders": len(spec.intruders), "ego_speed": spec.ego_speed,
           "position_noise": spec.position_noise, "velocity_noise": spec.velocity_noise,
           "wind_speed": spec.wind_speed, "wind_direction_deg": spec.wind_direction_deg, "gust_sigma": spec.gust_sigma}
    for j in range(MAX_INTRUDERS):
        it = spec.intruders[j] if j < len(spec.intruders) else None
        for name in ("kind", "course", "climb", "speed", "cpa_time", "miss", "miss_angle"):
            row[f"{name}_{j + 1}"] = "" if it is None else getattr(it, name)
    return row
