"""The figure of a fleet flight (core.fleet.FleetLog): paths, smallest distances, rules fired.

Three panels a person reads at a glance: the paths from above (a dot every 2 s, start hollow,
goal a cross, intruders dashed), the smallest distance between any two vehicles over time (and
to each non-cooperative intruder) against the separation, and which cooperation rules fired
when, one row per vehicle (the steady `nested` commitments are not drawn; unsafe plans are).
matplotlib only, no pyplot, like reach_ca.figures.plot.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from reach_ca.figures.plot import UNSAFE_COLOR, _save

__all__ = ["fleet_figure", "RULE_STYLE"]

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


def _rule_key(rule: str) -> str | None:
    return next((key for key in RULE_STYLE if rule.startswith(key)), None)


def fleet_figure(log, path, title: str = "", rules_title: str | None = None) -> Path:
    """Write the figure of `log` (a FleetLog) to `path` (PNG); `rules_title` replaces the
    title of the rules panel (e.g. for a method that has no plans)."""
    fig = Figure(figsize=(15, 5.2))
    ax_path, ax_dist, ax_rule = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.1, 1.0, 1.0]})
    every = max(1, int(round(2.0 / (log.times[1] - log.times[0]))))
    for k, vid in enumerate(log.ids):
        color = PATH_COLORS[k % len(PATH_COLORS)]
        xy = log.positions[k, :, :2]
        ax_path.plot(xy[:, 0], xy[:, 1], color=color, lw=1.6, label=vid)
        ax_path.plot(xy[::every, 0], xy[::every, 1], ".", color=color, ms=4)
        ax_path.plot(*xy[0], "o", mfc="none", color=color, ms=8)
        ax_path.plot(*log.goals[k, :2], "x", color=color, ms=9, mew=2)
    for j, iid in enumerate(log.intruder_ids):
        xy = log.intruders[j, :, :2]
        ax_path.plot(xy[:, 0], xy[:, 1], "--", color=UNSAFE_COLOR, lw=1.4, label=f"{iid} (non-cooperative)")
        ax_path.plot(xy[::every, 0], xy[::every, 1], ".", color=UNSAFE_COLOR, ms=4)
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.set_xlabel("x (m)")
    ax_path.set_ylabel("y (m)")
    ax_path.set_title("paths from above (dot every 2 s, o start, x goal)")
    ax_path.legend(fontsize=7, loc="best", ncol=2)
    ax_path.grid(alpha=0.3)

    smallest = log.smallest_pair_distance()
    ax_dist.plot(log.times, smallest, color="#1f77b4", lw=1.8, label="closest two vehicles")
    di = log.intruder_distances()
    if di.size:
        ax_dist.plot(log.times, di.min(axis=0).min(axis=0), color=UNSAFE_COLOR, lw=1.4, ls="--",
                     label="closest vehicle to an intruder")
    ax_dist.axhline(log.separation, color="k", lw=1.2, ls=":", label=f"separation {log.separation:g} m")
    t = int(np.argmin(smallest))
    ax_dist.annotate(f"{smallest[t]:.2f} m at {log.times[t]:.1f} s", (log.times[t], smallest[t]),
                     xytext=(10, 25), textcoords="offset points", arrowprops={"arrowstyle": "->"}, fontsize=8)
    arrive = log.arrival_times()
    for a in arrive[np.isfinite(arrive)]:
        ax_dist.axvline(a, color="#2ca02c", lw=0.6, alpha=0.5)
    ax_dist.set_ylim(0, max(4 * log.separation, min(float(np.nanmax(smallest[np.isfinite(smallest)])), 60.0)))
    ax_dist.set_xlabel("time (s)")
    ax_dist.set_ylabel("distance (m)")
    ax_dist.set_title("smallest distances (green: a vehicle arrives)")
    ax_dist.legend(fontsize=8, loc="upper right")
    ax_dist.grid(alpha=0.3)

    used = set()
    for k, plans in enumerate(log.plans):
        for p in plans:
            for rule in p[5]:
                key = _rule_key(rule)
                if key is None:
                    continue
                marker, color, _ = RULE_STYLE[key]
                ax_rule.plot(p[0], k, marker, color=color, ms=6, mfc="none" if key == "hold" else color)
                used.add(key)
            if p[1] == "ERROR":
                ax_rule.plot(p[0], k + 0.3, "|", color=UNSAFE_COLOR, ms=8, mew=2)
                used.add("unsafe")
    handles = [Line2D([], [], marker=RULE_STYLE[k][0], color=RULE_STYLE[k][1], ls="none", label=RULE_STYLE[k][2])
               for k in RULE_STYLE if k in used]
    if "unsafe" in used:
        handles.append(Line2D([], [], marker="|", color=UNSAFE_COLOR, ls="none", mew=2, label="unsafe plan"))
    ax_rule.set_yticks(range(len(log.ids)))
    ax_rule.set_yticklabels(log.ids)
    ax_rule.set_ylim(-0.7, len(log.ids) - 0.3)
    ax_rule.set_xlim(log.times[0], log.times[-1])
    ax_rule.set_xlabel("time (s)")
    ax_rule.set_title(rules_title or ("rules fired (steady nesting not drawn)" if log.cooperate
                                      else "cooperation off: peers predicted at constant velocity"))
    if handles:
        ax_rule.legend(handles=handles, fontsize=7, loc="upper right")
    ax_rule.grid(alpha=0.3, axis="x")
    s = log.summary()
    arrived = f"all at goals by {s['time_all_arrived_s']:.1f} s" if s["all_arrived"] else \
        f"{sum(a is not None for a in s['arrival_times_s'])} of {s['vehicles']} reached their goals"
    fig.suptitle(f"{title}  {s['vehicles']} vehicles: "
                 f"closest {s['smallest_pair_distance_m']:.2f} m (separation {log.separation:g} m), "
                 f"{s['losses_of_separation']} losses of separation, {arrived}", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)
