#!/usr/bin/env python
"""(c) How one update (`designer.design(...)`, directions='fixed') grows with the horizon's step
count N and with the number of intruders J.

Horizon: T = 5 s is kept (the head_on encounter is at t = 5 s), so dt = T / N: N = 10, 20, 40, 80
means dt = 0.5, 0.25, 0.125, 0.0625 s. Intruders: the scenario's own, then J - 1 more that reach
the same point at the same time from directions on a 45-degree cone about its approach (same
speed, covariance and prediction model), J = 1, 2, 4, 7, 8, 16 at N = 20; and the point N = 40
with J = 4. The growth with N and with J is fitted as a power law (least-squares slope of log
time against log N, or log J). The points N = 20, J = 1 and N = 40, J = 4 are also timed with
numpy's and scipy's OpenBLAS held to one thread (on a loaded 2-core machine its threads can turn
a 0.1 ms matrix product into 25 ms).

Targets (reported): N = 20 with 7 intruders median <= 8 ms; N = 40 with 4 intruders <= 10 ms;
at each of those, the update <= 1.5x Clarabel's own solve time inside it (medians, same run).

Each configuration has its designer built once (its program canonicalised once, reported as
'build', not in the update time); every update perturbs the ego initial set and every track by a
few mm, predicts the intruders (untimed) and times `design`. Configurations are interleaved:
every round runs each once, in a shuffled order.

Correctness (asserted, exit 1 on failure): every design returns a finite objective and its
planned margins honour the program (min planned margin >= buffer - shortfall - 1e-5 m).

Run: .venv/bin/python bench/bench_scaling.py [--rounds 25] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import benchlib as bl

import numpy as np


from reach_ca import ControlSetDesigner, predict

HORIZON = 5.0
STEPS = (10, 20, 40, 80)
INTRUDERS = (1, 2, 4, 7, 8, 16)
POINT = (40, 4)
TARGETS = {(20, 7): 8.0, POINT: 10.0}   # ms, medians
FLOOR_RATIO = 1.5                      # update / Clarabel's own solve time
ONE_THREAD = ((20, 1), POINT)   # also timed with numpy's/scipy's OpenBLAS held to one thread


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    print("bench_scaling: update time against N (T = 5 s kept, dt = T/N) and the number of intruders")
    print("env:", bl.environment())
    sc = bl.load_head_on()
    model = sc.model
    base = bl.with_settings(sc.settings, directions="fixed")
    ps = sc.prediction_settings()
    configs = sorted({(n, 1) for n in STEPS} | {(20, j) for j in INTRUDERS} | {POINT})
    tracks = {j: bl.converging_tracks(sc.tracks[0], j) for j in {c[1] for c in configs}}

    clock = bl.SolverClock().install()
    designers, builds = {}, {}
    for n, j in configs:
        settings = bl.with_settings(base, steps=n, dt=HORIZON / n, mu=(), max_intruders=max(8, j))
        t0 = time.perf_counter()
        d = ControlSetDesigner(model, sc.control_bound, settings)
        d.program(j)
        builds[(n, j)] = time.perf_counter() - t0
        designers[(n, j)] = d

    def update(cfg):
        d = designers[cfg]
        s = d.settings
        ego = bl.perturbed_ego(sc.ego_initial, rng)
        intr = [predict(bl.perturbed_track(tr, rng), 0.0, s.dt, s.steps, ps) for tr in tracks[cfg[1]]]
        clock.reset()
        design, elapsed = bl.timed(d.design, ego, intr)
        if not np.isfinite(design.objective):
            raise bl.CheckFailed(f"N={cfg[0]} J={cfg[1]}: objective {design.objective}")
        floor = s.buffer - design.shortfall - 1e-5
        if design.planned_margin.min() < floor:
            raise bl.CheckFailed(f"N={cfg[0]} J={cfg[1]}: planned margin {design.planned_margin.min():.3e} m "
                                 f"below buffer - shortfall = {floor + 1e-5:.3e} m")
        return design, elapsed, clock.total

    default_threads = bl.default_blas_threads()
    one_thread = bl.set_blas_threads(default_threads)
    runs = [(c, False) for c in configs] + ([(c, True) for c in ONE_THREAD] if one_thread else [])
    times = {r: [] for r in runs}
    solves = {r: [] for r in runs}
    owns = {r: [] for r in runs}
    last = {}
    for rnd in range(args.warmup + args.rounds):
        for idx in rng.permutation(len(runs)):
            cfg, single = runs[idx]
            bl.set_blas_threads(1 if single else default_threads)
            try:
                last[cfg], elapsed, own = update(cfg)
            finally:
                bl.set_blas_threads(default_threads)
            if rnd >= args.warmup:
                times[(cfg, single)].append(elapsed)
                solves[(cfg, single)].append(last[cfg].solve_time)
                owns[(cfg, single)].append(own)
    times1 = {c: times.pop((c, True)) for c in ONE_THREAD if (c, True) in times}
    solves1 = {c: solves.pop((c, True)) for c in ONE_THREAD if (c, True) in solves}
    times = {c: v for (c, _), v in times.items()}
    solves = {c: v for (c, _), v in solves.items()}
    owns = {c: v for (c, single), v in owns.items() if not single}
    bl.check(True, f"all {len(runs) * (args.warmup + args.rounds)} designs finite, planned margins >= "
                   f"buffer - shortfall")

    med = {c: bl.stats_ms(v)[0] for c, v in times.items()}
    print()
    print(f"{'N':>4} {'dt s':>7} {'J':>3} {'rows':>5} {'median ms':>10} {'p90 ms':>8} {'build s':>8} "
          f"{'solve ms':>9} {'clarabel ms':>11} {'x floor':>7} {'shortfall m':>12} {'objective':>10}")
    for cfg in configs:
        n, j = cfg
        d, des = designers[cfg], last[cfg]
        rows = d.settings.rows_per_step * n * j
        m, p90 = bl.stats_ms(times[cfg])
        print(f"{n:>4} {d.settings.dt:>7.4f} {j:>3} {rows:>5} {m:>10.2f} {p90:>8.2f} {builds[cfg]:>8.2f} "
              f"{bl.stats_ms(solves[cfg])[0]:>9.2f} {bl.stats_ms(owns[cfg])[0]:>11.2f} "
              f"{m / bl.stats_ms(owns[cfg])[0]:>7.2f} {des.shortfall:>12.2e} {des.objective:>10.4f}")
    print(f"(rows = separation rows = constraint phases x N x J; 'solve ms' = median of Design.solve_time, the "
          f"program's assembled numbers + Clarabel, inside the update time; 'clarabel ms' = Clarabel's own "
          f"solve alone; 'x floor' = update median / clarabel median; shortfall > 0: no design meets "
          f"every row, the exact-penalty slack is active; {args.rounds} rounds, interleaved)")

    print()
    print("growth (medians): fitted power law time ~ x^slope (least squares on log-log), and per step:")
    for label, seq, axis in (("N (J = 1)", [(n, 1) for n in STEPS], 0), ("J (N = 20)", [(20, j) for j in INTRUDERS], 1)):
        x = np.array([c[axis] for c in seq], dtype=float)
        y = np.array([med[c] for c in seq])
        slope, _ = np.polyfit(np.log(x), np.log(y), 1)
        steps = "; ".join(f"{a[axis]}->{b[axis]}: {med[b] / med[a]:.2f}x" for a, b in zip(seq, seq[1:]))
        print(f"  {label:<11} slope {slope:.2f}   ({steps})")
    if times1:
        print()
        print(f"numpy's/scipy's OpenBLAS at 1 thread instead of {default_threads} (interleaved with the runs above):")
        for c, v in times1.items():
            print(f"  N = {c[0]:>2}, J = {c[1]}: {bl.fmt(v)}, solve median {bl.stats_ms(solves1[c])[0]:.2f} ms; "
                  f"{med[c] / bl.stats_ms(v)[0]:.2f}x the default's speed")
    else:
        print("(OpenBLAS thread control not found: no 1-thread runs)")
    for cfg, limit in TARGETS.items():
        m, p90 = bl.stats_ms(times[cfg])
        own = bl.stats_ms(owns[cfg])[0]
        bl.target(m <= limit, f"N = {cfg[0]}, {cfg[1]} intruders: median {m:.2f} ms <= {limit:.0f} ms (p90 {p90:.2f} ms)")
        bl.target(m <= FLOOR_RATIO * own, f"N = {cfg[0]}, {cfg[1]} intruders: update {m:.2f} ms <= {FLOOR_RATIO} x "
                                          f"Clarabel's own {own:.2f} ms (ratio {m / own:.2f})")


if __name__ == "__main__":
    bl.main_guard(main)
