"""The node processes of a flight: reserved ROS domains, the installed executables, starting and
always reaping them.

Domain ids come from `reserved_domain()`, which takes an exclusive lock file per id, so test
sessions running at the same time on one machine never share a domain. `NodeProcesses` always
stops and reaps what it started: SIGINT, then SIGTERM, then SIGKILL, also on failure;
`stop_in_order` stops the vehicles' nodes before the sim.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

__all__ = ["reserved_domain", "ros_environment", "executable", "ros_arg", "NodeProcesses", "stop_in_order",
           "TOLERANT_AVOIDER", "TOLERANT_MPC"]

DOMAIN_RANGE = (1, 101)  # ROS_DOMAIN_ID values that are safe on every platform: 0..101

# Avoider parameters for flights on a shared, loaded test machine: there the sim's /clock reaches
# the nodes late and designs overrun 0.2 s, so a stamp "ahead" of a lagging clock or a missed
# deadline would test the machine's load, not the behaviour. The deadline and clock-skew paths have
# tests of their own (test_receding.py, test_faults_dds.py) that set what they need.
TOLERANT_AVOIDER = {"deadline": 1.0, "max_future": 0.5}
# The mpc on /clock, on a loaded machine: the same skew tolerance (its default 0.1 s makes it hold
# hover on odometry a late /clock puts "in the future", which at the setpoint levels brakes the
# vehicle).
TOLERANT_MPC = {"max_future": 0.5}


@contextmanager
def reserved_domain(lock_dir: str | os.PathLike | None = None):
    """Yield a ROS_DOMAIN_ID no other user of this function on the machine holds (flock per id)."""
    root = Path(lock_dir or Path(tempfile.gettempdir()) / "reach_ca_ros_domains")
    root.mkdir(parents=True, exist_ok=True)
    lo, hi = DOMAIN_RANGE
    span = hi - lo
    first = (os.getpid() * 7 + int(time.monotonic_ns() // 1000)) % span
    for i in range(span):
        dom = lo + (first + i) % span
        fh = open(root / f"{dom}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            fh.close()
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                continue
            raise
        try:
            yield dom
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
            fh.close()
        return
    raise RuntimeError(f"no free ROS domain id in {DOMAIN_RANGE} (all locked under {root})")


def ros_environment(domain_id: int, base: dict | None = None) -> dict:
    """The environment of a node process: its domain, localhost-only discovery, unbuffered output."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)     # deprecated in Jazzy; the range above replaces it
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_COLORIZED_OUTPUT"] = "0"
    env.setdefault("MPLBACKEND", "Agg")
    return env


def executable(name: str) -> str:
    """The installed console script `name`: next to sys.executable (the venv), else on PATH."""
    here = Path(sys.executable).parent / name
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    found = shutil.which(name)
    if found:
        return found
    raise FileNotFoundError(f"executable {name!r} not found next to {sys.executable} nor on PATH; "
                            "install the package (make venv, or colcon build and source install/setup.bash)")


def ros_arg(value) -> str:
    """A parameter value as `-p name:=value` wants it (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(ros_arg(v) for v in value) + "]"
    text = str(value)
    return text if text else "''"


class NodeProcesses:
    """Node processes on one domain; `stop()` (and leaving the `with` block) always reaps them."""

    def __init__(self, domain_id: int, log_dir: str | os.PathLike):
        self.domain_id = int(domain_id)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = ros_environment(self.domain_id)
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict = {}
        self.exit_codes: dict = {}

    def start(self, name: str, params: dict | None = None, params_file: str | None = None,
              program: str | None = None, extra_args: list | None = None) -> subprocess.Popen:
        cmd = [executable(program or name), "--ros-args"]
        if params_file:
            cmd += ["--params-file", str(params_file)]
        for key, value in (params or {}).items():
            cmd += ["-p", f"{key}:={ros_arg(value)}"]
        cmd += list(extra_args or [])
        log = open(self.log_dir / f"{name}.log", "wb")
        self._logs[name] = log
        proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.procs[name] = proc
        return proc

    def log_tail(self, name: str, lines: int = 40) -> str:
        try:
            text = (self.log_dir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def check_alive(self) -> None:
        """Raise (with the log's tail) if a process has exited."""
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                raise RuntimeError(f"node process {name!r} exited with code {code}:\n{self.log_tail(name)}")

    def stop(self, grace: float = 10.0, term_grace: float = 5.0) -> dict:
        """SIGINT, then SIGTERM after `grace` s, then SIGKILL after `term_grace` s; wait for each.
        Returns name -> exit code. Signals go to the processes this object started, by pid."""
        for proc in self.procs.values():
            if proc.poll() is None:
                try:
                    proc.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, term_grace)):
            deadline = time.monotonic() + wait
            for proc in self.procs.values():
                try:
                    proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            for proc in self.procs.values():
                if proc.poll() is None:
                    try:
                        proc.send_signal(sig)
                    except ProcessLookupError:
                        pass
        codes = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL did not take
                codes[name] = None
        for log in self._logs.values():
            log.close()
        self._logs.clear()
        self.exit_codes = codes
        return codes

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False


def stop_in_order(procs: NodeProcesses, grace: float = 20.0) -> dict:
    """SIGINT to every process but the sim (the avoiders and mpcs), wait, then to the sim, then NodeProcesses.stop for what
    is left (SIGTERM, SIGKILL) and the exit codes. The vehicles' nodes go first: while the sim
    runs, /clock and their peers are still there, so none tears down against vanished endpoints;
    and on a busy machine a dozen Python processes need longer than the default grace."""
    for group in ([n for n in procs.procs if n != "sim"], ["sim"]):
        for name in group:
            proc = procs.procs.get(name)
            if proc is not None and proc.poll() is None:
                try:
                    proc.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace
        for name in group:
            proc = procs.procs.get(name)
            if proc is not None:
                try:
                    proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
    return procs.stop(grace=5.0, term_grace=5.0)
