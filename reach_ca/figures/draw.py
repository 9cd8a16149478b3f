"""The drawing helpers every figure shares: colours, exact x-y outlines of tubes, paths, the
static constraints, equal axes and saving a PNG with the Agg canvas.

Every set drawn is the exact x-y projection of a reachable set: `ReachTube.set_at` (or its stacked
form) gives the position set as an `EllipsoidSum`, and `EllipsoidSum.outline_2d` its boundary
(support points over a circle of directions). Nothing is replaced by an external ellipsoid, so
what looks separated in a picture is separated (in x-y; the verifier works in 3-D).

matplotlib only, no pyplot and no ROS: figures are `matplotlib.figure.Figure` objects rendered by
the Agg canvas, so importing this module changes no global backend and leaks no figures.

  tube_outlines(tube, dt, steps)  exact x-y outlines of a tube at its grid times
  draw_tube(ax, tube, ...)        those outlines on a 3-D (x, y, t) or a 2-D axes
  draw_statics(ax, statics)       the geofence (its cross-section) and static obstacles, 2-D or 3-D
  save(fig, path)                 render with Agg and write the PNG

Static constraints (core.static) are drawn in red: the geofence's cross-section at the ego's
height as a thick line (hatched on the outside), obstacles filled grey.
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
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from reach_ca.core.sets.ellipsoid import EllipsoidSum
from reach_ca.core.tubes.intruder import IntruderTube

__all__ = ["EGO_COLOR", "INTRUDER_COLORS", "CONTROL_COLORS", "NONLINEAR_COLOR", "SAFE_COLOR", "UNSAFE_COLOR",
           "STATIC_COLOR", "STATIC_STYLES", "OUTLINE_SAMPLES", "DPI", "tube_outlines", "draw_statics",
           "intruder_color", "xy_sets", "is_3d", "draw_tube", "draw_path", "equal_xy_3d", "save"]

EGO_COLOR = "#1f77b4"
INTRUDER_COLORS = ("#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22")
CONTROL_COLORS = ("#ff7f0e", "#2ca02c", "#17becf")
NONLINEAR_COLOR = "#222222"
SAFE_COLOR, UNSAFE_COLOR = "#2ca02c", "#d62728"
OUTLINE_SAMPLES = 96
DPI = 120
STATIC_COLOR = "#b2182b"
STATIC_STYLES = ("-.", ":", (0, (5, 1, 1, 1, 1, 1)))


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
    three = is_3d(ax)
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
            _draw_fence_2d(ax, edges, pts, centre, half)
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


def _draw_fence_2d(ax, edges, pts, centre, half: float) -> None:
    """The geofence's faces as thick lines and everything outside its section `pts` (P, 2+)
    hatched, over a square of half-width 3 `half` (m) around `centre`."""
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


def intruder_color(j: int) -> str:
    return INTRUDER_COLORS[j % len(INTRUDER_COLORS)]

# --------------------------------------------------------------------------- sets in x-y

def xy_sets(tube, phase: float, ks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x-y position sets of an ego ReachTube or an IntruderTube at times k dt + phase, stacked."""
    if isinstance(tube, IntruderTube):
        c, q, w = tube.stacked_sets(phase, ks)
        return c[:, :2], q[:, :, :2, :2], w
    return tube.stacked_sets(phase, ks, tube.model.C[:2])


def tube_outlines(tube, dt: float, steps: int, samples: int = OUTLINE_SAMPLES):
    """Exact x-y outlines of `tube` (ReachTube of the ego, or IntruderTube) at t_k = k dt,
    k = 0..steps. Returns times (K,) s, outlines (K, samples, 2) m, centres (K, 2) m."""
    ks = np.arange(steps + 1)
    c, q, w = xy_sets(tube, 0.0, ks)
    outlines = np.stack([EllipsoidSum(c[i], q[i], w[i]).outline_2d(samples) for i in range(len(ks))])
    return ks * dt, outlines, c



# --------------------------------------------------------------------------- tubes

def is_3d(ax) -> bool:
    return getattr(ax, "name", "") == "3d"


def draw_tube(ax, tube, dt: float, steps: int, color: str, t0: float = 0.0, fill: float = 0.06,
               lw: float = 0.8, alpha: float = 0.75, t_max: float = np.inf):
    times, outlines, _ = tube_outlines(tube, dt, steps)
    times = times + t0
    keep = times <= t_max + 1e-9
    times, outlines = times[keep], outlines[keep]
    if is_3d(ax):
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


def draw_path(ax, times, xy, color, start: bool = False, **kw):
    """A path in x-y (over time on a 3-D axes); `start` marks its first point with a dot."""
    if is_3d(ax):
        out = ax.plot(xy[:, 0], xy[:, 1], times, color=color, **kw)
        if start:
            ax.scatter([xy[0, 0]], [xy[0, 1]], [times[0]], color=color, s=22, depthshade=False)
        return out
    out = ax.plot(xy[:, 0], xy[:, 1], color=color, **kw)
    if start:
        ax.plot([xy[0, 0]], [xy[0, 1]], "o", color=color, ms=5)
    return out



def equal_xy_3d(ax):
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




def save(fig: Figure, path) -> Path:
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)  # render with Agg whatever pyplot's backend is
    fig.savefig(path, dpi=DPI)
    return path
