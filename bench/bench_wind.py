"""Closed loop in wind: the realistic encounters in a steady wind from 8 directions plus gusts.

The target (docs/benchmarks.md, "Closed loop in wind"): the realistic head-on, crossing and
two-intruder encounters, each in a steady 5 m/s wind from 8 directions plus Dryden gusts of
1.5 m/s sigma, flown in the core loop (reach_ca.core.sim.closed_loop.fly: the nonlinear airframe,
the avoider and the MPC on one clock); the avoider is told nothing about the wind (the scenario's
`validity` flights stay calm, nothing else of the scenario changes). Every flight either keeps
the separation or shows an ERROR plan before its closest approach, and the ego ends within 2 m of
its goal.

The gusts: isotropic Dryden turbulence (core.sim.gusts.isotropic) of 1.5 m/s on every axis with
the integral scale MIL-HDBK-1797 gives L_u at the encounters' 20 m (116 m): the horizontal
components are the handbook's at that height, the vertical one takes the same intensity and
scale (the stated simplification). Flight k of a scenario has the wind blowing toward azimuth
45 k deg (ENU, 0 = +x, the ego's course: a tailwind) and gust seed k.

    .venv/bin/python bench/bench_wind.py [--scenarios head_on crossing two_intruders]
                                         [--directions 0 45 ...] [--wind 5] [--gusts 1.5] [--scale M]

Prints per flight: the closest approach and the separation, whether the separation was kept,
whether an ERROR plan came before the closest approach, the ego's distance from its goal at the
end, the realised gusts' standard deviation, and a summary line (flights that kept the
separation or declared ERROR before losing it, flights within 2 m of the goal). The target is
reported (TARGET MET / MISSED), not asserted; a gust field that did not blow is a CHECK FAILED.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.benchlib import check, environment, main_guard  # noqa: E402
from reach_ca.core.scenarios.scenario import scenario_from_dict  # noqa: E402
from reach_ca.core.sim.closed_loop import FlightSettings, fly  # noqa: E402
from reach_ca.core.sim.gusts import low_altitude  # noqa: E402

SCENARIOS = {"head_on": "realistic_head_on.yaml", "crossing": "realistic_crossing.yaml",
             "two_intruders": "realistic_two_intruders.yaml"}
DIRECTIONS = tuple(range(0, 360, 45))
GOAL_TOLERANCE = 2.0      # m


def windy_scenario(name: str, wind_toward_deg: float, speed: float, sigma: float, scale: float, seed: int):
    """The shipped realistic scenario `name` with a steady wind of `speed` m/s blowing toward
    azimuth `wind_toward_deg` and isotropic gusts (sigma m/s, scale m, seed)."""
    path = ROOT / "config" / "scenarios" / SCENARIOS[name]
    data = yaml.safe_load(path.read_text())
    a = math.radians(wind_toward_deg)
    sim = dict(data.get("simulation") or {})
    sim["wind"] = [speed * math.cos(a), speed * math.sin(a), 0.0]
    sim["gusts"] = {"sigma": sigma, "scale": scale, "seed": seed}
    data["simulation"] = sim
    data.pop("campaign", None)
    return scenario_from_dict(data, path.parent, str(path))


def fly_one(scenario) -> dict:
    """One flight: its measures (module docstring) and the gusts the ego met."""
    gusts = []

    def watch(world, t):
        gusts.append(world.air() - world.wind)
        return False

    t0 = time.perf_counter()
    log = fly(scenario, FlightSettings(), on_step=watch)
    closest = log.closest_time
    error_before = any(p[1] == "ERROR" and p[0] <= closest for p in log.plans)
    sep = scenario.settings.separation
    return {"closest": log.min_distance, "separation": sep, "kept": log.min_distance >= sep,
            "error_before": error_before, "goal_distance": float(np.linalg.norm(log.ego[-1] - scenario.goal)),
            "gust_std": np.std(np.array(gusts), axis=0), "plans": len(log.plans),
            "errors": sum(1 for p in log.plans if p[1] == "ERROR"), "wall": time.perf_counter() - t0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", choices=sorted(SCENARIOS), default=list(SCENARIOS))
    ap.add_argument("--directions", nargs="+", type=float, default=list(DIRECTIONS), metavar="DEG",
                    help="azimuths (deg, ENU, 0 = +x) the wind blows toward (default the 8 of 45 deg)")
    ap.add_argument("--wind", type=float, default=5.0, metavar="M/S", help="steady wind speed (default 5)")
    ap.add_argument("--gusts", type=float, default=1.5, metavar="SIGMA", help="gust intensity, m/s (default 1.5)")
    ap.add_argument("--scale", type=float, default=None, metavar="M",
                    help="gusts' integral scale (default MIL-HDBK-1797's L_u at 20 m)")
    args = ap.parse_args()
    scale = args.scale if args.scale is not None else low_altitude(1.0, 20.0, 1.0).lengths[0]
    print(environment())
    print(f"wind {args.wind:g} m/s toward {', '.join(f'{d:g}' for d in args.directions)} deg; isotropic Dryden "
          f"gusts sigma {args.gusts:g} m/s, scale {scale:.1f} m; the avoider is told nothing about the air")
    print(f"{'scenario':<14}{'toward':>7}{'closest':>9}{'sep':>5}{'kept':>6}{'ERROR<cpa':>10}{'goal m':>8}"
          f"{'gust std x,y,z':>18}{'plans':>7}{'errors':>7}{'wall s':>8}")
    rows = []
    for name in args.scenarios:
        for k, deg in enumerate(args.directions):
            r = fly_one(windy_scenario(name, deg, args.wind, args.gusts, scale, seed=k))
            rows.append(r)
            g = ",".join(f"{s:.2f}" for s in r["gust_std"])
            print(f"{name:<14}{deg:>7g}{r['closest']:>9.2f}{r['separation']:>5g}{'yes' if r['kept'] else 'NO':>6}"
                  f"{'yes' if r['error_before'] else 'no':>10}{r['goal_distance']:>8.2f}{g:>18}{r['plans']:>7}"
                  f"{r['errors']:>7}{r['wall']:>8.1f}", flush=True)
    n = len(rows)
    safe = sum(1 for r in rows if r["kept"] or r["error_before"])
    kept = sum(1 for r in rows if r["kept"])
    home = sum(1 for r in rows if r["goal_distance"] <= GOAL_TOLERANCE)
    print(f"summary: {kept} of {n} flights kept the separation ({safe} of {n} kept it or declared ERROR before "
          f"the closest approach); {home} of {n} ended within {GOAL_TOLERANCE:g} m of the goal "
          f"(median {np.median([r['goal_distance'] for r in rows]):.2f} m, worst "
          f"{max(r['goal_distance'] for r in rows):.2f} m)")
    check(all(np.all(r["gust_std"][:2] > 0.2 * args.gusts) for r in rows) or args.gusts == 0,
          "the gusts blew in every flight (horizontal std above 0.2 sigma)")
    met = safe == n and home == n
    print(f"TARGET {'MET' if met else 'MISSED'}: closed loop in wind: {safe}/{n} safe or declared, "
          f"{home}/{n} within {GOAL_TOLERANCE:g} m of the goal")
    return 0


if __name__ == "__main__":
    main_guard(main)
