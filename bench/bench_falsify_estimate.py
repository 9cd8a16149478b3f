#!/usr/bin/env python
"""The cross-entropy importance-sampling estimate of `reach-ca falsify --method cem --estimate`
against plain Monte Carlo on the same budget, on synthetic rare events in the search's own 43
dimensions (no flights): how large its stages must be before it says more than plain Monte Carlo.

Events, each with nominal probability p = P(N(0,1) > 3.5) = 2.33e-4 under z ~ N(0, I_43):
  tail:    z_0 > 3.5                                  (one coordinate matters)
  oblique: (z_0 + z_1 + z_2 + z_3) / 2 > 3.5          (four do)
The estimator is the search's (methods.CrossEntropySearch with estimate=True: stages of
`population` points shift the proposal's mean to the likelihood-ratio weighted elites, then the
final stage estimates), on score = 3.5 - projection (event: score < 0). Each configuration runs
`--runs` times (seeds 0..R-1); plain Monte Carlo on the same budget is Binomial(N, p) (drawn with
the same seeds), with its Clopper-Pearson interval.

Printed per (event, budget N, stage size n): the mean of the estimates over the truth, their
relative RMSE, the 95 percent intervals' coverage, the final stage's effective sample size
(ESS / its points, median), the share of degenerate runs (no hit in the final stage), and the
efficiency against plain Monte Carlo (MC's MSE / IS's MSE: how many times the budget plain Monte
Carlo would need for the same error). Checks (asserted): with the largest stages the estimate is
unbiased (mean within 3 standard errors) and covers in at least 80 percent of runs. Target
(reported): at N = 5000 some stage size gives at least 10 times plain Monte Carlo's efficiency.

Run: .venv/bin/python bench/bench_falsify_estimate.py [--runs 20] [--budgets 1000 5000]
     [--populations 12 50 100 250 500]
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from scipy.stats import norm

import benchlib as bl
from reach_ca.campaign.falsify.methods import (
    CrossEntropySearch, MethodSettings, importance_estimate, monte_carlo_estimate,
)

DIM, LEVEL = 43, 3.5
EVENTS = {"tail": np.eye(DIM)[0], "oblique": np.r_[np.full(4, 0.5), np.zeros(DIM - 4)]}


def is_run(direction: np.ndarray, seed: int, budget: int, population: int) -> dict:
    """One estimate as the search takes it (the stages, then the final stage)."""
    cem = CrossEntropySearch(DIM, seed, MethodSettings(population=population), estimate=True, budget=budget)
    lw, hit, done = [], [], 0
    while done < budget:
        z = cem.ask(budget - done)
        score = LEVEL - z @ direction
        if cem.frozen:
            lw.append(cem.log_weights(z))
            hit.append(score < 0)
        cem.tell(z, score)
        done += len(z)
    lw = np.concatenate(lw) if lw else np.zeros(0)
    return importance_estimate(lw, np.concatenate(hit) if hit else np.zeros(0, bool))


def row(name: str, direction: np.ndarray, budget: int, population: int, runs: int, truth: float) -> dict:
    got = [is_run(direction, s, budget, population) for s in range(runs)]
    est = np.array([g["estimate"] or 0.0 for g in got])
    cover = np.mean([g["interval"] is not None and g["interval"][0] <= truth <= g["interval"][1] for g in got])
    ess = np.median([g.get("effective_sample_size", 0.0) / max(g["n"], 1) for g in got])
    mse = float(np.mean((est - truth) ** 2))
    mc_mse = truth * (1 - truth) / budget
    return {"event": name, "N": budget, "n": population, "mean/truth": est.mean() / truth,
            "se/truth": est.std(ddof=1) / math.sqrt(runs) / truth, "rel_rmse": math.sqrt(mse) / truth,
            "cover": cover, "ess": ess, "degenerate": np.mean([g["degenerate"] for g in got]),
            "final_n": int(np.median([g["n"] for g in got])), "efficiency": mc_mse / mse if mse > 0 else math.inf}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--budgets", type=int, nargs="+", default=[1000, 5000])
    ap.add_argument("--populations", type=int, nargs="+", default=[12, 50, 100, 250, 500])
    args = ap.parse_args()
    print(bl.environment())
    truth = float(norm.sf(LEVEL))
    print(f"events in {DIM} dimensions, p = {truth:.3e}; {args.runs} runs per configuration")
    for budget in args.budgets:
        rng = np.random.default_rng(budget)
        mc = rng.binomial(budget, truth, size=args.runs)
        upper = np.median([monte_carlo_estimate(int(h), budget)["interval"][1] for h in mc])
        print(f"\nN = {budget}: plain Monte Carlo: relative RMSE {math.sqrt((1 - truth) / (truth * budget)):.2f}, "
              f"{np.mean(mc == 0):.0%} of runs see no event, median 95% upper bound {upper:.2e} "
              f"({upper / truth:.1f} x p)")
        print(f"{'event':8} {'n':>4} {'final':>5} {'mean/p':>7} {'+-se':>6} {'rel RMSE':>8} {'cover':>5} "
              f"{'ESS/n':>6} {'degen':>5} {'eff. vs MC':>10}")
        for name, d in EVENTS.items():
            for pop in args.populations:
                if pop * 2 > budget:
                    continue
                r = row(name, d, budget, pop, args.runs, truth)
                print(f"{name:8} {pop:4d} {r['final_n']:5d} {r['mean/truth']:7.2f} {r['se/truth']:6.2f} "
                      f"{r['rel_rmse']:8.2f} {r['cover']:5.0%} {r['ess']:6.2f} {r['degenerate']:5.0%} "
                      f"{r['efficiency']:10.1f}", flush=True)
                if budget == max(args.budgets):
                    ROWS.append(r)
    top = max(p for p in args.populations if p * 2 <= max(args.budgets))
    for r in ROWS:
        if r["n"] == top:
            bl.check(abs(r["mean/truth"] - 1) < 3 * max(r["se/truth"], 1e-9),
                     f"{r['event']}, N = {r['N']}, n = {top}: unbiased (mean/p {r['mean/truth']:.2f} "
                     f"+- {r['se/truth']:.2f})")
            bl.check(r["cover"] >= 0.8, f"{r['event']}, N = {r['N']}, n = {top}: coverage {r['cover']:.0%} >= 80%")
    for name in EVENTS:
        best = max((r for r in ROWS if r["event"] == name), key=lambda r: r["efficiency"])
        bl.target(best["efficiency"] >= 10, f"{name}, N = {best['N']}: efficiency {best['efficiency']:.1f} x plain "
                                            f"Monte Carlo at stage size {best['n']} (target >= 10)")


ROWS: list = []

if __name__ == "__main__":
    bl.main_guard(main)
