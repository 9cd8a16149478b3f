#!/usr/bin/env python
"""(b) Support function of the head_on ego tube under a designed (time-varying) ControlTube:
10 directions x 21 times (t = 0, 0.25, ..., 5 s), ours against the Ellipsoidal Toolbox port.

Ours: `ReachTube.support(L, t)`, one vectorised call per time for the 10 directions (exact for
the linear model up to the Gauss-Legendre quadrature; its grid geometry is cached per model and
phase: the 'cold' pass below includes building it).

Toolbox: `ellipsoidal_toolbox.systems.reach_ea` -- the external-ellipsoid shape ODE, integrated
with scipy's RK45 -- on LinSys(A, B, U) with U a callable t -> E(q_k, alpha_k Mbar): the port
takes time-varying control sets directly, so the designed tube is compared as it is (no fallback
to the constant Ubar tube is needed). An external ellipsoid computed from the initial direction
l0 touches the exact set at time t along l(t) = Phi(t)^-T l0; for the support along l at time t
the bench therefore starts the ODE from l0 = Phi(t)' l, one reach_ea call per time with the 10
directions as the columns of L0 (its time grid aligned to the steps, GRID points per step).

Agreement: rel = |rho_toolbox - rho_ours| / max(|rho_ours|, w), w = rho_ours(l) - l'c(t) the
half-width of the set along l (a support value alone can be near 0 for a set that straddles the
origin's hyperplane, which makes |diff| / |rho| meaningless; w is translation invariant). Two
toolbox runs: with the port's shipped ODE tolerances (rtol 1e-6, atol 1e-7, its
REL_TOL / ABS_TOL) and with tightened ones (the MATLAB toolbox's ellOptions rel_tol / abs_tol;
the port binds its defaults into ode_solve at import, so the bench passes them to ode_solve).
Asserted (exit 1 on failure): the tightened run agrees to 1e-3 and is external (never below
ours by more than 1e-4 of the half-width: both sides carry small errors), and at the two points
where it is furthest from ours an independent adaptive-quadrature evaluation of the support
function agrees with ours to 1e-4 of the half-width. The shipped-tolerance run is reported, not
asserted.
Target (reported only): ours >= 100x faster than the toolbox run that agrees.

Run: .venv/bin/python bench/bench_support.py [--grid 8] [--repeats 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import time

import benchlib as bl

import numpy as np


from scipy.linalg import expm

import ellipsoidal_toolbox as et
import ellipsoidal_toolbox.systems.ode_utils as et_ode
import ellipsoidal_toolbox.systems.reach as et_reach
from reach_ca import ControlSetDesigner, ReachTube, predict_intruders

AGREE_RTOL = 1e-3
EXTERNAL_TOL = 1e-4   # of the half-width: both sides carry errors (RK45 tolerance; ours' quadrature)
TIGHT = {"rtol": 1e-7, "atol": 1e-9}
_ORIGINAL_ODE_SOLVE = et_ode.ode_solve


@contextlib.contextmanager
def toolbox_tolerances(tol: dict | None):
    """Pass ODE tolerances to the port's ode_solve (None: its shipped defaults)."""
    if tol is None:
        yield
        return
    patched = functools.partial(_ORIGINAL_ODE_SOLVE, **tol)
    et_reach.ode_solve, et_ode.ode_solve = patched, patched
    try:
        yield
    finally:
        et_reach.ode_solve, et_ode.ode_solve = _ORIGINAL_ODE_SOLVE, _ORIGINAL_ODE_SOLVE


def toolbox_support(sysm, x0, A, L, t: float, dt: float, grid: int) -> np.ndarray:
    """rho(L[i] | external ellipsoid touching along L[i] at time t), (P,)."""
    if t == 0.0:
        return np.asarray(x0.rho(L.T)[0], dtype=float)
    k = int(round(t / dt))
    l0 = expm(A * t).T @ L.T                      # (n, P): l(t) = Phi(t)^-T l0 = L[i]
    rs = et_reach.reach_ea(sysm, x0, l0, (0.0, t), N_steps=grid * k + 1)
    return np.array([rs.ea_ellipsoid(-1, j).rho(L[j])[0] for j in range(L.shape[0])])



def adaptive_support(model, initial, controls, l, t: float) -> float:
    """An independent reference: section 4's support function with adaptive quadrature (scipy
    quad) of every step's integrals instead of ours' Gauss-Legendre nodes."""
    from scipy.integrate import quad

    A, B, dt = model.A, model.B, controls.dt
    phi = expm(A * t)
    val = l @ phi @ initial.center + np.sqrt(max(l @ phi @ initial.shape @ phi.T @ l, 0.0))
    half = np.linalg.cholesky(controls.shape)

    def row(s_: float) -> np.ndarray:
        return l @ expm(A * (t - s_)) @ B

    for i in range(int(np.ceil(t / dt - 1e-9))):
        lo, hi = i * dt, min((i + 1) * dt, t)
        val += quad(lambda s_, q=controls.centers[i]: row(s_) @ q, lo, hi, epsabs=1e-13, epsrel=1e-11, limit=200)[0]
        val += controls.a[i] * quad(lambda s_: np.linalg.norm(row(s_) @ half), lo, hi,
                                    epsabs=1e-13, epsrel=1e-11, limit=200)[0]
    return float(val)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--grid", type=int, default=8, help="toolbox time-grid points per step")
    ap.add_argument("--repeats", type=int, default=30, help="repeats of ours per time")
    ap.add_argument("--passes", type=int, default=200, help="full passes of ours (21 times) for the pass median")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    print("bench_support: support function of the designed head_on ego tube, 10 directions x 21 times")
    print("env:", bl.environment())
    sc = bl.load_head_on()
    model = sc.model
    s = sc.settings
    designer = ControlSetDesigner(model, sc.control_bound, s)
    design = designer.design(sc.ego_initial, predict_intruders(sc))
    controls = design.controls
    tube = ReachTube(model, sc.ego_initial, controls, s.nodes)
    print(f"designed ControlTube ({s.directions} directions): N = {controls.steps}, dt = {controls.dt} s, "
          f"alpha in [{controls.alpha.min():.3f}, {controls.alpha.max():.3f}], "
          f"{np.unique(np.round(controls.alpha, 6)).size} distinct alpha_k, centres vary by "
          f"{np.ptp(controls.centers, axis=0).max():.2e}")
    ell = rng.normal(size=(10, 3))
    ell /= np.linalg.norm(ell, axis=1, keepdims=True)
    L = ell @ model.C                               # 10 unit directions in position space, as state-space rows
    times = np.arange(21) * 0.25
    print("directions: 10 seeded random unit vectors in position space (l = C' ell), "
          f"times {times[0]}..{times[-1]} s step {times[1]} s")

    # The toolbox system: U(t) = U_k on [k dt, (k+1) dt).
    def u_at(t, ct=controls):
        k = ct.index_at(t)
        return et.Ellipsoid(ct.centers[k], ct.alpha[k] * ct.shape)

    sysm = et.LinSys(model.A, model.B, u_at)
    x0 = et.Ellipsoid(np.array(sc.ego_initial.center), np.array(sc.ego_initial.shape))
    configs = {"toolbox shipped": None, "toolbox tight": TIGHT}
    print(f"toolbox: reach_ea, {args.grid} grid points per step; shipped tolerances rtol 1e-6 / atol 1e-7, "
          f"tight rtol {TIGHT['rtol']:g} / atol {TIGHT['atol']:g}")

    # Cold pass of ours: grid geometry built inside (cache cleared).
    cold = float("nan")
    if bl.clear_geometry_cache():
        t0 = time.perf_counter()
        for t in times:
            tube.support(L, t)
        cold = time.perf_counter() - t0

    ours_vals = np.stack([tube.support(L, t) for t in times])
    halfw = ours_vals - np.stack([L @ tube.center(t) for t in times])
    tb_vals = {k: np.zeros_like(ours_vals) for k in configs}
    tb_time = {k: np.zeros(len(times)) for k in configs}
    ours_time = np.zeros(len(times))
    names = list(configs) + ["ours"]
    for i, t in enumerate(times):
        for idx in rng.permutation(len(names)):
            name = names[idx]
            if name == "ours":
                reps = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    tube.support(L, t)
                    reps.append(time.perf_counter() - t0)
                ours_time[i] = np.median(reps)
            else:
                with toolbox_tolerances(configs[name]):
                    t0 = time.perf_counter()
                    tb_vals[name][i] = toolbox_support(sysm, x0, model.A, L, float(t), controls.dt, args.grid)
                    tb_time[name][i] = time.perf_counter() - t0

    passes = []
    for _ in range(args.passes):
        t0 = time.perf_counter()
        for t in times:
            tube.support(L, t)
        passes.append(time.perf_counter() - t0)

    print()
    print("agreement (rel = |diff| / max(|rho|, half-width along l), over 10 directions x 21 times):")
    report = {}
    for name in configs:
        diff = tb_vals[name] - ours_vals
        rel = np.abs(diff) / np.maximum(np.abs(ours_vals), halfw)
        below = diff / halfw                        # < 0: the 'external' ellipsoid cuts into the exact set
        t_w, l_w = np.unravel_index(np.argmax(rel), rel.shape)
        report[name] = (rel.max(), below.min())
        print(f"  {name:<16} worst rel {rel.max():.2e} (t = {times[t_w]:.2f} s, direction {l_w}); "
              f"worst |diff| {np.abs(diff).max():.2e} m; worst |diff|/|rho| {(np.abs(diff) / np.abs(ours_vals)).max():.2e}; "
              f"most below ours {min(below.min(), 0.0):+.2e} of the half-width")
    # An independent reference where the tight toolbox run is furthest from ours, either way.
    diff_t = tb_vals["toolbox tight"] - ours_vals
    largest_rel = np.argmax(np.abs(diff_t) / np.maximum(np.abs(ours_vals), halfw))
    picks = {"largest rel difference": np.unravel_index(largest_rel, diff_t.shape),
             "toolbox most below ours": np.unravel_index(np.argmin(diff_t / halfw), diff_t.shape)}
    ref_err = 0.0
    for label, (ti, li) in picks.items():
        ref = adaptive_support(model, sc.ego_initial, controls, L[li], float(times[ti]))
        e_ours = (ours_vals[ti, li] - ref) / halfw[ti, li]
        e_tb = (tb_vals["toolbox tight"][ti, li] - ref) / halfw[ti, li]
        ref_err = max(ref_err, abs(e_ours))
        print(f"  adaptive-quadrature reference at the {label} (t = {times[ti]:.2f} s, direction {li}): "
              f"ours {e_ours:+.2e}, toolbox tight {e_tb:+.2e} of the half-width")
    shipped_rel, shipped_below = report["toolbox shipped"]
    if shipped_rel > AGREE_RTOL or shipped_below < -1e-6:
        print(f"  NOTE: at its shipped tolerances the port misses the 1e-3 agreement (worst rel {shipped_rel:.2e})"
              + (f" and its 'external' ellipsoids cut into the exact set (by {-shipped_below:.2e} of the half-width)"
                 if shipped_below < -1e-6 else "")
              + ": RK45 with atol 1e-7 on a right-hand side that jumps at every grid point and step")
    tight_rel, tight_below = report["toolbox tight"]
    bl.check(tight_rel <= AGREE_RTOL, f"toolbox (tight tolerances) support == ours to {AGREE_RTOL:g} relative: "
                                      f"worst {tight_rel:.2e}")
    bl.check(tight_below >= -EXTERNAL_TOL, f"toolbox (tight) external ellipsoids contain the exact set along their "
                                           f"directions: most below ours {min(tight_below, 0.0):+.2e} of the half-width "
                                           f"(>= -{EXTERNAL_TOL:g})")
    bl.check(ref_err <= 1e-4, f"ours == the adaptive-quadrature reference to {ref_err:.2e} of the half-width (<= 1e-4)")

    print()
    ours_sum = float(ours_time.sum())
    ours_pass = bl.stats_ms(passes)[0] * 1e-3
    ours_ref = max(ours_sum, ours_pass)  # the ratio uses the slower of the two measurements of ours
    print("time for all 21 times x 10 directions:")
    print(f"  ours, warm       pass {bl.fmt(passes)}; sum of per-time medians {ours_sum * 1e3:.3f} ms "
          f"({args.repeats} repeats per time, interleaved with the toolbox)")
    print(f"  ours, cold       {cold * 1e3:.2f} ms (one pass, grid geometry built inside)")
    for name in configs:
        print(f"  {name:<16} {tb_time[name].sum():.2f} s (one run per time, interleaved; slowest time "
              f"{tb_time[name].max():.2f} s at t = {times[np.argmax(tb_time[name])]:.2f} s)")
    ratio_tight = tb_time["toolbox tight"].sum() / ours_ref
    ratio_shipped = tb_time["toolbox shipped"].sum() / ours_ref
    print(f"RATIO toolbox/ours: {ratio_tight:.0f}x (tight tolerances, the run that agrees), "
          f"{ratio_shipped:.0f}x (shipped tolerances); ours taken as {ours_ref * 1e3:.2f} ms (the slower of its "
          f"two measurements); against cold ours: "
          f"{tb_time['toolbox tight'].sum() / cold:.0f}x (tight)")
    bl.target(ratio_tight >= 100.0, f"ours {ratio_tight:.0f}x faster than the toolbox (>= 100x)")
    bl.target(tight_rel <= AGREE_RTOL, f"agreement {tight_rel:.2e} <= {AGREE_RTOL:g} relative")


if __name__ == "__main__":
    bl.main_guard(main)
