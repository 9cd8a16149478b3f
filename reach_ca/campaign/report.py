"""What a campaign writes and prints: encounters.csv, summary.json (JSON-safe), summary.png and
the text summary."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from reach_ca.campaign.cost import COST_COLUMNS, cost_lines, plot_cost
from reach_ca.campaign.flight import ALERT_COLUMNS, NOMINAL_ALERT_COLUMNS
from reach_ca.campaign.sampling import MAX_INTRUDERS
from reach_ca.campaign.statistics import _rate


# The air of the encounter (schema 3): the steady wind's speed (m/s) and the azimuth it blows
# toward (deg, ENU, 0 = +x, the ego's course), the gusts' intensity (m/s); 0 in calm air.
AIR_COLUMNS = ("wind_speed", "wind_direction_deg", "gust_sigma")
CSV_COLUMNS = (
    ["index", "seed", "flight_seed", "n_intruders", "ego_speed", "position_noise", "velocity_noise"]
    + list(AIR_COLUMNS)
    + [f"{n}_{j}" for j in range(1, MAX_INTRUDERS + 1)
       for n in ("kind", "course", "climb", "speed", "cpa_time", "miss", "miss_angle")]
    + ["relative_speeds", "start_distances", "nominal_min_distance", "nominal_closest_time", "nominal_closest_intruder",
       "nominal_violation", "mitigated_min_distance", "mitigated_closest_time", "mitigated_closest_intruder",
       "mitigated_violation", "mitigated_margin", "separation", "flight_time", "ended_early", "plans",
       "plans_ok", "plans_warn", "plans_error", "unsafe_plans", "declared_unsafe_in_advance",
       "first_unsafe_time", "first_unsafe_margin", "worst_verified_margin", "fallbacks", "previous_tubes",
       "all_plans_safe"]
    + list(ALERT_COLUMNS) + NOMINAL_ALERT_COLUMNS + list(COST_COLUMNS)
    + ["solve_time_mean", "solve_time_max", "plan_time_mean", "plan_time_max", "plans_over_0_2s", "nominal_time_s",
       "mitigated_time_s", "shadow_time_s", "wall_time_s", "first_unsafe_message", "worst_message", "error"]
)
# The columns that measure wall time: they differ between two flights of the same encounter (the
# rest does not; reach_ca/campaign/store.py, OUTCOME_COLUMNS).
TIMING_COLUMNS = ("solve_time_mean", "solve_time_max", "plan_time_mean", "plan_time_max", "plans_over_0_2s",
                  "nominal_time_s", "mitigated_time_s", "shadow_time_s", "wall_time_s")


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in sorted(rows, key=lambda r: (int(r["seed"]), int(r["index"]))):
            w.writerow({k: _fmt(r.get(k, "")) for k in CSV_COLUMNS})


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else ""
    return v


def plot_summary(rows: list[dict], summary: dict, path: Path) -> Path:
    """Six panels: nominal vs mitigated min distance; mitigated margins; violation rates with
    exact 95 percent intervals; plan wall times; how far ahead of each loss of separation each
    alert level came; the alerts raised in encounters that never came near. Beside it, cost.png:
    the cost of avoiding (campaign.cost.plot_cost), when the rows carry its columns."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if not r.get("error")]
    fig, ax = plt.subplots(2, 3, figsize=(17, 9))
    _plot_distances(ax[0, 0], ok, float(ok[0]["separation"]) if ok else 1.0)
    _plot_margins(ax[0, 1], ok)
    _plot_rates(ax[1, 0], summary)
    _plot_plan_times(ax[1, 1], ok, summary["timing"])
    _plot_alert_leads(ax[0, 2], ok)
    _plot_nuisance(ax[1, 2], summary)
    fig.suptitle(f"reach-ca campaign: {summary['flown']} encounters, nominal vs mitigated", fontsize=13)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    plot_cost(ok, Path(path).with_name("cost.png"))
    return path


def _plot_distances(a, ok: list[dict], sep: float) -> None:
    """Nominal against mitigated min distance (m) per encounter, by what its plans said."""
    groups = (("reported safe (all plans OK)", lambda r: int(r["all_plans_safe"]), "tab:green", "o"),
              ("declared unsafe in advance", lambda r: int(r["declared_unsafe_in_advance"]), "tab:red", "x"),
              ("other (WARN/ERROR, none unsafe in advance)", lambda r: not int(r["all_plans_safe"]) and
               not int(r["declared_unsafe_in_advance"]), "tab:orange", "^"))
    for name, sel, color, marker in groups:
        pts = [(float(r["nominal_min_distance"]), float(r["mitigated_min_distance"])) for r in ok if sel(r)]
        if pts:
            x, y = zip(*pts)
            a.scatter(x, y, s=10, c=color, marker=marker, alpha=0.7, label=f"{name} ({len(pts)})")
    a.axvline(sep, color="k", ls="--", lw=1)
    a.axhline(sep, color="k", ls="--", lw=1)
    a.set_xlabel("nominal min distance [m]")
    a.set_ylabel("mitigated min distance [m]")
    a.set_title(f"min distance per encounter (separation {sep:g} m dashed)")
    a.legend(fontsize=8)


def _plot_margins(a, ok: list[dict]) -> None:
    """The histogram of the mitigated margins (m)."""
    margins = np.array([float(r["mitigated_margin"]) for r in ok])
    if margins.size:
        a.hist(margins, bins=40, color="tab:blue", alpha=0.8)
    a.axvline(0.0, color="k", ls="--", lw=1)
    a.set_xlabel("mitigated margin = min distance - separation [m]")
    a.set_ylabel("encounters")
    a.set_title("mitigated margins (< 0: lost separation)")


def _plot_rates(a, summary: dict) -> None:
    """The violation rates with their exact 95 percent intervals, and the Katz risk ratio."""
    bars = [("nominal", summary["nominal_violations"]), ("mitigated\n(all)", summary["mitigated_violations"]),
            ("mitigated\nreported safe", summary["reported_safe"]["rate"])]
    adv = summary["declared_unsafe_in_advance"]
    bars.append(("mitigated\ndeclared unsafe", _rate(adv["lost_separation"], adv["encounters"])))
    xs = np.arange(len(bars))
    vals = [b["rate"] or 0.0 for _, b in bars]
    lo = [v - b["ci95"][0] for v, (_, b) in zip(vals, bars)]
    hi = [b["ci95"][1] - v for v, (_, b) in zip(vals, bars)]
    a.bar(xs, vals, yerr=[lo, hi], capsize=6, color=["tab:gray", "tab:blue", "tab:green", "tab:red"])
    for x, (_, b) in zip(xs, bars):
        a.text(x, (b["rate"] or 0.0) + 0.02, f"{b['count']}/{b['of']}", ha="center", fontsize=9)
    a.set_xticks(xs, [name for name, _ in bars])
    a.set_ylim(0, 1.05)
    a.set_ylabel("violation rate (exact 95% CI)")
    rr = summary["risk_ratio"]["katz"]
    rr_txt = "n/a" if rr["low"] is None else (
        f"{rr['ratio'] if rr['ratio'] is not None else float('nan'):.3g} [{rr['low']:.2g}, {rr['high']:.2g}]")
    a.set_title(f"separation violations; risk ratio (Katz) {rr_txt}")


def _plot_plan_times(a, ok: list[dict], timing: dict) -> None:
    """The histogram of the mean plan wall time (ms) per encounter."""
    pt = np.array([float(r["plan_time_mean"]) for r in ok])
    if pt.size:
        a.hist(pt * 1e3, bins=40, color="tab:purple", alpha=0.8)
    a.set_xlabel("mean plan wall time per encounter [ms] (design + tube check)")
    a.set_ylabel("encounters")
    a.set_title(f"{timing['seconds_per_encounter_wall']:.2f} s per encounter on {timing['workers']} workers")


_ALERT_BAR = {"preventive": "#fee08b", "corrective": "#fc8d59", "warning": "#d73027"}


def _plot_alert_leads(a, rows: list[dict]) -> None:
    """Per loss of separation (mitigated, and nominal with the avoider in the shadow when flown),
    how long before it each alert level was first shown for the lost track."""
    groups = [("mitigated", ""), ("nominal (shadow)", "nominal_")]
    pos, ticks = 0, []
    for name, prefix in groups:
        losses = [r for r in rows if r.get(f"{prefix}loss_time", "") not in ("", None)]
        if not losses:
            continue
        for lv, color in _ALERT_BAR.items():
            leads = [float(r[f"{prefix}{lv}_lead_s"]) for r in losses if r.get(f"{prefix}{lv}_lead_s", "") != ""]
            missing = len(losses) - len(leads)
            if leads:
                a.boxplot([leads], positions=[pos], widths=0.6, patch_artist=True,
                          boxprops=dict(facecolor=color), medianprops=dict(color="k"))
                a.scatter(np.full(len(leads), pos) + np.linspace(-0.15, 0.15, len(leads)), leads, s=8, c="k",
                          alpha=0.5, zorder=3)
            ticks.append((pos, f"{lv}\n{name}\n{len(leads)}/{len(losses)}" + (f", {missing} none" if missing else "")))
            pos += 1
        pos += 0.5
    a.axhline(1.0, color="k", ls="--", lw=1, label="1 s: the warning target")
    if ticks:
        a.set_xticks([p for p, _ in ticks], [t for _, t in ticks], fontsize=7.5)
        a.legend(fontsize=8, loc="upper right")
    else:
        a.text(0.5, 0.5, "no loss of separation", ha="center", va="center", transform=a.transAxes)
        a.set_xticks([])
    a.set_ylim(bottom=0.0)
    a.set_ylabel("lead before the loss of separation [s]")
    a.set_title("alert lead per loss (count with a lead / losses)")


def _plot_nuisance(a, summary: dict) -> None:
    """Alerts raised per level in the encounters that never came near, and in those that kept
    the separation nominally."""
    blocks = [("mitigated", summary.get("alerts")), ("nominal (shadow)", summary.get("alerts_nominal_shadow"))]
    blocks = [(n, b) for n, b in blocks if b and b.get("encounters")]
    width = 0.8 / max(len(_ALERT_BAR), 1)
    labels = []
    for g, (key, what) in enumerate((("never_near", "never near"), ("no_nominal_loss", "no nominal loss"))):
        for b, (name, block) in enumerate(blocks):
            x = g * (len(blocks) + 0.5) + b
            far = block[key]
            labels.append((x, f"{what}\n{name}\n({far['encounters']} enc.)"))
            for k, (lv, color) in enumerate(_ALERT_BAR.items()):
                a.bar(x + (k - 1) * width, far["alerts_raised"][lv], width, color=color,
                      label=lv if (g, b) == (0, 0) else None)
    if labels:
        a.set_xticks([x for x, _ in labels], [t for _, t in labels], fontsize=7.5)
        a.legend(fontsize=8)
    a.set_ylabel("alerts raised (sum over the encounters)")
    a.set_title("nuisance alerts (never near: nominal closest >= 2 x separation)")




def _alert_lines(al: dict | None, label: str = "alerts") -> list[str]:
    """The alert lines of the text summary (statistics.alert_summary)."""
    if not al or not al.get("encounters"):
        return []

    def lead(lv):
        d = al["lead_s"][lv]
        if not d["losses_with_it"]:
            return f"{lv} never"
        return f"{lv} {d['median']:.2f} s median, {d['min']:.2f} s min ({d['losses_with_it']})"

    lines = [f"{label:<20}{al['losses']} losses of separation; warning >= {al['warning_lead_target_s']:g} s "
             f"ahead in {al['warned_ahead']}"]
    if al["losses"]:
        lines.append("  lead before loss  " + "; ".join(lead(lv) for lv in ("preventive", "corrective", "warning")))
    for d in al["not_warned_ahead"][:10]:
        w = "no warning" if d["warning_lead_s"] is None else f"warning {d['warning_lead_s']:.2f} s ahead"
        lines.append(f"  not warned ahead  encounter {d['index']} (seed {d['seed']}): loss at {d['loss_time']:.2f} s "
                     f"vs {d['loss_intruder']}, {w}")
    for key, what in (("never_near", "never came near (nominal closest >= {f:g} x separation)"),
                      ("no_nominal_loss", "kept the separation nominally")):
        far = al[key]
        raised, with_any = far["alerts_raised"], far["encounters_with_alert"]
        lines.append(f"  nuisance          {far['encounters']} encounters {what.format(f=far['near_factor'])}: "
                     f"alerts raised preventive {raised['preventive']}, corrective {raised['corrective']}, warning "
                     f"{raised['warning']} (in {with_any['preventive']}, {with_any['corrective']}, "
                     f"{with_any['warning']} encounters)")
    return lines


def format_summary(s: dict) -> str:
    """The lines `reach-ca campaign` prints at the end."""
    def pct(r):
        return "n/a" if r["rate"] is None else (f"{r['count']}/{r['of']} = {100 * r['rate']:.1f}% "
                                                f"[{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]%")
    rr = s["risk_ratio"]["katz"]
    bs = s["risk_ratio"]["bootstrap"]
    rs = s["reported_safe"]
    adv = s["declared_unsafe_in_advance"]
    t = s["timing"]
    rr_txt = "n/a" if rr["low"] is None else (
        f"{'n/a' if rr['ratio'] is None else format(rr['ratio'], '.4f')}, 95% CI [{rr['low']:.4f}, "
        f"{rr['high']:.4f}] ({rr['method']})")
    bs_txt = "n/a" if bs["low"] is None else f"[{bs['low']:.4f}, {bs['high']:.4f}] ({bs['method']})"
    lines = [
        f"encounters          {s['flown']} flown ({s['errors']} raised)",
        f"nominal violations  {pct(s['nominal_violations'])}  (exact 95% CI)",
        f"mitigated violations {pct(s['mitigated_violations'])}",
        f"risk ratio          {rr_txt}",
        f"  bootstrap CI      {bs_txt}",
        f"declared unsafe     {adv['encounters']} encounters in advance; {adv['lost_separation']} of them "
        f"lost separation",
        f"reported safe       {rs['encounters']} encounters (every plan OK); {rs['violations']} lost separation; "
        f"exact one-sided 95% upper bound {rs['rate']['upper95_one_sided']:.2e}",
        f"other               {s['other_not_all_ok']['encounters']} (a WARN/ERROR plan, but no unsafe one before the "
        f"closest approach); "
        f"{s['other_not_all_ok']['lost_separation']} lost separation",
    ] + _alert_lines(s.get("alerts")) + _alert_lines(s.get("alerts_nominal_shadow"), "alerts, nominal") \
        + cost_lines(s.get("cost")) + [
        f"timing              {t['seconds_per_encounter_wall']:.2f} s per encounter on {t['workers']} workers "
        f"(per worker {t['seconds_per_encounter_worker_mean']:.2f} s); 3000 encounters ~ "
        f"{t['projection_3000_wall_h']:.2f} h",
    ]
    return "\n".join(lines)
