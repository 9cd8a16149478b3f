"""What a search writes when it ends: summary.json (the counts, the best objective, the declared
rate, the estimates), the K worst encounters as scenario files with their flight figures
(each flown again from its file on the core loop to check that it reproduces), and search.png
(the best objective over evaluations, beside other searches' such as uniform sampling's)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import yaml

from reach_ca.campaign.falsify.flight import INDEX_BASE, evaluate, replay_file
from reach_ca.campaign.falsify.methods import importance_estimate, monte_carlo_estimate
from reach_ca.campaign.falsify.store import FalsifyManifest, read_records


def best_so_far(records: dict, stages=None) -> np.ndarray:
    """(n,) the lowest objective among evaluations 0..i (inf before the first flown one)."""
    ks = sorted(k for k, r in records.items() if stages is None or r["stage"] in stages)
    f = np.array([math.inf if records[k]["objective"] is None else records[k]["objective"] for k in ks])
    return np.minimum.accumulate(f) if len(f) else f


def _counts(recs: list) -> dict:
    flown = [r for r in recs if r["feasible"] and not r["error"] and r["objective"] is not None]
    safe = [r for r in flown if r["all_plans_safe"]]
    loss = [r for r in flown if r["violation"]]
    return {"evaluations": len(recs), "infeasible": sum(1 for r in recs if not r["feasible"]),
            "errors": sum(1 for r in recs if r["error"]), "flown": len(flown), "reported_safe": len(safe),
            "not_reported_safe": len(flown) - len(safe),
            "declared_unsafe_in_advance": sum(1 for r in flown if r["declared"]),
            "declared_rate": (len(flown) - len(safe)) / len(flown) if flown else None,
            "losses": len(loss), "reported_safe_losses": sum(1 for r in loss if r["all_plans_safe"])}


def summarise(records: dict, manifest: FalsifyManifest, feasible_fraction: tuple | None = None) -> dict:
    """summary.json's content (docs/campaign.md, "Falsification")."""
    recs = [records[k] for k in sorted(records)]
    search = [r for r in recs if r["stage"] != "mc"]
    out = {"method": manifest.method, "budget": manifest.budget, "seed": manifest.seed,
           "dimensions": manifest.dim, "absent_dimensions": manifest.absent,
           "weakening": manifest.weakening, **_counts(search)}
    first = min((r["k"] for r in search if r["violation"] and r["all_plans_safe"]), default=None)
    # Evaluations (in the order asked) up to and including the first reported-safe loss.
    out["first_reported_safe_loss_evaluations"] = None if first is None else first + 1
    best = [r for r in search if r["objective"] is not None]
    if best:
        b = min(best, key=lambda r: r["objective"])
        out.update(best_objective=b["objective"], best_k=b["k"], best_index=INDEX_BASE + b["k"],
                   best_reported_safe=b["all_plans_safe"], best_margin=b["mitigated_margin"])
    margins = [r["mitigated_margin"] for r in search if r["mitigated_margin"] is not None and r["all_plans_safe"]]
    out["worst_reported_safe_margin"] = min(margins) if margins else None
    if manifest.estimate:
        out["estimate"] = estimates(recs, feasible_fraction)
    return out


def estimates(recs: list, feasible_fraction: tuple | None) -> dict:
    """P(loss while reported safe) and P(loss) under the nominal distribution restricted to the
    feasible set: importance sampling on the cross-entropy run's final stage (mean of w 1{event},
    divided by P(feasible)), beside plain Monte Carlo on the mc phase (Clopper-Pearson among its
    feasible evaluations)."""
    p_a, se_a = feasible_fraction or (1.0, 0.0)
    final = [r for r in recs if r["stage"] == "final" and not r["error"]]
    mc = [r for r in recs if r["stage"] == "mc" and r["feasible"] and not r["error"]]
    lw = np.array([r["log_weight"] for r in final])
    out = {"distribution": "z ~ N(0, I) on the search space (the campaign's realistic draw plus the extra dimensions "
                           "uniform on their bounds) restricted to the start-range rule's feasible set",
           "p_feasible": p_a, "p_feasible_standard_error": se_a,
           "adapt_evaluations": sum(r["stage"] == "adapt" for r in recs)}
    for name, event in (("loss_while_reported_safe", lambda r: bool(r["violation"]) and bool(r["all_plans_safe"])),
                        ("loss", lambda r: bool(r["violation"]))):
        hit = np.array([r["feasible"] and r["violation"] is not None and event(r) for r in final], bool)
        out[name] = {"importance_sampling": importance_estimate(lw, hit, scale=p_a),
                     "monte_carlo": monte_carlo_estimate(sum(1 for r in mc if event(r)), len(mc))}
    return out


def write_worst(records: dict, out: Path, settings, base, space, seed: int, k_worst: int, note=print,
                weakening=None) -> list:
    """The k_worst flown evaluations (lowest objective) written as worst_<i>.yaml and
    worst_<i>.png, each flown again in this process and then once more from its file
    (replay_file): `reproduced` says whether the file gives the same objective, to the bit."""
    flown = sorted((r for r in records.values() if r["objective"] is not None and r["feasible"]),
                   key=lambda r: r["objective"])[:k_worst]
    written = []
    for i, rec in enumerate(flown, start=1):
        case = space.case(np.array(rec["z"]), seed, INDEX_BASE + rec["k"])
        row = evaluate(case, settings, base, keep=True, **({} if weakening is None else {"weakening": weakening}))
        path = out / f"worst_{i}.yaml"
        entry = _write_case(path, case, row, rec, Path(base[1]))
        again = replay_file(path)
        entry.update(reproduced=again["objective"] == rec["objective"], replayed_objective=again["objective"])
        _figure(row, out / f"worst_{i}.png", rec)
        note(f"worst {i}: evaluation {rec['k']}, objective {rec['objective']:+.3f} m "
             f"({'reported safe' if rec['all_plans_safe'] else 'not reported safe'}), written to {path}; "
             f"flown again from the file: {'the same' if entry['reproduced'] else 'DIFFERENT: ' + str(again['objective'])}")
        written.append(entry)
    return written


def _write_case(path: Path, case, row: dict, rec: dict, base_dir: Path) -> dict:
    """The scenario file of one evaluation, with its falsify.case record (and the design
    `reach-ca design` gives for it, to check that it reproduces). The vehicle file of the base
    (relative to `base_dir`) is written inline, so the file stands alone."""
    from reach_ca.core.scenarios.encounter import design
    from reach_ca.core.scenarios.scenario import scenario_from_dict

    d = dict(row["scenario_dict"])
    if "vehicle_file" in d:
        vf = Path(d.pop("vehicle_file"))
        d["vehicle"] = yaml.safe_load((vf if vf.is_absolute() else base_dir / vf).read_text(encoding="utf-8"))
    d["name"] = path.stem
    said = "reported safe" if row["all_plans_safe"] else "not reported safe"
    weak = row["flight"]["weaken"]
    said += (f"; flown by a WEAKENED avoider ({weak}: a test of the search; the intruders' accel_sigma here is the "
             f"weakened one, and reach-ca design designs for the full separation)" if min(weak.values()) < 1.0 else "")
    d["description"] = (f"Falsification evaluation {rec['k']} ({rec['method']}): mitigated margin "
                        f"{row['mitigated_margin']:+.4f} m, {said} "
                        f"(reach-ca falsify --reproduce {path.name} flies it again on the core loop)")
    scenario = scenario_from_dict(d, path.parent, source=d["name"])
    rep = design(scenario)
    d["falsify"] = {"case": {"k": rec["k"], "method": rec["method"], "objective": rec["objective"],
                             "mitigated_margin": row["mitigated_margin"], "all_plans_safe": row["all_plans_safe"],
                             "parameters": _plain(case.describe()), "flight": _plain(row["flight"]),
                             "design": {"status": rep.status, "verified_margin_m": float(rep.verified_margin)}}}
    d = _plain(d)
    path.write_text(yaml.safe_dump(d, sort_keys=False), encoding="utf-8")
    return {"file": str(path), "k": rec["k"], "objective": rec["objective"], "all_plans_safe": row["all_plans_safe"],
            "design_status": rep.status, "design_verified_margin_m": float(rep.verified_margin)}


def _plain(v):
    """A mapping of numpy scalars and tuples as plain YAML types."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _figure(row: dict, path: Path, rec: dict) -> None:
    from reach_ca.figures.flight import flight_figure
    log = row["logs"]["log"]
    nt, ne, ni = row["logs"]["nominal"]
    alerts = [(t, a.track_id, a.level) for t, al in log.alerts for a in al]
    flight_figure(log.times, log.ego, log.intruders, log.tubes, float(row["separation"]), path,
                  title=(f"falsification evaluation {rec['k']}: margin {row['mitigated_margin']:+.3f} m, "
                         f"{'reported safe' if row['all_plans_safe'] else 'not reported safe'}"),
                  intruder_ids=log.intruder_ids, nominal=(nt, ne, np.linalg.norm(ni - ne[None], axis=2)),
                  alerts=alerts)


def plot_search(directories: list, path: Path) -> Path:
    """search.png: the best objective (m) over evaluations of each search directory (the first
    is this one), one line per method and seed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    for d in map(Path, directories):
        m = FalsifyManifest.read(d)
        records = read_records(d, m.dim)
        lines = (((m.method, ("adapt", "final")), ("uniform (mc)", ("mc",))) if m.estimate else ((m.method, None),))
        for label, stages in lines:
            curve = best_so_far(records, stages)
            if len(curve):
                ax.step(np.arange(1, len(curve) + 1), curve, where="post", label=f"{label}, seed {m.seed} ({d.name})")
    ax.axhline(0.0, color="tab:red", lw=0.8, ls="--", label="loss of separation while reported safe")
    ax.set_xlabel("evaluations")
    ax.set_ylabel("best objective so far (m)")
    ax.set_title("falsification: the smallest margin found (reported-safe encounters; others + separation)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_summary(summary: dict, out: Path) -> Path:
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=float) + "\n", encoding="utf-8")
    return path
