"""Figures of a design (the paper's Figs. 1-3) and of a flown encounter, from exact outlines.

Every set drawn is the exact x-y projection of a reachable set: `ReachTube.set_at` (or its stacked
form) gives the position set as an `EllipsoidSum`, and `EllipsoidSum.outline_2d` its boundary
(support points over a circle of directions). Nothing is replaced by an external ellipsoid, so
what looks separated in a picture is separated (in x-y; the verifier works in 3-D).

matplotlib only, no pyplot and no ROS: figures are `matplotlib.figure.Figure` objects rendered by
the Agg canvas, so importing this module changes no global backend and leaks no figures.

  plot_tubes(ax, report, which)   the two tubes before/after design on a 3-D (x, y, t) or a 2-D axes
  design_figure(report, path)     one PNG: tubes before, after, top view, margin, control sets
  flight_figure(...)              flown closed-loop paths over the designed tubes, and distance
  draw_statics(ax, statics)       the geofence (its cross-section) and static obstacles, 2-D or 3-D

Static constraints (core.static) are drawn in red: the geofence's cross-section at the ego's
height as a thick line (hatched on the outside), obstacles filled grey; the graded alerts per
track (core.alerts) as coloured bars over time under the distance panel of a flight.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the '3d' projection)

from reach_ca.core.dynamics.levels import UNIT_OF_INPUT
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from reach_ca.core.sets.ellipsoid import EllipsoidSum
from reach_ca.core.tubes.intruder import IntruderTube
from reach_ca.core.tubes.reach import ReachTube

__all__ = ["EGO_COLOR", "INTRUDER_COLORS", "tube_outlines", "plot_tubes", "plot_margins",
           "plot_controls", "design_figure", "flight_figure", "draw_statics", "ALERT_COLORS"]

EGO_COLOR = "#1f77b4"
INTRUDER_COLORS = ("#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22")
CONTROL_COLORS = ("#ff7f0e", "#2ca02c", "#17becf")
NONLINEAR_COLOR = "#222222"
SAFE_COLOR, UNSAFE_COLOR = "#2ca02c", "#d62728"
OUTLINE_SAMPLES = 96
DPI = 120
STATIC_COLOR = "#b2182b"
STATIC_STYLES = ("-.", ":", (0, (5, 1, 1, 1, 1, 1)))
ALERT_COLORS = {"none": "#f0f0f0", "preventive": "#fee08b", "corrective": "#fc8d59", "warning": "#d73027"}


def _clip(a, b, x0, x1, y0, y1):
    """The part of the segment a-b (x, y first) inside [x0, x1] x [y0, y1], or None (Liang-Barsky)."""
    lo, hi = 0.0, 1.0
    d = b - a
    for p, q in ((-d[0], a[0] - x0), (d[0], x1 - a[0]), (-d[1], a[1] - y0), (d[1], y1 - a[1])):
        if abs(p) < 1e-15:
            if q < 0:
                return None
            continue
        r = q / p
        if p < 0:
            lo = max(lo, r)
        else:
            hi = min(hi, r)
    return None if lo > hi else (a + lo * d, a + hi * d)


def draw_statics(ax, statics, z: float = 0.0, t_range=None) -> list:
    """Draw `statics` (core.static.StaticConstraints, in the axes' frame) over what is already
    on `ax`, without changing its limits: the geofence's cross-section at height z (m) as a thick
    red line with the outside hatched, the obstacles' outlines filled grey. On a 3-D (x, y, t)
    axes the fence and the obstacles are drawn as walls over t_range (s). Returns legend handles."""
    if statics is None or not statics:
        return []
    three = _is_3d(ax)
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    zl = ax.get_zlim() if three else None
    centre = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), z])
    half = 0.75 * max(x1 - x0, y1 - y0) + 1.0
    handles = []
    ts = (t_range or zl or (0.0, 1.0)) if three else None
    # What is drawn here must not move the view: lines with scalex/scaley off, patches as artists.
    for name, pts in statics.outlines_xy(centre, half=half):
        fence = name == "geofence"
        edges = list(zip(pts[:-1], pts[1:]))
        if fence:
            # Only the edges on a face of the fence (the section is also clipped to a square).
            mids = np.array([0.5 * (a + b) for a, b in edges])
            on = np.abs(statics.offsets[None] - mids @ statics.normals.T) < 1e-6 * (1 + np.abs(statics.offsets))
            edges = [e for e, hit in zip(edges, on.any(axis=1)) if hit]
        if three:
            # 3-D axes do not clip: keep the part of each fence edge inside the view.
            edges = [c for c in (_clip(a, b, x0, x1, y0, y1) for a, b in edges) if c is not None] if fence else edges
            for t in ts:
                for a, b in (edges if fence else [(pts[i], pts[i + 1]) for i in range(len(pts) - 1)]):
                    ax.plot([a[0], b[0]], [a[1], b[1]], [t, t], color=STATIC_COLOR, lw=2.0 if fence else 1.2)
            walls = [[(a[0], a[1], ts[0]), (b[0], b[1], ts[0]), (b[0], b[1], ts[1]), (a[0], a[1], ts[1])]
                     for a, b in edges]
            ax.add_collection3d(Poly3DCollection(walls, facecolor=STATIC_COLOR if fence else "0.5",
                                                 alpha=0.06 if fence else 0.25, edgecolor="none"))
        elif fence:
            for a, b in edges:
                ax.plot([a[0], b[0]], [a[1], b[1]], color=STATIC_COLOR, lw=2.5, solid_capstyle="butt",
                        scalex=False, scaley=False)
            big = np.array([[centre[0] - 3 * half, centre[1] - 3 * half], [centre[0] + 3 * half, centre[1] - 3 * half],
                            [centre[0] + 3 * half, centre[1] + 3 * half], [centre[0] - 3 * half, centre[1] + 3 * half]])
            from matplotlib.path import Path as MPath
            from matplotlib.patches import PathPatch
            ring = np.vstack([big, big[:1], pts[::-1, :2]])
            codes = ([MPath.MOVETO] + [MPath.LINETO] * 3 + [MPath.CLOSEPOLY]
                     + [MPath.MOVETO] + [MPath.LINETO] * (len(pts) - 2) + [MPath.CLOSEPOLY])
            ax.add_artist(PathPatch(MPath(ring, codes), facecolor="none", edgecolor=STATIC_COLOR, hatch="//",
                                    lw=0, alpha=0.35))
        else:
            from matplotlib.patches import Polygon
            ax.add_artist(Polygon(pts[:, :2], closed=True, facecolor="0.55", alpha=0.6, edgecolor=STATIC_COLOR,
                                  lw=1.2))
            ax.annotate(name, (pts[:, 0].mean(), pts[:, 1].mean()), ha="center", va="center", fontsize=7.5)
    if three:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_zlim(*zl)
    if statics.faces:
        handles.append(Line2D([], [], color=STATIC_COLOR, lw=2.5, label="geofence (outside hatched)"))
    if statics.obstacles:
        handles.append(Patch(facecolor="0.55", edgecolor=STATIC_COLOR, alpha=0.6, label="static obstacles"))
    return handles


def _intruder_color(j: int) -> str:
    return INTRUDER_COLORS[j % len(INTRUDER_COLORS)]


# --------------------------------------------------------------------------- sets in x-y

def _xy_sets(tube, phase: float, ks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x-y position sets of an ego ReachTube or an IntruderTube at times k dt + phase, stacked."""
    if isinstance(tube, IntruderTube):
        c, q, w = tube.stacked_sets(phase, ks)
        return c[:, :2], q[:, :, :2, :2], w
    return tube.stacked_sets(phase, ks, tube.model.C[:2])


def _dt_steps(tube) -> tuple[float, int]:
    ctl = (tube.tube if isinstance(tube, IntruderTube) else tube).controls
    return ctl.dt, ctl.steps


def tube_outlines(tube, dt: float, steps: int, samples: int = OUTLINE_SAMPLES):
    """Exact x-y outlines of `tube` (ReachTube of the ego, or IntruderTube) at t_k = k dt,
    k = 0..steps. Returns times (K,) s, outlines (K, samples, 2) m, centres (K, 2) m."""
    ks = np.arange(steps + 1)
    c, q, w = _xy_sets(tube, 0.0, ks)
    outlines = np.stack([EllipsoidSum(c[i], q[i], w[i]).outline_2d(samples) for i in range(len(ks))])
    return ks * dt, outlines, c


def _centre_path(tube, dt: float, steps: int, per_step: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Nominal centre path in x-y on a grid of `per_step` points per step: times (K,), (K, 2)."""
    times, centres = [], []
    for j in range(per_step):
        phase = j * dt / per_step
        ks = np.arange(steps + 1) if j == 0 else np.arange(steps)
        times.append(ks * dt + phase)
        centres.append(_xy_sets(tube, phase, ks)[0])
    times = np.concatenate(times)
    order = np.argsort(times)
    return times[order], np.concatenate(centres)[order]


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


# --------------------------------------------------------------------------- tubes

def _is_3d(ax) -> bool:
    return getattr(ax, "name", "") == "3d"


def _draw_tube(ax, tube, dt: float, steps: int, color: str, t0: float = 0.0, fill: float = 0.06,
               lw: float = 0.8, alpha: float = 0.75, t_max: float = np.inf):
    times, outlines, _ = tube_outlines(tube, dt, steps)
    times = times + t0
    keep = times <= t_max + 1e-9
    times, outlines = times[keep], outlines[keep]
    if _is_3d(ax):
        polys = [np.column_stack([o, np.full(len(o), t)]) for t, o in zip(times, outlines)]
        if fill > 0:
            ax.add_collection3d(Poly3DCollection(polys, facecolors=color, edgecolors="none", alpha=fill))
        for p in polys:
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color=color, lw=lw, alpha=alpha)
    else:
        # Later times darker: the top view superposes all times, so shade by time.
        for i, o in enumerate(outlines):
            shade = 0.25 + 0.65 * i / max(len(outlines) - 1, 1)
            ax.plot(o[:, 0], o[:, 1], color=color, lw=lw, alpha=shade * alpha)
    return outlines


def _draw_path(ax, times, xy, color, start: bool = False, **kw):
    """A path in x-y (over time on a 3-D axes); `start` marks its first point with a dot."""
    if _is_3d(ax):
        out = ax.plot(xy[:, 0], xy[:, 1], times, color=color, **kw)
        if start:
            ax.scatter([xy[0, 0]], [xy[0, 1]], [times[0]], color=color, s=22, depthshade=False)
        return out
    out = ax.plot(xy[:, 0], xy[:, 1], color=color, **kw)
    if start:
        ax.plot([xy[0, 0]], [xy[0, 1]], "o", color=color, ms=5)
    return out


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
    _draw_tube(ax, ego, dt, steps, EGO_COLOR)
    tt, cxy = _centre_path(ego, dt, steps)
    _draw_path(ax, tt, cxy, EGO_COLOR, start=True, lw=2.0, ls="--")
    handles.append(Line2D([], [], color=EGO_COLOR, lw=1.2, label=f"ego set, every {dt:g} s"))
    for j, intr in enumerate(report.intruders):
        col = _intruder_color(j)
        _draw_tube(ax, intr, dt, steps, col)
        tt, ixy = _centre_path(intr, dt, steps)
        _draw_path(ax, tt, ixy, col, start=True, lw=2.0, ls="--")
        handles.append(Line2D([], [], color=col, lw=1.2, label=f"{intr.track_id} set"))
    handles.append(Line2D([], [], color="0.3", lw=2.0, ls="--", marker="o", ms=4, markevery=[0],
                          label="nominal centre paths (dot: t = 0)"))

    show_nl = (which == "after") if nonlinear is None else nonlinear
    nl = report.nonlinear
    if show_nl and nl is not None:
        for p in nl.positions:
            _draw_path(ax, nl.times, p[:, :2], NONLINEAR_COLOR, lw=0.7, alpha=0.8)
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
    if _is_3d(ax):
        for n, o in enumerate([eo] + ios):
            c = EGO_COLOR if n == 0 else _intruder_color(n - 1)
            ax.plot(o[:, 0], o[:, 1], np.full(len(o), tw), color=c, lw=2.4)
        return [Line2D([], [], color="k", lw=2.4, label=f"sets at worst t = {tw:.2f} s")]
    for n, o in enumerate([eo] + ios):
        c = EGO_COLOR if n == 0 else _intruder_color(n - 1)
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
    if _is_3d(ax):
        ax.set_zlabel("t [s]")
        ax.set_zlim(0.0, report.scenario.settings.dt * report.scenario.settings.steps)
        ax.view_init(elev=22, azim=-62)
        _equal_xy_3d(ax)
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.4, alpha=0.5)


def _equal_xy_3d(ax):
    """Equal x and y scales on a 3-D axes (time keeps its own scale)."""
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    half = 0.5 * max(x1 - x0, y1 - y0)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.xaxis.set_major_locator(MaxNLocator(6, steps=[1, 2, 5, 10]))
    ax.yaxis.set_major_locator(MaxNLocator(6, steps=[1, 2, 5, 10]))


# --------------------------------------------------------------------------- margins, controls

def plot_margins(ax, report):
    """Verified margin (distance between the position sets minus the separation, m) over [0, T],
    per intruder, after design (solid) and before (dashed), with the separation line at 0."""
    after, before = report.after, report.before
    for j, intr in enumerate(report.intruders):
        col = _intruder_color(j)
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

def _save(fig: Figure, path) -> Path:
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)  # render with Agg whatever pyplot's backend is
    fig.savefig(path, dpi=DPI)
    return path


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
    return _save(fig, path)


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


def _draw_alerts(ax, alerts, ids, t_end: float) -> None:
    """One row per track: the alert level shown from each plan to the next, coloured."""
    rows = list(ids) + sorted({a[1] for a in alerts} - set(ids))
    by_track: dict = {}
    for t, tid, level in sorted(alerts, key=lambda a: a[0]):
        by_track.setdefault(tid, []).append((float(t), level))
    for r, tid in enumerate(rows):
        seq = by_track.get(tid, [])
        for (t0, level), nxt in zip(seq, seq[1:] + [(t_end, None)]):
            ax.barh(r, nxt[0] - t0, left=t0, height=0.7, color=ALERT_COLORS[level], lw=0)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.invert_yaxis()
    ax.set_xlabel("t [s]")
    ax.set_title("Graded alert shown per track (after hysteresis and persistence)", fontsize=10)
    ax.legend(handles=[Patch(color=c, label=lv) for lv, c in ALERT_COLORS.items()], loc="upper right",
              ncols=4, fontsize=8, framealpha=0.85)


def _tube_entries(tubes) -> list:
    """(t0, ego ReachTube, [IntruderTube]) entries from `tubes`; also accepts FlightLog.tubes
    entries (start, ControlTube, Plan), taking the Plan's ego_tube and intruder_tubes, and skips
    entries without an ego ReachTube (a fallback plan)."""
    out = []
    for entry in tubes or ():
        t0, ego, intr = entry
        if not isinstance(ego, ReachTube):
            ego, intr = getattr(intr, "ego_tube", None), getattr(intr, "intruder_tubes", ())
        if isinstance(ego, ReachTube):
            out.append((float(t0), ego, list(intr or ())))
    return out


def flight_figure(times, ego_positions, intruder_positions, tubes=None, separation: float = 1.0,
                  path="flight.png", title: str | None = None, max_tubes: int = 3,
                  intruder_ids=None, nominal=None, statics=None, alerts=None) -> Path:
    """The flown closed-loop encounter over the designed tubes, and the distance between vehicles.

    times (T,) s; ego_positions (T, 3) m; intruder_positions (J, T, 3) m (or (T, 3) for one);
    tubes: None or a list of (t0 s, ego ReachTube, [IntruderTube]) designed at t0 (receding
    horizon), or FlightLog.tubes as it is ((start, ControlTube, Plan)); at most `max_tubes` of them, evenly spread, are drawn (outline every step, placed at
    t0 + k dt). separation (m). intruder_ids: the track ids of the rows of intruder_positions
    (FlightLog.intruder_ids), used for labels and to colour each predicted tube like its flown
    path (tubes are matched by IntruderTube.track_id; without ids, by order). Panels: (x, y, t) with the tubes, a top view, and the distance
    between the ego and each intruder over time with the separation line. nominal: optionally
    the same encounter flown without the avoider, (times (T',), ego (T', 3), distance (J, T')),
    drawn dashed in the top view and the distance panel for contrast. statics: the static
    constraints (core.static, world frame) drawn in both path panels. alerts: [(t s, track id,
    level)] the graded alert shown per track at each plan (core.alerts), drawn as coloured bars
    per track under the distance panel. Returns the path.
    """
    t = np.asarray(times, dtype=float)
    ego = np.asarray(ego_positions, dtype=float)
    intr = np.asarray(intruder_positions, dtype=float)
    if intr.ndim == 2:
        intr = intr[None]
    if ego.shape != (len(t), 3) or intr.shape[1:] != (len(t), 3):
        raise ValueError(f"flight_figure: expected times (T,), ego (T, 3), intruders (J, T, 3); got "
                         f"{t.shape}, {ego.shape}, {intr.shape}")
    ids = [str(i) for i in intruder_ids] if intruder_ids is not None else [f"intruder {j + 1}"
                                                                          for j in range(intr.shape[0])]
    if len(ids) != intr.shape[0]:
        raise ValueError(f"flight_figure: {len(ids)} intruder ids for {intr.shape[0]} intruder paths")

    def tube_color(j: int, it) -> str:
        name = getattr(it, "track_id", None)
        return _intruder_color(ids.index(name) if intruder_ids is not None and name in ids else j)
    alerts = list(alerts or ())
    fig = Figure(figsize=(14, 10.8 if alerts else 10), layout="constrained")
    gs = fig.add_gridspec(3 if alerts else 2, 2, height_ratios=(1.35, 1.0, 0.28) if alerts else (1.35, 1.0))
    ax3 = fig.add_subplot(gs[0, 0], projection="3d")
    axt = fig.add_subplot(gs[0, 1])
    axd = fig.add_subplot(gs[1, :])
    axa = fig.add_subplot(gs[2, :], sharex=axd) if alerts else None

    entries = _tube_entries(tubes)
    # Tubes that start late in the flight would show only a sliver: prefer those with at least
    # half their horizon inside it.
    inside = [e for e in entries if e[0] + 0.5 * e[1].horizon <= t[-1] + 1e-9]
    entries = inside or entries
    chosen = []
    if entries:
        idx = np.unique(np.linspace(0, len(entries) - 1, min(max_tubes, len(entries))).round().astype(int))
        chosen = [entries[i] for i in idx]
    handles = []
    for n, (t0, etube, itubes) in enumerate(chosen):
        dt, steps = etube.controls.dt, etube.controls.steps
        for ax in (ax3, axt):
            _draw_tube(ax, etube, dt, steps, EGO_COLOR, t0=t0, fill=0.04, lw=0.6, alpha=0.55, t_max=t[-1])
            for j, it in enumerate(itubes):
                _draw_tube(ax, it, dt, steps, tube_color(j, it), t0=t0, fill=0.04, lw=0.6, alpha=0.55,
                           t_max=t[-1])
    if chosen:
        starts = ", ".join(f"{c[0]:.1f}" for c in chosen)
        handles.append(Patch(facecolor=EGO_COLOR, alpha=0.3, label=f"designed ego tubes (t0 = {starts} s)"))
        handles.append(Patch(facecolor=INTRUDER_COLORS[0], alpha=0.3, label="predicted intruder tubes"))

    for ax in (ax3, axt):
        _draw_path(ax, t, ego[:, :2], "k", lw=2.4)
        for j in range(intr.shape[0]):
            _draw_path(ax, t, intr[j, :, :2], _intruder_color(j), lw=2.4)
    handles.insert(0, Line2D([], [], color="k", lw=2.4, label="ego, flown"))
    for j in range(intr.shape[0]):
        handles.insert(1 + j, Line2D([], [], color=_intruder_color(j), lw=2.4, label=f"{ids[j]}, flown"))

    dist = np.linalg.norm(intr - ego[None], axis=2)                   # (J, T)
    jmin, imin = np.unravel_index(np.argmin(dist), dist.shape)
    tmin, dmin = t[imin], dist[jmin, imin]
    # Closest approach: the two vehicles joined by a line, and separation circles on the top view.
    a, b = ego[imin], intr[jmin, imin]
    ax3.plot([a[0], b[0]], [a[1], b[1]], [tmin, tmin], color="0.2", lw=1.2, ls=":")
    axt.plot([a[0], b[0]], [a[1], b[1]], color="0.2", lw=1.2, ls=":")
    th = np.linspace(0, 2 * np.pi, 97)
    axt.plot(a[0] + separation * np.cos(th), a[1] + separation * np.sin(th), color="k", lw=1.0, ls="--")
    for ax in (ax3, axt):
        for p, c in [(ego[0], "k")] + [(intr[j, 0], _intruder_color(j)) for j in range(intr.shape[0])]:
            if ax is ax3:
                ax.scatter([p[0]], [p[1]], [t[0]], color=c, marker="o", s=25)
            else:
                ax.plot([p[0]], [p[1]], "o", color=c, ms=5)
    handles.append(Line2D([], [], color="k", lw=1.0, ls="--",
                          label=f"separation {separation:g} m around the ego at closest approach"))
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("t [s]")
    ax3.set_zlim(t[0], t[-1])
    ax3.view_init(elev=22, azim=-62)
    _equal_xy_3d(ax3)
    ax3.set_title("Flown paths over the designed tubes, x-y over time" if chosen else
                  "Flown paths, x-y over time", fontsize=10)
    axt.set_xlabel("x [m]")
    axt.set_ylabel("y [m]")
    axt.set_aspect("equal", adjustable="datalim")
    axt.grid(True, lw=0.4, alpha=0.5)
    axt.set_title(f"Top view (dots: start; dotted: closest approach at t = {tmin:.2f} s)", fontsize=10)
    for j in range(intr.shape[0]):
        axd.plot(t, dist[j], color=_intruder_color(j), lw=2.0, label=f"|ego - {ids[j]}|")
    if nominal is not None:
        nt, nego, ndist = (np.asarray(x, dtype=float) for x in nominal)
        handles.append(axt.plot(nego[:, 0], nego[:, 1], color="0.45", lw=1.5, ls="--",
                                label="ego without the avoider")[0])
        for j in range(ndist.shape[0]):
            axd.plot(nt, ndist[j], color=_intruder_color(j), lw=1.3, ls="--", alpha=0.8,
                     label=f"|ego - {ids[j]}| without the avoider (min {ndist[j].min():.3f} m)")
    axd.axhline(separation, color="k", lw=1.2, label=f"separation {separation:g} m")
    axd.axhspan(0.0, separation, color=UNSAFE_COLOR, alpha=0.07, lw=0)
    col = SAFE_COLOR if dmin >= separation else UNSAFE_COLOR
    axd.plot([tmin], [dmin], "o", ms=7, mfc="none", mec=col, mew=2)
    axd.annotate(f"closest {dmin:.3f} m at t = {tmin:.2f} s", (tmin, dmin), xytext=(12, 14),
                 textcoords="offset points", fontsize=8, color=col,
                 bbox=dict(boxstyle="round,pad=0.2", fc="w", ec=col, alpha=0.9))
    axd.set_xlim(t[0], t[-1])
    if statics:
        handles += draw_statics(axt, statics, float(ego[0, 2]))
        draw_statics(ax3, statics, float(ego[0, 2]), (t[0], t[-1]))
    if axa is not None:
        _draw_alerts(axa, alerts, ids, t[-1])
    axt.legend(handles=handles, loc="best" if statics else "upper left", fontsize=7.5, framealpha=0.85)
    axd.set_ylim(0.0, max(dist.max(), separation) * 1.08)
    axd.set_xlabel("" if axa is not None else "t [s]")
    axd.set_ylabel("distance between vehicles [m]")
    axd.set_title("Distance between the ego and each intruder (flown)", fontsize=10)
    axd.grid(True, lw=0.4, alpha=0.5)
    axd.legend(loc="upper right", fontsize=8, framealpha=0.85)
    status = "kept" if dmin >= separation else "VIOLATED"
    fig.suptitle(title or f"Closed-loop flight: separation {status}, closest approach {dmin:.3f} m "
                 f"at t = {tmin:.2f} s (separation {separation:g} m)", fontsize=12, color=col)
    return _save(fig, path)
