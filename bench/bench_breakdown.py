#!/usr/bin/env python
"""(d) Where one avoider update's time goes: prediction, rows, numbers into the program, the
solve, directions, the independent check, message conversion.

The scenario (default config/scenarios/head_on.yaml, the torque-level head-on encounter; any
scenario file can be given, so other input levels can be profiled the same way) is flown in
closed loop (`reach_ca.core.sim.closed_loop.fly`: world, avoider and MPC on one clock) and every
`RecedingHorizonAvoider.plan` call is one update. The pieces are timed by wrapping the core's
functions inside this script (nothing in the core is changed for it):

  prediction  receding.predict (a track -> its reachable tube)
  rows        ControlSetDesigner._rows (the ego's affine support along the directions and every
              intruder's nearest point along them)
  numbers     the assembled program's solve minus Clarabel's solve (writing ell, c, b, mu into
              the stored matrices, Clarabel's data update, reading x back)
  solve       Clarabel's DefaultSolver.solve alone (the solver's own time, measured around it)
  directions  nominal directions, the designer's direction search (_best_directions) and the
              avoider's carry-over of the check's directions (_warm_directions, _row_directions)
  check       RecedingHorizonAvoider.check (finite, inside Ubar, verify_separation)
  other       the rest of plan(): track bookkeeping, design's margins and Design, Plan
  message     tube_to_joint_trajectory of the plan's tube (what the node publishes), timed after
              each plan (not inside it) and added to the update; skipped without ROS messages

Printed: per piece the median and p90 over updates (ms) and its share of the summed time, the
whole update's median, and its ratio to the solve's median. Target (reported): whole update <=
1.5 x the solve, medians of the same run.

Run: .venv/bin/python bench/bench_breakdown.py [SCENARIO.yaml] [--flights 3] [--duration S]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from contextlib import contextmanager

import benchlib as bl

import numpy as np

from reach_ca import load_scenario
from reach_ca.core.design import designer as designer_mod
from reach_ca.core.design import program as program_mod
from reach_ca.core.online import receding as receding_mod
from reach_ca.core.sim.closed_loop import FlightSettings, avoider_for, fly

PIECES = ("prediction", "rows", "numbers", "solve", "directions", "check", "other", "message")
RATIO_TARGET = 1.5


class Timers:
    """Per update: seconds spent in each piece (a piece entered inside another is not subtracted:
    the wrapped pieces do not nest, see the module docstring)."""

    def __init__(self):
        self.current: dict = defaultdict(float)
        self.updates: list[dict] = []

    @contextmanager
    def piece(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.current[name] += time.perf_counter() - t0

    def wrap(self, owner, attr: str, name: str) -> None:
        fn = getattr(owner, attr)

        def timed(*args, **kwargs):
            with self.piece(name):
                return fn(*args, **kwargs)

        setattr(owner, attr, timed)


def instrument(timers: Timers) -> None:
    timers.wrap(receding_mod, "predict", "prediction")
    timers.wrap(designer_mod.ControlSetDesigner, "_rows", "rows")
    for attr in ("nominal_directions", "_best_directions"):
        timers.wrap(designer_mod.ControlSetDesigner, attr, "directions")
    for attr in ("_warm_directions", "_row_directions"):
        timers.wrap(receding_mod.RecedingHorizonAvoider, attr, "directions")
    timers.wrap(receding_mod.RecedingHorizonAvoider, "check", "check")

    clock, solve = bl.SolverClock().install(), program_mod._SocClarabel.solve

    def timed_solve(self, *args, **kwargs):
        before = clock.total
        t0 = time.perf_counter()
        try:
            return solve(self, *args, **kwargs)
        finally:
            # Clarabel's solve, and the program's own work: everything else in its solve
            timers.current["solve"] += clock.total - before
            timers.current["numbers"] += time.perf_counter() - t0 - (clock.total - before)

    program_mod._SocClarabel.solve = timed_solve


def message_converter(scenario):
    """tube -> the node's JointTrajectory message, or None where the ROS messages are missing."""
    try:
        from reach_ca.interface.convert import tube_to_joint_trajectory
    except ImportError as exc:
        print(f"message conversion not timed: {exc}")
        return None
    hover = scenario.vehicle.mass * scenario.vehicle.g
    return lambda plan: tube_to_joint_trajectory(plan.tube, plan.start, hover, "base_link")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(bl.HEAD_ON), help="scenario YAML (default: head_on)")
    ap.add_argument("--flights", type=int, default=3, help="closed-loop flights (seeds 0..flights-1)")
    ap.add_argument("--duration", type=float, default=None, help="s per flight (default: the scenario's)")
    ap.add_argument("--warmup", type=int, default=3, help="updates of the first flight left out")
    args = ap.parse_args()

    print("bench_breakdown: where one avoider update's time goes")
    print("env:", bl.environment())
    scenario = load_scenario(args.scenario)
    s = scenario.settings
    print(f"scenario {scenario.name} ({args.scenario}): n = {scenario.model.n}, m = {scenario.model.m}, "
          f"N = {s.steps}, dt = {s.dt} s, phases = {s.rows_per_step}, {len(scenario.tracks)} intruder(s), "
          f"directions {s.directions}")
    timers = Timers()
    instrument(timers)
    convert = message_converter(scenario)
    plan_fn = receding_mod.RecedingHorizonAvoider.plan
    levels, sources, solutions = defaultdict(int), defaultdict(int), defaultdict(int)

    def timed_plan(self, now):
        timers.current = defaultdict(float)
        t0 = time.perf_counter()
        plan = plan_fn(self, now)
        total = time.perf_counter() - t0
        if convert is not None and plan.tube is not None:
            with timers.piece("message"):
                convert(plan)
        if plan.design is not None:           # updates that designed (not bound / fallback)
            parts = dict(timers.current)
            parts["other"] = total - sum(v for k, v in parts.items() if k != "message")
            parts["update"] = total + parts.get("message", 0.0)
            timers.updates.append(parts)
            solutions[plan.design.solutions] += 1
        levels[plan.level] += 1
        sources[plan.source] += 1
        return plan

    receding_mod.RecedingHorizonAvoider.plan = timed_plan
    t0 = time.perf_counter()
    for seed in range(args.flights):
        fly(scenario, FlightSettings(duration=args.duration, seed=seed), avoider_for(scenario))
        if seed == 0:
            del timers.updates[:args.warmup]
    print(f"{args.flights} flight(s) in {time.perf_counter() - t0:.1f} s; plans by level {dict(levels)}, "
          f"by source {dict(sources)}; solves per designed update {dict(sorted(solutions.items()))}")
    ups = timers.updates
    if not ups:
        raise bl.CheckFailed("no update designed a tube")
    bl.check(all(np.isfinite(u["update"]) for u in ups), f"{len(ups)} designed updates timed")
    total = sum(u["update"] for u in ups)
    print()
    print(f"{'piece':<12} {'median ms':>10} {'p90 ms':>9} {'share':>7}   (over {len(ups)} designed updates; "
          "share = piece's summed time / summed update time)")
    for name in PIECES:
        vals = [u.get(name, 0.0) for u in ups]
        if name == "message" and convert is None:
            continue
        med, p90 = bl.stats_ms(vals)
        print(f"{name:<12} {med:10.3f} {p90:9.3f} {100 * sum(vals) / total:6.1f}%")
    med_up, p90_up = bl.stats_ms([u["update"] for u in ups])
    med_solve = bl.stats_ms([u.get("solve", 0.0) for u in ups])[0]
    print(f"{'update':<12} {med_up:10.3f} {p90_up:9.3f} {100.0:6.1f}%")
    ratio = med_up / med_solve
    print(f"RATIO update/solve (medians): {ratio:.2f}x")
    bl.target(ratio <= RATIO_TARGET, f"whole update median {med_up:.2f} ms <= {RATIO_TARGET} x the solve's "
                                     f"median {med_solve:.2f} ms (ratio {ratio:.2f})")


if __name__ == "__main__":
    bl.main_guard(main)
