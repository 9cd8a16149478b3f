#!/usr/bin/env python
"""(a) One receding-horizon update of the head_on scenario (N = 20, one intruder).

Ours: a ControlSetDesigner built once (its DPP program canonicalised once); per update a new
ego initial set and intruder track (centres shifted by a few mm, as a new odometry / track report
gives), and `designer.design(...)` re-solves with the new numbers. Timed: the wall time of
`designer.design(...)`, with directions='fixed' (the paper's nominal directions; the target) and,
separately, directions='refine' (the alternation of docs/math.md section 7).

Baseline: the paper's formulation of the same program -- the S-procedure LMI containment with a
multiplier lambda_k per step, the separation rows written densely over all of z (no position-
offset variables), built as a FRESH cvxpy problem on every update (constants, no Parameters) and
solved with Clarabel. Its numbers (nominal directions, affine support coefficients) come from
the same core routines, and its timed wall time includes computing them, like ours. It is built
in normalised control coordinates w = L^-1 (u - cbar), L L' = Mbar, as ours is: in raw physical
units Clarabel fails on it (docs/math.md section 6); the script shows that once, and what SCS returns
there, outside the timing.

Also timed, interleaved: ours (fixed) with the program re-solved through CVXPY (its DPP
Parameters) instead of assembled for Clarabel, and ours (fixed) with numpy's/scipy's OpenBLAS
held to one thread.

Correctness (asserted, exit 1 on failure): on every update the baseline's optimum equals ours
(objective to 1e-4 relative), the baseline's a stays in [0, 1], refine never ends below fixed and
the one-thread run gives the same optimum.
Targets (reported only): ours median <= 2.5 ms, >= 50x faster than the fresh-LMI baseline, and
<= 1.5x Clarabel's own solve time inside it (the solver's floor; medians of the same run).

Also, where qocogen and a C compiler are there (not with --no-generated): ours (fixed) with the
program's generated solver (`solver: generated`, core.design.solver_generated), built or loaded
from the cache before the timing; its optimum must equal Clarabel's (1e-6 relative) on every
update. Its targets: one update at most 2.5 ms at the torque level, 4 ms at the attitude level.

Run: .venv/bin/python bench/bench_update.py [--repeats 60] [--seed 0] [--no-raw] [--no-generated]
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections import Counter

import benchlib as bl

import numpy as np


import cvxpy as cp

from reach_ca import ControlSetDesigner, predict
from reach_ca.core.design.designer import support_along
from reach_ca.core.design.feedback import frame_disturbance
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.tubes.reach import affine_support

OBJ_RTOL = 1e-4
SCS_LIMIT = 15.0  # s: SCS's own time limit for the raw-units attempt (it ran ~1-50 s here)


# -- the baseline: the paper's program, fresh every update -------------------------------------

def baseline_numbers(designer: ControlSetDesigner, ego, intruders):
    """The same numbers ours pushes into its Parameters, from the core's public routines:
    nominal directions (F, N, J, 3), the ego's affine support coefficients along them and the
    intruders' nearest points. Returns (ells, mean (F, N, J, N, m) per physical q_i, spread
    (F, N, J, N), rhs b (F, N, J) for the physical-q form with cbar folded in as in ours)."""
    s, ubar = designer.settings, designer.ubar
    ells = designer.nominal_directions(ego, intruders)
    means, spreads, consts, nears = [], [], [], []
    for f, (g, ks) in enumerate(zip(designer.geometries, designer.row_ks)):
        aff = affine_support(g, ego, ubar.shape, ells[f] @ designer.C, ks)
        means.append(aff.mean)
        spreads.append(aff.spread)
        consts.append(aff.const)
        nears.append(np.stack([-support_along(t, -ells[f, :, j], g.phase, ks) for j, t in enumerate(intruders)],
                              axis=1))
    mean, spread, const, near = map(np.stack, (means, spreads, consts, nears))
    rhs = near - s.separation - s.buffer - const          # for: mean . q + spread . a - slack <= rhs
    return ells, mean, spread, rhs


def baseline_problem(designer: ControlSetDesigner, mean, spread, rhs, raw_units: bool = False):
    """The paper's Problem 3.3 with our objective, slack and constraint phases, as one fresh cvxpy
    problem: LMI containment (multiplier lambda_k), dense separation rows. Normalised
    coordinates z (u = cbar + L z) unless raw_units (then the variable is q in N and N m)."""
    s, ubar = designer.settings, designer.ubar
    f_count, steps, j_count, _, m = mean.shape
    L = designer.L
    x = cp.Variable((steps, m), name="q" if raw_units else "z")
    a = cp.Variable(steps, name="a")
    lam = cp.Variable(steps, nonneg=True, name="lambda")
    slack = cp.Variable((f_count * steps, j_count), nonneg=True, name="slack")
    worst = cp.Variable(nonneg=True, name="shortfall")
    xvec = cp.vec(x, order="C")
    cons = [a >= 0, a <= 1, slack <= worst]
    for f in range(f_count):
        for j in range(j_count):
            if raw_units:
                dense = mean[f, :, j].reshape(steps, steps * m)          # coefficients of q
                b = rhs[f, :, j]
            else:
                dense = (mean[f, :, j] @ L).reshape(steps, steps * m)    # coefficients of z
                b = rhs[f, :, j] - mean[f, :, j].reshape(steps, -1) @ np.tile(ubar.center, steps)
            cons.append(dense @ xvec + spread[f, :, j] @ a - slack[f * steps:(f + 1) * steps, j] <= b)
    # E(q_k, a_k^2 Mbar) in E(cbar, Mbar) as the paper's S-procedure LMI (in normalised
    # coordinates Mbar = I and q_k - cbar = z_k); a_k >= 0 kept explicitly (docs/math.md section 6).
    eye = np.eye(m)
    half = L if raw_units else eye                       # Mbar^(1/2): diagonal Mbar, so Cholesky = sqrt
    shape = ubar.shape if raw_units else eye
    for k in range(steps):
        dk = cp.reshape(x[k] - (ubar.center if raw_units else 0.0), (m, 1), order="C")
        block = cp.bmat([
            [cp.reshape(1 - lam[k], (1, 1), order="C"), np.zeros((1, m)), dk.T],
            [np.zeros((m, 1)), lam[k] * eye, a[k] * half],
            [dk, a[k] * half, shape],
        ])
        cons.append(0.5 * (block + block.T) >> 0)
    if raw_units:
        w = np.diag(1.0 / np.sqrt(np.diag(ubar.shape)))
        smooth = cp.norm((x[1:] - x[:-1]) @ w, "fro")
    else:
        smooth = cp.norm(x[1:] - x[:-1], "fro")
    objective = (np.asarray(s.mu) @ a / steps - s.smoothness * smooth
                 - s.penalty * (worst + cp.sum(slack) / (f_count * steps * j_count)))
    return cp.Problem(cp.Maximize(objective), cons), x, a


def baseline_update(designer, ego, intruders):
    """One full baseline update; returns (objective, a, timings dict)."""
    t0 = time.perf_counter()
    _, mean, spread, rhs = baseline_numbers(designer, ego, intruders)
    t1 = time.perf_counter()
    prob, _, a = baseline_problem(designer, mean, spread, rhs)
    t2 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # 'may be inaccurate': counted via the status
        prob.solve(solver=cp.CLARABEL)
    t3 = time.perf_counter()
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise bl.CheckFailed(f"baseline (normalised LMI, Clarabel) returned status {prob.status}")
    return float(prob.value), np.asarray(a.value), {
        "total": t3 - t0, "numbers": t1 - t0, "construct": t2 - t1, "solve": t3 - t2,
        "clarabel": float(prob.solver_stats.solve_time or np.nan), "status": prob.status}


def raw_units_attempt(designer, ego, intruders, reference: float) -> None:
    """Once, untimed for the ratio: the baseline in raw physical units."""
    _, mean, spread, rhs = baseline_numbers(designer, ego, intruders)
    prob, _, _ = baseline_problem(designer, mean, spread, rhs, raw_units=True)
    for solver, opts in ((cp.CLARABEL, {}), (cp.SCS, {"time_limit_secs": SCS_LIMIT})):
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=solver, **opts)
            val = prob.value
            rel = abs(val - reference) / max(1.0, abs(reference)) if val is not None and np.isfinite(val) else np.nan
            print(f"  raw units, {solver}: status {prob.status}, objective {val}, "
                  f"{time.perf_counter() - t0:.2f} s; relative difference from the normalised optimum {rel:.2e}"
                  + ("  <- NOT the optimum (unusable)" if not rel <= OBJ_RTOL else ""))
        except cp.error.SolverError as exc:
            print(f"  raw units, {solver}: FAILED after {time.perf_counter() - t0:.2f} s "
                  f"({str(exc).splitlines()[0][:100]})")


# -- the whole plan, calm and with the disturbance ----------------------------------------------

def plan_ratio(sc, w, repeats: int, rng) -> None:
    """The avoider's whole update (design, tube check, alerts: RecedingHorizonAvoider.plan) of the
    scenario flown forward at its speed, calm and with W (the disturbed designer's) and the
    feedback, interleaved; prints the medians and their ratio (reported beside the design's;
    target <= 1.3x). Only plans that designed are timed: a plan refused before its design would
    time nothing, so the bench stops if either variant designs none."""
    from dataclasses import replace

    from reach_ca.core.sim.closed_loop import avoider_for
    from reach_ca.core.tubes.tracks import EgoEstimate

    avs = {"calm": avoider_for(sc, measure_model=False), "W+K": avoider_for(sc, measure_model=False)}
    avs["calm"].set_disturbance(Disturbance.none())
    avs["W+K"].set_disturbance(w)
    times = {k: [] for k in avs}
    speed = sc.ego.state[3:6]
    for i in range(repeats + 3):
        t = 0.1 * i
        x = sc.ego.state.copy()
        x[0:3] += speed * t + rng.normal(0.0, 0.005, 3)
        est = EgoEstimate(t, x, sc.ego.covariance, sc.ego.yaw)
        for k in (list(avs) if i % 2 else list(avs)[::-1]):
            av = avs[k]
            av.update_ego(est)
            for tr in sc.tracks:
                av.update_track(replace(tr, stamp=t, position=tr.position + tr.velocity * t))
            plan, dt_s = bl.timed(av.plan, t)
            if i >= 3 and plan.design is not None:
                times[k].append(dt_s)
    for k, v in times.items():
        bl.check(len(v) > 0, f"whole update ({k}): {len(v)} of {repeats} plans designed (timed)")
    med = {k: bl.stats_ms(v)[0] for k, v in times.items()}
    paired = np.median(np.asarray(times["W+K"]) / np.asarray(times["calm"]))
    print(f"whole avoider update (plan: design, tube check, alerts), {repeats} updates interleaved: calm "
          f"{bl.fmt(times['calm'])}; with W and K {bl.fmt(times['W+K'])}")
    print(f"RATIO whole update with disturbance and feedback / calm: {med['W+K'] / med['calm']:.2f}x (ratio of "
          f"medians), {paired:.2f}x (median of per-update ratios)")
    bl.target(med["W+K"] / med["calm"] <= 1.3, f"the whole update with W and K {med['W+K'] / med['calm']:.2f}x the "
                                               "calm one (<= 1.3x)")


# -- the run -------------------------------------------------------------------------------------

def disturbed_designer(sc, model, base):
    """The fixed-direction designer with W and the ancillary feedback, and the W it carries.

    The vehicle file's W, or 0.6/0.6/0.4 m/s^2 for a calm vehicle; where the feedback needs all of
    the control bound for that W (beta >= 1, refused by the designer), the bound halves until it
    fits, and the bench says so: the cost measured is the term's, whatever its size.
    """
    w = sc.vehicle.disturbance if not sc.vehicle.disturbance.is_zero else Disturbance.from_bound([0.6, 0.6, 0.4])
    designer = ControlSetDesigner(model, sc.control_bound, bl.with_settings(base, directions="fixed"))
    for _ in range(6):
        try:
            designer.use_disturbance(frame_disturbance(model, sc.control_bound.shape, w, sc.yaw, base.feedback))
            return designer, w
        except InvalidInput as err:
            print(f"disturbed variant: {err}; halving W's bound")
            w = Disturbance(w.center / 2.0, w.shape / 4.0, w.quantile)
    raise SystemExit("disturbed variant: no W down to 1/64 of the bound leaves input to design")


def build_designers(sc, model, base, no_generated: bool):
    """The designers timed side by side (fixed, refine, through CVXPY, with W and K, and the
    generated solver where it is available), each program built once; returns them and the W of
    the disturbed one."""
    t0 = time.perf_counter()
    ours = {mode: ControlSetDesigner(model, sc.control_bound, bl.with_settings(base, directions=mode))
            for mode in ("fixed", "refine")}
    ours["cvxpy"] = ControlSetDesigner(model, sc.control_bound, bl.with_settings(base, directions="fixed",
                                                                                backend="cvxpy"))
    # The same update with the disturbance W (the vehicle file's, or 0.6/0.6/0.4 m/s^2 for a
    # calm vehicle) and the ancillary feedback: its term in every row, the tightened containment.
    ours["disturbed"], w = disturbed_designer(sc, model, base)
    print(f"disturbed variant: W bound {np.round(w.semi_axes, 3).tolist()} m/s^2 (semi-axes), feedback "
          f"{'on' if ours['disturbed'].disturbance.feedback else 'off'}, largest tightening beta "
          f"{ours['disturbed'].beta.max():.3f}")
    from reach_ca.core.design import solver_generated as gen
    why = "--no-generated" if no_generated else gen.generator_available()
    if why is None:
        ours["generated"] = ControlSetDesigner(model, sc.control_bound, bl.with_settings(base, directions="fixed",
                                                                                        solver="generated"))
        impl = ours["generated"].program(1)._impl
        t1 = time.perf_counter()
        impl.dispatch.wait = True
        impl.dispatch.ready(impl.q, impl.A.data, impl.b)
        print(f"generated solver ready (built or loaded from {gen.cache_root()}): {time.perf_counter() - t1:.1f} s")
    else:
        print(f"generated solver left out: {why}")
    for d in ours.values():
        d.program(1)
    print(f"designers built once (all programs): {time.perf_counter() - t0:.2f} s (not in the update times)")
    return ours, w


def check_update(rep: int, res: dict) -> float:
    """Every variant's optimum against ours (fixed) on one update; raises bl.CheckFailed on a
    mismatch, returns the baseline's relative objective difference."""
    fixed, refine = res["ours fixed"], res["ours refine"]
    if abs(res["ours cvxpy"].objective - fixed.objective) > 1e-6 * max(1.0, abs(fixed.objective)):
        raise bl.CheckFailed(f"update {rep}: CVXPY-backed objective {res['ours cvxpy'].objective} != {fixed.objective}")
    got = res.get("ours generated")
    if got is not None and abs(got.objective - fixed.objective) > 1e-6 * max(1.0, abs(fixed.objective)):
        raise bl.CheckFailed(f"update {rep}: generated solver's objective {got.objective} != {fixed.objective}")
    one_thread = res.get("ours fixed 1T")
    if one_thread is not None and abs(one_thread.objective - fixed.objective) > 1e-7 * max(1.0, abs(fixed.objective)):
        raise bl.CheckFailed(f"update {rep}: 1-thread objective {res['ours fixed 1T'].objective} != {fixed.objective}")
    obj_b, a_b, tb = res["baseline"]
    rel = abs(obj_b - fixed.objective) / max(1.0, abs(fixed.objective))
    if not rel <= OBJ_RTOL:
        raise bl.CheckFailed(f"update {rep}: baseline optimum {obj_b:.8f} != ours {fixed.objective:.8f} "
                             f"(relative {rel:.2e} > {OBJ_RTOL})")
    if np.any(a_b < -1e-6) or np.any(a_b > 1 + 1e-6):
        raise bl.CheckFailed(f"update {rep}: baseline a outside [0, 1]: {a_b.min():.3g}..{a_b.max():.3g}")
    if not refine.objective >= fixed.objective - 1e-6 * max(1.0, abs(fixed.objective)):
        raise bl.CheckFailed(f"update {rep}: refine objective {refine.objective} below fixed {fixed.objective}")
    return rel


def print_targets(sc, ours: dict, times: dict, floor: float) -> None:
    """The ratios side by side and the targets (floor: Clarabel's own solve, median ms)."""
    med = {k: bl.stats_ms(v)[0] for k, v in times.items()}
    paired = np.median(np.asarray(times["baseline"]) / np.asarray(times["ours fixed"]))
    ratio = med["baseline"] / med["ours fixed"]
    print(f"RATIO baseline/ours (fixed): {ratio:.1f}x (ratio of medians), {paired:.1f}x (median of per-update ratios)")
    cost = med["ours disturbed"] / med["ours fixed"]
    paired_w = np.median(np.asarray(times["ours disturbed"]) / np.asarray(times["ours fixed"]))
    print(f"RATIO ours with disturbance and feedback / ours calm (fixed): {cost:.2f}x (ratio of medians), "
          f"{paired_w:.2f}x (median of per-update ratios)")
    bl.target(cost <= 1.3, f"the update with disturbance and feedback {cost:.2f}x the calm one (<= 1.3x)")
    print(f"RATIO baseline/ours (refine): {med['baseline'] / med['ours refine']:.2f}x "
          f"(refine runs up to {ours['refine'].settings.refine_iterations} extra solves; no target)")
    # The torque level's targets are the solver floor's; a setpoint level's (N = 25 on the
    # realistic vehicle) those it was built to: 10 ms and 20x.
    limit, times_faster = (2.5, 50.0) if sc.level == "torque" else (10.0, 20.0)
    bl.target(med["ours fixed"] <= limit, f"ours (fixed) median {med['ours fixed']:.2f} ms <= {limit:g} ms")
    bl.target(ratio >= times_faster, f"ours (fixed) {ratio:.1f}x faster than the fresh-LMI baseline "
                                     f"(>= {times_faster:g}x)")
    bl.target(med["ours fixed"] <= 1.5 * floor, f"ours (fixed) median {med['ours fixed']:.2f} ms <= 1.5 x Clarabel's "
                                                f"own {floor:.2f} ms (ratio {med['ours fixed'] / floor:.2f})")

    if "ours generated" in med:
        limit_g = 2.5 if sc.level == "torque" else 4.0
        bl.target(med["ours generated"] <= limit_g, f"ours (generated solver) median {med['ours generated']:.2f} ms "
                                                    f"<= {limit_g:g} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-raw", action="store_true", help="skip the raw-units baseline attempt")
    ap.add_argument("--no-generated", action="store_true", help="leave the generated solver out")
    ap.add_argument("--scenario", default=None, metavar="FILE",
                    help="scenario file (default config/scenarios/head_on.yaml, the torque level; e.g. "
                         "config/scenarios/realistic_head_on.yaml for the attitude level, N = 25)")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    from reach_ca import load_scenario

    sc = bl.load_head_on() if args.scenario is None else load_scenario(args.scenario)
    print(f"bench_update: one receding-horizon update, {sc.name} ({sc.level} level), one intruder")
    print("env:", bl.environment())
    model = sc.model  # one model object: the grid-geometry cache is keyed by it
    base = sc.settings
    ps = sc.prediction_settings()
    print(f"N = {base.steps}, dt = {base.dt} s, constraint phases = {base.rows_per_step}, "
          f"nodes = {base.nodes}, containment (ours) = {base.containment}")
    clock = bl.SolverClock().install()     # Clarabel's own time inside each assembled program
    ours, w = build_designers(sc, model, base, args.no_generated)

    def make_update():
        ego = bl.perturbed_ego(sc.ego_initial, rng)
        intr = [predict(bl.perturbed_track(tr, rng), 0.0, base.dt, base.steps, ps) for tr in sc.design_tracks]
        return ego, intr

    blas_default = bl.default_blas_threads()
    times = {"ours fixed": [], "ours refine": [], "ours cvxpy": [], "ours disturbed": [], "baseline": []}
    if bl.set_blas_threads(blas_default):
        times["ours fixed 1T"] = []   # numpy's/scipy's OpenBLAS held to one thread
    if "generated" in ours:
        times["ours generated"] = []
    gen_solve = []
    parts = {k: [] for k in ("numbers", "construct", "solve", "clarabel")}
    ours_solve, cvxpy_solve, clarabel_own, gains, worst_rel, worst_a = [], [], [], [], 0.0, 0.0
    statuses = Counter()
    refine_solves = []
    variants = list(times)
    for rep in range(args.warmup + args.repeats):
        ego, intr = make_update()
        res = {}
        for idx in rng.permutation(len(variants)):
            name = variants[idx]
            if name == "baseline":
                res[name] = baseline_update(ours["fixed"], ego, intr)
                dt_s = res[name][2]["total"]
            elif name == "ours fixed 1T":
                bl.set_blas_threads(1)
                try:
                    res[name], dt_s = bl.timed(ours["fixed"].design, ego, intr)
                finally:
                    bl.set_blas_threads(blas_default)
            else:
                clock.reset()
                res[name], dt_s = bl.timed(ours[name.split()[1]].design, ego, intr)
                if name == "ours fixed" and rep >= args.warmup:
                    clarabel_own.append(clock.total)
            if rep >= args.warmup:
                times[name].append(dt_s)
        fixed, refine = res["ours fixed"], res["ours refine"]
        rel = check_update(rep, res)
        if "ours generated" in res and rep >= args.warmup:
            gen_solve.append(res["ours generated"].solve_time)
        obj_b, a_b, tb = res["baseline"]
        worst_rel = max(worst_rel, rel)
        statuses[tb["status"]] += 1
        worst_a = max(worst_a, float(np.max(np.abs(a_b - fixed.controls.a))))
        if rep >= args.warmup:
            for k in parts:
                parts[k].append(tb[k])
            ours_solve.append(fixed.solve_time)
            cvxpy_solve.append(res["ours cvxpy"].solve_time)
            gains.append(refine.refinement_gain)
            refine_solves.append(refine.solutions)

    n = args.repeats
    bl.check(True, f"baseline optimum == ours on all {args.warmup + n} updates: worst relative objective "
                   f"difference {worst_rel:.2e} (<= {OBJ_RTOL}); worst |a_baseline - a_ours| {worst_a:.2e}; "
                   f"baseline Clarabel statuses {dict(statuses)}")
    print(f"last update: objective {fixed.objective:.6f} (fixed), {refine.objective:.6f} (refine, "
          f"median gain {np.median(gains):+.2e}, median {np.median(refine_solves):.0f} solves); "
          f"shortfall {fixed.shortfall:.2e} m")
    print()
    print("wall time of one update (interleaved, shuffled order per update):")
    for name in variants:
        label = name.replace("1T", f"(1 BLAS thread, not {blas_default})").replace(
            "ours cvxpy", "ours fixed, through CVXPY").replace("ours disturbed", "ours fixed, with W and K")
        print(f"  {label:<34} {bl.fmt(times[name])}")
    print("  baseline parts: " + ", ".join(f"{k} {bl.stats_ms(v)[0]:.2f}" for k, v in parts.items())
          + " ms (medians; 'solve' = cvxpy canonicalisation + Clarabel, 'clarabel' = solver's own time)")
    print(f"  ours fixed, program solve (numbers written into the assembled matrices + Clarabel): median "
          f"{bl.stats_ms(ours_solve)[0]:.2f} ms; through CVXPY (parameter update + Clarabel + unpacking): "
          f"{bl.stats_ms(cvxpy_solve)[0]:.2f} ms")
    floor = bl.stats_ms(clarabel_own)[0]
    print(f"  ours fixed, Clarabel's own solve (DefaultSolver.solve alone): median {floor:.2f} ms")
    if gen_solve:
        print(f"  ours generated, program solve (numbers written + mapped + the generated solver): median "
              f"{bl.stats_ms(gen_solve)[0]:.2f} ms; RATIO program solve Clarabel / generated: "
              f"{bl.stats_ms(ours_solve)[0] / bl.stats_ms(gen_solve)[0]:.2f}x")
    print("  baseline: normalised coordinates w = L^-1 (u - cbar) (raw physical units make Clarabel fail, "
          "see below), LMI containment, dense separation rows, fresh cvxpy problem per update, Clarabel")
    print_targets(sc, ours, times, floor)
    print()
    plan_ratio(sc, w, max(10, args.repeats // 3), rng)

    if not args.no_raw and sc.level == "torque":
        print()
        print("the same baseline in raw physical units (q in N, N m; once, not timed for the ratio):")
        ego, intr = make_update()
        reference = ours["fixed"].design(ego, intr).objective
        raw_units_attempt(ours["fixed"], ego, intr, reference)


if __name__ == "__main__":
    bl.main_guard(main)
