"""Running a campaign: encounters on an engine (serial, or Dask distributed: engine.py) with rows
streamed to the campaign directory as they finish (store.py), resumable; the summary again from
CSVs or from several campaign directories; and the replay of one encounter."""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.campaign.engine import DaskEngine, EngineError, SerialEngine
from reach_ca.campaign.flight import run_encounter
from reach_ca.campaign.progress import Counts, Progress
from reach_ca.campaign.report import plot_summary, write_csv
from reach_ca.core.base.jsonable import jsonable
from reach_ca.campaign.sampling import _base_dict, sample_encounter
from reach_ca.campaign.settings import CampaignSettings
from reach_ca.campaign.statistics import summarise
from reach_ca.campaign.store import (
    MANIFEST, ROWS, SCHEMA_LACKS, SCHEMA_VERSION, DirectoryLock, Manifest, RowWriter, base_sha256, merge_rows, read_manifest,
    read_rows, write_manifest,
)


class CampaignStopped(Exception):
    """The campaign ended without all its encounters (interrupted, or encounters given up after
    their workers died); `message` says what is on disk and how to continue."""


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass(frozen=True)
class RunSettings:
    """How one call of `campaign` runs (see its docstring for each): which encounters, where,
    on which engine, and how it reports progress. mode: 'auto', 'bar', 'lines' or 'none'."""

    n: int
    out: Path
    settings: CampaignSettings
    seed: int = 0
    first: int = 0
    workers: int = 2
    scheduler: str | None = None
    dashboard_address: str = ":8787"
    resume: bool = False
    overwrite: bool = False
    time_limit: float = 0.0
    mode: str = "auto"
    progress_every: int = 100
    stream: object = None
    args: dict | None = None


def campaign(n: int, seed: int, workers: int, out: Path, settings: CampaignSettings,
             progress: bool | str = True, args: dict | None = None, time_limit: float = 0.0,
             first: int = 0, scheduler: str | None = None, resume: bool = False, overwrite: bool = False,
             progress_every: int = 100, dashboard_address: str = ":8787", stream=None) -> tuple[list[dict], dict]:
    """Fly encounters first..first+n-1 of `seed` into the campaign directory `out` and write
    summary.json and summary.png there (docs/campaign.md).

    Engine: `scheduler` 'tcp://HOST:PORT' (an existing Dask cluster), else a LocalCluster of
    `workers` processes, else (workers == 0) this process. Rows are appended to
    out/encounters.csv as they finish (fsync'ed, each index once). resume: continue the campaign
    already in `out` (its campaign.json must match seed, first, n and settings; the rows present
    are kept, a torn last line is dropped and flown again); without it `out` must not hold a
    campaign unless `overwrite`. time_limit (s of wall time, 0: none): stop starting encounters
    once it is spent; the summary then keeps the prefix first..k-1 that finished (so the early stop
    does not favour quick encounters; every finished row stays on disk for a resume).
    progress: True/'auto' (bar on a terminal, else a line every `progress_every` rows), 'bar',
    'lines', False/'none'. Returns (rows sorted by index, summary). A KeyboardInterrupt is re-raised
    after the session is recorded; encounters given up after worker deaths raise CampaignStopped
    after the summary of the rest is written."""
    run = RunSettings(n, out, settings, seed=seed, first=first, workers=workers, scheduler=scheduler,
                      dashboard_address=dashboard_address, resume=resume, overwrite=overwrite, time_limit=time_limit,
                      mode={True: "auto", False: "none"}.get(progress, progress), progress_every=progress_every,
                      stream=stream or sys.stderr, args=args)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInput(f"--out {out}: cannot create it ({exc.strerror or exc})") from exc
    lock = DirectoryLock(out)
    try:
        return _CampaignRun(run).run()
    finally:
        lock.release()


def _resume_range(rows_path: Path, stored: Manifest) -> str:
    """The options that fly the encounters of `stored` not yet in `rows_path` into a new directory."""
    done = {r["index"] for r in read_rows(rows_path, any_schema=True).rows} if rows_path.exists() else set()
    left = sorted(set(stored.indices()) - done)
    return (f"--first {left[0]} --encounters {len(left)}" if left and left[-1] - left[0] + 1 == len(left)
            else f"the {len(left)} encounters left, not one range: a range covering them (rows that "
                 "are in both count once)")


def _open_directory(out: Path, manifest: Manifest, resume: bool, overwrite: bool, note):
    """The rows already in `out` (resume) or a fresh directory; writes the manifest."""
    rows_path = out / ROWS
    if resume:
        stored = read_manifest(out)
        if stored.schema_version != SCHEMA_VERSION:
            raise InvalidInput(f"--resume {out}: written in campaign schema {stored.schema_version}, but this version "
                               f"appends rows of schema {SCHEMA_VERSION} only; fly the rest into a new directory "
                               f"({_resume_range(rows_path, stored)}) and merge the two with --from-csv")
        diff = stored.differences(manifest)
        if diff:
            raise InvalidInput(f"--resume {out}: this campaign differs from the one stored in {out / MANIFEST} "
                               f"({'; '.join(diff)}); resume with the stored values (omit those options) or "
                               f"start a new campaign in another --out")
        manifest.sessions = stored.sessions
        return _resumed_rows(out, manifest, note)
    if not overwrite and ((out / MANIFEST).exists() or rows_path.exists()):
        raise InvalidInput(f"--out {out} already holds a campaign ({MANIFEST} or {ROWS}); continue it with "
                           f"--resume {out}, or start again with --overwrite (deletes its rows)")
    for name in (ROWS, "errors.txt", "summary.json", "summary.png"):
        (out / name).unlink(missing_ok=True)
    return [], 0


def _resumed_rows(out: Path, manifest: Manifest, note) -> tuple[list[dict], int]:
    """The rows of the campaign resumed in `out` and the bytes up to its last complete line."""
    rows_path = out / ROWS
    got = read_rows(rows_path) if rows_path.exists() else None
    rows = got.rows if got else []
    if got and got.torn is not None:
        note(f"{rows_path}: the last line is incomplete (a torn write: {got.torn[:40]!r}...); dropped, "
             f"its encounter is flown again")
    bad = [r["index"] for r in rows if r["seed"] != manifest.seed or r["index"] not in manifest.indices()]
    if bad:
        raise InvalidInput(f"{rows_path}: rows {bad[:5]} are not encounters {manifest.first}.."
                           f"{manifest.first + manifest.encounters - 1} of seed {manifest.seed} "
                           f"(what {out / MANIFEST} says this campaign is)")
    return rows, (got.good_bytes if got else 0)


class _CampaignRun:
    """One session of a campaign (`campaign`): opens the directory, flies what is left on the
    engine while rows stream to disk, records the session in campaign.json and writes the summary."""

    def __init__(self, run: RunSettings):
        self.cfg = run
        self.out = run.out
        self.bar: Progress | None = None    # notes go through it once it runs (opening the directory may note)
        self.manifest = Manifest(seed=run.seed, first=run.first, encounters=run.n, settings=run.settings,
                                 base_sha256=base_sha256(run.settings.base))
        old, good_bytes = _open_directory(run.out, self.manifest, run.resume, run.overwrite, self.note)
        self.present = {int(r["index"]) for r in old}
        self.todo = [i for i in self.manifest.indices() if i not in self.present]
        self.counts = Counts()
        for r in old:
            self.counts.add(r)
        self.session = {"started": _now(), "engine": None, "rows": 0, "wall_s": None, "ended": "running"}
        self.manifest.sessions.append(self.session)
        write_manifest(run.out, self.manifest)
        self.writer = RowWriter(run.out / ROWS, good_bytes, self.present)
        self.engine = (DaskEngine(run.scheduler, run.workers, run.dashboard_address, note=self.note)
                       if run.scheduler or run.workers > 0 else SerialEngine())
        self.t0 = time.perf_counter()
        self.stopped = False          # by the time limit
        self.interrupted = False      # by SIGINT

    def note(self, text: str) -> None:
        """One line for the user: printed, or through the progress bar once it runs."""
        if self.bar is not None:
            self.bar.note(text)
        else:
            print(text, file=self.cfg.stream, flush=True)

    def over(self) -> bool:
        """Whether to stop starting encounters: the time limit is spent, or SIGINT came."""
        limit = self.cfg.time_limit
        self.stopped = self.stopped or (limit > 0 and time.perf_counter() - self.t0 > limit)
        return self.stopped or self.interrupted

    def on_sigint(self, signum, frame) -> None:
        # A KeyboardInterrupt raised wherever the signal lands can be swallowed inside the
        # engine's waits (measured: a driver told SIGINT finished its 24 encounters); a flag the
        # loop reads after every finished encounter cannot. A second SIGINT interrupts at once.
        self.interrupted = True
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def take(self, row: dict) -> None:
        """A finished encounter's row: appended (once), counted, shown; its traceback kept."""
        if not self.writer.write(row):
            return
        self.session["rows"] += 1
        self.counts.add(row)
        self.bar.update(row)
        if row.get("traceback"):
            with open(self.out / "errors.txt", "a", encoding="utf-8") as fh:
                fh.write(f"encounter {row['index']}:\n{row['traceback']}\n")

    def run(self) -> tuple[list[dict], dict]:
        """Fly, record how the session ended, summarise; see `campaign`."""
        unfinished = self._fly_recorded()
        given_up = [i for i in unfinished if i in getattr(self.engine, "unfinished_reason", {})]
        self.session["ended"] = "time limit" if self.stopped else ("incomplete" if given_up else "finished")
        write_manifest(self.out, self.manifest)
        rows, summary = self._summarise(given_up)
        if given_up:
            reasons = "; ".join(f"{i}: {self.engine.unfinished_reason[i]}" for i in given_up[:5])
            raise CampaignStopped(f"{len(given_up)} encounters were not finished, their workers died every time "
                                  f"({reasons}); the summary covers the other {len(rows)}; --resume {self.out} "
                                  f"flies them again")
        return rows, summary

    def _on_disk(self) -> int:
        return len(self.present) + self.session["rows"]

    def _fly_recorded(self) -> list[int]:
        """`_fly`, with the session's end recorded in campaign.json when it raises."""
        try:
            try:
                return self._fly()
            except EngineError as exc:
                raise EngineError(f"{exc}; the {self._on_disk()} rows on disk are kept: --resume {self.out}") from exc
            finally:
                if self.bar is not None:
                    self.bar.close()
                self.writer.close()
                self.session["wall_s"] = time.perf_counter() - self.t0
        except KeyboardInterrupt:
            self.session["ended"] = "interrupted"
            write_manifest(self.out, self.manifest)
            print(f"campaign interrupted: {self._on_disk()} of {self.cfg.n} encounters are in {self.out / ROWS}; "
                  f"continue with: reach-ca campaign --resume {self.out}", file=self.cfg.stream, flush=True)
            raise
        except BaseException:
            self.session["ended"] = "failed"
            write_manifest(self.out, self.manifest)
            raise

    def _fly(self) -> list[int]:
        """Run the encounters left on the engine; the indices it did not finish."""
        cfg, engine = self.cfg, self.engine
        with engine:
            self.session["engine"] = engine.description
            write_manifest(self.out, self.manifest)
            if cfg.mode != "none":
                self.note(f"campaign: {len(self.todo)} of {cfg.n} encounters to fly ({len(self.present)} already in "
                          f"{self.out / ROWS}) on {engine.description}")
                if isinstance(engine, DaskEngine):
                    self.note(f"dask dashboard: {engine.dashboard}" if engine.dashboard else
                              "dask dashboard: none (the scheduler serves none: bokeh is not installed there)")
            self.t0 = time.perf_counter()
            self.bar = Progress(cfg.n, len(self.present), cfg.mode, cfg.progress_every, cfg.stream, self.counts)
            engine.note = self.bar.note
            previous = (signal.signal(signal.SIGINT, self.on_sigint)
                        if threading.current_thread() is threading.main_thread() else None)
            try:
                unfinished = engine.run(cfg.seed, self.todo, cfg.settings, self.manifest.base_sha256, self.take,
                                        self.over)
            finally:
                if previous is not None:
                    signal.signal(signal.SIGINT, previous)
            if self.interrupted:
                raise KeyboardInterrupt
        return unfinished

    def _summarise(self, given_up: list[int]) -> tuple[list[dict], dict]:
        """The rows on disk (the finished prefix after a time limit) and summary.json/.png of them."""
        cfg = self.cfg
        rows = read_rows(self.out / ROWS).rows
        rows.sort(key=lambda r: int(r["index"]))
        if self.stopped:
            done = {int(r["index"]) for r in rows}
            k = next(i for i in range(cfg.first, cfg.first + cfg.n + 1) if i not in done)
            rows = [r for r in rows if int(r["index"]) < k]
        summary = summarise(rows, cfg.settings, self.engine.workers, self.session["wall_s"], cfg.args,
                            timed_rows=self.session["rows"])
        summary.update(requested=cfg.n, first=cfg.first, stopped_by_time_limit=self.stopped,
                       engine=self.engine.description, sessions=len(self.manifest.sessions), not_finished=given_up)
        with open(self.out / "summary.json", "w", encoding="utf-8") as fh:
            json.dump(jsonable(summary), fh, indent=2, allow_nan=False)
        plot_summary(rows, summary, self.out / "summary.png")
        return rows, summary


def _read_csvs(paths: list[Path], what: str) -> tuple[list[tuple[str, list[dict]]], list[str]]:
    sources, notes = [], []
    for path in paths:
        got = read_rows(path, any_schema=True)
        if not got.rows:
            raise InvalidInput(f"{what} {path}: no encounter rows in it")
        if got.torn is not None:
            notes.append(f"{path}: dropped an incomplete last line (a torn write, or a campaign still writing)")
        if got.schema_version < SCHEMA_VERSION:
            notes.append(f"{path}: campaign schema {got.schema_version} ({SCHEMA_LACKS[got.schema_version]}): its "
                         f"{len(got.rows)} rows count in every statistic but those of the columns it lacks")
        sources.append((str(path), got.rows))
    return sources, notes


def _write_summary(rows: list[dict], out: Path, settings: CampaignSettings, workers: int, extra: dict,
                   args: dict) -> dict:
    wall = sum(float(r["wall_time_s"]) for r in rows) / max(workers, 1)
    summary = summarise(rows, settings, workers, wall, args)
    summary["timing"]["wall_estimated"] = True
    summary.update(extra)
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(jsonable(summary), fh, indent=2, allow_nan=False)
    plot_summary(rows, summary, out / "summary.png")
    return summary


def resummarise(csv_path, out: Path, settings: CampaignSettings, workers: int) -> dict:
    """summary.json and summary.png (and the merged encounters.csv) from one or more encounters
    CSVs (a path or a list of paths). The same (seed, index) twice counts once when both rows
    have the same outcome (store.OUTCOME_COLUMNS) and is an error otherwise; an incomplete last
    line is dropped (summary 'notes'). The wall time is estimated as the encounters' summed cost
    over `workers` (timing.wall_estimated is then true)."""
    paths = [Path(csv_path)] if isinstance(csv_path, (str, Path)) else [Path(p) for p in csv_path]
    sources, notes = _read_csvs(paths, "--from-csv")
    rows, dropped = merge_rows(sources)
    out.mkdir(parents=True, exist_ok=True)
    if len(paths) > 1:
        write_csv(rows, out / "encounters.csv")
    return _write_summary(rows, out, settings, workers, {"duplicates_dropped": dropped, "notes": notes},
                          {"from_csv": ";".join(str(p) for p in paths)})


def report(directories: list[Path], out: Path | None = None) -> dict:
    """One summary (summary.json, summary.png, the exact bounds of statistics.summarise) over the
    rows of several campaign directories (shards, resumed runs, runs of other seeds). Every
    directory must have been flown with the same settings and base scenario; identical duplicate
    encounters count once, differing ones are an error. out: where to write (default: the one
    directory given; required for several, and then not one of them, since the merged
    encounters.csv is written there). The summary says which requested encounters are missing."""
    dirs = [Path(d) for d in directories]
    if not dirs:
        raise InvalidInput("campaign report: expected at least one campaign directory")
    if out is None:
        if len(dirs) > 1:
            raise InvalidInput("campaign report: --out DIR is required with several directories (the merged "
                               "encounters.csv goes there)")
        out = dirs[0]
    merged_csv = len(dirs) > 1
    if merged_csv and any(Path(out).resolve() == d.resolve() for d in dirs):
        raise InvalidInput(f"campaign report: --out {out} is one of the directories merged; its encounters.csv "
                           f"would be overwritten: choose another --out")
    manifests = [read_manifest(d) for d in dirs]
    ref = manifests[0]
    for d, m in zip(dirs[1:], manifests[1:]):
        diff = ref.differences(m, labels=(str(dirs[0]), str(d)), skip=("seed", "first", "encounters"))
        if diff:
            raise InvalidInput(f"campaign report: {dirs[0]} and {d} were flown differently ({'; '.join(diff)}); "
                               f"only campaigns of the same settings and base scenario merge into one statistic")
    sources, notes = [], []
    for d, m in zip(dirs, manifests):
        if not (d / ROWS).exists():
            notes.append(f"{d}: no {ROWS} yet")
            continue
        got = read_rows(d / ROWS)
        if got.torn is not None:
            notes.append(f"{d / ROWS}: dropped an incomplete last line (a torn write, or a campaign still writing)")
        bad = [r["index"] for r in got.rows if r["seed"] != m.seed or r["index"] not in m.indices()]
        if bad:
            raise InvalidInput(f"{d / ROWS}: rows {bad[:5]} are not encounters {m.first}..{m.first + m.encounters - 1} "
                               f"of seed {m.seed}, what {d / MANIFEST} says")
        sources.append((str(d), got.rows))
    rows, dropped = merge_rows(sources)
    if not rows:
        raise InvalidInput(f"campaign report: no encounter rows in {', '.join(map(str, dirs))}")
    wanted = {(m.seed, i) for m in manifests for i in m.indices()}
    missing = sorted(wanted - {(int(r["seed"]), int(r["index"])) for r in rows})
    Path(out).mkdir(parents=True, exist_ok=True)
    if merged_csv:
        write_csv(rows, Path(out) / ROWS)
    extra = {"sources": [{"directory": str(d), "seed": m.seed, "first": m.first, "encounters": m.encounters}
                         for d, m in zip(dirs, manifests)],
             "duplicates_dropped": dropped, "missing": len(missing),
             "missing_examples": [{"seed": s, "index": i} for s, i in missing[:20]], "notes": notes}
    return _write_summary(rows, Path(out), ref.settings, 1, extra, {"report": [str(d) for d in dirs]})


def replay(seed: int, index: int, settings: CampaignSettings = CampaignSettings(), stream=None) -> int:
    """Fly encounter `index` of campaign `seed` again and print its draw, the placed intruders,
    the outcome and every plan of the mitigated flight (to dig into one encounter)."""
    stream = stream or sys.stdout
    base = _base_dict(settings.base)
    spec = sample_encounter(seed, index, float(base[0]["separation"]), settings)
    row = run_encounter(spec, settings, base, keep_logs=True)

    def p(*a) -> None:
        print(*a, file=stream)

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
