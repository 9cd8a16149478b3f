"""The figures of flights: one vehicle's closed-loop encounter, and a fleet (core.sim.fleet.FleetLog).

  flight_figure(times, ego, intruders, ...)  the flown paths over the designed tubes (x-y over
                                             time, and a top view), the distance to each intruder
                                             over time, and the graded alerts per track
  fleet_figure(log, path)                    a fleet: the paths from above, the smallest distances
                                             over time, and the cooperation rules that fired

The drawing helpers (colours, exact tube outlines, paths, static constraints, saving) are
reach_ca.figures.draw, shared with the design figure (reach_ca.figures.plot). matplotlib only,
no pyplot and no ROS.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from reach_ca.core.tubes.reach import ReachTube
from reach_ca.figures.draw import (EGO_COLOR, INTRUDER_COLORS, SAFE_COLOR, UNSAFE_COLOR, draw_path, draw_statics,
                                   draw_tube, equal_xy_3d, intruder_color, save)

__all__ = ["flight_figure", "fleet_figure", "ALERT_COLORS", "RULE_STYLE"]

ALERT_COLORS = {"none": "#f0f0f0", "preventive": "#fee08b", "corrective": "#fc8d59", "warning": "#d73027"}
# rule -> (marker, colour, label)
RULE_STYLE = {
    "first contact": ("o", "#1f77b4", "first contact"),
    "hold": ("s", "#ff7f0e", "hold the commitment"),
    "renewed": ("D", "#9467bd", "renewed"),
    "keep priority": ("^", "#2ca02c", "keep (priority)"),
    "yield": ("v", "#8c564b", "yield"),
    "link lost": ("x", "#7f7f7f", "link lost"),
    "recheck": ("+", "#17becf", "recheck"),
}
PATH_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22",
               "#7f7f7f", "#aec7e8", "#ffbb78", "#98df8a")


# --------------------------------------------------------------------------- one vehicle's flight

def flight_figure(times, ego_positions, intruder_positions, tubes=None, separation: float = 1.0,
                  path="flight.png", title: str | None = None, max_tubes: int = 3,
                  intruder_ids=None, nominal=None, statics=None, alerts=None) -> Path:
    """The flown closed-loop encounter over the designed tubes, and the distance between vehicles.

    times (T,) s; ego_positions (T, 3) m; intruder_positions (J, T, 3) m (or (T, 3) for one);
    tubes: None or a list of (t0 s, ego ReachTube, [IntruderTube]) designed at t0 (receding
    horizon), or FlightLog.tubes as it is ((start, ControlTube, Plan)); at most `max_tubes` of
    them, evenly spread, are drawn (outline every step, placed at t0 + k dt). separation (m).
    intruder_ids: the track ids of the rows of intruder_positions (FlightLog.intruder_ids), used
    for labels and to colour each predicted tube like its flown path (tubes are matched by
    IntruderTube.track_id; without ids, by order). Panels: (x, y, t) with the tubes, a top view,
    and the distance between the ego and each intruder over time with the separation line.
    nominal: optionally the same encounter flown without the avoider, (times (T',), ego (T', 3),
    distance (J, T')), drawn dashed in the top view and the distance panel for contrast.
    statics: the static constraints (core.static, world frame) drawn in both path panels.
    alerts: [(t s, track id, level)] the graded alert shown per track at each plan
    (core.alerts), drawn as coloured bars per track under the distance panel. Returns the path.
    """
    t, ego, intr, ids = _flight_arrays(times, ego_positions, intruder_positions, intruder_ids)
    alerts = list(alerts or ())
    fig, (ax3, axt, axd, axa) = _flight_axes(bool(alerts))
    chosen = _chosen_tubes(tubes, t[-1], max_tubes)
    tube_handles = _draw_designed(ax3, axt, chosen, t[-1], _tube_colors(ids, intruder_ids is not None))
    handles = _draw_flown(ax3, axt, t, ego, intr, ids) + tube_handles      # the paths over the tubes
    dist = np.linalg.norm(intr - ego[None], axis=2)                   # (J, T)
    handles.append(_draw_closest(ax3, axt, t, ego, intr, dist, separation))
    tmin, dmin = _closest(t, dist)
    _frame_paths(ax3, axt, t, bool(chosen), tmin)
    if nominal is not None:
        handles.append(_draw_nominal_path(axt, nominal))
    _draw_distances(axd, t, dist, ids, separation, nominal, has_alerts=axa is not None)
    if statics:
        handles += draw_statics(axt, statics, float(ego[0, 2]))
        draw_statics(ax3, statics, float(ego[0, 2]), (t[0], t[-1]))
    if axa is not None:
        _draw_alerts(axa, alerts, ids, t[-1])
    axt.legend(handles=handles, loc="best" if statics else "upper left", fontsize=7.5, framealpha=0.85)
    col = SAFE_COLOR if dmin >= separation else UNSAFE_COLOR
    status = "kept" if dmin >= separation else "VIOLATED"
    fig.suptitle(title or f"Closed-loop flight: separation {status}, closest approach {dmin:.3f} m "
                 f"at t = {tmin:.2f} s (separation {separation:g} m)", fontsize=12, color=col)
    return save(fig, path)


def _flight_arrays(times, ego_positions, intruder_positions, intruder_ids):
    """times (T,), ego (T, 3), intruders (J, T, 3) as float arrays and the J labels; ValueError
    saying which shapes were given when they do not fit together."""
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
    return t, ego, intr, ids


def _flight_axes(alerts: bool):
    """The figure and its axes: (x, y, t) 3-D, top view, distance, and the alerts (or None)."""
    fig = Figure(figsize=(14, 10.8 if alerts else 10), layout="constrained")
    gs = fig.add_gridspec(3 if alerts else 2, 2, height_ratios=(1.35, 1.0, 0.28) if alerts else (1.35, 1.0))
    ax3 = fig.add_subplot(gs[0, 0], projection="3d")
    axt = fig.add_subplot(gs[0, 1])
    axd = fig.add_subplot(gs[1, :])
    axa = fig.add_subplot(gs[2, :], sharex=axd) if alerts else None
    return fig, (ax3, axt, axd, axa)


def _tube_colors(ids: list, by_id: bool):
    """colour(j, intruder tube): its flown path's colour, matched by track id when ids were given."""
    def color(j: int, it) -> str:
        name = getattr(it, "track_id", None)
        return intruder_color(ids.index(name) if by_id and name in ids else j)
    return color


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


def _chosen_tubes(tubes, t_end: float, max_tubes: int) -> list:
    """At most `max_tubes` entries, evenly spread over the flight."""
    entries = _tube_entries(tubes)
    # Tubes that start late in the flight would show only a sliver: prefer those with at least
    # half their horizon inside it.
    inside = [e for e in entries if e[0] + 0.5 * e[1].horizon <= t_end + 1e-9]
    entries = inside or entries
    if not entries:
        return []
    idx = np.unique(np.linspace(0, len(entries) - 1, min(max_tubes, len(entries))).round().astype(int))
    return [entries[i] for i in idx]


def _draw_designed(ax3, axt, chosen: list, t_end: float, tube_color) -> list:
    """The chosen designed ego tubes and predicted intruder tubes on both path panels; their handles."""
    for t0, etube, itubes in chosen:
        dt, steps = etube.controls.dt, etube.controls.steps
        for ax in (ax3, axt):
            draw_tube(ax, etube, dt, steps, EGO_COLOR, t0=t0, fill=0.04, lw=0.6, alpha=0.55, t_max=t_end)
            for j, it in enumerate(itubes):
                draw_tube(ax, it, dt, steps, tube_color(j, it), t0=t0, fill=0.04, lw=0.6, alpha=0.55, t_max=t_end)
    if not chosen:
        return []
    starts = ", ".join(f"{c[0]:.1f}" for c in chosen)
    return [Patch(facecolor=EGO_COLOR, alpha=0.3, label=f"designed ego tubes (t0 = {starts} s)"),
            Patch(facecolor=INTRUDER_COLORS[0], alpha=0.3, label="predicted intruder tubes")]


def _draw_flown(ax3, axt, t, ego, intr, ids) -> list:
    """The flown paths on both path panels; their handles (the ego first)."""
    for ax in (ax3, axt):
        draw_path(ax, t, ego[:, :2], "k", lw=2.4)
        for j in range(intr.shape[0]):
            draw_path(ax, t, intr[j, :, :2], intruder_color(j), lw=2.4)
    return [Line2D([], [], color="k", lw=2.4, label="ego, flown")] + [
        Line2D([], [], color=intruder_color(j), lw=2.4, label=f"{ids[j]}, flown") for j in range(intr.shape[0])]


def _closest(t, dist) -> tuple[float, float]:
    """(time s, distance m) of the closest approach over every intruder."""
    jmin, imin = np.unravel_index(np.argmin(dist), dist.shape)
    return t[imin], dist[jmin, imin]


def _draw_closest(ax3, axt, t, ego, intr, dist, separation: float):
    """The closest approach: the two vehicles joined by a line, the separation circle on the top
    view, and the start dots; the circle's handle."""
    jmin, imin = np.unravel_index(np.argmin(dist), dist.shape)
    tmin = t[imin]
    a, b = ego[imin], intr[jmin, imin]
    ax3.plot([a[0], b[0]], [a[1], b[1]], [tmin, tmin], color="0.2", lw=1.2, ls=":")
    axt.plot([a[0], b[0]], [a[1], b[1]], color="0.2", lw=1.2, ls=":")
    th = np.linspace(0, 2 * np.pi, 97)
    axt.plot(a[0] + separation * np.cos(th), a[1] + separation * np.sin(th), color="k", lw=1.0, ls="--")
    for p, c in [(ego[0], "k")] + [(intr[j, 0], intruder_color(j)) for j in range(intr.shape[0])]:
        ax3.scatter([p[0]], [p[1]], [t[0]], color=c, marker="o", s=25)
        axt.plot([p[0]], [p[1]], "o", color=c, ms=5)
    return Line2D([], [], color="k", lw=1.0, ls="--",
                  label=f"separation {separation:g} m around the ego at closest approach")


def _frame_paths(ax3, axt, t, with_tubes: bool, tmin: float) -> None:
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("t [s]")
    ax3.set_zlim(t[0], t[-1])
    ax3.view_init(elev=22, azim=-62)
    equal_xy_3d(ax3)
    ax3.set_title("Flown paths over the designed tubes, x-y over time" if with_tubes else
                  "Flown paths, x-y over time", fontsize=10)
    axt.set_xlabel("x [m]")
    axt.set_ylabel("y [m]")
    axt.set_aspect("equal", adjustable="datalim")
    axt.grid(True, lw=0.4, alpha=0.5)
    axt.set_title(f"Top view (dots: start; dotted: closest approach at t = {tmin:.2f} s)", fontsize=10)


def _draw_nominal_path(axt, nominal):
    """The ego's path flown without the avoider, dashed on the top view; its handle."""
    nego = np.asarray(nominal[1], dtype=float)
    return axt.plot(nego[:, 0], nego[:, 1], color="0.45", lw=1.5, ls="--", label="ego without the avoider")[0]


def _draw_distances(axd, t, dist, ids, separation: float, nominal, has_alerts: bool) -> None:
    """The distance to each intruder over time (and without the avoider, dashed), the separation
    and the closest approach marked."""
    for j in range(dist.shape[0]):
        axd.plot(t, dist[j], color=intruder_color(j), lw=2.0, label=f"|ego - {ids[j]}|")
    if nominal is not None:
        nt, ndist = np.asarray(nominal[0], dtype=float), np.asarray(nominal[2], dtype=float)
        for j in range(ndist.shape[0]):
            axd.plot(nt, ndist[j], color=intruder_color(j), lw=1.3, ls="--", alpha=0.8,
                     label=f"|ego - {ids[j]}| without the avoider (min {ndist[j].min():.3f} m)")
    tmin, dmin = _closest(t, dist)
    axd.axhline(separation, color="k", lw=1.2, label=f"separation {separation:g} m")
    axd.axhspan(0.0, separation, color=UNSAFE_COLOR, alpha=0.07, lw=0)
    col = SAFE_COLOR if dmin >= separation else UNSAFE_COLOR
    axd.plot([tmin], [dmin], "o", ms=7, mfc="none", mec=col, mew=2)
    axd.annotate(f"closest {dmin:.3f} m at t = {tmin:.2f} s", (tmin, dmin), xytext=(12, 14),
                 textcoords="offset points", fontsize=8, color=col,
                 bbox=dict(boxstyle="round,pad=0.2", fc="w", ec=col, alpha=0.9))
    axd.set_xlim(t[0], t[-1])
    axd.set_ylim(0.0, max(dist.max(), separation) * 1.08)
    axd.set_xlabel("" if has_alerts else "t [s]")
    axd.set_ylabel("distance between vehicles [m]")
    axd.set_title("Distance between the ego and each intruder (flown)", fontsize=10)
    axd.grid(True, lw=0.4, alpha=0.5)
    axd.legend(loc="upper right", fontsize=8, framealpha=0.85)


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


# --------------------------------------------------------------------------- a fleet

def fleet_figure(log, path, title: str = "", rules_title: str | None = None) -> Path:
    """Write the figure of `log` (a FleetLog: times (T,) s, positions (K, T, 3) m, intruders
    (J, T, 3) m, plans per vehicle) to `path` (PNG); `rules_title` replaces the title of the
    rules panel (e.g. for a method that has no plans). Three panels a person reads at a glance:
    the paths from above (a dot every 2 s, start hollow, goal a cross, intruders dashed), the
    smallest distance between any two vehicles over time (and to each non-cooperative intruder)
    against the separation, and which cooperation rules fired when, one row per vehicle (the
    steady `nested` commitments are not drawn; unsafe plans are). Returns the path."""
    fig = Figure(figsize=(15, 5.2))
    ax_path, ax_dist, ax_rule = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.1, 1.0, 1.0]})
    _fleet_paths(ax_path, log)
    _fleet_distances(ax_dist, log)
    _fleet_rules(ax_rule, log, rules_title)
    s = log.summary()
    arrived = f"all at goals by {s['time_all_arrived_s']:.1f} s" if s["all_arrived"] else \
        f"{sum(a is not None for a in s['arrival_times_s'])} of {s['vehicles']} reached their goals"
    fig.suptitle(f"{title}  {s['vehicles']} vehicles: "
                 f"closest {s['smallest_pair_distance_m']:.2f} m (separation {log.separation:g} m), "
                 f"{s['losses_of_separation']} losses of separation, {arrived}", fontsize=11)
    fig.tight_layout()
    return save(fig, path)


def _fleet_paths(ax, log) -> None:
    every = max(1, int(round(2.0 / (log.times[1] - log.times[0]))))
    for k, vid in enumerate(log.ids):
        color = PATH_COLORS[k % len(PATH_COLORS)]
        xy = log.positions[k, :, :2]
        ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.6, label=vid)
        ax.plot(xy[::every, 0], xy[::every, 1], ".", color=color, ms=4)
        ax.plot(*xy[0], "o", mfc="none", color=color, ms=8)
        ax.plot(*log.goals[k, :2], "x", color=color, ms=9, mew=2)
    for j, iid in enumerate(log.intruder_ids):
        xy = log.intruders[j, :, :2]
        ax.plot(xy[:, 0], xy[:, 1], "--", color=UNSAFE_COLOR, lw=1.4, label=f"{iid} (non-cooperative)")
        ax.plot(xy[::every, 0], xy[::every, 1], ".", color=UNSAFE_COLOR, ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("paths from above (dot every 2 s, o start, x goal)")
    ax.legend(fontsize=7, loc="best", ncol=2)
    ax.grid(alpha=0.3)


def _fleet_distances(ax, log) -> None:
    smallest = log.smallest_pair_distance()
    ax.plot(log.times, smallest, color="#1f77b4", lw=1.8, label="closest two vehicles")
    di = log.intruder_distances()
    if di.size:
        ax.plot(log.times, di.min(axis=0).min(axis=0), color=UNSAFE_COLOR, lw=1.4, ls="--",
                label="closest vehicle to an intruder")
    ax.axhline(log.separation, color="k", lw=1.2, ls=":", label=f"separation {log.separation:g} m")
    t = int(np.argmin(smallest))
    ax.annotate(f"{smallest[t]:.2f} m at {log.times[t]:.1f} s", (log.times[t], smallest[t]),
                xytext=(10, 25), textcoords="offset points", arrowprops={"arrowstyle": "->"}, fontsize=8)
    arrive = log.arrival_times()
    for a in arrive[np.isfinite(arrive)]:
        ax.axvline(a, color="#2ca02c", lw=0.6, alpha=0.5)
    ax.set_ylim(0, max(4 * log.separation, min(float(np.nanmax(smallest[np.isfinite(smallest)])), 60.0)))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("distance (m)")
    ax.set_title("smallest distances (green: a vehicle arrives)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)


def _rule_key(rule: str) -> str | None:
    return next((key for key in RULE_STYLE if rule.startswith(key)), None)


def _fleet_rules(ax, log, rules_title: str | None) -> None:
    used = set()
    for k, plans in enumerate(log.plans):
        for p in plans:
            for rule in p[5]:
                key = _rule_key(rule)
                if key is None:
                    continue
                marker, color, _ = RULE_STYLE[key]
                ax.plot(p[0], k, marker, color=color, ms=6, mfc="none" if key == "hold" else color)
                used.add(key)
            if p[1] == "ERROR":
                ax.plot(p[0], k + 0.3, "|", color=UNSAFE_COLOR, ms=8, mew=2)
                used.add("unsafe")
    handles = [Line2D([], [], marker=RULE_STYLE[k][0], color=RULE_STYLE[k][1], ls="none", label=RULE_STYLE[k][2])
               for k in RULE_STYLE if k in used]
    if "unsafe" in used:
        handles.append(Line2D([], [], marker="|", color=UNSAFE_COLOR, ls="none", mew=2, label="unsafe plan"))
    ax.set_yticks(range(len(log.ids)))
    ax.set_yticklabels(log.ids)
    ax.set_ylim(-0.7, len(log.ids) - 0.3)
    ax.set_xlim(log.times[0], log.times[-1])
    ax.set_xlabel("time (s)")
    ax.set_title(rules_title or ("rules fired (steady nesting not drawn)" if log.cooperate
                                 else "cooperation off: peers predicted at constant velocity"))
    if handles:
        ax.legend(handles=handles, fontsize=7, loc="upper right")
    ax.grid(alpha=0.3, axis="x")
