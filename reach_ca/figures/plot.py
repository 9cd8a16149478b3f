"""The figure of a design (the paper's Figs. 1-3), from exact outlines (reach_ca.figures.draw).

  plot_tubes(ax, report, which)   the two tubes before/after design on a 3-D (x, y, t) or a 2-D axes
  plot_margins(ax, report)        the verified margin over time, before and after design
  plot_controls(ax, report)       the designed control sets' sizes and centres
  design_figure(report, path)     one PNG: tubes before, after, top view, margin, control sets

The figures of flights (a flown encounter, a fleet) are reach_ca.figures.flight.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from reach_ca.core.dynamics.levels import UNIT_OF_INPUT
from reach_ca.core.sets.ellipsoid import EllipsoidSum
from reach_ca.core.tubes.intruder import IntruderTube
from reach_ca.figures.draw import (CONTROL_COLORS, EGO_COLOR, INTRUDER_COLORS, NONLINEAR_COLOR, OUTLINE_SAMPLES,
                                   SAFE_COLOR, STATIC_COLOR, STATIC_STYLES, UNSAFE_COLOR, draw_path, draw_statics,
                                   draw_tube, equal_xy_3d, intruder_color, is_3d, save, tube_outlines, xy_sets)

__all__ = ["EGO_COLOR", "INTRUDER_COLORS", "tube_outlines", "plot_tubes", "plot_margins",
           "plot_controls", "design_figure", "draw_statics"]


def _centre_path(tube, dt: float, steps: int, per_step: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Nominal centre path in x-y on a grid of `per_step` points per step: times (K,), (K, 2)."""
    times, centres = [], []
    for j in range(per_step):
        phase = j * dt / per_step
        ks = np.arange(steps + 1) if j == 0 else np.arange(steps)
        times.append(ks * dt + phase)
        centres.append(xy_sets(tube, phase, ks)[0])
    times = np.concatenate(times)
    order = np.argsort(times)
    return times[order], np.concatenate(centres)[order]


def _dt_steps(tube) -> tuple[float, int]:
    ctl = (tube.tube if isinstance(tube, IntruderTube) else tube).controls
    return ctl.dt, ctl.steps


def _set_at(tube, t: float) -> EllipsoidSum:
    """The 3-D position set of an ego ReachTube or an IntruderTube at design time t (s)."""
    dt, steps = _dt_steps(tube)
    k = int(np.floor(t / dt + 1e-9))
    phase = t - k * dt
    if phase < 1e-9 * dt or k >= steps:
        k, phase = min(k, steps), 0.0
    if isinstance(tube, IntruderTube):
        c, q, w = tube.stacked_sets(phase, [k])
    else:
        c, q, w = tube.stacked_sets(phase, [k], tube.model.C)
    return EllipsoidSum(c[0], q[0], w[0])


def _ball(dim: int, radius: float) -> EllipsoidSum:
    return EllipsoidSum(np.zeros(dim), (radius**2 * np.eye(dim))[None], np.ones(1))


def _worst(report, which: str) -> tuple[float, int, np.ndarray]:
    sep = report.before if which == "before" else report.after
    i = int(np.argmin(sep.margins[:, sep.worst_intruder]))
    return sep.worst_time, sep.worst_intruder, sep.directions[i, sep.worst_intruder]



def plot_tubes(ax, report, which: str = "after", nonlinear: bool | None = None, legend: bool = True,
               highlight_worst: bool = True):
    """Draw the ego's and the intruders' tubes of `report` (a DesignReport) in x-y.

    which: 'before' (the ego tube under the bound Ubar held, the undesigned encounter, Fig. 1) or
    'after' (the designed tube, Figs. 2-3). On a 3-D axes time is the vertical axis and an
    outline is drawn at every step t_k = k dt; on a 2-D axes (a top view) all outlines are
    superposed, later ones darker, and the pair at the verifier's worst time is drawn bold with the
    ego's set grown by the separation (dashed): the intruder's set must stay outside that line.
    Nominal centre paths are drawn; nonlinear sample trajectories (report.nonlinear) on 'after'
    unless nonlinear=False. Returns the legend handles.
    """
    if which not in ("before", "after"):
        raise ValueError(f"plot_tubes: which must be 'before' or 'after', got {which!r}")
    s = report.scenario.settings
    ego = report.bound_tube if which == "before" else report.ego_tube
    dt, steps = s.dt, s.steps
    handles = []
    draw_tube(ax, ego, dt, steps, EGO_COLOR)
    tt, cxy = _centre_path(ego, dt, steps)
    draw_path(ax, tt, cxy, EGO_COLOR, start=True, lw=2.0, ls="--")
    handles.append(Line2D([], [], color=EGO_COLOR, lw=1.2, label=f"ego set, every {dt:g} s"))
    for j, intr in enumerate(report.intruders):
        col = intruder_color(j)
        draw_tube(ax, intr, dt, steps, col)
        tt, ixy = _centre_path(intr, dt, steps)
        draw_path(ax, tt, ixy, col, start=True, lw=2.0, ls="--")
        handles.append(Line2D([], [], color=col, lw=1.2, label=f"{intr.track_id} set"))
    handles.append(Line2D([], [], color="0.3", lw=2.0, ls="--", marker="o", ms=4, markevery=[0],
                          label="nominal centre paths (dot: t = 0)"))

    show_nl = (which == "after") if nonlinear is None else nonlinear
    nl = report.nonlinear
    if show_nl and nl is not None:
        for p in nl.positions:
            draw_path(ax, nl.times, p[:, :2], NONLINEAR_COLOR, lw=0.7, alpha=0.8)
        handles.append(Line2D([], [], color=NONLINEAR_COLOR, lw=0.7,
                              label=f"nonlinear flights ({nl.positions.shape[0]}, with the flight controller)"))

    if highlight_worst:
        handles += _draw_worst(ax, report, which, ego)
    _frame(ax, report)
    statics = report.scenario.design_statics
    if statics:
        handles += draw_statics(ax, statics, float((report.scenario.model.C @ report.ego_tube.initial.center)[2]),
                                (0.0, dt * steps))
    if legend:
        ax.legend(handles=handles, loc="upper left", fontsize=7.5, framealpha=0.85)
    return handles


def _draw_worst(ax, report, which, ego):
    """Bold sets at the worst time; on a top view also the grown ego set and the gap."""
    sep = report.scenario.settings.separation
    tw, j, ell = _worst(report, which)
    xy = np.eye(3)[:2]
    e3 = _set_at(ego, tw)
    i3s = [_set_at(it, tw) for it in report.intruders]
    eo = e3.project(xy).outline_2d(OUTLINE_SAMPLES)
    ios = [i3.project(xy).outline_2d(OUTLINE_SAMPLES) for i3 in i3s]
    margin = (report.before if which == "before" else report.after).worst_margin
    if is_3d(ax):
        for n, o in enumerate([eo] + ios):
            c = EGO_COLOR if n == 0 else intruder_color(n - 1)
            ax.plot(o[:, 0], o[:, 1], np.full(len(o), tw), color=c, lw=2.4)
        return [Line2D([], [], color="k", lw=2.4, label=f"sets at worst t = {tw:.2f} s")]
    for n, o in enumerate([eo] + ios):
        c = EGO_COLOR if n == 0 else intruder_color(n - 1)
        ax.fill(o[:, 0], o[:, 1], color=c, alpha=0.25, lw=0)
        ax.plot(o[:, 0], o[:, 1], color=c, lw=2.2)
    grown = (e3.project(xy) + _ball(2, sep)).outline_2d(OUTLINE_SAMPLES)
    ax.plot(grown[:, 0], grown[:, 1], color=EGO_COLOR, lw=1.4, ls=(0, (4, 2)))
    handles = [Patch(facecolor="0.6", alpha=0.5, edgecolor="k", label=f"sets at worst t = {tw:.2f} s"),
               Line2D([], [], color=EGO_COLOR, lw=1.4, ls=(0, (4, 2)),
                      label=f"ego set grown by separation {sep:g} m")]
    i3 = i3s[j]
    if margin >= 0:
        a, b = e3.support_point(ell)[:2], i3.support_point(-ell)[:2]
        ax.annotate("", xy=b, xytext=a, arrowprops=dict(arrowstyle="<->", color="k", lw=1.2))
        mid = 0.5 * (a + b)
        ax.annotate(f"gap {margin + sep:.3f} m", mid, xytext=(8, -14), textcoords="offset points",
                    fontsize=8, bbox=dict(boxstyle="round,pad=0.2", fc="w", ec="0.5", alpha=0.9))
    else:
        c = 0.5 * (e3.center + i3.center)[:2]
        ax.annotate(f"sets overlap: distance - separation\n= {margin:.2f} m at t = {tw:.2f} s", c,
                    xytext=(-60, 45), textcoords="offset points", fontsize=8,
                    arrowprops=dict(arrowstyle="-", color=UNSAFE_COLOR, lw=0.8),
                    bbox=dict(boxstyle="round,pad=0.2", fc="w", ec=UNSAFE_COLOR, alpha=0.9))
    return handles


def _frame(ax, report):
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if is_3d(ax):
        ax.set_zlabel("t [s]")
        ax.set_zlim(0.0, report.scenario.settings.dt * report.scenario.settings.steps)
        ax.view_init(elev=22, azim=-62)
        equal_xy_3d(ax)
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.4, alpha=0.5)



# --------------------------------------------------------------------------- margins, controls

def plot_margins(ax, report):
    """Verified margin (distance between the position sets minus the separation, m) over [0, T],
    per intruder, after design (solid) and before (dashed), with the separation line at 0."""
    after, before = report.after, report.before
    for j, intr in enumerate(report.intruders):
        col = intruder_color(j)
        ax.plot(after.times, after.margins[:, j], color=col, lw=2.0, label=f"after design, vs {intr.track_id}")
        ax.plot(before.times, before.margins[:, j], color=col, lw=1.2, ls="--",
                label=f"before design (Ubar held), vs {intr.track_id}")
    lo = min(after.margins.min(), before.margins.min())
    hi = max(after.margins.max(), before.margins.max())
    st = getattr(report, "static", None)
    if st is not None:
        # The (at most three) static constraints that come closest: their verified margins.
        near = [k for k in np.argsort(st.margins.min(axis=0))[:3] if st.margins[:, k].min() <= hi]
        for n, k in enumerate(near):
            ax.plot(st.times, st.margins[:, k], color=STATIC_COLOR, lw=1.6, ls=STATIC_STYLES[n],
                    label=f"after design, to {st.names[k]} (min {_mm(st.margins[:, k].min())})")
            lo = min(lo, st.margins[:, k].min())
        hi = max(hi, min(st.margins.max(), 2 * max(hi, 1e-3)))
    pad = 0.06 * (hi - lo + 1e-9)
    ax.axhspan(lo - pad, 0.0, color=UNSAFE_COLOR, alpha=0.07, lw=0)
    ax.axhline(0.0, color="k", lw=1.2, label=f"separation {report.scenario.settings.separation:g} m (margin 0)")
    col = SAFE_COLOR if after.safe else UNSAFE_COLOR
    ax.plot([after.worst_time], [after.worst_margin], "o", ms=7, mfc="none", mec=col, mew=2)
    right = after.worst_time > 0.6 * after.times[-1]
    ax.annotate(f"worst after: {_mm(after.worst_margin)}\nat t = {after.worst_time:.2f} s",
                (after.worst_time, after.worst_margin), xytext=(-110 if right else 12, 18),
                textcoords="offset points",
                fontsize=8, color=col, arrowprops=dict(arrowstyle="-", color=col, lw=0.8),
                bbox=dict(boxstyle="round,pad=0.2", fc="w", ec=col, alpha=0.9))
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlim(0.0, after.times[-1])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("margin = set distance - separation [m]")
    ax.set_title("Verified margin over [0, T] (fine grid, 3-D, independent of the solver)", fontsize=10)
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="lower left", fontsize=7.5, framealpha=0.85)


def plot_controls(ax, report):
    """Designed alpha_k and the nominal controls q_k normalised by the bound, (q_k - cbar) / semi-axis,
    as step plots over the steps [(k-1) dt, k dt). Containment in Ubar is |w_k| + sqrt(alpha_k) <= 1,
    w_k the normalised q_k."""
    ctl = report.design.controls
    ubar = report.scenario.control_bound
    semi = np.sqrt(np.diag(ubar.shape))
    edges = np.arange(ctl.steps + 1) * ctl.dt
    step = lambda v: np.append(v, v[-1])  # noqa: E731
    ax.step(edges, step(ctl.alpha), where="post", color="k", lw=2.2, zorder=4,
            label="alpha_k (U_k size / Ubar size)")
    names = report.scenario.model.input_names
    units = tuple(UNIT_OF_INPUT.get(n, "") for n in names)
    norm = (ctl.centers - ubar.center) / semi
    for i in range(ctl.m):
        unit = f" {units[i]}" if ctl.m == 3 else ""
        label = f"q_k {names[i]}: (q - cbar) / {semi[i]:.3g}{unit}"
        ax.step(edges, step(norm[:, i]), where="post", color=CONTROL_COLORS[i % 3], lw=1.5, label=label)
    ax.axhline(0.0, color="0.5", lw=0.6)
    for v in (-1.0, 1.0):
        ax.axhline(v, color="0.5", lw=0.8, ls=":")
    ax.set_ylim(-1.08, 1.08)
    ax.set_xlim(0.0, edges[-1])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("dimensionless (bound = +-1)")
    ax.set_title("Designed control sets U_k = E(q_k, alpha_k Mbar): size and normalised centre", fontsize=10)
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="lower right", fontsize=7.5, framealpha=0.85)


def _mm(m: float) -> str:
    return f"{m * 1e3:+.1f} mm" if abs(m) < 0.1 else f"{m:+.3f} m"


# --------------------------------------------------------------------------- figures


# --------------------------------------------------------------------------- figures

def design_figure(report, path) -> Path:
    """One PNG of a design (DesignReport) at ~14 x 10 in: the tubes before design (Fig. 1), after
    design with nonlinear flights (Figs. 2-3), a top view at the worst time, the verified margin
    over time (before for contrast), and the designed alpha_k and normalised q_k. Returns the path."""
    s = report.scenario
    fig = Figure(figsize=(14, 10), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=(1.3, 1.0))
    ax1 = top.add_subplot(1, 3, 1, projection="3d")
    ax2 = top.add_subplot(1, 3, 2, projection="3d")
    ax3 = top.add_subplot(1, 3, 3)
    ax4, ax5 = bottom.subplots(1, 2)
    horizon = s.settings.dt * s.settings.steps
    plot_tubes(ax1, report, "before", legend=False)
    ax1.set_title(f"1. Before design: ego with the full bound Ubar (Fig. 1)\nx-y sets over t in [0, {horizon:g}] s",
                  fontsize=10)
    h2 = plot_tubes(ax2, report, "after", legend=False)
    ax2.set_title("2. After design, with nonlinear flights (Figs. 2-3)\nx-y sets over t (vertical)",
                  fontsize=10)
    h3 = plot_tubes(ax3, report, "after", legend=False, nonlinear=False)
    ax3.set_title("3. After design, top view (all times, later = darker)\nbold: the sets at the worst time",
                  fontsize=10)
    plot_margins(ax4, report)
    plot_controls(ax5, report)
    ax4.set_title("4. " + ax4.get_title(), fontsize=10)
    ax5.set_title("5. " + ax5.get_title(), fontsize=10)
    handles, seen = [], set()
    for h in h2 + h3:
        if h.get_label() not in seen:
            seen.add(h.get_label())
            handles.append(h)
    top.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4), fontsize=8.5,
               frameon=False)
    title = _design_title(report)
    if s.yaw != 0.0:
        title += f"\npositions in the ego's heading frame (x along its yaw of {np.degrees(s.yaw):.0f} deg), where it designs"
    fig.suptitle(title, fontsize=12, color=SAFE_COLOR if report.status == "safe" else UNSAFE_COLOR)
    return save(fig, path)


def _design_title(report) -> str:
    s, a, b = report.scenario, report.after, report.before
    wid = report.intruders[a.worst_intruder].track_id
    bid = report.intruders[b.worst_intruder].track_id
    nl = report.nonlinear
    nl_txt = "no nonlinear check" if nl is None else (
        f"nonlinear excursion outside the tube {nl.max_excursion * 1e3:.1f} mm ({nl.positions.shape[0]} flights)")
    tm = report.timings
    st = getattr(report, "static", None)
    st_txt = "" if st is None else (f"\nstatic constraints {'kept' if st.safe else 'LEFT'}: worst margin "
                                    f"{_mm(st.worst_margin)} to {st.worst_name} at t = {st.worst_time:.2f} s")
    return (f"{s.name}: {report.status.upper()}  -  verified margin {_mm(a.worst_margin)} at t = {a.worst_time:.2f} s "
            f"(vs {wid});  margin before design {b.worst_margin:+.2f} m (vs {bid})\n"
            f"separation {s.settings.separation:g} m, dt {s.settings.dt:g} s, N = {s.settings.steps} steps;  "
            f"{nl_txt};  design {tm.get('design', float('nan')):.2f} s, verify {tm.get('verify', float('nan')):.2f} s"
            f"{st_txt}")
