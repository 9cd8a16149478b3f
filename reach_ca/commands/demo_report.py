"""What `reach-ca demo` reports of one vehicle's flight over DDS: the summary (closest approach,
separation kept or not, the cost of avoiding against the flight without the avoider, solve and
update times, tubes published, the levels the avoider
reported, the alerts per track), its printed form, and the designed tubes the figure draws,
rebuilt from what was on the wire. Also `jsonable`, the JSON form of both demos' summaries.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from reach_ca.core.sim.cost import AvoidanceCost, avoidance_cost, format_cost

__all__ = ["summarise", "format_summary", "designed_tubes", "alert_series", "alert_summary", "jsonable"]


def _percentile(values, q) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _floats(diagnostics, key) -> list[float]:
    out = []
    for d in diagnostics:
        v = d["values"].get(key, "")
        try:
            x = float(v)
        except ValueError:
            continue
        if math.isfinite(x):
            out.append(x)
    return out


def designed_tubes(record, scenario, count: int = 3) -> list:
    """(t0 s from the flight's start, ego ReachTube, [IntruderTube]) for up to `count` (<= 3)
    published tubes around the closest approach, rebuilt from what was on the wire: the tube as the mpc decodes it,
    the ego's initial set from the odometry it was designed from (same stamp), the intruders'
    tubes predicted from their tracks of that stamp, as the avoider does."""
    from reach_ca.core.sim.closed_loop import avoider_for
    from reach_ca.core.sets.ellipsoid import Ellipsoid
    from reach_ca.core.tubes.intruder import predict
    from reach_ca.core.dynamics.levels import world_tube
    from reach_ca.core.tubes.reach import ReachTube
    from reach_ca.interface.convert import joint_trajectory_to_tube, odometry_to_ego, odometry_to_track
    from reach_ca.interface.feedback_msg import unmark_feedback
    from reach_ca.interface.contract import LEVEL_JOINTS
    from reach_ca.interface.validation import OdometryValidator

    if record.shape is None or not record.tubes:
        return []
    known = {t.track_id: t for t in scenario.tracks}
    s = scenario.settings
    # The avoider's own mapping of an estimate into its level's state and frame (no design).
    frames = avoider_for(scenario, measure_model=False)
    hover = scenario.vehicle.hover_thrust
    usable = []
    for start, msg in record.tubes:
        ns = int(round(start * 1e9))
        if ns in record.odom and ns in record.tracks and len(msg.points) == s.steps:
            usable.append((start, msg, ns))
    if not usable:
        return []
    # The first tube, one a second before the closest approach and one after it: the tube that
    # saw the encounter coming, the one flying through it, and one leaving it (each with at
    # least half its horizon inside the flight, so it is not a sliver on the figure).
    t_c = record.closest_time + record.start_time
    horizon = s.dt * s.steps
    last = record.start_time + (record.times[-1] if len(record.times) else 0.0) - 0.5 * horizon
    starts = np.array([u[0] for u in usable])
    wanted = [starts[0], t_c - 1.0, min(t_c + 1.5, last)]
    picks = sorted({int(np.argmin(np.abs(starts - w))) for w in wanted[:count]})
    out = []
    for i in picks:
        start, msg, ns = usable[i]
        _, tube = joint_trajectory_to_tube(unmark_feedback(msg)[0], record.shape, hover, joints=LEVEL_JOINTS[scenario.level])

        def check(odom, start=start):
            v = OdometryValidator(odom.header.frame_id, 1e9, 1e6, 1e6, 0.5)
            return v.check(odom, start)

        ego = odometry_to_ego(check(record.odom[ns]))
        x, cov, psi = frames.operating_point(ego)
        # Drawn over the flown world paths: the design frame's tube rotated back into the world.
        ego_tube = world_tube(ReachTube(frames.model, Ellipsoid(x, frames._kappa2 * cov), tube, s.nodes), psi)
        intruders = []
        for tid, odom in sorted(record.tracks[ns].items()):
            t = known.get(tid)
            track = odometry_to_track(check(odom), *(() if t is None else (t.model, t.accel_sigma, t.beta)))
            intruders.append(predict(track, start, s.dt, s.steps, frames.prediction))
        out.append((start - record.start_time, ego_tube, intruders))
    return out


def summarise(record, scenario, nominal=None) -> dict:
    """The demo's numbers as a JSON-able dict."""
    sep = scenario.settings.separation
    diags = record.diagnostics
    levels: dict[str, int] = {}
    notes: dict[str, str] = {}
    names = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
    for d in diags:
        name = names.get(d["level"], str(d["level"]))
        levels[name] = levels.get(name, 0) + 1
        if d["level"] != 0:
            notes.setdefault(name, d["message"])
    solve, update = _floats(diags, "solve time ms"), _floats(diags, "update time ms")
    margins = _floats(diags, "verified margin m")
    d = record.distance
    j, k = np.unravel_index(np.argmin(d), d.shape)
    last = diags[-1]["values"] if diags else {}
    out = {
        "scenario": scenario.name,
        "scenario_file": record.scenario,
        "separation_m": sep,
        "duration_s": float(record.times[-1]) if len(record.times) else 0.0,
        "wall_time_s": record.wall_time,
        "closest_approach_m": float(d[j, k]),
        "closest_time_s": float(record.times[k]),
        "closest_intruder": record.ids[j],
        "separation_kept": bool(d[j, k] >= sep),
        "input_level": scenario.level,
        "goal_distance_end_m": float(np.linalg.norm(record.ego[-1] - scenario.goal)) if len(record.ego) else None,
        "model_error_m": _float_or_none(last.get("model error m")),
        "tubes_published": len(record.tubes),
        "odometry_accepted": int(float(last.get("odometry accepted", 0) or 0)),
        "odometry_superseded": int(float(last.get("odometry superseded", 0) or 0)),
        "solve_time_ms": {"median": _percentile(solve, 50), "p95": _percentile(solve, 95), "count": len(solve)},
        "update_time_ms": {"median": _percentile(update, 50), "p95": _percentile(update, 95), "count": len(update)},
        "verified_margin_m": {"min": min(margins) if margins else None,
                              "median": _percentile(margins, 50)},
        "rejected_messages": {t: int(float(last.get(f"rejected {t}", 0) or 0)) for t in ("odom", "intruders")},
        "levels": levels,
        "first_message_per_level": notes,
        "alerts": alert_summary(getattr(record, "alerts", []), record.start_time),
        "exit_codes": record.exit_codes,
    }
    if nominal is not None:
        out["nominal"] = {"closest_approach_m": nominal.min_distance, "closest_time_s": nominal.closest_time,
                          "separation_kept": bool(nominal.min_distance >= sep),
                          "how": "the same MPC inside the plain bound Ubar, no avoider (core closed loop)"}
        if len(record.times) > 1:
            out["cost"] = avoidance_cost(record.times, record.ego, record.intruders, nominal.times, nominal.ego,
                                         scenario.goal, sep).as_dict()
    return out


def alert_series(alert_statuses, start_time: float) -> list:
    """[(t s from the flight's start, track id, level)] from the avoider's per-track alert
    statuses on /diagnostics (FlightRecord.alerts)."""
    return [(d["stamp"] - start_time, d["values"].get("track id", d["name"]), d["values"].get("alert level", "none"))
            for d in alert_statuses]


def alert_summary(alert_statuses, start_time: float) -> dict:
    """Per track: the highest alert level shown, when each level was first shown (s from the
    flight's start) and the time to loss of separation the avoider gave then."""
    from reach_ca.core.online.alerts import ALERT_LEVELS, level_rank

    out: dict = {}
    for d in alert_statuses:
        v = d["values"]
        tid, level = v.get("track id", d["name"]), v.get("alert level", "none")
        t = d["stamp"] - start_time
        entry = out.setdefault(tid, {"highest": "none", "first_s": {}, "time_to_loss_s": {}})
        if level_rank(level) > level_rank(entry["highest"]):
            entry["highest"] = level
        if level != "none" and level not in entry["first_s"]:
            entry["first_s"][level] = t
            entry["time_to_loss_s"][level] = _float_or_none(v.get("time to loss of separation s"))
    for entry in out.values():
        entry["first_s"] = {lv: entry["first_s"][lv] for lv in ALERT_LEVELS if lv in entry["first_s"]}
    return out


def _float_or_none(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def format_summary(summary: dict, out_dir: Path) -> str:
    s = summary
    kept = "KEPT" if s["separation_kept"] else "LOST"
    rate = s["tubes_published"] / s["duration_s"] if s["duration_s"] else 0.0

    def ms(d):
        if d["median"] is None:
            return "n/a"
        return f"median {d['median']:.1f} ms, p95 {d['p95']:.1f} ms"

    lines = [
        f"reach-ca demo: {s['scenario']}  ({s['scenario_file']})",
        f"  closed loop over DDS: sim (nonlinear quadrotor and its flight controller, /clock) -> avoider -> mpc "
        f"-> sim, {s['input_level']} level",
        f"  flight             {s['duration_s']:.1f} s simulated, {s['wall_time_s']:.1f} s wall (with start-up)",
        f"  closest approach   {s['closest_approach_m']:.3f} m at t = {s['closest_time_s']:.2f} s vs "
        f"{s['closest_intruder']}: separation {s['separation_m']:g} m {kept}",
    ]
    if "nominal" in s:
        n = s["nominal"]
        lines.append(f"  without avoider    {n['closest_approach_m']:.3f} m at t = {n['closest_time_s']:.2f} s "
                     f"({'kept' if n['separation_kept'] else 'lost'}; {n['how']})")
    if s.get("cost") is not None:
        lines.append("  cost of avoiding (against the flight without the avoider):")
        lines += format_cost(AvoidanceCost(**s["cost"]), "    ")
    if s.get("goal_distance_end_m") is not None:
        lines.append(f"  goal               {s['goal_distance_end_m']:.2f} m from the goal at the end of the flight")
    if s.get("model_error_m") is not None:
        lines.append(f"  model error        {s['model_error_m']:.3f} m (measured at start-up, added to the separation)")
    lines += [
        f"  tubes published    {s['tubes_published']} ({rate:.1f} per s; odometry accepted "
        f"{s['odometry_accepted']}, superseded while a design ran {s['odometry_superseded']})",
        f"  solve time         {ms(s['solve_time_ms'])}",
        f"  update time        {ms(s['update_time_ms'])}  (odometry in -> tube out, incl. prediction and check)",
    ]
    vm = s["verified_margin_m"]
    if vm["min"] is not None:
        lines.append(f"  verified margin    min {vm['min']:+.3f} m over the plans (independent verifier)")
    levels = ", ".join(f"{k} {v}" for k, v in sorted(s["levels"].items(), key=lambda kv: ["OK", "WARN", "ERROR",
                                                                                          "STALE"].index(kv[0])))
    lines.append(f"  levels seen        {levels or 'none'}")
    rej = s["rejected_messages"]
    lines.append(f"  rejected inputs    odom {rej['odom']}, intruders {rej['intruders']} (validated at the boundary)")
    for lvl, msg in s["first_message_per_level"].items():
        lines.append(f"    first {lvl}: {msg}")
    for tid, a in sorted(s.get("alerts", {}).items()):
        firsts = ", ".join(f"{lv} from t = {t:.2f} s" + ("" if a["time_to_loss_s"].get(lv) is None else
                                                          f" (loss of separation in {a['time_to_loss_s'][lv]:.2f} s)")
                           for lv, t in a["first_s"].items())
        lines.append(f"  alerts {tid:<11} highest {a['highest']}" + (f": {firsts}" if firsts else ""))
    lines.append(f"  wrote              {out_dir / 'flight.png'}, {out_dir / 'summary.json'}")
    return "\n".join(lines)


def jsonable(value):
    """`value` for json.dumps(allow_nan=False): mappings and sequences through, numpy scalars as
    Python ones, non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return jsonable(value.item())
    return value
