#!/usr/bin/env python
"""(d) Campaign throughput on Dask distributed: encounters per second with a LocalCluster of 1 and of
2 worker processes, and through a separate `dask scheduler` with 2 `dask worker` processes (the
--scheduler path), all three driven by the campaign's own engine (reach_ca.campaign.engine).

All three clusters are started first and warmed up (every worker flies one encounter, so imports
and first-solve costs are outside the timing). Then every round flies the same batch of
encounters (new indices each round) once on each cluster, in a shuffled order; what is timed is
DaskEngine.run from the first submission to the last row. Printed: encounters per second (median
over rounds, with the 90th percentile of the batch times), the 1 -> 2 worker scaling efficiency
(rate with 2 / (2 x rate with 1); target >= 90 percent), the scheduler's overhead against the
LocalCluster of 2 (rate LocalCluster / rate scheduler - 1; target <= 5 percent), the cost per
encounter in worker-seconds and what 10^6 encounters need (worker-hours; workers for one hour),
and the row store alone (2000 rows appended with the fsync per row: rows per second, bytes per
row, memory per row read back).
On 2 cores shared with other work the 2-worker numbers are bounded by the cores actually free.

The end of an encounter, side by side: every round also flies its batch on the LocalCluster of 2
with --fly-to-goal (every mitigated flight on to the goal, the campaign's rule before flights
ended when the encounter was over); printed: the wall time per encounter on 2 workers with each
rule, their ratio, and the target (at most 1.0 s per encounter with the default rule).

Correctness (asserted, exit 1 on failure): the three clusters give the same rows
(store.OUTCOME_COLUMNS) for every encounter; the two rules classify every encounter the same.

--profile N: instead, N encounters flown serially in this process under cProfile (after one
warm-up encounter), and the table of where their time goes (docs/campaign.md, "Where an
encounter's time goes"); with --fly-to-goal as the campaign flew them before flights ended when
the encounter was over.

--serial N: instead, N encounters flown serially in this process with each rule, interleaved
(after one warm-up): wall and CPU seconds (process_time) per encounter and their ratios; CPU time
is what a dedicated core would take, so it stays meaningful on a loaded machine.

Run: .venv/bin/python bench/bench_campaign.py [--rounds 3] [--batch 12] [--seed 0] [--cheap] [--base B]
     [--no-scheduler] [--profile N [--fly-to-goal]] [--serial N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

import benchlib as bl

import numpy as np

from reach_ca.campaign import CampaignSettings, DaskEngine
from reach_ca.campaign.processes import LocalDaskProcesses
from reach_ca.campaign.slice import classification
from reach_ca.campaign.store import base_sha256, same_outcome

EFFICIENCY_TARGET = 0.90
OVERHEAD_TARGET = 0.05
PER_ENCOUNTER_TARGET = 1.0          # s of wall per encounter on two local workers
# --cheap: the paper's base (open-loop torque level at 20 Hz physics), the cheapest encounters.
PAPER_BASE = str(Path(__file__).resolve().parents[1] / "config" / "scenarios" / "head_on.yaml")
CHEAP = CampaignSettings(rate=2.0, refine_iterations=0, tail=1.0, extra=0.0, cpa_min=3.5, cpa_max=3.6,
                         base=PAPER_BASE)


def fly(engine: DaskEngine, seed: int, indices: list[int], settings: CampaignSettings, sha: str):
    rows = {}
    t0 = time.perf_counter()
    left = engine.run(seed, indices, settings, sha, lambda r: rows.__setitem__(int(r["index"]), r), lambda: False)
    elapsed = time.perf_counter() - t0
    if left or sorted(rows) != indices:
        raise bl.CheckFailed(f"{engine.description}: {len(rows)} of {len(indices)} encounters flown (left: {left})")
    return rows, elapsed


def row_store(rows: list[dict], directory: Path, count: int = 2000) -> tuple[float, float, float]:
    """The campaign's row writer alone: `count` rows (copies of `rows`, new indices) appended with
    the fsync per row; returns (rows per s, bytes per row on disk, KiB per row read back)."""
    import tracemalloc
    from reach_ca.campaign.store import RowWriter, read_rows
    path = directory / "encounters.csv"
    writer = RowWriter(path, 0, set())
    t0 = time.perf_counter()
    for i in range(count):
        writer.write({**rows[i % len(rows)], "index": i})
    elapsed = time.perf_counter() - t0
    writer.close()
    tracemalloc.start()
    back = read_rows(path).rows
    held = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    if len(back) != count:
        raise bl.CheckFailed(f"row store: {len(back)} of {count} rows read back")
    return count / elapsed, path.stat().st_size / count, held / count / 1024


GOAL = "LocalCluster 2, --fly-to-goal"


def _arguments():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, default=12, help="encounters per cluster per round (default 12)")
    ap.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    ap.add_argument("--cheap", action="store_true",
                    help="the test's cheap settings instead of the campaign's defaults")
    ap.add_argument("--base", default="", help="base scenario (default: the campaign's)")
    ap.add_argument("--no-scheduler", action="store_true",
                    help="leave out the separate scheduler + 2 workers (on a loaded machine: a third less time)")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="profile N encounters serially instead (cProfile), and print where their time goes")
    ap.add_argument("--fly-to-goal", action="store_true", help="with --profile: every flight on to the goal")
    ap.add_argument("--serial", type=int, default=0, metavar="N",
                    help="N encounters serially with each rule instead: wall and CPU seconds per encounter")
    return ap.parse_args()


# (label, file, function, only where called from this function or None): the parts of an encounter.
PARTS = (("encounter (run_encounter)", "campaign/flight.py", "run_encounter", None),
         ("model-error measurement (measure_model_error)", "design/validity.py", "measure_model_error", None),
         ("- its nonlinear flights (boundary_trajectories)", "nonlinear_check.py", "boundary_trajectories", None),
         ("- their excursion outside the tube (maximise_margin)", "directions.py", "maximise_margin", "check_nonlinear"),
         ("nominal flight (_fly_nominal)", "campaign/flight.py", "_fly_nominal", None),
         ("mitigated flight (_fly_mitigated)", "campaign/flight.py", "_fly_mitigated", None),
         ("plans (RecedingHorizonAvoider.plan)", "online/receding.py", "plan", None),
         ("MPC commands, both flights (ControlSetMPC.command)", "online/mpc.py", "command", None),
         ("airframe physics, both flights (World.step)", "sim/world.py", "step", None),
         ("cost columns (cost_columns)", "campaign/cost.py", "cost_columns", None))


def _cumulative(stats, path: str, func: str, caller: str | None) -> float:
    """Cumulative seconds of `func` in a file ending with `path` (only its calls from `caller`
    when given)."""
    total = 0.0
    for (file, _, name), (_, _, _, ct, callers) in stats.stats.items():
        if name != func or not file.endswith(path):
            continue
        if caller is None:
            total += ct
        else:
            total += sum(v[3] for (_, _, cname), v in callers.items() if cname == caller)
    return total


def serial(args, settings: CampaignSettings) -> None:
    """args.serial encounters with the default rule and flown to the goal, interleaved: wall and
    CPU seconds per encounter, the ratios, and the classification of each compared."""
    from reach_ca.campaign import run_encounter, sample_encounter
    from reach_ca.campaign.flight import _base_of
    rules = {"ended when over": settings, "flown to the goal": replace(settings, fly_to_goal=True)}
    b = _base_of(settings, None)
    base = (b.data, b.directory)
    run_encounter(sample_encounter(args.seed, 10**6, b.separation, settings), settings, base)   # warm-up
    wall = {k: [] for k in rules}
    cpu = {k: [] for k in rules}
    rows = {k: [] for k in rules}
    for i in range(args.serial):
        for name, st in rules.items():
            spec = sample_encounter(args.seed, i, b.separation, st)
            w0, c0 = time.perf_counter(), time.process_time()
            rows[name].append(run_encounter(spec, st, base))
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(time.process_time() - c0)
            print(f"  encounter {i} {name:<18} wall {wall[name][-1]:7.2f} s  cpu {cpu[name][-1]:6.2f} s  flight "
                  f"{float(rows[name][-1]['flight_time']):5.2f} s", flush=True)
    print("env:", bl.environment())
    for name in rules:
        print(f"{name:<18} per encounter: wall {np.mean(wall[name]):.2f} s, cpu {np.mean(cpu[name]):.2f} s (mean of "
              f"{args.serial}); mitigated flight {np.mean([float(r['flight_time']) for r in rows[name]]):.2f} s")
    a, g = rules
    print(f"ratio ended / to the goal: cpu {np.sum(cpu[a]) / np.sum(cpu[g]):.3f}, "
          f"wall {np.sum(wall[a]) / np.sum(wall[g]):.3f}")
    same = [classification(x) == classification(y) for x, y in zip(rows[a], rows[g])]
    bl.check(all(same), f"the two rules classify {sum(same)} of {len(same)} encounters the same")


def profile(args, settings: CampaignSettings) -> None:
    """args.profile encounters serially under cProfile; the table of PARTS."""
    import cProfile
    import pstats
    from reach_ca.campaign import run_encounter, sample_encounter
    from reach_ca.campaign.flight import _base_of
    if args.fly_to_goal:
        settings = replace(settings, fly_to_goal=True)
    b = _base_of(settings, None)
    base = (b.data, b.directory)
    run_encounter(sample_encounter(args.seed, 10**6, b.separation, settings), settings, base)   # warm-up
    prof = cProfile.Profile()
    rows = []
    for i in range(args.profile):
        spec = sample_encounter(args.seed, i, b.separation, settings)
        prof.enable()
        rows.append(run_encounter(spec, settings, base))
        prof.disable()
    stats = pstats.Stats(prof)
    total = _cumulative(stats, *PARTS[0][1:])
    rule = "flown to the goal" if args.fly_to_goal else "ended when over"
    print(f"profile: {args.profile} encounters of seed {args.seed}, {rule}; mitigated flight time "
          f"{np.mean([float(r['flight_time']) for r in rows]):.2f} s (mean)")
    print("env:", bl.environment())
    for label, path, func, caller in PARTS:
        t = _cumulative(stats, path, func, caller)
        print(f"  {label:<56} {t:8.2f} s  {100 * t / total:5.1f} %")
    print(f"  per encounter: {total / args.profile:.2f} s (profiled)")


def _rounds(engines: dict, args, settings: CampaignSettings, sha: str, rng):
    """Every round's batch on every engine, in a shuffled order: (batch times, rows) per engine."""
    nxt = 10**6                                     # warm-up indices, far from the timed ones
    for eng, w, st in engines.values():
        fly(eng, args.seed, list(range(nxt, nxt + w)), st, sha)
        nxt += w
    times = {name: [] for name in engines}
    rows = {name: {} for name in engines}
    for rnd in range(args.rounds):
        batch = list(range(rnd * args.batch, (rnd + 1) * args.batch))
        for k in rng.permutation(len(engines)):
            name = list(engines)[k]
            eng, _, st = engines[name]
            got, elapsed = fly(eng, args.seed, batch, st, sha)
            times[name].append(elapsed)
            rows[name].update(got)
            print(f"  round {rnd + 1}: {name:<32} {len(batch) / elapsed:6.3f} enc/s", flush=True)
    return times, rows


def main() -> None:
    args = _arguments()
    settings = CHEAP if args.cheap else CampaignSettings()
    if args.base:
        settings = replace(settings, base=str(Path(args.base).resolve()))
    if args.profile:
        return profile(args, settings)
    if args.serial:
        return serial(args, settings)
    sha = base_sha256(settings.base)
    rng = np.random.default_rng(args.seed)
    print("bench_campaign: campaign encounters per second on Dask (LocalCluster 1 and 2 workers, scheduler + 2 "
          "workers), and the end of an encounter against flying on to the goal")
    print("env:", bl.environment())
    import dask
    import distributed
    print(f"dask {dask.__version__}, distributed {distributed.__version__}; settings: "
          f"{'cheap (test)' if args.cheap else 'campaign defaults'}, base {settings.base or 'default'}; "
          f"{args.rounds} rounds of {args.batch} encounters per cluster, interleaved")

    def quiet(text: str) -> None:
        """The engines' notes are not part of the benchmark's output."""

    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp, ExitStack() as stack:
        local1 = stack.enter_context(DaskEngine(None, 1, dashboard_address=None, note=quiet))
        local2 = stack.enter_context(DaskEngine(None, 2, dashboard_address=None, note=quiet))
        engines = {"LocalCluster 1 worker": (local1, 1, settings), "LocalCluster 2 workers": (local2, 2, settings),
                   GOAL: (local2, 2, replace(settings, fly_to_goal=True))}
        if not args.no_scheduler:
            procs = stack.enter_context(LocalDaskProcesses(Path(tmp)))
            procs.start_worker(nanny=True)
            procs.start_worker(nanny=True)
            procs.wait_for_workers(2)
            engines["scheduler + 2 workers"] = (stack.enter_context(DaskEngine(procs.address, note=quiet)), 2,
                                                settings)
        times, rows = _rounds(engines, args, settings, sha, rng)
        store = row_store(list(rows[list(engines)[0]].values()), Path(tmp))
    _report(args, times, rows, store)


def _report(args, times: dict, rows: dict, store) -> None:
    names = [n for n in times if n != GOAL]
    bl.check(True, f"every batch flown completely on every cluster ({args.rounds} rounds)")
    differ = [(n, i) for n in names[1:] for i in rows[names[0]] if same_outcome(rows[names[0]][i], rows[n][i])]
    bl.check(not differ, f"the {len(names)} clusters give the same rows for all {len(rows[names[0]])} encounters"
                         + (f" (differ: {differ[:5]})" if differ else ""))
    other = [i for i in rows[names[0]] if classification(rows[names[0]][i]) != classification(rows[GOAL][i])]
    bl.check(not other, f"ended when over and flown to the goal classify all {len(rows[GOAL])} encounters the same"
                        + (f" (differ: {other[:5]})" if other else ""))
    rate = {n: args.batch / float(np.median(t)) for n, t in times.items()}
    print()
    for n in times:
        med, p90 = bl.stats_ms(times[n])
        print(f"{n:<32} {rate[n]:7.3f} enc/s  (batch of {args.batch}: median {med / 1e3:6.2f} s, p90 "
              f"{p90 / 1e3:6.2f} s, n={len(times[n])})")
    cost = np.median([float(r["wall_time_s"]) for r in rows[names[0]].values()])
    per_enc_1 = 1.0 / rate[names[0]]
    eff = rate[names[1]] / (2 * rate[names[0]])
    print(f"cost per encounter: {per_enc_1:.3f} worker-s from the 1-worker rate (median row wall_time_s "
          f"{cost:.3f} s)")
    flown = [(float(rows[names[1]][i]["flight_time"]), float(rows[GOAL][i]["flight_time"])) for i in rows[GOAL]]
    print(f"end of the encounter: {1 / rate[names[1]]:.3f} s of wall per encounter on 2 workers against "
          f"{1 / rate[GOAL]:.3f} s flown to the goal (ratio {rate[GOAL] / rate[names[1]]:.2f}); mitigated flight "
          f"time {np.mean([a for a, _ in flown]):.2f} s against {np.mean([b for _, b in flown]):.2f} s (mean)")
    wh = 1e6 * per_enc_1 / 3600
    print(f"10^6 encounters: {wh:.0f} worker-hours at this cost; for a one-hour run {np.ceil(wh):.0f} single-thread "
          f"workers on dedicated cores, {np.ceil(wh / max(eff, 1e-9)):.0f} at this run's 1 -> 2 scaling efficiency")
    print(f"row store (encounters.csv, fsync per row): {store[0]:.0f} rows/s, {store[1]:.0f} bytes per row on disk, "
          f"{store[2]:.1f} KiB per row read back into memory; 10^6 rows in one hour need {1e6 / 3600:.0f} rows/s")
    bl.target(1 / rate[names[1]] <= PER_ENCOUNTER_TARGET,
              f"wall per encounter on 2 local workers {1 / rate[names[1]]:.3f} s <= {PER_ENCOUNTER_TARGET:g} s")
    bl.target(eff >= EFFICIENCY_TARGET, f"scaling 1 -> 2 workers: efficiency {100 * eff:.1f}% >= "
                                        f"{100 * EFFICIENCY_TARGET:.0f}%")
    if len(names) > 2:
        overhead = rate[names[1]] / rate[names[2]] - 1.0
        bl.target(overhead <= OVERHEAD_TARGET, f"scheduler + 2 workers against LocalCluster 2 workers: overhead "
                                               f"{100 * overhead:+.1f}% <= {100 * OVERHEAD_TARGET:.0f}%")


if __name__ == "__main__":
    bl.main_guard(main)
