#!/usr/bin/env python
"""The trade of the progress objective (docs/math.md section 17): set size against detour over
the weight, on one design of the realistic head-on with the intruder 40 m ahead (closest in 4 s).

For each progress_weight (and the paper's size objective and the lexicographic form beside them)
one design from the same start: the mean set size (1/N) sum alpha_k, the RMS and largest deviation of the designed mean
path from the goal-directed one (m), its mean lateral (+ right) and along-goal (+ ahead) shift, and
the verifier's margin, and the solver's time over the design's solves (the lexicographic form
solves twice per solve). With --fly, the whole encounter is also flown at each weight in the core
loop, and its extra path and closest approach printed (core.sim.cost). Writes the figure.

Run: .venv/bin/python bench/bench_progress_weight.py [--weights 0 0.01 ...] [--fly] [--out FILE]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml

from reach_ca.core.design.designer import ControlSetDesigner
from reach_ca.core.design.settings import ProgressGoal
from reach_ca.core.design.verify import verify_separation
from reach_ca.core.scenarios.scenario import scenario_from_dict
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.sim.closed_loop import FlightSettings, avoider_for, fly
from reach_ca.core.sim.cost import avoidance_cost
from reach_ca.core.tubes.reach import ReachTube

ROOT = Path(__file__).resolve().parent.parent


def encounter(ahead: float):
    data = yaml.safe_load((ROOT / "config" / "scenarios" / "realistic_head_on.yaml").read_text())
    data["intruders"][0]["position"] = [-35.0 + ahead, 1.0, 20.0]
    return data


def one_design(data: dict, objective: str, weight: float) -> dict:
    data = dict(data, design={**data.get("design", {}), "objective": objective, "progress_weight": weight})
    scenario = scenario_from_dict(data, ROOT / "config" / "scenarios")
    avoider = avoider_for(scenario, measure_model=False)
    designer = ControlSetDesigner(avoider.model, avoider.ubar, avoider.settings.design)
    avoider.update_ego(scenario.ego)
    x, cov, psi = avoider.operating_point(avoider.ego)
    initial = Ellipsoid(x, avoider._kappa2 * cov)
    for tr in scenario.tracks:
        avoider.update_track(tr)
    intruders = avoider._predictions(avoider.settings, 0.0, psi, sorted(avoider.tracks))
    goal = ProgressGoal(tuple(scenario.goal), scenario.cruise_speed, 1)
    design = designer.design(initial, intruders, goal=goal, max_solves=30)
    terms = designer.progress_terms(initial, goal)
    z, _ = designer._normalised(design.controls)
    y = np.stack([(lift @ z.ravel()).reshape(-1, 3) for lift in designer.lifts])
    dev = (y - terms.y_nominal).reshape(-1, 3)
    tube = ReachTube(avoider.model, initial, design.controls, avoider.settings.design.nodes)
    sep = verify_separation(tube, intruders, avoider.settings.design.separation, 8)
    return {"objective": objective, "weight": weight, "size": float(design.controls.alpha.mean()),
            "rms_m": float(np.sqrt((dev ** 2).sum(axis=1).mean())), "max_m": float(np.linalg.norm(dev, axis=1).max()),
            "lateral_m": float(-dev[:, 1].mean()), "ahead_m": float(dev[:, 0].mean()), "margin_m": sep.worst_margin,
            "solve_ms": 1e3 * design.solve_time, "solves": design.solutions}


def one_flight(objective: str, weight: float) -> dict:
    data = yaml.safe_load((ROOT / "config" / "scenarios" / "realistic_head_on.yaml").read_text())
    data["design"] = {**data.get("design", {}), "objective": objective, "progress_weight": weight}
    scenario = scenario_from_dict(data, ROOT / "config" / "scenarios")
    nominal = fly(scenario, FlightSettings(avoid=False))
    flown = fly(scenario, FlightSettings(avoid=True))
    c = avoidance_cost(flown.times, flown.ego, flown.intruders, nominal.times, nominal.ego, scenario.goal,
                       scenario.settings.separation)
    return {"extra_path_pct": 100 * c.extra_path_ratio, "closest_sep": c.closest_ratio, "delay_s": c.delay,
            "unsafe_plans": flown.unsafe_plans}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0])
    ap.add_argument("--ahead", type=float, default=40.0, help="m between the vehicles at the design")
    ap.add_argument("--fly", action="store_true")
    ap.add_argument("--out", default="out/progress_weight.png")
    args = ap.parse_args()
    data = encounter(args.ahead)
    rows = [one_design(data, "size", 0.0)] + [one_design(data, "progress", w) for w in args.weights]
    # The lexicographic form (largest sets, then the smallest deviation): the weight only scales
    # its second solve's terms, so one row; its solve time beside the weighted form's.
    rows.append(one_design(data, "lexicographic", 0.3))
    print(f"{'objective':>9} {'weight':>7} {'size':>6} {'rms m':>7} {'max m':>7} {'right m':>8} {'ahead m':>8} "
          f"{'margin m':>9} {'solve ms':>9} {'solves':>6}"
          + ("  flight: extra path %, closest sep, delay s, unsafe plans" if args.fly else ""))
    for r in rows:
        line = (f"{r['objective']:>9} {r['weight']:7.3f} {r['size']:6.3f} {r['rms_m']:7.2f} {r['max_m']:7.2f} "
                f"{r['lateral_m']:8.2f} {r['ahead_m']:8.2f} {r['margin_m']:+9.3f} {r['solve_ms']:9.1f} {r['solves']:6d}")
        if args.fly:
            f = one_flight(r["objective"], r["weight"])
            r.update(f)
            line += f"  {f['extra_path_pct']:6.2f} {f['closest_sep']:5.2f} {f['delay_s']:6.2f} {f['unsafe_plans']}"
        print(line, flush=True)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 5))
    prog = [r for r in rows if r["objective"] == "progress"]
    ax.plot([r["rms_m"] for r in prog], [r["size"] for r in prog], "o-", color="tab:blue", label="progress objective")
    for r in prog:
        ax.annotate(f"w={r['weight']:g}", (r["rms_m"], r["size"]), textcoords="offset points", xytext=(5, 5),
                    fontsize=8)
    ax.plot([rows[0]["rms_m"]], [rows[0]["size"]], "s", color="tab:red", label="size objective (the paper's)")
    ax.plot([rows[-1]["rms_m"]], [rows[-1]["size"]], "D", color="tab:green", label="lexicographic")
    ax.set_xlabel("detour: RMS deviation of the designed mean path from the goal-directed one (m)")
    ax.set_ylabel("set size: mean alpha_k")
    ax.set_title(f"realistic head-on, intruder {args.ahead:g} m ahead: size against detour over the weight")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
