#!/usr/bin/env python
"""(d) Where every millisecond goes, per path: the single vehicle's plan, a fleet member's plan,
the MPC's command and one campaign encounter.

Every path is flown in closed loop on the core's clock (no ROS) and timed by wrapping the core's
functions inside this script (nothing in the core is changed for it). Pieces nest: a piece's time
excludes the pieces timed inside it, so the pieces of one update add up to it ("other" is what no
piece holds: the plan's bookkeeping, the design's margins and values, the Plan).

Paths (--paths, default all):

  single    `RecedingHorizonAvoider.plan` over whole flights of SCENARIOS (default: head_on, the
            torque level N = 20; realistic_head_on, the attitude level N = 25; geofence_head_on,
            head_on beside a wall, the static constraints). Pieces: prediction (the tracks' tubes),
            rows (the ego's affine support, the intruders' nearest points), numbers (the program's
            data written and read back), solve (Clarabel's own), directions (nominal, the search
            against a tube, the warm start), ego sets and intruder sets (the tubes' sets the check
            searches), search (the check's batched direction search: the designed tube and, in
            the same search, the full bound's for the alerts), check (the rest of the tube check:
            containment, static constraints), alerts (the levels and their filter, and a
            full-bound check where the tube check did not run one), other. "without alerts" is the
            update less its alerts piece; the full bound's share of the search is not split out.
  fleet     every member's plan in config/fleets/swap_8.yaml (fly_fleet, --fleet-duration s): the
            same pieces, with prediction including the peers' commitments read as tubes and
            cooperation (nesting, hold, renewal, the commitment) its own piece.
  mpc       `ControlSetMPC.command` over the single path's first scenario's flights: the whole
            command and Clarabel's solve inside it.
  campaign  --encounters encounters of the realistic campaign (seed 0, the campaign engine's
            fly_one): per encounter the nominal flight and the mitigated flight (each the loop's
            own work outside the pieces in it), and in them the avoider's plans, its wind
            estimator (update_ego), the MPC's commands, the airframe's steps (World.step) and the
            sensors (World.ego_estimate); bookkeeping is the rest (the row's columns).

Clock (--clock): cpu (default) times each piece in this process's CPU time
(time.process_time), which on a machine shared with other work is what the piece costs a free
core; wall (time.perf_counter) is the wall time, which on a loaded machine also holds the time
the process waited for a core.

Printed: per piece the median and p90 over updates (ms) and its share of the summed time; per
path the update's median, its ratio to the solve's median, and the targets (reported, never
asserted): single head_on whole plan <= 1.5 x the solve; a fleet member's plan median <= 12 ms;
the MPC command median <= 1 ms. Comparisons with another version of the code are made by
running this same script on both, alternately (docs/benchmarks.md says how).

Run: .venv/bin/python bench/bench_breakdown.py [SCENARIO.yaml ...] [--paths single fleet mpc campaign]
     [--flights 2] [--fleet-duration 30] [--encounters 2] [--clock cpu|wall]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import benchlib as bl

import numpy as np

from reach_ca import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = [ROOT / "config" / "scenarios" / n for n in ("head_on.yaml", "realistic_head_on.yaml",
                                                        "geofence_head_on.yaml")]
FLEET = ROOT / "config" / "fleets" / "swap_8.yaml"
PIECES = ("prediction", "rows", "numbers", "solve", "directions", "design other", "ego sets", "intruder sets",
          "search", "check", "alerts", "cooperation", "other")
RATIO_TARGET, FLEET_TARGET_MS, MPC_TARGET_MS = 1.5, 12.0, 1.0
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
clock = time.process_time           # set from --clock in main()


class Timers:
    """Seconds per piece of the current update, exclusive of the pieces timed inside it."""

    def __init__(self):
        self.current: dict = defaultdict(float)
        self.updates: list[dict] = []
        self._stack: list = []           # [name, seconds of the pieces inside it]

    @contextmanager
    def piece(self, name: str):
        if self._stack and self._stack[-1][0] == name:      # a piece re-entered (recursion): one piece
            yield
            return
        t0 = clock()
        self._stack.append([name, 0.0])
        try:
            yield
        finally:
            elapsed = clock() - t0
            _, inner = self._stack.pop()
            self.current[name] += elapsed - inner
            if self._stack:
                self._stack[-1][1] += elapsed

    def wrap(self, owner, attr: str, name: str, unless_in: tuple = ()) -> None:
        """Time owner.attr as piece `name` (skipped where this version of the code lacks it), and
        as part of the enclosing piece when called inside one of `unless_in`."""
        fn = owner.__dict__.get(attr) if isinstance(owner, type) else getattr(owner, attr, None)
        if fn is None:
            return
        if isinstance(fn, (staticmethod, classmethod)):
            return

        def timed(*args, **kwargs):
            if unless_in and any(entry[0] in unless_in for entry in self._stack):
                return fn(*args, **kwargs)
            with self.piece(name):
                return fn(*args, **kwargs)

        setattr(owner, attr, timed)


def instrument(timers: Timers) -> None:
    """Wrap the plan's pieces (module docstring)."""
    from reach_ca.core.design import designer as designer_mod, program as program_mod, verify as verify_mod
    from reach_ca.core.online import cooperation as coop_mod, receding as receding_mod
    from reach_ca.core.tubes import intruder as intruder_mod, reach as reach_mod

    av, co, des = receding_mod.RecedingHorizonAvoider, coop_mod.CooperativeAvoider, designer_mod.ControlSetDesigner
    for owner in (av, co):
        timers.wrap(owner, "_predictions", "prediction")
    timers.wrap(des, "_rows", "rows")
    for attr in ("nominal_directions", "_best_directions"):
        timers.wrap(des, attr, "directions")
    timers.wrap(av, "_warm_directions", "directions")
    timers.wrap(des, "design", "design other")
    timers.wrap(program_mod.ControlSetProgram, "solve", "numbers")
    timers.wrap(reach_mod.ReachTube, "sum_parts", "ego sets", unless_in=("intruder sets",))
    timers.wrap(intruder_mod.IntruderTube, "sum_parts", "intruder sets")
    timers.wrap(intruder_mod.IntruderTube, "stacked_sets", "intruder sets")
    timers.wrap(verify_mod, "maximise_margin_batch", "search")
    timers.wrap(av, "check", "check")
    timers.wrap(av, "_alerts", "alerts")
    timers.wrap(co, "_settle", "cooperation")
    _time_clarabel(timers, program_mod)


def _time_clarabel(timers: Timers, program_mod) -> None:
    """Clarabel's own solve inside the assembled program, as the piece 'solve'."""
    if getattr(program_mod, "_SocClarabel", None) is None:
        print("solve: no _SocClarabel in this version: Clarabel's own time is left in 'numbers'")
        return
    bl.wrap_clarabel_solve(lambda: timers.piece("solve"))


def time_plans(timers: Timers, on_plan=None) -> None:
    """Every RecedingHorizonAvoider.plan call becomes one update of `timers` (designed ones only)."""
    from reach_ca.core.online import receding as receding_mod
    plan_fn = receding_mod.RecedingHorizonAvoider.plan

    def timed_plan(self, now):
        timers.current = defaultdict(float)
        t0 = clock()
        plan = plan_fn(self, now)
        total = clock() - t0
        if plan.source in ("designed", "committed") or plan.design is not None:
            parts = dict(timers.current)
            parts["other"] = total - sum(parts.values())
            parts["update"] = total
            timers.updates.append(parts)
        return plan

    receding_mod.RecedingHorizonAvoider.plan = timed_plan


def table(title: str, ups: list[dict]) -> tuple[float, float]:
    """Print the pieces of `ups`; returns the medians (update, solve) in ms."""
    if not ups:
        raise bl.CheckFailed(f"{title}: no update designed a tube")
    bl.check(all(np.isfinite(u["update"]) for u in ups), f"{title}: {len(ups)} designed updates timed")
    total = sum(u["update"] for u in ups)
    print(f"\n{title}\n{'piece':<14} {'median ms':>10} {'p90 ms':>9} {'share':>7}   (over {len(ups)} updates; "
          "share = the piece's summed time / the summed update time)")
    for name in PIECES:
        vals = [u.get(name, 0.0) for u in ups]
        if sum(vals) == 0.0:
            continue
        med, p90 = bl.stats_ms(vals)
        print(f"{name:<14} {med:10.3f} {p90:9.3f} {100 * sum(vals) / total:6.1f}%")
    med_up, p90_up = bl.stats_ms([u["update"] for u in ups])
    no_alerts = bl.stats_ms([u["update"] - u.get("alerts", 0.0) for u in ups])[0]
    med_solve = bl.stats_ms([u.get("solve", 0.0) for u in ups])[0]
    print(f"{'update':<14} {med_up:10.3f} {p90_up:9.3f} {100.0:6.1f}%   (without its alerts piece: "
          f"median {no_alerts:.3f} ms)")
    if med_solve > 0:
        print(f"RATIO update/solve (medians): {med_up / med_solve:.2f}x")
    return med_up, med_solve


def single(paths: list[str], flights: int, warmup: int, mpc_times: list) -> None:
    """The single-vehicle path over each scenario (and the MPC's commands of the first)."""
    from reach_ca.core.online import mpc as mpc_mod
    from reach_ca.core.sim.closed_loop import FlightSettings, avoider_for, fly
    command = mpc_mod.ControlSetMPC.command
    for i, path in enumerate(paths):
        scenario = load_scenario(path)
        s = scenario.settings
        timers = Timers()
        instrument(timers)
        time_plans(timers)
        if i == 0:
            def timed_command(self, *args, **kwargs):
                t0 = clock()
                cmd = command(self, *args, **kwargs)
                mpc_times.append((clock() - t0, cmd.solve_time))
                return cmd
            mpc_mod.ControlSetMPC.command = timed_command
        t0 = clock()
        for seed in range(flights):
            fly(scenario, FlightSettings(seed=seed), avoider_for(scenario))
            if seed == 0:
                del timers.updates[:warmup]
        mpc_mod.ControlSetMPC.command = command
        print(f"\n== single: {scenario.name}: n = {scenario.model.n}, m = {scenario.model.m}, N = {s.steps}, "
              f"dt = {s.dt} s, {len(scenario.tracks)} intruder(s), static constraints: "
              f"{'yes' if scenario.statics else 'no'}; {flights} flight(s) in {clock() - t0:.1f} s")
        med_up, med_solve = table(f"single vehicle, {scenario.name}", timers.updates)
        if i == 0 and med_solve > 0:
            bl.target(med_up <= RATIO_TARGET * med_solve, f"{scenario.name}: whole plan median {med_up:.2f} ms <= "
                                                          f"{RATIO_TARGET} x the solve's median {med_solve:.2f} ms")
        _restore()


def fleet(duration: float) -> None:
    """Every member's plans in the eight-drone swap."""
    from reach_ca.core.scenarios.fleet_scenario import load_fleet
    from reach_ca.core.sim.fleet import FleetSettings, fly_fleet
    timers = Timers()
    instrument(timers)
    time_plans(timers)
    t0 = clock()
    log = fly_fleet(load_fleet(FLEET), FleetSettings(duration=duration))
    print(f"\n== fleet: {FLEET.name}, {duration:.0f} s flown in {clock() - t0:.1f} s; smallest pair "
          f"distance {float(np.min(log.smallest_pair_distance())):.2f} m (separation {log.separation} m)")
    med_up, _ = table("a fleet member's plan (swap_8)", timers.updates)
    bl.target(med_up <= FLEET_TARGET_MS, f"a fleet member's plan median {med_up:.2f} ms <= {FLEET_TARGET_MS} ms")
    _restore()


def mpc(times: list) -> None:
    if not times:
        print("\n== mpc: no command timed (the single path did not run)")
        return
    cmd, solver = zip(*times)
    med, p90 = bl.stats_ms(cmd)
    smed, sp90 = bl.stats_ms(solver)
    print(f"\n== mpc: ControlSetMPC.command over the single path's first scenario ({len(cmd)} commands)\n"
          f"{'command':<14} {med:10.3f} {p90:9.3f}\n{'solver':<14} {smed:10.3f} {sp90:9.3f}   (the solver's own "
          "report of its solve, wall time)")
    bl.target(med <= MPC_TARGET_MS, f"the MPC command median {med:.3f} ms <= {MPC_TARGET_MS} ms")


def campaign(encounters: int) -> None:
    """One realistic-campaign encounter at a time: where its wall time goes."""
    from reach_ca.campaign import CampaignSettings, engine, flight as flight_mod
    from reach_ca.campaign.store import base_sha256
    from reach_ca.core.online import mpc as mpc_mod, receding as receding_mod
    from reach_ca.core.sim import world as world_mod
    timers = Timers()
    timers.wrap(flight_mod, "_fly_nominal", "nominal flight")
    timers.wrap(flight_mod, "_fly_mitigated", "mitigated flight")
    timers.wrap(flight_mod, "_shadow_columns", "shadow flight")
    timers.wrap(receding_mod.RecedingHorizonAvoider, "plan", "avoider")
    timers.wrap(mpc_mod.ControlSetMPC, "command", "MPC")
    timers.wrap(world_mod.World, "step", "airframe")
    timers.wrap(world_mod.World, "ego_estimate", "sensors")
    timers.wrap(receding_mod.RecedingHorizonAvoider, "update_ego", "wind estimator")
    settings = CampaignSettings()
    sha = base_sha256(settings.base)
    rows = []
    for index in range(encounters):
        timers.current = defaultdict(float)
        t0 = clock()
        row = engine.fly_one(0, index, settings, sha)
        total = clock() - t0
        parts = dict(timers.current)
        parts["bookkeeping"] = total - sum(parts.values())
        parts["encounter"] = total
        rows.append(parts)
        bl.check(not row.get("error"), f"encounter {index} flew ({row.get('error') or 'no error'})")
    names = ("nominal flight", "mitigated flight", "shadow flight", "avoider", "wind estimator", "MPC", "airframe",
             "sensors", "bookkeeping", "encounter")
    print(f"\n== campaign: {encounters} realistic encounter(s) (seed 0)\n{'piece':<18} "
          + " ".join(f"{'#' + str(i):>9}" for i in range(encounters)) + "   (s; shares of the encounter)")
    for name in names:
        vals = [r.get(name, 0.0) for r in rows]
        if sum(vals) == 0.0:
            continue
        print(f"{name:<18} " + " ".join(f"{v:9.3f}" for v in vals)
              + f"   {100 * sum(vals) / sum(r['encounter'] for r in rows):5.1f}%")


_ORIGINAL: dict = {}


def _restore() -> None:
    """Undo every wrap (so the next path starts from the code as it is)."""
    for (owner, attr), fn in _ORIGINAL.items():
        setattr(owner, attr, fn)


def _remember() -> None:
    from reach_ca.core.design import designer, program, verify
    from reach_ca.core.online import cooperation, mpc as mpc_mod, receding
    from reach_ca.core.tubes import intruder, reach
    owners = [receding.RecedingHorizonAvoider, cooperation.CooperativeAvoider, designer.ControlSetDesigner,
              program.ControlSetProgram, reach.ReachTube, intruder.IntruderTube, mpc_mod.ControlSetMPC]
    for owner in owners:
        for attr, fn in list(vars(owner).items()):
            if callable(fn):
                _ORIGINAL[(owner, attr)] = fn
    _ORIGINAL[(verify, "maximise_margin_batch")] = verify.maximise_margin_batch
    soc = getattr(program, "_SocClarabel", None)
    if soc is not None:
        _ORIGINAL[(soc, "__init__")] = soc.__init__


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenarios", nargs="*", default=[str(p) for p in SCENARIOS], help="single path's scenario YAMLs")
    ap.add_argument("--paths", nargs="+", default=["single", "fleet", "mpc", "campaign"],
                    choices=["single", "fleet", "mpc", "campaign"])
    ap.add_argument("--flights", type=int, default=2, help="closed-loop flights per scenario (seeds 0..)")
    ap.add_argument("--warmup", type=int, default=3, help="updates of the first flight left out")
    ap.add_argument("--fleet-duration", type=float, default=30.0, help="s of the swap flown")
    ap.add_argument("--encounters", type=int, default=2, help="campaign encounters (indices 0..)")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="cpu", help="cpu: process CPU time; wall: wall time")
    args = ap.parse_args()
    global clock
    clock = CLOCKS[args.clock]
    print(f"bench_breakdown: where every millisecond goes, per path ({args.clock} clock)")
    print("env:", bl.environment())
    _remember()
    mpc_times: list = []
    if "single" in args.paths or "mpc" in args.paths:
        single(args.scenarios if "single" in args.paths else args.scenarios[:1], args.flights, args.warmup, mpc_times)
    if "fleet" in args.paths:
        fleet(args.fleet_duration)
    if "mpc" in args.paths:
        mpc(mpc_times)
    if "campaign" in args.paths:
        campaign(args.encounters)


if __name__ == "__main__":
    bl.main_guard(main)
