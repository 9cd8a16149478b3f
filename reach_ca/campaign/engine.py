"""Where the encounters are flown: in this process (serial, the reference) or on Dask distributed,
either an embedded LocalCluster of W worker processes or an existing cluster at a scheduler address
(docs/campaign.md, "Running on Dask").

Both engines take the encounter indices still to fly and hand every finished row, in the order
they finish, to a callback in the driver (which writes it to disk); they never write themselves.
A worker that dies mid-encounter loses nothing: the scheduler reschedules the encounter on another
worker (up to its `distributed.scheduler.allowed-failures`, 3 by default), and if it still gives
up (KilledWorker) the engine submits the encounter again, up to RESUBMITS more times; an encounter
that kills workers beyond that is reported as not finished (no row is written, a --resume flies it
again) rather than turned into a row.
"""

from __future__ import annotations

import hashlib
import os
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Callable, Iterable

from reach_ca.campaign.settings import CampaignSettings

RESUBMITS = 2          # submissions after a KilledWorker, per encounter
WAIT_FOR_WORKERS_S = 120.0

_BASES: dict = {}


class EngineError(RuntimeError):
    """The cluster could not fly the campaign (no workers, a worker without reach_ca, a task
    that raised outside the flight); the message says which and what to do."""


def fly_one(seed: int, index: int, settings: CampaignSettings, base_sha256: str) -> dict:
    """Encounter `index` of campaign `seed`, flown nominal and mitigated: its row (a dict with the
    CSV_COLUMNS keys, plus 'traceback' when it raised). Runs on a worker; the base scenario is
    read once per process and must have the driver's SHA-256 (else RuntimeError: a worker with a
    different base would fly a different encounter)."""
    from reach_ca.campaign.flight import run_encounter
    from reach_ca.campaign.sampling import _base_dict, _default_base, sample_encounter

    cached = _BASES.get(settings.base)
    if cached is None:
        path = Path(settings.base) if settings.base else _default_base()
        sha = hashlib.sha256(path.read_bytes()).hexdigest()
        cached = _BASES[settings.base] = (_base_dict(settings.base), sha, path)
    base, sha, path = cached
    if sha != base_sha256:
        raise RuntimeError(f"the base scenario {path} on this worker has SHA-256 {sha[:12]}..., the driver's has "
                           f"{base_sha256[:12]}...: install the same reach_ca and configuration on every worker")
    spec = sample_encounter(seed, index, float(base[0]["separation"]), settings)
    row = run_encounter(spec, settings, base)
    row.pop("logs", None)
    return row


def _worker_probe() -> dict:
    """What a worker runs before the campaign: proof that reach_ca imports there, and from where."""
    import reach_ca
    return {"reach_ca": str(Path(reach_ca.__file__).resolve().parent), "pid": os.getpid()}


class SerialEngine:
    """Every encounter in this process, one after the other (the reference the tests compare
    the distributed rows with; `--workers 0`)."""

    description = "serial, in this process"
    dashboard = None
    workers = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def run(self, seed: int, indices: Iterable[int], settings: CampaignSettings, base_sha256: str,
            on_row: Callable[[dict], None], should_stop: Callable[[], bool]) -> list[int]:
        """Fly `indices` in order; on_row(row) after each; stop starting new ones once
        should_stop() is true. Returns the indices not flown."""
        return self.map(fly_one, {i: (seed, i, settings, base_sha256) for i in indices}, lambda i, row: on_row(row),
                        should_stop)

    def map(self, fn: Callable, tasks: dict, on_result: Callable, should_stop: Callable[[], bool] = lambda: False,
            label: str = "encounter") -> list:
        """fn(*tasks[key]) for every key in order; on_result(key, result) after each; stop starting
        new ones once should_stop() is true. Returns the keys not run."""
        todo = list(tasks)
        for k, key in enumerate(todo):
            if should_stop():
                return todo[k:]
            on_result(key, fn(*tasks[key]))
        return []


class DaskEngine:
    """Encounters as Dask futures. scheduler: 'tcp://HOST:PORT' of a running `dask scheduler`, or
    None for an embedded LocalCluster of `workers` processes (processes=True,
    threads_per_worker=1, the dashboard at `dashboard_address` when bokeh is installed).
    At most `window` futures per worker thread are in flight, so a campaign of 10^6 encounters
    never holds 10^6 futures. Use as a context manager: the cluster (if embedded) and the client
    are closed on the way out, also on Ctrl-C."""

    def __init__(self, scheduler: str | None = None, workers: int = 2, dashboard_address: str = ":8787",
                 window: int = 2, note: Callable[[str], None] = print):
        if scheduler is None and workers < 1:
            raise ValueError(f"workers: expected >= 1 for a LocalCluster, got {workers}")
        self.scheduler, self.n_workers, self.window = scheduler, workers, max(1, int(window))
        self.dashboard_address, self.note = dashboard_address, note
        self.cluster = self.client = None
        self.description, self.dashboard, self.workers = "", None, 0
        self.unfinished_reason: dict[int, str] = {}

    def __enter__(self):
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise EngineError(f"Dask distributed is not installed ({exc}): pip install -e '.[campaign]' (or "
                              f"--workers 0 to fly serially in this process)") from exc
        try:
            if self.scheduler is None:
                self.cluster = LocalCluster(n_workers=self.n_workers, processes=True, threads_per_worker=1,
                                            dashboard_address=self.dashboard_address)
                self.client = Client(self.cluster)
                self.description = (f"Dask LocalCluster of {self.n_workers} worker processes "
                                    f"({self.cluster.scheduler_address})")
            else:
                try:
                    self.client = Client(self.scheduler, timeout=30)
                except (OSError, TimeoutError) as exc:
                    raise EngineError(f"--scheduler {self.scheduler}: cannot connect ({type(exc).__name__}: {exc}); "
                                      f"expected the address a running `dask scheduler` prints, tcp://HOST:PORT") from exc
                self.description = f"Dask scheduler {self.scheduler}"
            self._check_workers()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        services = self.client.scheduler_info().get("services", {})
        self.dashboard = self.client.dashboard_link if "dashboard" in services else None
        return self

    def _check_workers(self) -> None:
        if not self.client.scheduler_info().get("workers"):
            self.note(f"waiting up to {WAIT_FOR_WORKERS_S:.0f} s for a worker to connect to {self.scheduler}")
            try:
                self.client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS_S)
            except TimeoutError as exc:
                raise EngineError(f"no Dask worker connected to {self.scheduler} within {WAIT_FOR_WORKERS_S:.0f} s; "
                                  f"start some with `dask worker {self.scheduler}`") from exc
        try:
            probes = self.client.run(_worker_probe)
        except Exception as exc:
            raise EngineError(f"a Dask worker cannot import reach_ca ({type(exc).__name__}: {exc}); install this "
                              f"package (pip install -e .) in every worker's environment") from exc
        self.workers = len(probes)

    def threads(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def __exit__(self, *exc):
        for thing in (self.client, self.cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # noqa: BLE001 - closing after a failure must not hide it
                    pass
        self.client = self.cluster = None
        return False

    def run(self, seed: int, indices: Iterable[int], settings: CampaignSettings, base_sha256: str,
            on_row: Callable[[dict], None], should_stop: Callable[[], bool]) -> list[int]:
        """Fly `indices` on the cluster; on_row(row) in this process for each finished one, in
        the order they finish; stop submitting once should_stop() is true (the futures in flight
        are cancelled). Returns the indices without a row: not submitted, cancelled, or given up
        after RESUBMITS KilledWorker (their reason in `unfinished_reason`). A task that raised
        (not a worker death: the flight turns its own exceptions into rows) is an EngineError."""
        return self.map(fly_one, {i: (seed, i, settings, base_sha256) for i in indices}, lambda i, row: on_row(row),
                        should_stop, label=f"encounter-{seed}")

    def map(self, fn: Callable, tasks: dict, on_result: Callable, should_stop: Callable[[], bool] = lambda: False,
            label: str = "encounter") -> list:
        """fn(*tasks[key]) for every key on the cluster (at most `window` per worker thread in
        flight); on_result(key, result) in this process as each finishes; stop submitting once
        should_stop() is true (the futures in flight are cancelled). Returns the keys without a
        result: not submitted, cancelled, or given up after RESUBMITS KilledWorker (their reason
        in `unfinished_reason`). A task that raised (not a worker death) is an EngineError."""
        from distributed import KilledWorker, as_completed

        todo = deque(tasks)
        attempts: dict = {}
        inflight: dict = {}
        session = uuid.uuid4().hex[:8]
        ac = as_completed(loop=self.client.loop)      # else it waits on the default (latest) client's loop

        def submit(i) -> None:
            attempts[i] = attempts.get(i, 0) + 1
            fut = self.client.submit(fn, *tasks[i], pure=False, key=f"reach-ca-{label}-{i}-{session}-{attempts[i]}")
            inflight[fut] = i
            ac.add(fut)

        limit, refreshed = self.window * self.threads(), time.monotonic()
        try:
            while todo and len(inflight) < limit:
                submit(todo.popleft())
            for fut in ac:
                i = inflight.pop(fut)
                if fut.status == "finished":
                    result = fut.result()
                    fut.release()
                    on_result(i, result)
                elif fut.status != "cancelled":
                    exc = fut.exception()
                    fut.release()
                    if not isinstance(exc, KilledWorker):
                        raise EngineError(f"{label.split('-')[0]} {i} raised on a worker ({type(exc).__name__}: {exc})")
                    if attempts[i] <= RESUBMITS:
                        self.note(f"{label.split('-')[0]} {i}: its workers died ({exc}); submitting it again")
                        todo.appendleft(i)
                    else:
                        self.unfinished_reason[i] = f"killed {attempts[i]} times ({exc})"
                if should_stop():
                    break
                if time.monotonic() - refreshed > 5.0:
                    limit, refreshed = self.window * self.threads(), time.monotonic()
                while todo and len(inflight) < limit:
                    submit(todo.popleft())
        finally:
            left = list(inflight)
            if left and self.client is not None:
                try:
                    self.client.cancel(left)
                except Exception:  # noqa: BLE001 - on the way out after an interrupt or a lost scheduler
                    pass
        return sorted(set(inflight.values()) | set(todo) | set(self.unfinished_reason))
