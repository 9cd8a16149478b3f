"""Closed-loop harness for the three nodes, used by the tests and by `reach-ca demo`.

Two ways to run avoider, sim and mpc together:

* `InProcessLoop`: the three nodes in this process, in a fresh rclpy Context on a private domain,
  on one executor, stepped deterministically. Every node runs on sim time and the loop *is* the
  clock: it sets the nodes' ROS time override itself (no /clock messages, so no ordering races),
  calls `SimNode.advance` for one command period, spins until the avoider has planned on the new
  odometry and the mpc holds the new tube, then calls `MpcNode.step` and spins until the sim has
  the command. Fast and repeatable; most node tests use it.

* `fly_processes`: the installed executables (`avoider`, `sim`, `mpc`, next to sys.executable)
  started as processes with their own ROS_DOMAIN_ID and localhost-only discovery, talking over
  real DDS, the sim publishing /clock and every node on sim time. A `Recorder` node in this
  process records what flows (truth, odometry, tracks, control_set, diagnostics). The sim starts
  paused and is unpaused (parameter service) once every node is in the graph. `NodeProcesses`
  always stops and reaps what it started: SIGINT, then SIGTERM, then SIGKILL, also on failure.

Domain ids come from `reserved_domain()`, which takes an exclusive lock file per id, so test
sessions running at the same time on one machine never share a domain.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from reach_ca.interface.contract import COMMAND_TYPES, SHAPE_QOS
from reach_ca.interface.convert import multiarray_to_shape
from reach_ca.interface.stamps import stamp_to_seconds

__all__ = ["reserved_domain", "ros_environment", "executable", "NodeProcesses", "Recorder", "FlightRecord",
           "fly_processes", "set_remote_parameters", "InProcessLoop", "spin_until", "HarnessTimeout",
           "change_lifecycle_state", "get_lifecycle_state"]

_NS = 1_000_000_000
DOMAIN_RANGE = (1, 101)  # ROS_DOMAIN_ID values that are safe on every platform: 0..101


class HarnessTimeout(TimeoutError):
    """A predicate did not come true before its wall-clock deadline."""


# ----------------------------------------------------------------------------- domains, processes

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


# ----------------------------------------------------------------------------- spinning

def spin_until(executor, predicate, timeout: float, what: str = "condition", poll: float = 0.01,
               check=None) -> None:
    """spin_once until predicate() is true; HarnessTimeout after `timeout` wall seconds.
    `check()` (optional) is called every turn and may raise (e.g. a node process died)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if check is not None:
            check()
        if time.monotonic() > deadline:
            raise HarnessTimeout(f"timed out after {timeout:g} s waiting for {what}")
        executor.spin_once(timeout_sec=poll)


@contextmanager
def probe_node(domain_id: int, make=None):
    """(node, executor): a node on a fresh rclpy context for `domain_id` (not the caller's argv),
    spun by its own SingleThreadedExecutor, and all three torn down on the way out, also on
    failure. `make(context) -> Node` builds the node (default: a plain Node named 'probe')."""
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    node = executor = None
    try:
        node = make(ctx) if make is not None else Node("probe", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        yield node, executor
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        ctx.try_shutdown()


def set_remote_parameters(node: Node, executor, target: str, values: dict, timeout: float = 20.0) -> list:
    """Set parameters of node `target` through its parameter service (what `ros2 param set` does).
    Returns the SetParametersResult list."""
    client = node.create_client(SetParameters, f"{target.rstrip('/')}/set_parameters")
    try:
        spin_until(executor, lambda: client.service_is_ready(), timeout, f"{target}/set_parameters")
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        future = client.call_async(req)
        spin_until(executor, future.done, timeout, f"the reply of {target}/set_parameters")
        return list(future.result().results)
    finally:
        node.destroy_client(client)


def _call(node: Node, executor, srv_type, name: str, request, timeout: float):
    client = node.create_client(srv_type, name)
    try:
        spin_until(executor, lambda: client.service_is_ready(), timeout, name)
        future = client.call_async(request)
        spin_until(executor, future.done, timeout, f"the reply of {name}")
        return future.result()
    finally:
        node.destroy_client(client)


def change_lifecycle_state(node: Node, executor, target: str, transition: str, timeout: float = 60.0) -> bool:
    """Ask lifecycle node `target` for `transition` ('configure', 'activate', 'deactivate',
    'cleanup', 'shutdown') through its ChangeState service (what `ros2 lifecycle set` does).
    Returns whether the transition succeeded."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    req = ChangeState.Request(transition=Transition(label=transition))
    return bool(_call(node, executor, ChangeState, f"{target.rstrip('/')}/change_state", req, timeout).success)


def get_lifecycle_state(node: Node, executor, target: str, timeout: float = 30.0) -> str:
    """The current state label of lifecycle node `target` ('unconfigured', 'inactive', 'active',
    'finalized'), through its GetState service (what `ros2 lifecycle get` does)."""
    from lifecycle_msgs.srv import GetState

    return _call(node, executor, GetState, f"{target.rstrip('/')}/get_state", GetState.Request(),
                 timeout).current_state.label


# ----------------------------------------------------------------------------- recording

def _reliable(depth: int, transient: bool = False) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


def _ns(stamp) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


class Recorder(Node):
    """Records what flows between the nodes: truth, odometry, tracks, tubes, commands, diagnostics."""

    def __init__(self, node_name: str = "recorder", max_messages: int = 20000, command_type=WrenchStamped,
                 **kwargs):
        super().__init__(node_name, **kwargs)
        self.max_messages = max_messages
        self.truth_ego: dict[int, np.ndarray] = {}
        self.truth_intruders: dict[int, dict[str, np.ndarray]] = {}
        self.odom: dict[int, Odometry] = {}
        self.intruders: dict[int, dict[str, Odometry]] = {}
        self.tubes: list[tuple[float, JointTrajectory]] = []      # (wall receive time, msg)
        self.shape: np.ndarray | None = None
        self.shape_msg: Float64MultiArray | None = None
        self.diagnostics: list[dict] = []
        self.cmds = 0
        self.create_subscription(Odometry, "truth/ego", self._on_truth_ego, _reliable(200))
        self.create_subscription(Odometry, "truth/intruders", self._on_truth_intruder, _reliable(200))
        self.create_subscription(Odometry, "odom", self._on_odom, _reliable(50))
        self.create_subscription(Odometry, "intruders", self._on_intruder, _reliable(50))
        # Keep last 50 (not 1): the recorder must see every tube, not only the newest.
        self.create_subscription(JointTrajectory, "control_set", self._on_tube, _reliable(50, transient=True))
        self.create_subscription(Float64MultiArray, "control_set/shape", self._on_shape, SHAPE_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, _reliable(50))
        # The type of the input level's command (interface.COMMAND_TYPES): another type on the
        # same topic would leave two types in the graph, which a recording cannot take.
        self.create_subscription(command_type, "cmd", self._on_cmd, _reliable(50))

    def _bounded(self, store: dict) -> None:
        if len(store) > self.max_messages:
            for key in sorted(store)[: len(store) // 4]:
                del store[key]

    def _on_truth_ego(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.truth_ego[_ns(msg.header.stamp)] = np.array([p.x, p.y, p.z])

    def _on_truth_intruder(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.truth_intruders.setdefault(_ns(msg.header.stamp), {})[msg.child_frame_id] = np.array([p.x, p.y, p.z])

    def _on_odom(self, msg: Odometry) -> None:
        self.odom[_ns(msg.header.stamp)] = msg
        self._bounded(self.odom)

    def _on_intruder(self, msg: Odometry) -> None:
        self.intruders.setdefault(_ns(msg.header.stamp), {})[msg.child_frame_id] = msg
        self._bounded(self.intruders)

    def _on_tube(self, msg: JointTrajectory) -> None:
        self.tubes.append((time.monotonic(), msg))

    def _on_shape(self, msg: Float64MultiArray) -> None:
        self.shape_msg = msg
        self.shape = multiarray_to_shape(msg)

    def _on_cmd(self, msg) -> None:
        self.cmds += 1

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.diagnostics.append({"stamp": stamp_to_seconds(msg.header.stamp), "name": st.name,
                                     "level": int(st.level[0]) if isinstance(st.level, (bytes, bytearray))
                                     else int(st.level),
                                     "message": st.message, "values": {kv.key: kv.value for kv in st.values}})

    # -- views ---------------------------------------------------------------------------------
    @property
    def latest_truth_time(self) -> float:
        return max(self.truth_ego) / _NS if self.truth_ego else -math.inf

    def flight(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
        """(times (T,) s, ego (T, 3), intruders (J, T, 3), ids) at the truth stamps where both are known."""
        ids = sorted({i for d in self.truth_intruders.values() for i in d})
        stamps = [s for s in sorted(self.truth_ego) if s in self.truth_intruders
                  and all(i in self.truth_intruders[s] for i in ids)]
        times = np.array([s / _NS for s in stamps])
        ego = np.array([self.truth_ego[s] for s in stamps]).reshape(-1, 3)
        intr = np.array([[self.truth_intruders[s][i] for s in stamps] for i in ids]).reshape(len(ids), -1, 3)
        return times, ego, intr, tuple(ids)

    def avoider_diagnostics(self, name: str = "avoider: control-set tube") -> list[dict]:
        """The avoider's per-plan statuses (not its other statuses, such as its input publishers)."""
        return [d for d in self.diagnostics if d["name"] == name]

    def alert_diagnostics(self) -> list[dict]:
        """The avoider's per-track alert statuses ("alert: <track> (<node>)")."""
        return [d for d in self.diagnostics if d["name"].startswith("alert: ")]


@dataclass
class FlightRecord:
    """A recorded closed-loop flight. times (T,) s of sim time; ego (T, 3), intruders (J, T, 3) m
    (true positions); tubes: [(start s, JointTrajectory)] as received; diagnostics: the avoider's
    statuses as dicts; wall_time: s from the first process start to the end of the flight."""

    scenario: str
    avoid: bool
    times: np.ndarray
    ego: np.ndarray
    intruders: np.ndarray
    ids: tuple
    tubes: list
    shape: np.ndarray | None
    diagnostics: list
    odom: dict = field(repr=False, default_factory=dict)
    tracks: dict = field(repr=False, default_factory=dict)
    wall_time: float = 0.0
    start_time: float = 0.0
    logs: dict = field(repr=False, default_factory=dict)
    exit_codes: dict = field(default_factory=dict)
    alerts: list = field(default_factory=list)      # the per-track alert statuses, as dicts

    @property
    def distance(self) -> np.ndarray:
        """(J, T) centre distance ego - intruder (m)."""
        return np.linalg.norm(self.intruders - self.ego[None], axis=2)

    @property
    def min_distance(self) -> float:
        return float(self.distance.min()) if self.distance.size else math.nan

    @property
    def closest_time(self) -> float:
        d = self.distance
        return float(self.times[np.unravel_index(np.argmin(d), d.shape)[1]]) if d.size else math.nan


# Avoider parameters for flights on a shared, loaded test machine: there the sim's /clock reaches
# the nodes late and designs overrun 0.2 s, so a stamp "ahead" of a lagging clock or a missed
# deadline would test the machine's load, not the behaviour. The deadline and clock-skew paths have
# tests of their own (test_receding.py, test_faults_dds.py) that set what they need.
TOLERANT_AVOIDER = {"deadline": 1.0, "max_future": 0.5}
# The mpc on /clock, on a loaded machine: the same skew tolerance (its default 0.1 s makes it hold
# hover on odometry a late /clock puts "in the future", which at the setpoint levels brakes the
# vehicle).
TOLERANT_MPC = {"max_future": 0.5}


def fly_processes(scenario: str, *, avoid: bool = True, domain_id: int, log_dir, real_time_factor: float = 1.0,
                  duration: float | None = None, startup_timeout: float = 60.0, flight_timeout: float | None = None,
                  avoider_params: dict | None = None, mpc_params: dict | None = None,
                  sim_params: dict | None = None, start_time: float = 1.0, bag=None) -> FlightRecord:
    """Fly `scenario` with the installed executables over DDS (see the module docstring).
    `bag`: a reach_ca.commands.recording.BagRecorder that records every topic of the flight, from before
    the sim is unpaused to the end (closed here)."""
    from reach_ca.core.scenarios.scenario import load_scenario

    sc = load_scenario(scenario)
    duration = sc.simulation.duration if duration is None else float(duration)
    scenario = str(Path(scenario).resolve())
    t_wall = time.monotonic()
    with NodeProcesses(domain_id, log_dir) as procs:
        procs.start("sim", {"scenario": scenario, "publish_clock": True, "paused": True,
                            "real_time_factor": float(real_time_factor), "start_time": float(start_time),
                            **(sim_params or {})})
        if avoid:
            procs.start("avoider", {"scenario": scenario, "use_sim_time": True, **(avoider_params or {})})
        procs.start("mpc", {"scenario": scenario, "use_sim_time": True, "require_tube": bool(avoid),
                            **(mpc_params or {})})
        try:
            with probe_node(domain_id, lambda ctx: Recorder(context=ctx, command_type=COMMAND_TYPES[sc.level])
                            ) as (rec, executor):
                if bag is not None:
                    bag.attach(rec)
                    rec.create_timer(0.5, bag.discover)       # topics that appear later

                def ready() -> bool:
                    ok = (rec.count_publishers("truth/ego") >= 1 and rec.count_publishers("cmd") >= 1
                          and rec.count_subscribers("cmd") >= 2)
                    if bag is not None:
                        bag.discover()
                        ok = ok and {"/odom", "/intruders", "/cmd", "/truth/ego", "/clock"} <= bag.topics
                        if avoid:
                            ok = ok and {"/control_set", "/control_set/shape", "/diagnostics"} <= bag.topics
                    if avoid:
                        ok = (ok and rec.shape is not None and rec.count_subscribers("odom") >= 3
                              and rec.count_subscribers("intruders") >= 2
                              and rec.count_subscribers("control_set") >= 2)
                    return ok

                spin_until(executor, ready, startup_timeout, "every node to come up", check=procs.check_alive)
                # A moment for the nodes to match each other's endpoints too (we only see the graph).
                settle = time.monotonic() + 1.0
                spin_until(executor, lambda: time.monotonic() > settle, 5.0, "settling")
                results = set_remote_parameters(rec, executor, "/sim", {"paused": False})
                if not results or not results[0].successful:
                    raise RuntimeError(f"could not unpause the sim: {results}")
                end = start_time + duration
                timeout = flight_timeout if flight_timeout is not None else 3.0 * duration / real_time_factor + 30.0
                spin_until(executor, lambda: rec.latest_truth_time >= end - 1e-9, timeout,
                           f"the flight to reach t = {duration:g} s", check=procs.check_alive)
                # Collect what is still in flight (the last tube and diagnostics).
                settle = time.monotonic() + 0.3
                spin_until(executor, lambda: time.monotonic() > settle, 5.0, "the last messages")
                times, ego, intr, ids = rec.flight()
                keep = times <= end + 1e-9
                tubes = [(stamp_to_seconds(m.header.stamp), m) for _, m in rec.tubes]
                record = FlightRecord(str(scenario), avoid, times[keep] - start_time, ego[keep], intr[:, keep], ids,
                                      tubes, rec.shape, rec.avoider_diagnostics(), dict(rec.odom), dict(rec.intruders),
                                      time.monotonic() - t_wall, start_time)
                if bag is not None:
                    bag.close()
        finally:
            if bag is not None:
                bag.close()                # idempotent; a failed flight still leaves a readable bag
            codes = procs.stop()
    record.exit_codes = codes
    record.alerts = rec.alert_diagnostics()
    record.logs = {name: procs.log_tail(name, 200) for name in procs.procs}
    return record


# ----------------------------------------------------------------------------- in process

class InProcessLoop:
    """avoider, sim and mpc in this process on one executor, stepped on a clock the loop owns.

    `step()` advances one command period (1 / mpc rate). With `avoid=False` there is no avoider
    and the mpc flies inside the plain bound (require_tube false). Use as a context manager, or
    call `close()`: it destroys the nodes and shuts the context down."""

    def __init__(self, scenario: str, domain_id: int, avoid: bool = True, avoider_params: dict | None = None,
                 mpc_params: dict | None = None, sim_params: dict | None = None, timeout: float = 60.0,
                 start_avoider: bool = True):
        from reach_ca.nodes.avoider import AvoiderNode
        from reach_ca.nodes.mpc import MpcNode
        from reach_ca.nodes.sim import SimNode

        self.timeout = timeout
        self.context = Context()
        rclpy.init(args=[], context=self.context, domain_id=domain_id)
        self.nodes: list[Node] = []
        self.executor = None
        try:
            common = {"scenario": str(scenario), "use_sim_time": True}
            self.sim = self._add(SimNode, common, {"use_timer": False, "publish_clock": False}, sim_params)
            # In process the clock is the loop's own (no /clock lag): only the deadline is relaxed.
            self.avoider = (self._add(AvoiderNode, common, {"deadline": TOLERANT_AVOIDER["deadline"]}, avoider_params)
                            if avoid and start_avoider else None)
            self.mpc = self._add(MpcNode, common, {"use_timer": False, "command_on_tube": False,
                                                   "require_tube": bool(avoid)}, mpc_params)
            self.executor = SingleThreadedExecutor(context=self.context)
            for node in self.nodes:
                self.executor.add_node(node)
        except BaseException:
            self.close()
            raise
        self.period = self.mpc.config.period
        self.times: list[float] = []
        self.ego: list[np.ndarray] = []
        self.intruders: list[np.ndarray] = []
        self.set_time(self.sim.time)

    def _add(self, cls, common: dict, fixed: dict, extra: dict | None):
        values = {**common, **fixed, **(extra or {})}
        node = cls(context=self.context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        self.nodes.append(node)
        return node

    def add_node(self, node: Node) -> Node:
        """Put another node (e.g. a probe) on the loop's executor and clock."""
        self.nodes.append(node)
        self.executor.add_node(node)
        node.get_clock().set_ros_time_override(Time(nanoseconds=int(round(self.now * _NS))))
        return node

    # -- time ------------------------------------------------------------------------------------
    def set_time(self, t: float) -> None:
        """Set every node's ROS time (they run on sim time; the loop is their /clock)."""
        self.now = float(t)
        stamp = Time(nanoseconds=int(round(t * _NS)))
        for node in self.nodes:
            node.get_clock().set_ros_time_override(stamp)

    def spin_until(self, predicate, what: str = "condition", timeout: float | None = None) -> None:
        spin_until(self.executor, predicate, self.timeout if timeout is None else timeout, what)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    # -- stepping --------------------------------------------------------------------------------
    def _record(self) -> None:
        self.times.append(self.sim.time)
        self.ego.append(self.sim.world.ego_position)
        self.intruders.append(np.array([it.position for it in self.sim.intruders]))

    def step(self) -> None:
        """One command period: world, odometry -> plan -> tube -> command -> world."""
        if not self.times:
            self._record()
        stamps = self.sim.advance(self.period)
        self.set_time(self.sim.time)
        self._record()
        for s in stamps:
            if self.avoider is not None:
                self.spin_until(lambda: self.avoider.last_input_stamp is not None
                                and abs(self.avoider.last_input_stamp - s) < 1e-9, f"the avoider to plan on t = {s}")
                plan = self.avoider.last_plan
                if plan.tube is not None and self.avoider.last_tube_msg is not None:
                    start = stamp_to_seconds(self.avoider.last_tube_msg.header.stamp)
                    self.spin_until(lambda: self.mpc.tube_start is not None
                                    and abs(self.mpc.tube_start - start) < 1e-9, "the mpc to receive the tube")
            self.spin_until(lambda: self.mpc.estimate is not None and abs(self.mpc.estimate.stamp - s) < 1e-9,
                            "the mpc to receive the odometry")
        sent = self.mpc.stats["commands"] + 1
        self.mpc.step()
        self.spin_until(lambda: self.sim.stats["cmds"] >= sent, "the sim to receive the command")

    def run(self, duration: float) -> None:
        for _ in range(int(round(duration / self.period))):
            self.step()

    @property
    def min_distance(self) -> float:
        ego = np.array(self.ego)
        intr = np.array(self.intruders)
        return float(np.linalg.norm(intr - ego[:, None], axis=2).min())

    # -- teardown --------------------------------------------------------------------------------
    def close(self) -> None:
        for node in reversed(self.nodes):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - keep tearing down
                pass
        self.nodes = []
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=1.0)
            self.executor = None
        self.context.try_shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
