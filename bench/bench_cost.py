#!/usr/bin/env python
"""The cost of avoiding on the realistic encounters, in the core closed loop (no ROS).

Each scenario is flown twice on core.sim.closed_loop.fly with the same seed: nominal (the same
MPC inside the plain bound, no avoider) and mitigated (the avoider on), and the mitigated flight
is measured against the nominal (core.sim.cost). With several --objective values every scenario
is flown once per objective, side by side (the design's `objective` setting, docs/math.md
section 17); `baseline` among them flies the constant-velocity DAIDALUS-like baseline instead of
the avoider (core.sim.baseline: a turn to the right at the first predicted loss of well-clear),
on the same flight. --set KEY=VALUE overrides a key of the scenarios' design section. Printed
per flight: separation kept, closest approach over the separation, extra path, goal time and
delay, largest deviation, distance flown away from the goal, time avoiding, the plans' levels;
and the targets (closest <= 2 separations, goal within nominal + 5 s, never more than 5 m away
from the goal) as met or not.

Run: .venv/bin/python bench/bench_cost.py [--objective size progress lexicographic baseline]
                                          [--scenarios NAME ...] [--duration S] [--plant airframe|rotorpy]
                                          [--set KEY=VALUE ...] [--json FILE]

With --plant rotorpy the ego flies rotorpy's multirotor (core.sim.rotorpy_plant; needs rotorpy).

With --compare NAME=DIR ... it flies nothing: it reads campaign directories flown on the same seed
(e.g. `reach-ca campaign --seed 23 --objective size|progress|baseline --out DIR`), keeps the
encounters finished in all of them, and prints side by side the losses of separation, the median
closest approach over the separation, the median and p95 extra path and the share of goals in
time (campaign.cost.cost_summary on those encounters).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import yaml

from reach_ca.core.scenarios.scenario import scenario_from_dict
from reach_ca.core.sim.baseline import fly_baseline
from reach_ca.core.sim.closed_loop import FlightSettings, fly
from reach_ca.core.sim.cost import CostSettings, avoidance_cost, format_cost

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("realistic_head_on", "realistic_crossing", "realistic_overtaking", "realistic_two_intruders")


def load(name: str, objective: str, plant: str, overrides: dict | None = None):
    """The scenario `name`, with the objective (unless 'scenario') and on the plant: 'rotorpy'
    flies rotorpy's Hummingbird with the vehicle file written from its parameters
    (config/vehicles/rotorpy_hummingbird.yaml) and the thrust semi-axis scaled to its 0.5 kg."""
    data = yaml.safe_load((ROOT / "config" / "scenarios" / f"{name}.yaml").read_text())
    if objective not in ("scenario", "baseline"):
        data["design"] = {**data.get("design", {}), "objective": objective}
    data["design"] = {**data.get("design", {}), **(overrides or {})}
    if plant == "rotorpy":
        data["vehicle_file"] = "../vehicles/rotorpy_hummingbird.yaml"
        data["control_bound"]["semi_axes"][0] *= 0.5
        data["simulation"] = {**data.get("simulation", {}), "plant": "rotorpy"}
    return scenario_from_dict(data, ROOT / "config" / "scenarios")


def fly_one(name: str, objective: str, duration: float | None, plant: str, overrides: dict | None = None) -> dict:
    scenario = load(name, objective, plant, overrides)
    t0 = time.perf_counter()
    nominal = fly(scenario, FlightSettings(avoid=False, duration=duration))
    flown = (fly_baseline if objective == "baseline" else fly)(scenario, FlightSettings(avoid=True, duration=duration))
    cost = avoidance_cost(flown.times, flown.ego, flown.intruders, nominal.times, nominal.ego, scenario.goal,
                          scenario.settings.separation, CostSettings())
    levels = [p[1] for p in flown.plans]
    return {"scenario": name, "objective": objective, "plant": plant, "cost": cost.as_dict(),
            "plans": {lv: levels.count(lv) for lv in ("OK", "WARN", "ERROR")}, "unsafe_plans": flown.unsafe_plans,
            "wall_s": time.perf_counter() - t0, "_cost": cost}


def targets(c) -> dict:
    return {"separation kept": c.closest >= c.separation, "closest <= 2 sep": c.closest_ratio <= 2.0,
            "goal in nominal + 5 s": bool(c.in_time), "<= 5 m away from goal": c.away_from_goal <= 5.0}


def compare(pairs: list[str]) -> int:
    """The campaigns NAME=DIR side by side on the encounters all of them finished."""
    from reach_ca.campaign.cost import cost_summary
    from reach_ca.campaign.store import read_rows
    runs = {}
    for pair in pairs:
        name, directory = pair.split("=", 1)
        runs[name] = {r["index"]: r for r in read_rows(Path(directory) / "encounters.csv").rows if not r["error"]}
    common = sorted(set.intersection(*(set(r) for r in runs.values())))
    print(f"{len(common)} encounters finished in every campaign ({', '.join(runs)}); indices {common}")
    if not common:
        return 1
    print(f"{'':>14} {'losses':>7} {'closest/sep':>12} {'extra path':>11} {'p95 extra':>10} {'in time':>9}")
    for name, rows in runs.items():
        ok = [rows[i] for i in common]
        c = cost_summary(ok)
        losses = sum(int(r["mitigated_violation"]) for r in ok)
        it = c["in_time"]
        print(f"{name:>14} {losses:>7d} {c['closest_ratio']['median']:12.2f} "
              f"{100 * c['extra_path_ratio']['median']:10.1f}% {100 * c['extra_path_ratio']['p95']:9.1f}% "
              f"{it['count']:>4d}/{it['of']:<4d}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objective", nargs="+", default=["scenario"])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--plant", choices=("airframe", "rotorpy"), default="airframe")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="design-section overrides, e.g. progress_weight=0.3")
    ap.add_argument("--json", default="")
    ap.add_argument("--compare", nargs="+", default=[], metavar="NAME=DIR")
    args = ap.parse_args()
    if args.compare:
        return compare(args.compare)
    overrides = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    rows = []
    for name in args.scenarios:
        for objective in args.objective:
            r = fly_one(name, objective, args.duration, args.plant, overrides)
            c = r.pop("_cost")
            met = targets(c)
            r["targets"] = met
            rows.append(r)
            changed = f", {args.set}" if overrides else ""
            print(f"{name} [{objective}, plant {args.plant}{changed}] ({r['wall_s']:.0f} s wall; plans {r['plans']}, "
                  f"unsafe {r['unsafe_plans']})")
            print("\n".join(format_cost(c)))
            print("  targets            " + ", ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in met.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=lambda v: None if isinstance(v, float)
                                              and math.isnan(v) else v) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
