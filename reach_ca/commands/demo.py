"""Fly a scenario file or a fleet file in closed loop with the ROS 2 nodes over DDS.

    reach-ca demo FILE [--out DIR] [--real-time-factor F] [--duration S] [--seed S]
                  [--avoider-param NAME=VALUE ...]
                  one vehicle: [--no-nominal] [--record BAG [--record-exclude REGEX]]
                               [--wind VX,VY,VZ] [--gusts SIGMA]
                  a fleet:     [--runs N] [--no-cooperation]

FILE is told apart by its contents: a scenario file (an `ego` section, config/scenarios/) or a
fleet file (a `fleet` section, config/fleets/); anything else is refused. Both start the
installed `sim` and, per vehicle, an `avoider` and an `mpc` as processes on a private ROS domain
(localhost discovery only; the sim publishes /clock and every node runs on sim time), record the
flight from a node in this process, stop and reap the processes (reach_ca.harness.flight).

A scenario file (one vehicle, default --out out/demo, real-time factor 1): prints a summary
(closest approach, separation kept or not, solve and update times, tubes published, the levels
the avoider reported) and writes DIR/flight.png (the flown paths over the designed tubes, and
the distance between the vehicles over time) and DIR/summary.json. For comparison it also flies
the nominal encounter (the same MPC inside the plain bound Ubar, no avoider) on the core's
closed loop, which takes a second or two; --no-nominal skips that. --record BAG records every
topic of the flight into a new rosbag2 bag in MCAP storage (the directory BAG, with
metadata.yaml and BAG/<name>.mcap), with what was flown (the scenario and the avoider's
parameters) in its metadata, for `reach-ca replay BAG` (docs/recording.md). --wind VX,VY,VZ
(m/s, world ENU) and --gusts SIGMA (m/s, Dryden turbulence, docs/scenarios.md "Wind and gusts")
replace the scenario's `simulation.wind` and `simulation.gusts.sigma` (its other gust keys stay;
without a section, MIL-HDBK-1797's low-altitude form with sigma_w = SIGMA, seeded with the
sim's seed): the flight flies DIR/scenario.yaml, the scenario so changed, and the nominal
comparison too. Only the simulated air changes; the avoider is told nothing about it.

A fleet file (K vehicles, default --out out/fleet-demo, real-time factor 0.5, seed 0): the
same DIR/fleet.png and DIR/summary.json as `reach-ca fleet`, with an `over_dds` section
(reach_ca.commands.demo_fleet; docs/fleet.md, "Over DDS").

Exit codes: 0 separation kept (a fleet: every run kept it between every pair and brought every
vehicle to its goal), 1 otherwise, 2 invalid input, 3 the nodes could not run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from reach_ca.commands.argtypes import nonnegative_float, vector3

HELP = "fly a scenario file or a fleet file in closed loop with the ROS 2 nodes over DDS; summary, figure, JSON"

EXIT_KEPT, EXIT_LOST, EXIT_INVALID, EXIT_FAILURE = 0, 1, 2, 3


def add_arguments(parser) -> None:
    parser.add_argument("file", metavar="FILE",
                        help="a scenario file (config/scenarios/) or a fleet file (config/fleets/)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="directory for the figure, summary.json, logs/ (default out/demo, a fleet out/fleet-demo)")
    parser.add_argument("--real-time-factor", type=float, default=None, metavar="F",
                        help="simulated seconds per wall second (default 1.0, a fleet 0.5)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="fly only the first S simulated seconds (default: the file's duration)")
    parser.add_argument("--seed", type=int, default=None, metavar="S",
                        help="the sim's noise seed (default: the scenario's; a fleet 0, its runs S, S+1, ...)")
    parser.add_argument("--avoider-param", action="append", default=[], metavar="NAME=VALUE",
                        help="an avoider parameter (YAML value), e.g. deadline=1.0; repeatable")
    parser.add_argument("--no-nominal", action="store_true",
                        help="one vehicle: do not fly the nominal encounter (no avoider) for comparison")
    parser.add_argument("--record", metavar="BAG", default=None,
                        help="one vehicle: record every topic into the new rosbag2 (MCAP) bag directory BAG")
    parser.add_argument("--record-exclude", metavar="REGEX", default=None,
                        help="topics not to record (a regular expression, as ros2 bag record --exclude), "
                             "e.g. '/avoider/tubes' (the RViz outlines, the bulk of a bag)")
    parser.add_argument("--wind", type=vector3, default=None, metavar="VX,VY,VZ",
                        help="one vehicle: a steady wind (m/s, world ENU) in the simulator instead of the scenario's")
    parser.add_argument("--gusts", type=nonnegative_float, default=None, metavar="SIGMA",
                        help="one vehicle: Dryden gusts of intensity SIGMA m/s on top of the wind "
                             "(the scenario's simulation.gusts.sigma; docs/scenarios.md)")
    parser.add_argument("--runs", type=int, default=1, metavar="N", help="a fleet: fly N times (seeds S, S+1, ...)")
    parser.add_argument("--no-cooperation", action="store_true",
                        help="a fleet: the avoiders predict their peers from tracks (no commitments)")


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


_ONE_VEHICLE = (("no_nominal", "--no-nominal"), ("record", "--record"), ("record_exclude", "--record-exclude"),
                ("wind", "--wind"), ("gusts", "--gusts"))
_FLEET = (("no_cooperation", "--no-cooperation"),)


def _misplaced(args, kind: str) -> str | None:
    """The first option given that is not for this kind of file, said with what it is for."""
    wrong = _FLEET if kind == "scenario" else _ONE_VEHICLE
    for attr, option in wrong:
        value = getattr(args, attr)
        if value is not None and value is not False:
            return f"{option} is for {'a fleet file' if kind == 'scenario' else 'one vehicle (a scenario file)'}"
    if kind == "scenario" and args.runs != 1:
        return f"--runs {args.runs} is for a fleet file; a scenario file flies once"
    return None


def run(args) -> int:
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.harness.files import flight_file_kind

    try:
        kind = flight_file_kind(args.file)
        args.avoider_params = parse_parameters(args.avoider_param)
    except InvalidInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    misplaced = _misplaced(args, kind)
    if misplaced is not None:
        print(f"error: {misplaced}; {args.file} is a {kind} file", file=sys.stderr)
        return EXIT_INVALID
    if args.real_time_factor is not None and not args.real_time_factor > 0:
        print(f"error: --real-time-factor must be > 0, got {args.real_time_factor}", file=sys.stderr)
        return EXIT_INVALID
    if kind == "fleet":
        return _run_fleet(args)
    return _run_scenario(args)


def _run_fleet(args) -> int:
    args.out = args.out or "out/fleet-demo"
    args.real_time_factor = args.real_time_factor or 0.5
    args.seed = 0 if args.seed is None else args.seed
    try:
        from reach_ca.commands.demo_fleet import run_fleet
        from reach_ca.interface.fleet_link import fleet_of
    except ImportError as exc:
        print(f"error: the demo needs rclpy and the ROS messages ({exc}); run `make venv`", file=sys.stderr)
        return EXIT_FAILURE
    if args.runs < 1:
        print(f"error: --runs must be >= 1, got {args.runs}", file=sys.stderr)
        return EXIT_INVALID
    # A bad fleet file raises InvalidInput: the command line reports it (exit 2).
    return run_fleet(args, fleet_of(str(Path(args.file).resolve())))


def _run_scenario(args) -> int:
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.core.scenarios.scenario import load_scenario

    out_dir = Path(args.out or "out/demo")
    try:
        if args.wind is not None or args.gusts is not None:
            args.file = str(windy_scenario_file(args.file, out_dir, args.wind, args.gusts, args.seed))
        scenario = load_scenario(args.file)
    except (InvalidInput, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    rtf = args.real_time_factor or 1.0
    duration = scenario.simulation.duration if args.duration is None else args.duration
    if not 0 < duration <= scenario.simulation.duration:
        print(f"error: --duration must be in (0, {scenario.simulation.duration:g}] s (the scenario's), got "
              f"{args.duration}", file=sys.stderr)
        return EXIT_INVALID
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
                              recording_metadata(args.file, scenario, args.avoider_params, duration))
        except InvalidInput as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_INVALID

    print(f"flying {scenario.name} with avoider, sim and mpc as processes (this takes about "
          f"{duration / rtf + 10:.0f} s) ...", flush=True)
    try:
        with reserved_domain() as domain:
            record = fly_processes(args.file, avoid=True, domain_id=domain, log_dir=out_dir / "logs",
                                   real_time_factor=rtf, duration=duration, avoider_params=args.avoider_params,
                                   seed=-1 if args.seed is None else args.seed, bag=bag)
    except (HarnessTimeout, RuntimeError, FileNotFoundError) as exc:
        print(f"error: the closed loop could not run: {exc}\n(logs in {out_dir / 'logs'})", file=sys.stderr)
        return EXIT_FAILURE
    nominal = None
    if not args.no_nominal:
        from reach_ca.core.sim.closed_loop import FlightSettings, fly
        nominal = fly(scenario, FlightSettings(avoid=False, duration=duration))
    kept = _report(record, scenario, nominal, domain, out_dir)
    if bag is not None:
        size = sum(f.stat().st_size for f in bag.path.iterdir())
        topics = ", ".join(f"{t} {n}" for t, n in sorted(bag.counts.items()))
        print(f"  recorded           {bag.path} ({size / 1024:.0f} KiB, {sum(bag.counts.values())} messages: {topics})")
        for topic, why in sorted(bag.skipped.items()):
            print(f"    not recorded {topic}: {why}")
    return EXIT_KEPT if kept else EXIT_LOST


def windy_scenario_file(file: str, out_dir: Path, wind, gusts, seed) -> Path:
    """out_dir/scenario.yaml: the scenario `file` with the simulated air changed (--wind (3,) m/s
    and --gusts sigma m/s, each None: the file's), its vehicle file made absolute so it reads from
    there. Refusals of the changed file are the scenario's (InvalidInput)."""
    import yaml

    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.core.scenarios.scenario import scenario_from_dict

    src = Path(file)
    data = yaml.safe_load(src.read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise InvalidInput(f"{file}: expected a scenario mapping")
    if "vehicle_file" in data:
        data["vehicle_file"] = str((src.parent / data["vehicle_file"]).resolve())
    sim = dict(data.get("simulation") or {})
    if wind is not None:
        sim["wind"] = [float(w) for w in wind]
    if gusts is not None:
        section = dict(sim.get("gusts") or {})
        section["sigma"] = float(gusts)
        if seed is not None:
            section["seed"] = int(seed)
        sim["gusts"] = section
    data["simulation"] = sim
    scenario_from_dict(data, src.parent, str(src))          # refused here, before anything starts
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "scenario.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _report(record, scenario, nominal, domain: int, out_dir: Path) -> bool:
    """Write flight.png and summary.json, print the summary; whether separation was kept."""
    from reach_ca.commands.demo_report import alert_series, designed_tubes, format_summary, jsonable, summarise
    from reach_ca.figures.flight import flight_figure

    summary = summarise(record, scenario, nominal)
    summary["domain_id"] = domain
    kept = "kept" if summary["separation_kept"] else "LOST"
    title = (f"{scenario.name}, closed loop over ROS 2 (avoider + sim + mpc): separation "
             f"{scenario.settings.separation:g} m {kept}, closest approach {summary['closest_approach_m']:.3f} m "
             f"at t = {summary['closest_time_s']:.2f} s")
    if nominal is not None:
        title += f"\nwithout the avoider the same encounter comes to {nominal.min_distance:.3f} m"
    flight_figure(record.times, record.ego, record.intruders, tubes=designed_tubes(record, scenario),
                  separation=scenario.settings.separation, path=out_dir / "flight.png", title=title,
                  intruder_ids=record.ids, statics=scenario.statics,
                  alerts=alert_series(record.alerts, record.start_time),
                  nominal=None if nominal is None else (nominal.times, nominal.ego, nominal.distance))
    (out_dir / "summary.json").write_text(json.dumps(jsonable(summary), indent=2, allow_nan=False) + "\n")
    print(format_summary(summary, out_dir))
    return summary["separation_kept"]


if __name__ == "__main__":  # pragma: no cover
    import argparse

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    sys.exit(run(p.parse_args()))
