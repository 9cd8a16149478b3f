"""The classification of a fixed slice of encounters, and that ending a flight when its encounter is
over does not change it (docs/campaign.md, "When an encounter is over").

An encounter's classification is CLASS_COLUMNS of its row: nominal and mitigated violation,
reported safe (every plan OK), declared unsafe in advance, and the highest alert shown. The
reference flies every mitigated flight on to the goal (CampaignSettings.fly_to_goal), as the
campaign did before flights ended when the encounter was over. A flight is deterministic and its
watch only observes, so both flights are prefixes of one flight flown until both rules have
ended it (run_encounter's both_ends; its logs say when each would have: goal_time, over_time):
`classify_cut` classifies that flight up to either end as the row of the flight ended there
would be (test_campaign_stop checks this against real ended flights). One flight per encounter
thus gives both classifications.

    python -m reach_ca.campaign.slice --encounters 200 [--seed 0] [--base B] [--workers 2] \\
        [--record FILE] [--check FILE]

prints per encounter both classifications and the flight times, and the counts of differences;
--record writes the reference classification (one CSV row per encounter), --check compares with a
recorded file. Exit 1 when the two rules classify any encounter differently (or it differs from
the recorded file).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace

from reach_ca.campaign.flight import (
    _base_of, _distance_columns, _Flown, _plan_columns, alert_columns, run_encounter,
)
from reach_ca.campaign.sampling import sample_encounter
from reach_ca.campaign.settings import CampaignSettings

CLASS_COLUMNS = ("nominal_violation", "mitigated_violation", "all_plans_safe", "declared_unsafe_in_advance",
                 "max_alert")


def classification(row: dict) -> dict:
    """CLASS_COLUMNS of a row, as strings (the recorded file's form)."""
    return {c: str(row[c]) for c in CLASS_COLUMNS}


def classify_cut(row: dict, separation: float, end: float | None) -> tuple[dict, float]:
    """The classification of the flight in `row` (a run_encounter row with its logs) ended at
    `end` s (None: at its own end), and that end (s)."""
    logs = row["logs"]
    times, ego, intr = logs["mitigated"]
    if end is None:
        end = float(times[-1])
    n = int((times <= end + 1e-9).sum())
    plans = [p for p in logs["plans"] if p["t"] < end - 1e-9]
    nominal = _Flown(*logs["nominal"], [], False, 0.0)
    cut = _Flown(times[:n], ego[:n], intr[:, :n], plans, True, 0.0)
    out = _distance_columns(logs["intruders"], nominal, cut, separation)
    out.update(_plan_columns(plans, out["mitigated_closest_time"]))
    out.update(alert_columns(plans, cut.times, cut.ego, cut.intr, [it["id"] for it in logs["intruders"]],
                             separation))
    return classification(out), float(times[n - 1])


def reference_row(seed: int, index: int, settings: CampaignSettings) -> dict:
    """Encounter `index` of `seed` flown until both the reference rule (on to the goal) and the
    end of the encounter have ended it, with its logs (over_time and goal_time: the two ends)."""
    ref = replace(settings, fly_to_goal=True)
    b = _base_of(ref, None)
    spec = sample_encounter(seed, index, b.separation, ref)
    return run_encounter(spec, ref, (b.data, b.directory), keep_logs=True, both_ends=True)


def _one(job) -> dict:
    seed, index, settings = job
    row = reference_row(seed, index, settings)
    out = {"index": index, "error": row["error"], "wall_time_s": row["wall_time_s"]}
    if not row["error"]:
        sep = float(row["separation"])
        out["reference"], out["reference_time"] = classify_cut(row, sep, row["logs"]["goal_time"])
        ends = [t for t in (row["logs"]["over_time"], row["logs"]["goal_time"]) if t is not None]
        out["ended"], out["ended_time"] = classify_cut(row, sep, min(ends) if ends else None)
    return out


def _read(path) -> dict:
    with open(path, newline="") as fh:
        return {int(r["index"]): {c: r[c] for c in CLASS_COLUMNS} for r in csv.DictReader(fh)}


def _line(r: dict, recorded: dict) -> str:
    if r["error"]:
        return f"{r['index']}: error {r['error']}"
    rec = "" if not recorded or recorded.get(r["index"]) == r["reference"] else f", recorded {recorded.get(r['index'])}"
    ended = "same" if r["reference"] == r["ended"] else r["ended"]
    return (f"{r['index']}: reference {r['reference']} ({float(r['reference_time']):.2f} s), ended {ended} "
            f"({r['ended_time']:.2f} s), wall {r['wall_time_s']:.1f} s{rec}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--encounters", type=int, default=200)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--base", default="", help="base scenario (default: the campaign's)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--record", default=None, metavar="FILE")
    ap.add_argument("--check", default=None, metavar="FILE")
    args = ap.parse_args(argv)
    settings = CampaignSettings(base=args.base)
    jobs = [(args.seed, i, settings) for i in range(args.first, args.first + args.encounters)]
    t0 = time.perf_counter()
    recorded = _read(args.check) if args.check else {}
    differ, errors, saved, flown, results = [], 0, 0.0, 0.0, []
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        for fut in as_completed([pool.submit(_one, job) for job in jobs]):
            r = fut.result()
            results.append(r)
            print(_line(r, recorded), flush=True)
            if r["error"]:
                errors += 1
                continue
            saved += float(r["reference_time"]) - r["ended_time"]
            flown += float(r["reference_time"])
            if r["reference"] != r["ended"] or (recorded and recorded.get(r["index"]) != r["reference"]):
                differ.append(r["index"])
    if args.record:
        with open(args.record, "w", newline="") as fh:
            w = csv.DictWriter(fh, ("index",) + CLASS_COLUMNS, lineterminator="\n")
            w.writeheader()
            for r in sorted(results, key=lambda r: r["index"]):
                if not r["error"]:
                    w.writerow({"index": r["index"], **r["reference"]})
    ok = len(results) - errors
    print(f"slice seed {args.seed}, encounters {args.first}..{args.first + args.encounters - 1}: {ok} flown, "
          f"{errors} errors, {len(differ)} classified differently {differ[:20]}; the ended flights are "
          f"{100 * saved / max(flown, 1e-9):.1f} % shorter in flight time; {time.perf_counter() - t0:.0f} s wall")
    return 1 if differ or errors else 0


if __name__ == "__main__":
    sys.exit(main())
