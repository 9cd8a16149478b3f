"""`reach-ca demo FLEET_FILE`: a fleet over DDS, the `sim` with the fleet file and one `avoider`
and one `mpc` process per vehicle in its namespace (docs/fleet.md, "Over DDS").

It writes the same DIR/fleet.png and DIR/summary.json as `reach-ca fleet` (and DIR/plans.json:
every plan as the avoiders reported it on /diagnostics; DIR/flight.npz: the true paths), the
summary with an `over_dds` section: per avoider its update time (median, p95), plans, plan rate
(per simulated and per wall second), plan latency (publish time minus the estimate's stamp) and
backlog (design steps it did not plan on). With --runs N it flies N times (seeds S, S+1, ...)
into DIR/run_1, ... and writes DIR/runs.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from reach_ca.commands.demo_report import jsonable

__all__ = ["run_fleet", "kept_up", "format_dds", "MIN_PLAN_RATE"]

EXIT_OK, EXIT_LOST, EXIT_FAILURE = 0, 1, 3

MIN_PLAN_RATE = 4.0     # Hz of simulated time: what "keeping up" asks of every avoider


def add_arguments(p) -> None:
    p.add_argument("fleet", metavar="FLEET_FILE", help="a fleet file (config/fleets/*.yaml)")
    p.add_argument("--out", default="out/fleet-demo", metavar="DIR", help="where fleet.png and summary.json go")
    p.add_argument("--real-time-factor", type=float, default=0.5, metavar="F",
                   help="simulated seconds per wall second (default 0.5)")
    p.add_argument("--duration", type=float, default=None, metavar="SEC", help="flight time (default: the file's)")
    p.add_argument("--seed", type=int, default=0, help="noise seed of the first run (default 0)")
    p.add_argument("--runs", type=int, default=1, metavar="N", help="fly N times (seeds S, S+1, ...)")
    p.add_argument("--no-cooperation", action="store_true",
                   help="the avoiders predict their peers from tracks (no commitments)")


def kept_up(stats: dict) -> bool:
    """Every avoider planned at >= MIN_PLAN_RATE per simulated second and on every design step:
    no backlog, i.e. no grid estimate superseded before a design was free (the last step of the
    flight may end before its plan is out). A design longer than a step is caught up on the next
    estimate; that shows as plan latency, reported beside this."""
    return all(s["plan_rate_hz_sim"] is not None and s["plan_rate_hz_sim"] >= MIN_PLAN_RATE
               and s["odometry_superseded"] == 0 and s["backlog_steps_missed"] <= 1 for s in stats.values())


def format_dds(over: dict) -> str:
    lines = [f"over DDS            {over['vehicles']} avoider + {over['vehicles']} mpc processes and the sim, "
             f"real-time factor {over['real_time_factor']:g} asked, {over['achieved_real_time_factor']:.2f} achieved; "
             f"{over['wall_time_s']:.0f} s wall"]
    for vid, s in over["avoiders"].items():
        if s["plans"] == 0:
            lines.append(f"  {vid:<8} no plans")
            continue
        lines.append(f"  {vid:<8} update median {s['update_ms_median']:.0f} ms, p95 {s['update_ms_p95']:.0f} ms; "
                     f"{s['plans']} plans of {s['grid_steps']} steps ({s['plan_rate_hz_sim']:.1f} Hz sim, "
                     f"{s['plan_rate_hz_wall']:.1f} Hz wall); latency median {s['plan_latency_s_median']:.2f} s, "
                     f"max {s['plan_latency_s_max']:.2f} s; {s['odometry_superseded']} estimates superseded; "
                     f"{s['commitments_published']} commitments")
    lines.append(f"kept up             {'yes' if over['kept_up'] else 'NO'} (every avoider >= {MIN_PLAN_RATE:g} Hz "
                 "of sim time, no estimate superseded, no step missed)")
    return "\n".join(lines)


def _fly_once(args, fleet, out: Path, seed: int) -> tuple[dict, bool]:
    from reach_ca.commands.fleet import format_summary
    from reach_ca.figures.flight import fleet_figure
    from reach_ca.harness.flight import avoider_stats, fly_processes, reserved_domain

    out.mkdir(parents=True, exist_ok=True)
    with reserved_domain() as domain:
        flight = fly_processes(args.file, domain_id=domain, log_dir=out / "logs",
                               real_time_factor=args.real_time_factor, duration=args.duration, seed=seed,
                               cooperate=not args.no_cooperation, avoider_params=args.avoider_params)
    summary = flight.log.summary()
    summary["fleet"] = fleet.name
    stats = avoider_stats(flight)
    summary["over_dds"] = {
        "vehicles": len(fleet.ids), "seed": seed, "domain_id": domain,
        "real_time_factor": flight.real_time_factor,
        "achieved_real_time_factor": flight.duration / flight.flight_wall_time,
        "wall_time_s": flight.wall_time, "flight_wall_time_s": flight.flight_wall_time,
        "avoiders": stats, "kept_up": kept_up(stats), "exit_codes": flight.exit_codes,
    }
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    # Every plan as the avoiders reported it (stamp on the sim clock, message, diagnostics values).
    (out / "plans.json").write_text(json.dumps(jsonable(flight.diagnostics)) + "\n")
    import numpy as np
    log = flight.log
    np.savez_compressed(out / "flight.npz", times=log.times, positions=log.positions, intruders=log.intruders,
                        goals=log.goals, ids=np.array(log.ids))
    fig = fleet_figure(flight.log, out / "fleet.png", f"{fleet.name} over DDS (sim + {len(fleet.ids)} avoider and "
                                                      f"mpc processes)")
    # The core loop's summary line says one process flew every vehicle; here each has its own.
    print(format_summary(summary).replace("(one process flies every vehicle)", "(over every avoider process)"))
    print(format_dds(summary["over_dds"]))
    print(f"wrote {fig}, {out / 'summary.json'}")
    ok = summary["losses_of_separation"] == 0 and summary["all_arrived"]
    return summary, ok


def run_fleet(args, fleet) -> int:
    """Fly the fleet file args.file (loaded: `fleet`, a core FleetScenario) over DDS args.runs times,
    with the options of `reach-ca demo` resolved for a fleet; the exit code."""
    from reach_ca.harness.flight import HarnessTimeout

    out = Path(args.out)
    results = []
    for i in range(args.runs):
        where = out if args.runs == 1 else out / f"run_{i + 1}"
        seed = args.seed + i
        if args.runs > 1:
            print(f"== run {i + 1} of {args.runs} (seed {seed})", flush=True)
        try:
            summary, ok = _fly_once(args, fleet, where, seed)
        except (HarnessTimeout, RuntimeError, FileNotFoundError) as exc:
            print(f"error: the fleet could not run: {exc}\n(logs in {where / 'logs'})", file=sys.stderr)
            return EXIT_FAILURE
        dds = summary["over_dds"]
        results.append({"seed": seed, "passed": ok, "kept_up": dds["kept_up"],
                        "smallest_pair_distance_m": summary["smallest_pair_distance_m"],
                        "all_arrived": summary["all_arrived"], "time_all_arrived_s": summary["time_all_arrived_s"],
                        "update_ms_median": max(s["update_ms_median"] or 0 for s in dds["avoiders"].values()),
                        "update_ms_p95": max(s["update_ms_p95"] or 0 for s in dds["avoiders"].values()),
                        "plan_rate_hz_sim_min": min(s["plan_rate_hz_sim"] or 0 for s in dds["avoiders"].values()),
                        "achieved_real_time_factor": dds["achieved_real_time_factor"]})
    if args.runs > 1:
        passed = sum(r["passed"] for r in results)
        up = sum(r["kept_up"] for r in results)
        (out / "runs.json").write_text(json.dumps(jsonable({"fleet": fleet.name, "runs": results, "passed": passed,
                                                             "kept_up": up}), indent=2) + "\n")
        print(f"runs passed         {passed} of {len(results)} (separation kept, every goal reached); avoiders kept "
              f"up in {up} of {len(results)}; closest two over the runs "
              f"{min(r['smallest_pair_distance_m'] for r in results):.2f} m; wrote {out / 'runs.json'}")
    return EXIT_OK if all(r["passed"] for r in results) else EXIT_LOST
