"""Fly a fleet of cooperating vehicles on the core loop (no ROS: core.sim.fleet.fly_fleet, K
vehicles on core.sim.loop.fly_loop): every vehicle its own avoider and MPC, committed tubes over
a simulated link (docs/fleet.md).

    reach-ca fleet FLEET_FILE [--out DIR] [--no-cooperation] [--seed S] [--duration SEC]
                              [--latency SEC] [--loss P]
    reach-ca fleet FLEET_FILE --random N [--first I] [--seed S] [--out DIR]   (N random fleet encounters)

Writes DIR/fleet.png (paths from above, the smallest distances over time, the cooperation rules
that fired) and DIR/summary.json, and prints the summary. With --random, flies N random
encounters on the file's settings (core.fleet_scenario.random_fleet: 4 to 8 drones, some with a
non-cooperative intruder), appends one row per encounter to DIR/random.csv as it finishes and
prints the totals. Exit codes: 0 when no two vehicles came closer than the separation and every
vehicle reached its goal (with --random: no undeclared loss and no deadlock), 1 otherwise, 2 for
invalid input.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.base.jsonable import jsonable
from reach_ca.core.sim.fleet import FleetSettings, fleet_cost, fly_fleet, fly_fleet_nominal
from reach_ca.core.scenarios.fleet_scenario import load_fleet
from reach_ca.figures.flight import fleet_figure

HELP = "fly a fleet with committed tubes on the core loop; figure and summary"
__all__ = ["add_arguments", "run", "format_summary", "HELP"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("fleet", metavar="FLEET_FILE", help="a fleet file (config/fleets/*.yaml)")
    p.add_argument("--out", default="out/fleet", metavar="DIR", help="where fleet.png and summary.json go")
    p.add_argument("--no-cooperation", action="store_true",
                   help="predict every peer from its track at constant velocity (no commitments)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="SEC", help="flight time (default: the file's)")
    p.add_argument("--latency", type=float, default=None, metavar="SEC", help="override the link latency")
    p.add_argument("--loss", type=float, default=None, metavar="P", help="override the link loss probability")
    p.add_argument("--random", type=int, default=0, metavar="N", help="fly N random encounters on the file's settings")
    p.add_argument("--first", type=int, default=0, metavar="I",
                   help="with --random: the index of the first encounter (shards of one set: 0, then N, ...)")


def format_summary(s: dict) -> str:
    """The summary as lines a person reads."""
    arrived = (f"all {s['vehicles']} at their goals by {s['time_all_arrived_s']:.1f} s" if s["all_arrived"] else
               f"{sum(a is not None for a in s['arrival_times_s'])} of {s['vehicles']} reached their goals")
    lines = [
        f"vehicles            {s['vehicles']} "
        f"({'cooperating: committed tubes' if s['cooperate'] else 'not cooperating: constant-velocity peers'}), "
        f"{s['intruders']} non-cooperative intruder(s)",
        f"closest two         {s['smallest_pair_distance_m']:.2f} m (separation {s['separation_m']:g} m); "
        f"{s['losses_of_separation']} pair(s) lost separation",
    ]
    if s["intruders"]:
        lines.append(f"closest intruder    {s['smallest_intruder_distance_m']:.2f} m; {s['losses_to_intruders']} loss(es), "
                     f"{s['losses_to_intruders_declared']} declared at least 1 s ahead")
    lines += [
        f"goals               {arrived}",
        f"path length         {', '.join(f'{x:.1f}' for x in s['path_length_m'])} m (straight: "
        f"{', '.join(f'{x:.1f}' for x in s['straight_line_m'])} m)",
        f"plans               {s['plans']}, {s['unsafe_plans']} unsafe (ERROR)",
        "rules fired         " + (", ".join(f"{k} {v}" for k, v in sorted(s["rules"].items())) or "none"),
    ]
    for c in s.get("cost", ()):
        lines.append(f"cost {c['vehicle']:<14} extra path {c['extra_path']:.1f} m "
                     f"({100 * c['extra_path_ratio']:.1f} %), delay {c['delay']:.1f} s, deviation at most "
                     f"{c['max_deviation']:.1f} m, {c['away_from_goal']:.1f} m away from the goal at worst "
                     "(against the fleet flown without avoiders)")
    if s["update_ms_median"] is not None:
        lines.append(f"update time         median {s['update_ms_median']:.1f} ms, p95 {s['update_ms_p95']:.1f} ms "
                     "(one process flies every vehicle)")
    return "\n".join(lines)


RANDOM_COLUMNS = ("index", "seed", "vehicles", "intruders", "closest_pair_m", "losses", "losses_undeclared",
                  "closest_intruder_m", "intruder_losses", "intruder_losses_declared", "all_arrived",
                  "time_all_arrived_s", "farthest_from_goal_m", "unsafe_plans", "plans", "update_ms_median",
                  "wall_s")


def run_random(args) -> int:
    """N random fleet encounters (see the module docstring), one CSV row each as it finishes."""
    import csv
    import time

    import numpy as np
    import yaml

    from reach_ca.core.scenarios.fleet_scenario import fleet_from_dict, random_fleet

    if args.random < 0 or args.first < 0:
        raise InvalidInput(f"--random {args.random} --first {args.first}: expected a count and a first index >= 0")

    path = Path(args.fleet)
    base = yaml.safe_load(path.read_text())
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with open(out / "random.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, RANDOM_COLUMNS)
        writer.writeheader()
        for i in range(args.first, args.first + args.random):
            rng = np.random.default_rng([args.seed, i])
            fleet = fleet_from_dict(random_fleet(base, rng), path.parent, f"{path}#random{i}")
            t0 = time.perf_counter()
            s = fly_fleet(fleet, FleetSettings(seed=int(rng.integers(2**31)))).summary()
            row = {"index": i, "seed": args.seed, "vehicles": s["vehicles"], "intruders": s["intruders"],
                   "closest_pair_m": round(s["smallest_pair_distance_m"], 3), "losses": s["losses_of_separation"],
                   "losses_undeclared": s["losses_undeclared"],
                   "closest_intruder_m": None if s["smallest_intruder_distance_m"] is None else
                   round(s["smallest_intruder_distance_m"], 3),
                   "intruder_losses": s["losses_to_intruders"], "intruder_losses_declared":
                   s["losses_to_intruders_declared"], "all_arrived": s["all_arrived"],
                   "time_all_arrived_s": s["time_all_arrived_s"],
                   "farthest_from_goal_m": max(s["goal_distance_end_m"]), "unsafe_plans": s["unsafe_plans"],
                   "plans": s["plans"], "update_ms_median": round(s["update_ms_median"] or 0.0, 1),
                   "wall_s": round(time.perf_counter() - t0, 1)}
            writer.writerow(row)
            fh.flush()
            rows.append(row)
            print(", ".join(f"{k} {row[k]}" for k in RANDOM_COLUMNS), flush=True)
    undeclared = sum(r["losses_undeclared"] for r in rows)
    deadlocks = sum(not r["all_arrived"] for r in rows)
    intr = sum(r["intruder_losses"] for r in rows)
    intr_declared = sum(r["intruder_losses_declared"] for r in rows)
    print(f"{len(rows)} random fleet encounters: {sum(r['losses'] for r in rows)} pair losses of separation "
          f"({undeclared} undeclared), {deadlocks} without every vehicle at its goal, {intr} losses to "
          f"non-cooperative intruders ({intr_declared} declared at least 1 s ahead); rows in {out / 'random.csv'}")
    return 0 if undeclared == 0 and deadlocks == 0 and intr == intr_declared else 1


def run(args) -> int:
    if args.random:
        return run_random(args)
    fleet = load_fleet(args.fleet)
    link = fleet.link
    if args.latency is not None:
        link = replace(link, latency=args.latency)
    if args.loss is not None:
        link = replace(link, loss=args.loss)
    fleet = replace(fleet, link=link)
    log = fly_fleet(fleet, FleetSettings(seed=args.seed, duration=args.duration,
                                         cooperate=False if args.no_cooperation else None))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = log.summary()
    summary["fleet"] = fleet.name
    summary["cost"] = fleet_cost(log, fly_fleet_nominal(fleet, FleetSettings(seed=args.seed, duration=args.duration)))
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2, allow_nan=False) + "\n")
    fig = fleet_figure(log, out / "fleet.png", fleet.name)
    print(format_summary(summary))
    print(f"wrote {fig}, {out / 'summary.json'}")
    return 0 if summary["losses_of_separation"] == 0 and summary["all_arrived"] else 1
