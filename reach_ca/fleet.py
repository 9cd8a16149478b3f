"""Fly a fleet of cooperating vehicles on the core loop (no ROS): every vehicle its own avoider
and MPC, committed tubes over a simulated link (docs/fleet.md).

    reach-ca fleet FLEET_FILE [--out DIR] [--no-cooperation] [--seed S] [--duration SEC]
                              [--latency SEC] [--loss P]

Writes DIR/fleet.png (paths from above, the smallest distances over time, the cooperation rules
that fired) and DIR/summary.json, and prints the summary. Exit codes: 0 when no two vehicles
came closer than the separation and every vehicle reached its goal, 1 otherwise, 2 for invalid
input.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from .core.fleet import FleetSettings, fly_fleet
from .core.fleet_scenario import load_fleet
from .fleet_plot import fleet_figure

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


def format_summary(s: dict) -> str:
    """The summary as lines a person reads."""
    arrived = (f"all {s['vehicles']} at their goals by {s['time_all_arrived_s']:.1f} s" if s["all_arrived"] else
               f"{sum(a is not None for a in s['arrival_times_s'])} of {s['vehicles']} reached their goals")
    lines = [
        f"vehicles            {s['vehicles']} ({'cooperating: committed tubes' if s['cooperate'] else 'not cooperating: constant-velocity peers'}), "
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
        f"rules fired         " + (", ".join(f"{k} {v}" for k, v in sorted(s["rules"].items())) or "none"),
    ]
    if s["update_ms_median"] is not None:
        lines.append(f"update time         median {s['update_ms_median']:.1f} ms, p95 {s['update_ms_p95']:.1f} ms "
                     "(one process flies every vehicle)")
    return "\n".join(lines)


def run(args) -> int:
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
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    fig = fleet_figure(log, out / "fleet.png", fleet.name)
    print(format_summary(summary))
    print(f"wrote {fig}, {out / 'summary.json'}")
    return 0 if summary["losses_of_separation"] == 0 and summary["all_arrived"] else 1
