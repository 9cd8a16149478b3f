#!/usr/bin/env python
"""(e) Which solver for the assembled SOC program: measured on the programs the avoider solves.

Instances: every shipped scenario (config/scenarios/*.yaml, infeasible.yaml among them) is flown
in closed loop (`reach_ca.core.sim.closed_loop.fly`), and every solve of the assembled program is
recorded as Clarabel's data after the numbers are written: q, A (its CSC values on the program's
fixed pattern), b and the cones. So the set holds the feasible updates, the near-infeasible ones
of the tight encounters and the infeasible ones (shortfall > 0) of infeasible.yaml.

Solvers, each on the same data (interleaved instance by instance, in a shuffled order, `--repeats`
times over the whole set):
  clarabel   as the avoider runs it: the program's own solver object (built once on the pattern,
             data updated in place, iterative refinement off)
  qoco       QOCO (interior point for small SOCPs), built once per pattern, vectors and matrix
             values updated per instance (equality rows = Clarabel's zero cone)
  clarabel-fresh  Clarabel set up anew on every instance (same settings): its equilibration is
             computed from the instance's own numbers, not from the pattern's placeholder zeros
  ecos       ECOS, set up per instance (its Python interface has no data update)
  scs        SCS at eps 1e-9, per instance, on --scs instances, at most 3 s each (reference only)
  generated  the solver generated for the program's structure (core.design.solver_generated:
             qocogen's C, compiled here, long cones split exactly), as the avoider runs it with
             `solver: generated`: Clarabel's data mapped onto its pattern, one C call. Built (or
             loaded from the cache) for every pattern before the timing, build times printed;
             left out with --no-generated or where qocogen or a compiler is missing
Reference: Clarabel at tight tolerances (1e-10, iterative refinement on), built per instance.

Per solver: median and p99 of the wall time of (data update +) solve, iterations, failures (a
status other than solved / almost solved, or an exception), the largest objective difference
from the reference (relative to max(1, |reference|)) and the classification: feasible with zero
worst shortfall t (t <= 1e-6 m) or shortfall, compared with the reference's on every instance.
Decision rule (printed): a solver replaces Clarabel only if it is faster on the median AND the
p99 AND classifies every instance as the reference does.

Speed-up: the ratio of Clarabel's median (and p99) to each solver's, measured interleaved.

Run: .venv/bin/python bench/bench_solvers.py [--repeats 3] [--scs 40] [--duration S]
     [--scenarios head_on realistic_head_on] [--no-generated]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import benchlib as bl

import numpy as np
import scipy.sparse as sp

import clarabel

from reach_ca import load_scenario
from reach_ca.core.design import program as program_mod
from reach_ca.core.design import solver_generated as gen
from reach_ca.core.sim.closed_loop import FlightSettings, avoider_for, fly

SHORT = 1e-6            # m: worst shortfall above this is "shortfall"
SCENARIOS = sorted((bl.ROOT / "config" / "scenarios").glob("*.yaml"))


class Pattern:
    """One assembled program's fixed structure: CSC pattern, cone sizes, index of t in x."""

    def __init__(self, impl):
        self.impl = impl
        self.shape, self.indices, self.indptr = impl.A.shape, impl.A.indices.copy(), impl.A.indptr.copy()
        self.cones = list(impl.cones)
        self.t = impl.layout.t
        kinds = [type(c).__name__ for c in self.cones]
        dims = [_dim(c) for c in self.cones]
        self.zero = sum(d for k, d in zip(kinds, dims) if k.startswith("Zero"))
        self.nonneg = sum(d for k, d in zip(kinds, dims) if k.startswith("Nonneg"))
        self.soc = [d for k, d in zip(kinds, dims) if k.startswith("SecondOrder")]
        # where the zero-cone rows' and the conic rows' entries sit in A.data (numbering trick)
        number = sp.csc_matrix((np.arange(1.0, len(self.indices) + 1), self.indices, self.indptr), shape=self.shape)
        self.eq_pos = number[:self.zero].tocsc().data.astype(int) - 1
        self.cone_pos = number[self.zero:].tocsc().data.astype(int) - 1
        self.qoco = None
        self.generated = None

    def matrix(self, data) -> sp.csc_matrix:
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)


def _dim(cone) -> int:
    return int(str(cone).split("(")[-1].rstrip(")"))


def collect(duration: float | None, scenarios=SCENARIOS) -> list[tuple]:
    """Fly every scenario given; (scenario name, Pattern, q, A data, b) per solve."""
    patterns, out = {}, []
    solve = program_mod._SocClarabel.solve
    current = {"name": ""}

    def recording(self, *args, **kwargs):
        try:
            return solve(self, *args, **kwargs)
        finally:
            pat = patterns.setdefault(id(self), Pattern(self))
            out.append((current["name"], pat, self.q.copy(), self.A.data.copy(), self.b.copy()))

    program_mod._SocClarabel.solve = recording
    try:
        for path in scenarios:
            sc = load_scenario(path)
            current["name"] = sc.name
            fly(sc, FlightSettings(duration=duration), avoider_for(sc))
    finally:
        program_mod._SocClarabel.solve = solve
    return out


def _trusted(status: str) -> bool:
    return status in ("Solved", "AlmostSolved", "QOCO_SOLVED", "QOCO_SOLVED_INACCURATE", "optimal", "solved",
                      "Optimal solution found", "Close to optimal solution found")


def run_clarabel(pat, q, a, b):
    solver = pat.impl.solver
    solver.update(q=q, A=a, b=b)
    r = solver.solve()
    return str(r.status), np.asarray(r.x), float(r.obj_val), int(r.iterations)


def run_clarabel_fresh(pat, q, a, b):
    r = clarabel.DefaultSolver(pat.impl.P, q, pat.matrix(a), b, pat.cones, pat.impl.settings).solve()
    return str(r.status), np.asarray(r.x), float(r.obj_val), int(r.iterations)


def run_reference(pat, q, a, b):
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.presolve_enable = False
    for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
        setattr(s, name, 1e-10)
    s.max_iter = 400
    r = clarabel.DefaultSolver(pat.impl.P, q, pat.matrix(a), b, pat.cones, s).solve()
    return str(r.status), np.asarray(r.x), float(r.obj_val), int(r.iterations)


def run_qoco(pat, q, a, b):
    import qoco

    if pat.qoco is None:
        pat.qoco = qoco.QOCO()
        full = pat.matrix(a)
        pat.qoco.setup(pat.shape[1], pat.shape[0] - pat.zero, pat.zero, None, q, full[:pat.zero].tocsc(),
                       b[:pat.zero], full[pat.zero:].tocsc(), b[pat.zero:], pat.nonneg, len(pat.soc),
                       np.array(pat.soc), verbose=0)
    solver = pat.qoco
    solver.update_vector_data(c=q, b=b[:pat.zero], h=b[pat.zero:])
    solver.update_matrix_data(A=a[pat.eq_pos], G=a[pat.cone_pos])
    r = solver.solve()
    return str(r.status), np.asarray(r.x), float(r.obj), int(r.iters)


def run_ecos(pat, q, a, b):
    import ecos

    full = pat.matrix(a)
    r = ecos.solve(q, full[pat.zero:].tocsc(), b[pat.zero:], {"l": pat.nonneg, "q": pat.soc},
                   full[:pat.zero].tocsc(), b[:pat.zero], verbose=False)
    return str(r["info"]["infostring"]), np.asarray(r["x"]), float(r["info"]["pcost"]), int(r["info"]["iter"])


def run_scs(pat, q, a, b):
    import scs

    data = {"A": pat.matrix(a), "b": b, "c": q}
    cone = {"z": pat.zero, "l": pat.nonneg, "q": pat.soc}
    solver = scs.SCS(data, cone, eps_abs=1e-9, eps_rel=1e-9, verbose=False, max_iters=200_000, time_limit_secs=3.0)
    r = solver.solve()
    return str(r["info"]["status"]), np.asarray(r["x"]), float(r["info"]["pobj"]), int(r["info"]["iter"])


def run_generated(pat, q, a, b):
    status, x, _, its = pat.generated.solve(q, a, b)
    return status, x, float(q @ x), its


def prepare_generated(inst) -> None:
    """Build (or load from the cache) the generated solver of every pattern, outside the timing."""
    for rec in inst:
        pat = rec[1]
        if pat.generated is None:
            structure = gen.Structure.of(pat.impl.A, pat.cones)
            t0 = time.perf_counter()
            pat.generated = gen.load(structure)
            how = "loaded from the cache"
            if pat.generated is None:
                pat.generated, how = gen.build(structure, *rec[2:]), "generated and compiled"
            print(f"generated solver {structure.key} ({pat.shape[0]} rows, {pat.shape[1]} columns): {how} in "
                  f"{time.perf_counter() - t0:.1f} s")


SOLVERS = {"clarabel": run_clarabel, "clarabel-fresh": run_clarabel_fresh, "qoco": run_qoco, "ecos": run_ecos,
           "scs": run_scs}


def available(generated: bool) -> dict:
    out = {"clarabel": run_clarabel, "clarabel-fresh": run_clarabel_fresh}
    why = gen.generator_available() if generated else "--no-generated"
    if why is None:
        out["generated"] = run_generated
    else:
        print(f"generated: left out ({why})")
    for name in ("qoco", "ecos", "scs"):
        try:
            __import__(name)
            out[name] = SOLVERS[name]
        except ImportError:
            print(f"{name}: not installed (pip install -e '.[bench]'), left out")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scs", type=int, default=12, help="instances SCS is run on (evenly spread)")
    ap.add_argument("--duration", type=float, default=None, help="s per flight (default: each scenario's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenarios", nargs="*", default=None, help="scenario names (default: every shipped one)")
    ap.add_argument("--no-generated", action="store_true", help="leave the generated solver out")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    print("bench_solvers: the assembled SOC program under several solvers, on recorded closed-loop instances")
    print("env:", bl.environment())
    t0 = time.perf_counter()
    paths = SCENARIOS if not args.scenarios else [bl.ROOT / "config" / "scenarios" / f"{n}.yaml" for n in args.scenarios]
    inst = collect(args.duration, paths)
    by_name = defaultdict(int)
    for rec in inst:
        by_name[rec[0]] += 1
    print(f"{len(inst)} instances from {len(paths)} scenarios in {time.perf_counter() - t0:.1f} s: {dict(by_name)}")
    solvers = available(not args.no_generated)
    if args.scs <= 0:
        solvers.pop("scs", None)          # --scs 0: no instance for it, no row
    if "generated" in solvers:
        prepare_generated(inst)
    scs_set = set(np.linspace(0, len(inst) - 1, min(args.scs, len(inst))).astype(int).tolist())

    ref = [run_reference(*rec[1:]) for rec in inst]
    bad_ref = [i for i, r in enumerate(ref) if not _trusted(r[0])]
    bl.check(not bad_ref, f"tight-tolerance Clarabel reference solved every instance ({len(inst)})")
    ref_short = np.array([r[1][rec[1].t] > SHORT for r, rec in zip(ref, inst)])
    print(f"reference classification: {int((~ref_short).sum())} feasible (t = 0), {int(ref_short.sum())} with shortfall")

    times, iters, fails, diff, misclass = (defaultdict(list), defaultdict(list), defaultdict(int),
                                           defaultdict(float), defaultdict(int))
    for rep in range(args.repeats):
        for i in rng.permutation(len(inst)):
            _, pat, q, a, b = inst[i]
            names = [n for n in solvers if n != "scs" or (i in scs_set and rep == 0)]
            for name in rng.permutation(names):
                t1 = time.perf_counter()
                try:
                    status, x, obj, its = solvers[name](pat, q, a, b)
                except Exception:  # noqa: BLE001 - a solver error is a failure to count
                    status, x, obj, its = "error", None, np.nan, 0
                times[name].append(time.perf_counter() - t1)
                if rep:
                    continue
                iters[name].append(its)
                if not _trusted(status) or x is None or not np.all(np.isfinite(x)):
                    fails[name] += 1
                    continue
                ref_obj = -ref[i][2]
                diff[name] = max(diff[name], abs(-obj - ref_obj) / max(1.0, abs(ref_obj)))
                misclass[name] += int((x[pat.t] > SHORT) != ref_short[i])

    print()
    print(f"{'solver':<15} {'median ms':>10} {'p99 ms':>9} {'iters med':>9} {'fails':>6} {'max rel obj diff':>17} "
          f"{'misclassified':>14} {'speed-up med':>12} {'p99':>6}  (n solves)")
    med, p99 = {}, {}
    for name in solvers:
        arr = np.asarray(times[name]) * 1e3
        med[name], p99[name] = float(np.median(arr)), float(np.percentile(arr, 99))
    for name in solvers:
        print(f"{name:<15} {med[name]:10.3f} {p99[name]:9.3f} {np.median(iters[name]):9.0f} {fails[name]:6d} "
              f"{diff[name]:17.2e} {misclass[name]:14d} {med['clarabel'] / med[name]:11.2f}x "
              f"{p99['clarabel'] / p99[name]:5.2f}x  ({len(times[name])})")
    print("(objective difference against Clarabel at tolerances 1e-10 with iterative refinement; "
          "qoco/clarabel times include the data update, ecos/scs their whole set-up)")
    winners = [n for n in solvers if n not in ("clarabel", "clarabel-fresh", "scs") and med[n] < med["clarabel"]
               and p99[n] < p99["clarabel"] and misclass[n] == 0 and fails[n] == 0]
    if winners:
        print(f"DECISION: {', '.join(winners)} faster than Clarabel on median and p99 with the same classification")
    else:
        print("DECISION: Clarabel stays: no other solver is faster on the median AND the p99 with the same "
              "classification on every instance and no failure")
    if "generated" in solvers:
        g = "generated"
        met = min(med["clarabel"] / med[g], p99["clarabel"] / p99[g]) >= 3.0 and misclass[g] == 0 and fails[g] == 0
        print(f"TARGET generated >= 3x Clarabel on median and p99, same classification, no failure: "
              f"{'met' if met else 'missed'} ({med['clarabel'] / med[g]:.2f}x median, {p99['clarabel'] / p99[g]:.2f}x p99, "
              f"{misclass[g]} misclassified, {fails[g]} failures)")


if __name__ == "__main__":
    bl.main_guard(main)
