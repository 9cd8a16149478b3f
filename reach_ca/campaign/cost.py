"""The cost of avoiding in a campaign (core.sim.cost, docs/math.md section 17): its columns per
encounter, their distributions in summary.json, the printed lines and the figure DIR/cost.png.

Every encounter's mitigated flight is measured against its own nominal flight (the same seed and
noise, no avoider): the cost_* columns. The distributions are over the encounters without an
error; the goal rate counts those whose nominal flight reaches the goal.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from reach_ca.core.sim.cost import COST_COLUMNS, CostSettings, avoidance_cost

__all__ = ["COST_COLUMNS", "cost_columns", "cost_summary", "cost_lines", "plot_cost", "COST_TARGETS"]

# The targets of the progress objective on the realistic base (docs/campaign.md).
COST_TARGETS = {"closest_ratio_median_le": 1.6, "extra_path_median_le": 0.05, "extra_path_p95_le": 0.15,
                "in_time_ge": 0.98}


def cost_columns(times, ego, intruders, nominal_times, nominal_ego, goal, separation: float,
                 settings: CostSettings = CostSettings()) -> dict:
    """The cost_* columns of one encounter (core.sim.cost.avoidance_cost); in_time as 1/0, blank
    when the nominal flight does not reach the goal, NaN measures blank."""
    c = avoidance_cost(times, ego, intruders, nominal_times, nominal_ego, goal, separation, settings).as_dict()
    out = {}
    for col in COST_COLUMNS:
        v = c[col.removeprefix("cost_")]
        if col == "cost_in_time":
            out[col] = "" if v is None else int(v)
        else:
            out[col] = "" if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)
    return out


def _values(rows: list[dict], col: str) -> np.ndarray:
    return np.array([float(r[col]) for r in rows if r.get(col, "") != ""], dtype=float)


def _stats(v: np.ndarray) -> dict:
    if v.size == 0:
        return {"count": 0, "min": None, "median": None, "p90": None, "p95": None, "max": None}
    q = np.quantile(v, [0.5, 0.9, 0.95])
    return {"count": int(v.size), "min": float(v.min()), "median": float(q[0]), "p90": float(q[1]),
            "p95": float(q[2]), "max": float(v.max())}


def cost_summary(ok: list[dict]) -> dict:
    """The distributions of the cost columns over `ok` (rows without an error) and the targets."""
    out = {col.removeprefix("cost_"): _stats(_values(ok, col)) for col in COST_COLUMNS if col != "cost_in_time"}
    judged = [r for r in ok if r.get("cost_in_time", "") != ""]
    in_time = sum(int(r["cost_in_time"]) for r in judged)
    out["in_time"] = {"count": in_time, "of": len(judged), "rate": in_time / len(judged) if judged else None,
                      "allowance_s": CostSettings().allowance}
    med = out["closest_ratio"]["median"]
    ext = out["extra_path_ratio"]
    t = COST_TARGETS
    out["targets"] = {
        "closest_ratio_median_le_1.6": med is not None and med <= t["closest_ratio_median_le"],
        "extra_path_median_le_5pct": ext["median"] is not None and ext["median"] <= t["extra_path_median_le"],
        "extra_path_p95_le_15pct": ext["p95"] is not None and ext["p95"] <= t["extra_path_p95_le"],
        "in_time_ge_98pct": out["in_time"]["rate"] is not None and out["in_time"]["rate"] >= t["in_time_ge"],
    }
    return out


def cost_lines(c: dict | None) -> list[str]:
    """The printed lines of the cost block (none when the rows carry no cost columns)."""
    if not c or not c["closest_ratio"]["count"]:
        return []

    def dist(key, scale=1.0, unit=""):
        s = c[key]
        return (f"median {scale * s['median']:.2f}{unit}, p95 {scale * s['p95']:.2f}{unit}, "
                f"max {scale * s['max']:.2f}{unit}") if s["count"] else "n/a"
    it = c["in_time"]
    rate = "n/a" if it["rate"] is None else f"{it['count']}/{it['of']} = {100 * it['rate']:.1f}%"
    return [f"cost: closest      {dist('closest_ratio')} separations (least {c['closest_ratio']['min']:.2f})",
            f"cost: extra path   {dist('extra_path_ratio', 100, ' %')}",
            f"cost: goal         in time (nominal + {it['allowance_s']:g} s) {rate}; delay {dist('delay', 1, ' s')}",
            f"cost: deviation    {dist('max_deviation', 1, ' m')}; away from the goal "
            f"{dist('away_from_goal', 1, ' m')}; avoiding {dist('avoiding_time', 1, ' s')}",
            "cost: targets      " + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in c["targets"].items())]


def plot_cost(ok: list[dict], path: Path) -> Path | None:
    """Four histograms: closest approach over the separation, extra path (%), delay to the goal
    (s), largest deviation from the nominal path (m). None when no row has the columns."""
    if not ok or _values(ok, "cost_closest_ratio").size == 0:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(18, 4))
    panels = [("cost_closest_ratio", 1.0, "closest approach / separation", 1.6),
              ("cost_extra_path_ratio", 100.0, "extra path (% of the nominal)", 5.0),
              ("cost_delay", 1.0, "delay to the goal (s)", 5.0),
              ("cost_max_deviation", 1.0, "largest deviation from the nominal path (m)", None)]
    for a, (col, scale, label, target) in zip(ax, panels):
        v = scale * _values(ok, col)
        a.hist(v, bins=30, color="tab:blue", alpha=0.8)
        if v.size:
            a.axvline(np.median(v), color="k", lw=1.5, label=f"median {np.median(v):.2f}")
        if target is not None:
            a.axvline(target, color="tab:red", ls="--", lw=1.2, label=f"target {target:g}")
        a.set_xlabel(label)
        a.legend(fontsize=8)
    ax[0].set_ylabel("encounters")
    fig.suptitle(f"the cost of avoiding over {len(ok)} encounters (mitigated against its nominal flight)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
