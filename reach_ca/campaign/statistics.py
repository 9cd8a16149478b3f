"""The campaign's statistics: exact (Clopper-Pearson) intervals, the risk ratio with the Katz
interval and a paired bootstrap, and the summary of a set of encounter rows."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from reach_ca.campaign.cost import cost_summary
from reach_ca.campaign.sampling import COUNT_PROBS, KINDS, KIND_PROBS, MAX_INTRUDERS, cpa_range, distribution_for
from reach_ca.campaign.settings import CampaignSettings


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided exact (Clopper-Pearson) interval of a binomial proportion k / n."""
    from scipy.stats import beta
    if n <= 0:
        return (0.0, 1.0)
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided exact upper bound of a binomial proportion: P(X <= k | p_u) = 1 - confidence.
    For k = 0 it is 1 - (1 - confidence)^(1/n) (about 3/n at 95 percent)."""
    from scipy.stats import beta
    if n <= 0:
        return 1.0
    if k >= n:
        return 1.0
    return float(beta.ppf(confidence, k + 1, n - k))


def risk_ratio_katz(a: int, n1: int, b: int, n0: int, confidence: float = 0.95) -> dict:
    """Risk ratio (a / n1) / (b / n0) with the Katz log interval exp(ln RR +- z SE),
    SE = sqrt(1/a - 1/n1 + 1/b - 1/n0). With a zero count, 0.5 is added to every cell of the
    2x2 table (a -> a + 0.5, n1 -> n1 + 1, likewise b, n0: Haldane-Anscombe) for the interval;
    the point estimate is reported raw too. None fields when there is nothing to compare."""
    from scipy.stats import norm
    out = {"ratio": None, "low": None, "high": None, "corrected": False,
           "method": "Katz log interval"}
    if n1 <= 0 or n0 <= 0 or b == 0 and a == 0:
        return out
    out["ratio"] = (a / n1) / (b / n0) if b > 0 else None
    corrected = a == 0 or b == 0
    aa, nn1, bb, nn0 = (a + 0.5, n1 + 1.0, b + 0.5, n0 + 1.0) if corrected else (a, n1, b, n0)
    rr = (aa / nn1) / (bb / nn0)
    se = math.sqrt(1 / aa - 1 / nn1 + 1 / bb - 1 / nn0)
    z = float(norm.ppf(0.5 + confidence / 2))
    out.update(low=rr * math.exp(-z * se), high=rr * math.exp(z * se), corrected=corrected,
               corrected_ratio=rr if corrected else None)
    if corrected:
        out["method"] = "Katz log interval, 0.5 added to each cell (Haldane-Anscombe)"
    return out


def paired_bootstrap_ratio(mitigated: np.ndarray, nominal: np.ndarray, resamples: int = 2000,
                           seed: int = 0, confidence: float = 0.95) -> dict:
    """Percentile bootstrap of the risk ratio, resampling encounters (each with both of its
    flights, so the pairing is kept). Resamples without a nominal violation are dropped."""
    m, nm = np.asarray(mitigated, float), np.asarray(nominal, float)
    n = m.size
    out = {"low": None, "high": None, "resamples": int(resamples), "method": "paired percentile bootstrap"}
    if n == 0 or nm.sum() == 0:
        return out
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(resamples, n))
    num, den = m[idx].sum(axis=1), nm[idx].sum(axis=1)
    ok = den > 0
    r = num[ok] / den[ok]
    a = (1 - confidence) / 2
    out.update(low=float(np.quantile(r, a)), high=float(np.quantile(r, 1 - a)), used=int(ok.sum()))
    if m.sum() == 0:
        out["note"] = "no mitigated violation: every resample gives 0, the interval is degenerate"
    return out


def _count(rows, key, where=None) -> tuple[int, int]:
    sel = [r for r in rows if where is None or where(r)]
    return sum(int(r[key]) for r in sel), len(sel)


def _rate(k: int, n: int) -> dict:
    lo, hi = clopper_pearson(k, n)
    return {"count": k, "of": n, "rate": (k / n) if n else None, "ci95": [lo, hi],
            "upper95_one_sided": clopper_pearson_upper(k, n)}


def _realised(rows: list[dict]) -> dict:
    """What the draws actually were (after the start-range rule): class shares, quantiles of the
    relative speed and of the crossing angle."""
    kinds, rel, cross = [], [], []
    for r in rows:
        speeds = [float(x) for x in str(r.get("relative_speeds", "")).split(";") if x]
        for j in range(1, int(r["n_intruders"]) + 1):
            kinds.append(r[f"kind_{j}"])
            if j <= len(speeds):
                rel.append(speeds[j - 1])
            if r[f"kind_{j}"] == "crossing":
                cross.append(abs(float(r[f"course_{j}"])))
    q = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)
    share = {k: (kinds.count(k) / len(kinds)) if kinds else None for k in KINDS}
    return {"intruders": len(kinds), "class_share": share,
            "quantiles": list(q),
            "relative_speed_quantiles": np.quantile(rel, q).tolist() if rel else None,
            "crossing_angle_quantiles": np.quantile(cross, q).tolist() if cross else None}


NEAR_FACTOR = 2.0   # an encounter "comes near" when its nominal closest approach is below this many separations
WARNING_LEAD = 1.0  # s: the target lead of a warning before a loss of separation
ALERTED = ("preventive", "corrective", "warning")


def _num(value):
    return None if value in ("", None) else float(value)


def _far(rows: list[dict], factor: float, prefix: str) -> dict:
    far = [r for r in rows if float(r["nominal_min_distance"]) >= factor * float(r["separation"])]
    return {"encounters": len(far), "near_factor": factor,
            "alerts_raised": {lv: sum(int(r[f"{prefix}{lv}_raises"]) for r in far) for lv in ALERTED},
            "encounters_with_alert": {lv: sum(int(r[f"{prefix}{lv}_raises"]) > 0 for r in far) for lv in ALERTED}}


def alert_summary(rows: list[dict], prefix: str = "") -> dict:
    """How far ahead of each loss of separation each alert level came, and the nuisance alerts,
    for the mitigated flights (prefix '') or the nominal ones with the avoider in the shadow
    (prefix 'nominal_', CampaignSettings.shadow_alerts).

    losses: the encounters whose flight lost separation, with the lead (s) of each level (None:
    that level was never shown for the lost track before the loss); warned_ahead: those whose
    warning came at least WARNING_LEAD s ahead, not_warned_ahead: the others, listed. lead_s: per
    level, the minimum, median and maximum of the leads over the losses that had one.
    never_near: in the encounters that never came near (nominal closest approach at least
    NEAR_FACTOR separations), the alerts raised per level (the nuisance alerts) and the
    encounters with any; no_nominal_loss: the same over the encounters whose nominal flight
    kept the separation."""
    rows = [r for r in rows if r.get(f"{prefix}max_alert", "") != ""]
    losses = [r for r in rows if r.get(f"{prefix}loss_time", "") != ""]
    detail = [{"index": r["index"], "seed": r["seed"], "loss_time": _num(r[f"{prefix}loss_time"]),
               "loss_intruder": r[f"{prefix}loss_intruder"], "max_alert": r[f"{prefix}max_alert"],
               **{f"{lv}_lead_s": _num(r[f"{prefix}{lv}_lead_s"]) for lv in ALERTED}} for r in losses]
    ahead = [d for d in detail if d["warning_lead_s"] is not None and d["warning_lead_s"] >= WARNING_LEAD - 1e-9]
    lead = {}
    for lv in ALERTED:
        vals = [d[f"{lv}_lead_s"] for d in detail if d[f"{lv}_lead_s"] is not None]
        lead[lv] = {"losses_with_it": len(vals),
                    "min": min(vals) if vals else None, "median": float(np.median(vals)) if vals else None,
                    "max": max(vals) if vals else None}
    return {
        "encounters": len(rows),
        "losses": len(losses),
        "warned_ahead": len(ahead), "warning_lead_target_s": WARNING_LEAD,
        "not_warned_ahead": [d for d in detail if d not in ahead][:50],
        "loss_details": detail[:50],
        "lead_s": lead,
        "never_near": _far(rows, NEAR_FACTOR, prefix),
        "no_nominal_loss": _far(rows, 1.0, prefix),
        "max_alert": {lv: sum(r[f"{prefix}max_alert"] == lv for r in rows) for lv in ("none",) + ALERTED},
    }


def summarise(rows: list[dict], settings: CampaignSettings, workers: int, wall: float,
              args: dict | None = None, timed_rows: int | None = None) -> dict:
    """The summary.json content (see README.md, "The encounter campaign"). wall: s of wall time
    that flew `timed_rows` of the rows (default all of them; fewer for a resumed campaign, whose
    earlier sessions' rows were flown in other runs)."""
    ok = [r for r in rows if not r.get("error")]
    errors = [r for r in rows if r.get("error")]
    n = len(ok)
    nom, _ = _count(ok, "nominal_violation")
    mit, _ = _count(ok, "mitigated_violation")
    nom_flags = np.array([int(r["nominal_violation"]) for r in ok])
    mit_flags = np.array([int(r["mitigated_violation"]) for r in ok])
    summary = {
        "encounters": len(rows), "flown": n, "errors": len(errors),
        "error_examples": [{"index": r["index"], "error": r["error"]} for r in errors[:5]],
        "nominal_violations": _rate(nom, n),
        "mitigated_violations": _rate(mit, n),
        "risk_ratio": {"katz": risk_ratio_katz(mit, n, nom, n),
                       "bootstrap": paired_bootstrap_ratio(mit_flags, nom_flags)},
    }
    summary.update(_by_plans(ok))
    summary["mitigated_violation_details"] = [
        {k: r[k] for k in ("index", "seed", "flight_seed", "n_intruders", "mitigated_min_distance",
                           "mitigated_closest_time", "mitigated_closest_intruder", "nominal_min_distance",
                           "all_plans_safe", "declared_unsafe_in_advance", "first_unsafe_time",
                           "first_unsafe_message", "worst_message")}
        for r in ok if int(r["mitigated_violation"])][:50]
    summary["cost"] = cost_summary(ok)
    summary.update(alerts=alert_summary(ok), alerts_nominal_shadow=alert_summary(ok, "nominal_"),
                   by_kind=_by_kind(ok), by_intruder_count=_by_intruder_count(ok), realised=_realised(ok))
    safe = summary["reported_safe"]
    summary["targets"] = {
        "reported_safe_encounters_ge_3000": safe["encounters"] >= 3000,
        "zero_violations_when_reported_safe": safe["violations"] == 0,
        "upper95_le_1e-3": clopper_pearson_upper(safe["violations"], safe["encounters"]) <= 1e-3,
        "nominal_violations_ge_half": n > 0 and nom >= 0.5 * n,
    }
    summary["timing"] = _timing(rows, ok, wall, workers, timed_rows)
    summary["settings"] = asdict(settings)
    summary["distribution"] = {"name": distribution_for(settings).name, "ranges": distribution_for(settings).ranges,
                               "kinds": dict(zip(KINDS, KIND_PROBS)),
                               "intruder_count": dict(zip(("1", "2", "3"), COUNT_PROBS)),
                               "cpa_time": list(cpa_range(settings)),
                               "doc": "reach_ca/campaign/__init__.py docstring; README.md, The encounter campaign"}
    if args:
        summary["command"] = args
    return summary


def _by_plans(ok: list[dict]) -> dict:
    """The encounters by what their plans said: declared unsafe in advance, reported safe at
    every plan (and how many of those lost separation), and the others."""
    adv = [r for r in ok if int(r["declared_unsafe_in_advance"])]
    safe = [r for r in ok if int(r["all_plans_safe"])]
    other = [r for r in ok if not int(r["all_plans_safe"]) and not int(r["declared_unsafe_in_advance"])]
    safe_viol = [r for r in safe if int(r["mitigated_violation"])]
    return {
        "declared_unsafe_in_advance": {"encounters": len(adv),
                                       "lost_separation": sum(int(r["mitigated_violation"]) for r in adv),
                                       "nominal_violations": sum(int(r["nominal_violation"]) for r in adv)},
        "reported_safe": {"encounters": len(safe), "violations": len(safe_viol),
                          "rate": _rate(len(safe_viol), len(safe)),
                          "nominal_violations": sum(int(r["nominal_violation"]) for r in safe)},
        "other_not_all_ok": {"encounters": len(other),
                             "unsafe_after_closest_approach": sum(int(r["unsafe_plans"]) > 0 for r in other),
                             "lost_separation": sum(int(r["mitigated_violation"]) for r in other),
                             "with_fallback": sum(int(r["fallbacks"]) > 0 for r in other),
                             "with_previous_tube": sum(int(r["previous_tubes"]) > 0 for r in other)},
    }


def _counts_of(sel: list[dict], *flags: str) -> dict:
    """How many encounters `sel` holds, and how many of them have each of `flags`."""
    return {"encounters": len(sel), **{f"{flag}s" if flag.endswith("violation") else flag: _count(sel, flag)[0]
                                       for flag in flags}}


def _by_kind(ok: list[dict]) -> dict:
    """The counts per intruder kind (an encounter counts under every kind it has)."""
    out = {}
    for kind in KINDS:
        sel = [r for r in ok if kind in {r.get(f"kind_{j}") for j in range(1, MAX_INTRUDERS + 1)}]
        out[kind] = _counts_of(sel, "nominal_violation", "mitigated_violation", "declared_unsafe_in_advance")
    return out


def _by_intruder_count(ok: list[dict]) -> dict:
    """The counts per number of intruders ('1', '2', ...)."""
    return {str(j): _counts_of([r for r in ok if int(r["n_intruders"]) == j], "nominal_violation",
                               "mitigated_violation", "declared_unsafe_in_advance", "all_plans_safe")
            for j in range(1, MAX_INTRUDERS + 1)}


def _timing(rows: list[dict], ok: list[dict], wall: float, workers: int, timed_rows: int | None) -> dict:
    """Wall time (s) per encounter, its projection to 3000 encounters, and the plans' times."""
    per_enc = np.array([float(r["wall_time_s"]) for r in rows]) if rows else np.zeros(1)
    throughput = wall / max(len(rows) if timed_rows is None else timed_rows, 1)
    plan_times = [float(r["plan_time_mean"]) for r in ok]
    return {
        "wall_s": wall, "workers": workers,
        "rows_timed": len(rows) if timed_rows is None else timed_rows,
        "seconds_per_encounter_wall": throughput,
        "seconds_per_encounter_worker_mean": float(per_enc.mean()),
        "seconds_per_encounter_worker_p95": float(np.quantile(per_enc, 0.95)),
        "projection_3000_wall_s": 3000 * throughput,
        "projection_3000_wall_h": 3000 * throughput / 3600,
        "plan_time_mean_s": float(np.mean(plan_times)) if plan_times else None,
        "plans_over_0_2s": sum(int(r["plans_over_0_2s"]) for r in ok),
        "plans": sum(int(r["plans"]) for r in ok),
    }
