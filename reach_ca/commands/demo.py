"""Fly a scenario in closed loop with the three ROS 2 nodes (avoider, sim, mpc) over DDS.

    reach-ca demo SCENARIO --out DIR [--real-time-factor F] [--no-nominal] [--duration S]
                  [--avoider-param NAME=VALUE ...] [--record BAG [--record-exclude REGEX]]

Starts the installed `sim`, `avoider` and `mpc` executables as processes on a private ROS domain
(localhost discovery only; the sim publishes /clock and every node runs on sim time), records the
flight from a node in this process, stops and reaps the processes, then prints a summary (closest
approach, separation kept or not, solve and update times, tubes published, the levels the avoider
reported) and writes DIR/flight.png (the flown paths over the designed tubes, and the distance
between the vehicles over time) and DIR/summary.json. For comparison it also flies the nominal
encounter (the same MPC inside the plain bound Ubar, no avoider) on the core's closed loop, which
takes a second or two; --no-nominal skips that.

--record BAG records every topic of the flight into a new rosbag2 bag in MCAP storage (the
directory BAG, with metadata.yaml and BAG/<name>.mcap), with what was flown (the scenario and
the avoider's parameters) in its metadata, for `reach-ca replay BAG` (docs/recording.md).

Exit codes: 0 separation kept, 1 separation lost, 2 invalid input, 3 the nodes could not run.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

HELP = "fly a scenario in closed loop with the avoider, sim and mpc nodes over DDS; summary, figure, JSON"

EXIT_KEPT, EXIT_LOST, EXIT_INVALID, EXIT_FAILURE = 0, 1, 2, 3


def add_arguments(parser) -> None:
    parser.add_argument("scenario", metavar="SCENARIO", help="scenario YAML file (see config/scenarios/)")
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for flight.png, summary.json, logs/")
    parser.add_argument("--real-time-factor", type=float, default=1.0, metavar="F",
                        help="simulated seconds per wall second (default 1.0)")
    parser.add_argument("--no-nominal", action="store_true",
                        help="do not fly the nominal encounter (no avoider) for comparison")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="fly only the first S simulated seconds (default: the scenario's duration)")
    parser.add_argument("--avoider-param", action="append", default=[], metavar="NAME=VALUE",
                        help="an avoider parameter (YAML value), e.g. deadline=1.0; repeatable")
    parser.add_argument("--record", metavar="BAG", default=None,
                        help="record every topic into the new rosbag2 (MCAP) bag directory BAG")
    parser.add_argument("--record-exclude", metavar="REGEX", default=None,
                        help="topics not to record (a regular expression, as ros2 bag record --exclude), "
                             "e.g. '/avoider/tubes' (the RViz outlines, the bulk of a bag)")


def parse_parameters(items, option: str = "--avoider-param") -> dict:
    """NAME=VALUE strings -> {name: value}, each value read as YAML (1.0 a float, true a bool)."""
    import yaml

    from reach_ca.core.base.errors import InvalidInput

    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise InvalidInput(f"{option} {item!r}: expected NAME=VALUE, e.g. deadline=1.0")
        try:
            out[name.strip()] = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise InvalidInput(f"{option} {item!r}: the value is not YAML ({exc})") from exc
    return out


def recording_metadata(scenario_file: str, scenario, avoider_params: dict, duration: float) -> dict:
    """What a replay needs to build the same avoider: the scenario (as a path relative to the
    package's root when it is one of the shipped ones, so a bag made here replays elsewhere; its
    digest, to notice a changed file) and the avoider's parameters."""
    import hashlib

    from reach_ca.interface.params import default_scenario_path

    path = Path(scenario_file).resolve()
    root = Path(default_scenario_path()).parents[2]     # the source tree, or the installed share directory
    try:
        shown = path.relative_to(root).as_posix()
    except ValueError:
        shown = str(path)
    return {"recorded_by": "reach-ca demo", "scenario": shown, "scenario_name": scenario.name,
            "scenario_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "avoider_parameters": avoider_params, "duration_s": duration}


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
        _, tube = joint_trajectory_to_tube(msg, record.shape, hover, joints=LEVEL_JOINTS[scenario.level])

        def check(odom):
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


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def run(args) -> int:
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.core.scenarios.scenario import load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except (InvalidInput, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    if not args.real_time_factor > 0:
        print(f"error: --real-time-factor must be > 0, got {args.real_time_factor}", file=sys.stderr)
        return EXIT_INVALID
    duration = scenario.simulation.duration if args.duration is None else args.duration
    if not 0 < duration <= scenario.simulation.duration:
        print(f"error: --duration must be in (0, {scenario.simulation.duration:g}] s (the scenario's), got "
              f"{args.duration}", file=sys.stderr)
        return EXIT_INVALID
    try:
        avoider_params = parse_parameters(args.avoider_param)
    except InvalidInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        from reach_ca.harness.flight import HarnessTimeout, fly_processes, reserved_domain
    except ImportError as exc:
        print(f"error: the demo needs rclpy and the ROS messages ({exc}); run `make venv`", file=sys.stderr)
        return EXIT_FAILURE
    bag = None
    if args.record:
        from reach_ca.commands.recording import BagRecorder
        try:
            bag = BagRecorder(args.record, args.record_exclude,
                              recording_metadata(args.scenario, scenario, avoider_params, duration))
        except InvalidInput as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_INVALID

    print(f"flying {scenario.name} with avoider, sim and mpc as processes (this takes about "
          f"{duration / args.real_time_factor + 10:.0f} s) ...", flush=True)
    try:
        with reserved_domain() as domain:
            record = fly_processes(args.scenario, avoid=True, domain_id=domain, log_dir=out_dir / "logs",
                                   real_time_factor=args.real_time_factor, duration=duration,
                                   avoider_params=avoider_params, bag=bag)
    except (HarnessTimeout, RuntimeError, FileNotFoundError) as exc:
        print(f"error: the closed loop could not run: {exc}\n(logs in {out_dir / 'logs'})", file=sys.stderr)
        return EXIT_FAILURE
    nominal = None
    if not args.no_nominal:
        from reach_ca.core.sim.closed_loop import FlightSettings, fly
        nominal = fly(scenario, FlightSettings(avoid=False, duration=duration))

    summary = summarise(record, scenario, nominal)
    summary["domain_id"] = domain
    tubes = designed_tubes(record, scenario)
    from reach_ca.figures.flight import flight_figure
    kept = "kept" if summary["separation_kept"] else "LOST"
    title = (f"{scenario.name}, closed loop over ROS 2 (avoider + sim + mpc): separation "
             f"{scenario.settings.separation:g} m {kept}, closest approach {summary['closest_approach_m']:.3f} m "
             f"at t = {summary['closest_time_s']:.2f} s")
    if nominal is not None:
        title += f"\nwithout the avoider the same encounter comes to {nominal.min_distance:.3f} m"
    flight_figure(record.times, record.ego, record.intruders, tubes=tubes,
                  separation=scenario.settings.separation, path=out_dir / "flight.png", title=title,
                  intruder_ids=record.ids, statics=scenario.statics,
                  alerts=alert_series(record.alerts, record.start_time),
                  nominal=None if nominal is None else (nominal.times, nominal.ego, nominal.distance))
    (out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2, allow_nan=False) + "\n")
    print(format_summary(summary, out_dir))
    if bag is not None:
        size = sum(f.stat().st_size for f in bag.path.iterdir())
        topics = ", ".join(f"{t} {n}" for t, n in sorted(bag.counts.items()))
        print(f"  recorded           {bag.path} ({size / 1024:.0f} KiB, {sum(bag.counts.values())} messages: {topics})")
        for topic, why in sorted(bag.skipped.items()):
            print(f"    not recorded {topic}: {why}")
    return EXIT_KEPT if summary["separation_kept"] else EXIT_LOST


if __name__ == "__main__":  # pragma: no cover
    import argparse

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    sys.exit(run(p.parse_args()))
