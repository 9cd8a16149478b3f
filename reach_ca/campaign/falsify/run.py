"""A falsification search on the campaign's engine: generation after generation asked of the
method, its feasible points flown in parallel (Dask or serially), every evaluation appended to
the directory as it finishes (store.py), and on --resume the stored generations replayed into the
method (their objectives told again, nothing flown twice) before the search goes on."""

from __future__ import annotations

import hashlib
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.campaign.engine import DaskEngine, SerialEngine
from reach_ca.campaign.sampling import _base_dict, _default_base
from reach_ca.campaign.settings import CampaignSettings
from reach_ca.campaign.store import ROWS, DirectoryLock, RowWriter, base_sha256, read_rows
from reach_ca.campaign.falsify.flight import INDEX_BASE, evaluate
from reach_ca.campaign.falsify.methods import (
    METHODS, MethodSettings, RandomSearch, estimate_stage_floor, make_method,
)
from reach_ca.campaign.falsify.space import ABSENT, SearchSpace
from reach_ca.campaign.falsify.store import EvaluationLog, FalsifyManifest
from reach_ca.campaign.falsify.weaken import NONE, Weakening

_BASES: dict = {}


class SearchStopped(Exception):
    """The search ended before its budget (interrupted, or evaluations lost with their workers);
    the message says what is on disk and how to continue."""


def evaluate_task(case, settings: CampaignSettings, sha: str, weakening: Weakening = NONE) -> dict:
    """A worker's evaluation of one case (the base read once per process and checked against the
    driver's SHA-256, as the campaign's tasks are); weakening: a weakened avoider (weaken.py)."""
    cached = _BASES.get(settings.base)
    if cached is None:
        path = Path(settings.base) if settings.base else _default_base()
        cached = _BASES[settings.base] = (_base_dict(settings.base), hashlib.sha256(path.read_bytes()).hexdigest())
    base, got = cached
    if got != sha:
        raise RuntimeError(f"the base scenario on this worker has SHA-256 {got[:12]}..., the driver's {sha[:12]}...: "
                           f"install the same reach_ca and configuration on every worker")
    return evaluate(case, settings, base, weakening=weakening)


@dataclass(frozen=True)
class SearchSettings:
    """method (METHODS), budget (evaluations; with estimate, the cross-entropy run's, and as many
    again for plain Monte Carlo), seed, estimate (rare-event estimation, cem only), method
    settings, and the campaign's flight settings (base among them). weakening: a deliberately weakened avoider
    (weaken.py; NONE: as shipped), a test of the search. stop_at_loss: end the search once its
    first reported-safe loss is settled (it and every point asked before it evaluated; the later
    points of its generation are not flown; the budget is then a bound)."""

    method: str
    budget: int
    seed: int = 0
    estimate: bool = False
    methods: MethodSettings = MethodSettings()
    settings: CampaignSettings = CampaignSettings()
    weakening: Weakening = NONE
    stop_at_loss: bool = False


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


class FalsifyRun:
    """One session of a search into `out` (resume: continue what is there)."""

    def __init__(self, search: SearchSettings, out: Path, engine, resume: bool = False, evaluator=None,
                 stream=None, time_limit: float = 0.0):
        if search.method not in METHODS:
            raise InvalidInput(f"--method: expected one of {METHODS}, got {search.method!r}")
        if search.estimate and search.method != "cem":
            raise InvalidInput(f"--estimate is the cross-entropy method's importance sampling: it needs --method cem, "
                               f"got --method {search.method}")
        if search.estimate and search.stop_at_loss:
            raise InvalidInput("--stop-at-loss ends the search at its first loss; --estimate needs its whole budget "
                               "(give one of the two)")
        self.search, self.out, self.engine = search, Path(out), engine
        self.evaluator = evaluator or evaluate_task
        self.stream = stream or sys.stderr
        self.time_limit, self.t0 = time_limit, time.perf_counter()
        self.base = _base_dict(search.settings.base)
        self.space = SearchSpace(self.base[0])
        floor = estimate_stage_floor(self.space.dim, search.methods.elite)
        if search.estimate and search.methods.population < floor:
            raise InvalidInput(f"--estimate: the importance-sampling stages need at least {floor} points in "
                               f"{self.space.dim} dimensions (2 d / rho; fewer give an estimate biased low with an "
                               f"interval that does not cover), got --population {search.methods.population}")
        sha = base_sha256(search.settings.base)
        self.manifest = FalsifyManifest(search.method, search.budget, search.seed, search.estimate,
                                        asdict(search.methods), search.settings, sha, self.space.dim,
                                        self.space.table(), dict(ABSENT), asdict(search.weakening),
                                        search.stop_at_loss)
        self.out.mkdir(parents=True, exist_ok=True)
        self._open(resume)
        self.interrupted = False

    def _open(self, resume: bool) -> None:
        if resume:
            stored = FalsifyManifest.read(self.out)
            diff = stored.differences(self.manifest)
            if diff:
                raise InvalidInput(f"--resume {self.out}: this search differs from the stored one ({'; '.join(diff)})")
            self.manifest.sessions = stored.sessions
        elif (self.out / "falsify.json").exists():
            raise InvalidInput(f"--out {self.out} already holds a search; continue it with --resume {self.out} or "
                               f"choose another --out")
        self.log = EvaluationLog(self.out, self.space.dim, resume)
        rows = self.out / ROWS
        got = read_rows(rows) if resume and rows.exists() else None
        present = {int(r["index"]) for r in got.rows} if got else set()
        # A weakened avoider's flights are no campaign's encounters: they get no rows to merge.
        self.writer = (RowWriter(rows, got.good_bytes if got else 0, present)
                       if not self.search.weakening.active else None)
        self.session = {"started": _now(), "engine": getattr(self.engine, "description", ""), "evaluations": 0,
                        "ended": "running"}
        self.manifest.sessions.append(self.session)
        self.manifest.write(self.out)

    def note(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def phases(self) -> list:
        """(name, method, evaluations) in order: the search; with estimate, the cross-entropy
        run and then plain Monte Carlo on the same budget."""
        s = self.search
        first = make_method(s.method, self.space.dim, s.seed, s.methods, s.estimate, s.budget)
        out = [("cem-is" if s.estimate else s.method, first, s.budget)]
        if s.estimate:
            out.append(("mc", RandomSearch(self.space.dim, s.seed + 1, s.methods), s.budget))
        return out

    def run(self) -> dict:
        """Every phase to its budget; the evaluation records by k."""
        lock = DirectoryLock(self.out)
        previous = (signal.signal(signal.SIGINT, self._on_sigint)
                    if threading.current_thread() is threading.main_thread() else None)
        try:
            with self.engine:
                self.session["engine"] = self.engine.description
                self.note(f"falsify: {self.search.method}{' --estimate' if self.search.estimate else ''}, budget "
                          f"{self.search.budget}, {self.space.dim} dimensions ({', '.join(ABSENT) or 'none'} absent), "
                          f"{len(self.log.records)} evaluations already in {self.out}, on {self.engine.description}")
                if self.search.weakening.active:
                    self.note(f"falsify: a WEAKENED avoider ({self.search.weakening.describe()}): "
                              f"a test of the search, not of the avoider; no campaign rows are written")
                k = 0
                for name, method, n in self.phases():
                    k = self._phase(name, method, n, k)
                    if self._loss_found():
                        break
            self.session["ended"] = "finished"
        except KeyboardInterrupt:
            self.session["ended"] = "interrupted"
            raise
        except SearchStopped:
            self.session["ended"] = ("interrupted" if self.interrupted else
                                     "time limit" if self._over() else "incomplete (evaluations lost with their workers)")
            raise
        except BaseException:
            self.session["ended"] = "failed"
            raise
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
            self.log.close()
            if self.writer is not None:
                self.writer.close()
            self.manifest.write(self.out)
            lock.release()
        return self.log.records

    def _on_sigint(self, signum, frame) -> None:
        self.interrupted = True
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def _over(self) -> bool:
        limit = self.time_limit
        return self.interrupted or (limit > 0 and time.perf_counter() - self.t0 > limit)

    def _first_loss(self):
        """With stop_at_loss: the lowest k of a reported-safe loss of separation (None: none)."""
        if not self.search.stop_at_loss:
            return None
        return min((k for k, r in self.log.records.items() if r["violation"] and r["all_plans_safe"]), default=None)

    def _loss_found(self) -> bool:
        return self._first_loss() is not None

    def _loss_settled(self, keys: list) -> bool:
        """A reported-safe loss is known and so is every point of `keys` asked before it: the
        first loss cannot change, the rest of the generation need not fly."""
        first = self._first_loss()
        return first is not None and all(k in self.log.records for k in keys if k < first)

    def _phase(self, name: str, method, n: int, k: int) -> int:
        """Ask, fly and tell generations until `n` evaluations of this phase (with stop_at_loss,
        until the generation that found a reported-safe loss); returns the next k."""
        done, gen = 0, 0
        while done < n and not self._loss_found():
            z = method.ask(n - done)
            lw = method.log_weights(z) if hasattr(method, "log_weights") else np.zeros(len(z))
            stage = name if not getattr(method, "estimate", False) else ("final" if method.frozen else "adapt")
            keys = list(range(k, k + len(z)))
            self._generation(keys, z, lw, name, stage, gen)
            if self._loss_found():
                break                    # its later points need not fly: the first loss is known
            f = self._told(keys)
            method.tell(z, f)
            k, done, gen = k + len(z), done + len(z), gen + 1
            best = min((r["objective"] for r in self.log.records.values() if r["objective"] is not None),
                       default=None)
            self.note(f"{name} generation {gen}: {done}/{n} evaluations, best objective so far "
                      f"{'none' if best is None else f'{best:+.3f} m'}")
        return k

    def _generation(self, keys: list, z: np.ndarray, lw: np.ndarray, name: str, stage: str, gen: int) -> None:
        """Evaluate the generation's points not already stored (the stored ones must be the same
        points: the same search replayed)."""
        s = self.search
        tasks, meta = {}, {}
        for key, zi, w in zip(keys, z, lw):
            old = self.log.records.get(key)
            if old is not None:
                if old["z"] != tuple(float(v) for v in zi):
                    raise InvalidInput(f"{self.log.path}: evaluation {key} is not the point this search asks now "
                                       f"(another version of the method or of its settings wrote it)")
                continue
            case = self.space.case(zi, s.seed, INDEX_BASE + key)
            meta[key] = {"k": key, "method": name, "stage": stage, "generation": gen, "log_weight": float(w),
                         "z": case.z}
            if case.feasible:
                tasks[key] = (case, s.settings, self.manifest.base_sha256, s.weakening)
            else:
                self._take(meta[key], {"feasible": 0, "objective": None, "error": ""})
        if tasks and self._over():
            raise SearchStopped(self._stopped_message())
        if self._loss_settled(keys):
            return
        left = self.engine.map(self.evaluator, tasks, lambda key, row: self._take(meta[key], row),
                               lambda: self._over() or self._loss_settled(keys), label=f"falsify-{s.seed}")
        if left and not self._loss_settled(keys):
            raise SearchStopped(self._stopped_message())

    def _stopped_message(self) -> str:
        return (f"search stopped: {len(self.log.records)} evaluations are in {self.log.path}; continue with: "
                f"reach-ca falsify --resume {self.out}")

    def _take(self, meta: dict, row: dict) -> None:
        flown = "nominal_min_distance" in row and not row.get("error")
        rec = dict(meta, feasible=int(row.get("feasible", 1)), objective=row.get("objective"), error=row.get("error", ""),
                   mitigated_margin=row.get("mitigated_margin") if flown else None,
                   all_plans_safe=row.get("all_plans_safe") if flown or "all_plans_safe" in row else None,
                   declared=row.get("declared_unsafe_in_advance"), violation=row.get("mitigated_violation"))
        if rec["mitigated_margin"] is None and row.get("mitigated_margin") is not None:
            rec["mitigated_margin"] = row["mitigated_margin"]
        if flown and self.writer is not None:
            self.writer.write(row)               # the campaign's schema first, then the search's record
        self.log.add(rec)
        self.session["evaluations"] += 1
        if row.get("traceback"):
            with open(self.out / "errors.txt", "a", encoding="utf-8") as fh:
                fh.write(f"evaluation {meta['k']}:\n{row['traceback']}\n")

    def _told(self, keys: list) -> np.ndarray:
        """The objectives told to the method: infeasible and failed points get the worst feasible
        objective of the generation plus the separation (10 separations when there is none)."""
        f = [self.log.records[k]["objective"] for k in keys]
        good = [v for v in f if v is not None]
        penalty = (max(good) if good else 9.0 * self.space.separation) + self.space.separation
        return np.array([penalty if v is None else v for v in f], float)


def open_engine(scheduler: str | None, workers: int, stream=None):
    """The campaign's engine: a Dask cluster at `scheduler`, a LocalCluster of `workers`, or
    serial (workers 0)."""
    def note(text: str) -> None:
        print(text, file=stream or sys.stderr, flush=True)

    if scheduler is None and workers == 0:
        return SerialEngine()
    return DaskEngine(scheduler, workers, note=note)


def falsify(search: SearchSettings, out: Path, scheduler: str | None = None, workers: int = 2, resume: bool = False,
            worst: int = 3, compare: tuple = (), evaluator=None, stream=None, time_limit: float = 0.0) -> dict:
    """Run (or continue) the search into `out` and write what it found: summary.json, the `worst`
    worst encounters as scenario files with their flight figures (flights only: not with a
    test `evaluator`) and search.png beside the searches in `compare` (directories). Returns the
    summary; SearchStopped when it ended before its budget (the rows stay for --resume, and
    summary.json then summarises them, `stopped` true)."""
    from reach_ca.campaign.falsify.report import plot_search, summarise, write_summary, write_worst

    stream = stream or sys.stderr
    out = Path(out)
    engine = open_engine(scheduler, workers, stream)
    run = FalsifyRun(search, out, engine, resume=resume, evaluator=evaluator, stream=stream, time_limit=time_limit)
    try:
        records = run.run()
    except (SearchStopped, KeyboardInterrupt):
        # What is on disk so far, summarised (no worst cases, no estimate: the search goes on).
        summary = summarise(run.log.records, run.manifest)
        summary.pop("estimate", None)
        summary.update(stopped=True, session_evaluations=run.session["evaluations"],
                       wall_s=time.perf_counter() - run.t0)
        write_summary(summary, out)
        raise
    p_a = run.space.feasible_fraction() if search.estimate else None
    summary = summarise(records, run.manifest, p_a)
    summary["session_evaluations"] = run.session["evaluations"]
    summary["wall_s"] = time.perf_counter() - run.t0
    if evaluator is None and worst > 0:
        summary["worst"] = write_worst(records, out, search.settings, run.base, run.space, search.seed, worst,
                                       note=run.note, weakening=search.weakening)
    write_summary(summary, out)
    plot_search([out, *map(Path, compare)], out / "search.png")
    return summary
