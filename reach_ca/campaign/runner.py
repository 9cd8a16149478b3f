"""Running a campaign: encounters over worker processes with a progress line, a summary again
from CSVs, and the replay of one encounter."""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .flight import run_encounter
from .report import CSV_COLUMNS, _fmt, _jsonable, plot_summary, write_csv
from .sampling import EncounterSpec, _base_dict, sample_encounter
from .settings import CampaignSettings
from .statistics import summarise


_WORKER = {}


def _worker_init(settings: CampaignSettings):
    _WORKER["settings"] = settings
    _WORKER["base"] = _base_dict(settings.base)


def _worker_run(spec: EncounterSpec) -> dict:
    return run_encounter(spec, _WORKER["settings"], _WORKER["base"])


class _Progress:
    """One stderr line, rewritten in place: done/total, rate, ETA and the running counts."""

    def __init__(self, total: int, stream=None):
        self.total, self.stream, self.t0 = total, stream or sys.stderr, time.perf_counter()
        self.done = self.nom = self.mit = self.err = self.adv = 0

    def update(self, row: dict) -> None:
        self.done += 1
        if row.get("error"):
            self.err += 1
        else:
            self.nom += int(row["nominal_violation"])
            self.mit += int(row["mitigated_violation"])
            self.adv += int(row["declared_unsafe_in_advance"])
        el = time.perf_counter() - self.t0
        per = el / self.done
        eta = per * (self.total - self.done)
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        line = (f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} "
                f"{per:5.2f} s/enc ETA {_hms(eta)} | nominal viol {self.nom} mitigated viol {self.mit} "
                f"declared unsafe {self.adv} errors {self.err} ")
        self.stream.write(line)
        self.stream.flush()

    def close(self):
        self.stream.write("\n")
        self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


def campaign(n: int, seed: int, workers: int, out: Path, settings: CampaignSettings,
             progress: bool = True, args: dict | None = None, time_limit: float = 0.0,
             first: int = 0) -> tuple[list[dict], dict]:
    """Run `n` encounters and write encounters.csv, summary.json, summary.png into `out`.
    time_limit (s of wall time, 0: none): stop starting encounters once it is spent and keep the
    encounters first..k-1 that finished (a prefix, so the early stop does not favour quick ones).
    first: the index of the first encounter (to extend an earlier run of the same seed)."""
    out.mkdir(parents=True, exist_ok=True)
    base = _base_dict(settings.base)
    sep = float(base[0]["separation"])
    specs = [sample_encounter(seed, i, sep, settings) for i in range(first, first + n)]
    bar = _Progress(n) if progress else None
    rows = []
    t0 = time.perf_counter()
    stopped = False
    partial = out / "encounters.partial.csv"
    with open(partial, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()

        def take(row):
            rows.append(row)
            w.writerow({k: _fmt(row.get(k, "")) for k in CSV_COLUMNS})
            fh.flush()
            if bar:
                bar.update(row)

        def over() -> bool:
            return time_limit > 0 and time.perf_counter() - t0 > time_limit

        if workers <= 1:
            for spec in specs:
                if over():
                    stopped = True
                    break
                take(run_encounter(spec, settings, base))
        else:
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")
            ctx = mp.get_context("spawn")
            pool = ctx.Pool(workers, initializer=_worker_init, initargs=(settings,))
            try:
                for row in pool.imap_unordered(_worker_run, specs, chunksize=1):
                    take(row)
                    if over():
                        stopped = True
                        break
            finally:
                pool.terminate()
                pool.join()
    if bar:
        bar.close()
    wall = time.perf_counter() - t0
    if stopped:
        done = {int(r["index"]) for r in rows}
        k = next(i for i in range(first, first + n + 1) if i not in done)
        rows = [r for r in rows if int(r["index"]) < k]
    summary = summarise(rows, settings, workers, wall, args)
    summary["requested"] = n
    summary["first"] = first
    summary["stopped_by_time_limit"] = stopped
    write_csv(rows, out / "encounters.csv")
    partial.unlink(missing_ok=True)
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(_jsonable(summary), fh, indent=2, allow_nan=False)
    plot_summary(rows, summary, out / "summary.png")
    tb = [r for r in rows if r.get("traceback")]
    if tb:
        with open(out / "errors.txt", "w", encoding="utf-8") as fh:
            for r in tb:
                fh.write(f"encounter {r['index']}:\n{r['traceback']}\n")
    return rows, summary


def resummarise(csv_path, out: Path, settings: CampaignSettings, workers: int) -> dict:
    """summary.json and summary.png (and the merged encounters.csv) from one or more encounters
    CSVs (a path or a list of paths; the same (seed, index) twice is an error). The wall time is
    estimated as the encounters' summed cost over `workers` (timing.wall_estimated is then true)."""
    from ..core.errors import InvalidInput
    paths = [Path(csv_path)] if isinstance(csv_path, (str, Path)) else [Path(p) for p in csv_path]
    rows = []
    for path in paths:
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                part = list(csv.DictReader(fh))
        except OSError as exc:
            raise InvalidInput(f"--from-csv {path}: cannot read it ({exc.strerror or exc})") from exc
        missing = set(CSV_COLUMNS) - set(part[0]) if part else set()
        if not part or missing:
            raise InvalidInput(f"--from-csv {path}: expected a campaign CSV (missing columns {sorted(missing)[:5]})")
        rows += part
    keys = [(r["seed"], r["index"]) for r in rows]
    if len(set(keys)) != len(keys):
        raise InvalidInput("--from-csv: the same encounter (seed, index) appears more than once")
    csv_path = ";".join(str(p) for p in paths)
    for r in rows:
        r["n_intruders"] = int(r["n_intruders"])
    wall = sum(float(r["wall_time_s"]) for r in rows) / max(workers, 1)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(rows, settings, workers, wall, {"from_csv": str(csv_path)})
    summary["timing"]["wall_estimated"] = True
    if len(paths) > 1:
        write_csv(rows, out / "encounters.csv")
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(_jsonable(summary), fh, indent=2, allow_nan=False)
    plot_summary(rows, summary, out / "summary.png")
    return summary


def replay(seed: int, index: int, settings: CampaignSettings = CampaignSettings(), stream=None) -> int:
    """Fly encounter `index` of campaign `seed` again and print its draw, the placed intruders,
    the outcome and every plan of the mitigated flight (to dig into one encounter)."""
    stream = stream or sys.stdout
    base = _base_dict(settings.base)
    spec = sample_encounter(seed, index, float(base[0]["separation"]), settings)
    row = run_encounter(spec, settings, base, keep_logs=True)
    p = lambda *a: print(*a, file=stream)  # noqa: E731
    p(f"encounter {index} of seed {seed} (flight seed {spec.flight_seed}): ego {spec.ego_speed:.3f} m/s, "
      f"noise {spec.position_noise:.4f} m / {spec.velocity_noise:.4f} m/s")
    if row.get("error"):
        p(row["traceback"])
        return 3
    logs = row["logs"]
    for it, placed in zip(spec.intruders, logs["intruders"]):
        p(f"  {placed['id']}: {asdict(it)}")
        p(f"      start {np.round(placed['position'], 3).tolist()} m, velocity "
          f"{np.round(placed['velocity'], 3).tolist()} m/s, relative speed at t_c {placed['relative_speed']:.3f} m/s")
    p(f"nominal   min distance {row['nominal_min_distance']:.3f} m at t = {row['nominal_closest_time']:.2f} s "
      f"({row['nominal_closest_intruder']})")
    p(f"mitigated min distance {row['mitigated_min_distance']:.3f} m at t = {row['mitigated_closest_time']:.2f} s "
      f"({row['mitigated_closest_intruder']}); flight {row['flight_time']:.2f} s")
    for pl in logs["plans"]:
        m = "   n/a" if pl["margin"] is None else f"{pl['margin']:+.3f}"
        p(f"  t={pl['t']:5.2f} {pl['level']:<5} {pl['source']:<9} margin {m} m  {pl['update'] * 1e3:6.0f} ms  "
          f"{pl['message']}")
    return 1 if row["mitigated_violation"] else 0
