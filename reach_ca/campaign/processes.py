"""A `dask scheduler` and `dask worker` processes started as children of this process on 127.0.0.1:
what the Dask tests and bench/bench_campaign.py run `--scheduler` against. On a real cluster the
same commands run on other machines (docs/campaign.md, "On a cluster").

The executables are the ones next to sys.executable (the venv's bin/dask). Every process is
started in its own session (a Ctrl-C in the terminal reaches only the driver) with its output in
a log file, and `close()` terminates and reaps all of them (SIGKILL after 10 s).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ONE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """Terminate `proc` and reap it (SIGKILL after `timeout` s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)


class LocalDaskProcesses:
    """A scheduler listening on 127.0.0.1 (a free port; `address` is tcp://127.0.0.1:PORT, no
    dashboard) and the workers `start_worker` adds, one thread each. nanny=False starts the worker
    itself as the child (so a SIGKILL kills it and nothing restarts it); nanny=True starts it as
    `dask worker` does by default, under a nanny process, as LocalCluster does. Logs go to
    `logs`/scheduler.log and workerK.log."""

    def __init__(self, logs: Path, env: dict | None = None):
        self.dask = Path(sys.executable).parent / "dask"
        if not self.dask.exists():
            raise FileNotFoundError(f"{self.dask} does not exist: install Dask distributed in this environment "
                                    f"(pip install -e '.[campaign]')")
        self.logs = Path(logs)
        self.logs.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, **ONE_THREAD_ENV, **(env or {})}
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        try:
            self.scheduler = self._spawn("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(self.port),
                                                       "--no-dashboard"])
            self._wait_listening(60.0)
        except BaseException:
            self.close()
            raise

    def _spawn(self, name: str, args: list) -> subprocess.Popen:
        with open(self.logs / f"{name}.log", "wb") as log:
            proc = subprocess.Popen([str(self.dask), *args], stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                    start_new_session=True)
        self.procs.append(proc)
        return proc

    def _wait_listening(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1).close()
                return
            except OSError:
                if self.scheduler.poll() is not None:
                    raise RuntimeError(f"dask scheduler exited ({self.scheduler.returncode}): "
                                       f"{(self.logs / 'scheduler.log').read_text(errors='replace')[-2000:]}") from None
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the dask scheduler did not listen on {self.address} "
                                       f"within {timeout:.0f} s") from None
                time.sleep(0.2)

    def start_worker(self, nanny: bool = False) -> subprocess.Popen:
        """One more worker (name wK, K = how many were started before), one thread."""
        k = len(self.workers)
        w = self._spawn(f"worker{k}", ["worker", self.address, "--nthreads", "1", "--nanny" if nanny else "--no-nanny",
                                       "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{k}",
                                       "--local-directory", str(self.logs / f"w{k}")])
        self.workers.append(w)
        return w

    def wait_for_workers(self, n: int, timeout: float = 60.0) -> None:
        """Until `n` workers are connected (TimeoutError after `timeout` s)."""
        from distributed import Client
        with Client(self.address, timeout=30) as c:
            c.wait_for_workers(n, timeout=timeout)

    def executing(self, worker: subprocess.Popen) -> list[str]:
        """The keys of the tasks `worker` is running right now."""
        from distributed import Client
        name = f"w{self.workers.index(worker)}"

        def keys(dask_worker):
            return [str(ts.key) for ts in dask_worker.state.executing]

        with Client(self.address, timeout=30) as c:
            addr = [a for a, w in c.scheduler_info()["workers"].items() if w["name"] == name]
            if not addr:
                raise RuntimeError(f"worker {name} is not connected to {self.address}")
            return c.run(keys, workers=addr)[addr[0]]

    def close(self) -> None:
        """Terminate and reap every process started (workers first)."""
        for p in reversed(self.procs):
            stop(p)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
