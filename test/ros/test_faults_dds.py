"""Fault injection over real DDS (docs/faults.md, and the target "under 30 percent message loss,
the avoider keeps publishing at the update rate it has inputs for, and its diagnostics say what
it lacks"). The core-level versions of these faults (without ROS) are in test_faults_core.py.

Every flight is the paper's head-on encounter (nominal closest approach 0.5 m, separation 1 m)
flown by the installed executables (`sim`, `avoider`, `mpc`) as processes on a private ROS domain
with localhost-only discovery, every node on the sim's /clock at real time, recorded by the
harness's `Recorder` in this process (reach_ca.harness.flight). The processes are always stopped
and reaped (NodeProcesses: SIGINT, SIGTERM, SIGKILL), also when a test fails.

A fault sits in a `Relay` node in this process: the sim's `odom` and `intruders` are remapped to
`raw/odom` and `raw/intruders`, the relay republishes them on `odom` and `intruders` for the
avoider, dropping, holding back, delaying or renaming them. The mpc reads `raw/odom` directly, so
the fault is in the avoider's inputs only. Drops are a seeded choice of odometry ticks (and,
drawn separately, of track ticks), so the pattern does not depend on arrival order.

Each flight runs once per module (a fixture) and several tests check what it recorded; every
test's docstring says the behaviour expected. Nothing is timed: counts, stamps, levels and
distances are compared, with generous wall-clock deadlines for things to happen.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np
import pytest

from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.interface.convert import joint_trajectory_to_tube
from reach_ca.interface.stamps import stamp_to_seconds
from reach_ca.harness.ros import HarnessTimeout
from reach_ca.harness.flight import (
    TOLERANT_AVOIDER,
    NodeProcesses,
    Recorder,
    probe_node,
    reserved_domain,
    set_remote_parameters,
    spin_until,
    start_up,
)

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one

HEAD_ON = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "head_on.yaml"
SEPARATION = 1.0
START = 1.0              # the sim's start_time: scenario time t is stamp START + t
PERIOD = 0.1             # the scenario's odometry period (10 Hz)
NS = 1_000_000_000
STARTUP = 90.0           # s of wall time for the processes to come up on a loaded machine
SEED = 7

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _ns(stamp) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def _tick(ns: int) -> int:
    """The odometry tick of a stamp: 0 at the first state, one per PERIOD."""
    return int(round((ns / NS - START) / PERIOD))


# ----------------------------------------------------------------------------- the relay

class Relay(Node):
    """raw/odom, raw/intruders -> odom, intruders, through `policy(topic, msg, ns)`, which returns
    None (drop), or the stamp (ns) of the raw stream at which to forward the message (the
    message's own stamp: at once). It may change the message (a renamed track). Held messages go
    out, oldest first (tracks before the ego estimate of the same instant, as the sim sends them),
    as soon as a raw message with a stamp that late has arrived: the raw stream is the clock."""

    def __init__(self, policy, **kwargs):
        super().__init__("fault_relay", **kwargs)
        self.policy = policy
        self.pubs = {"odom": self.create_publisher(Odometry, "odom", QoSProfile(
                         history=HistoryPolicy.KEEP_LAST, depth=20, reliability=ReliabilityPolicy.RELIABLE)),
                     "intruders": self.create_publisher(Odometry, "intruders", RELIABLE)}
        self.raw = {"odom": [], "intruders": []}        # (stamp ns, child) received
        self.sent = {"odom": [], "intruders": []}       # (stamp ns, child) forwarded
        self.releases: dict[int, list[int]] = {}        # release stamp (ns) -> odom stamps it forwarded
        self.latest = 0
        self._held: list[tuple[int, int, int, str, Odometry]] = []
        self.subs = [self.create_subscription(Odometry, "raw/odom", lambda m: self._on(m, "odom"), RELIABLE),
                     self.create_subscription(Odometry, "raw/intruders", lambda m: self._on(m, "intruders"),
                                              RELIABLE)]

    def matched(self) -> bool:
        """The relay's endpoints matched: the sim's raw streams in, the avoider's inputs out."""
        return (all(sub.get_publisher_count() >= 1 for sub in self.subs)
                and all(pub.get_subscription_count() >= 2 for pub in self.pubs.values()))

    def _on(self, msg: Odometry, topic: str) -> None:
        ns = _ns(msg.header.stamp)
        self.raw[topic].append((ns, msg.child_frame_id))
        self.latest = max(self.latest, ns)
        when = self.policy(topic, msg, ns)
        if when is not None:
            self._held.append((int(when), ns, 0 if topic == "intruders" else 1, topic, msg))
        due = sorted(h for h in self._held if h[0] <= self.latest)
        if not due:
            return
        self._held = [h for h in self._held if h[0] > self.latest]
        for when, stamp, _, t, m in due:
            self.pubs[t].publish(m)
            self.sent[t].append((stamp, m.child_frame_id))
            if t == "odom":
                self.releases.setdefault(when, []).append(stamp)


def drop_policy(p: float, ticks: int, seed: int = SEED):
    """Exactly a fraction p of the odometry ticks, and (drawn separately) of every track's ticks,
    lost: a seeded choice of tick indices, so the pattern does not depend on arrival order."""
    rng = np.random.default_rng(seed)
    lost = {topic: set(rng.choice(ticks, size=int(round(p * ticks)), replace=False).tolist())
            for topic in ("odom", "intruders")}

    def policy(topic, msg, ns):
        return None if _tick(ns) % ticks in lost[topic] else ns
    return policy


def burst_policy(every: int, track_delay: float):
    """Everything held back and released together at every `every`-th odometry tick; tracks are
    in addition `track_delay` s late (released at the first burst after stamp + delay)."""
    def policy(topic, msg, ns):
        extra = int(round(track_delay * NS)) if topic == "intruders" else 0
        tick = math.ceil(_tick(ns + extra) / every - 1e-9) * every
        return int(round((START + tick * PERIOD) * NS))
    return policy


def delay_policy(odom_delay: float):
    def policy(topic, msg, ns):
        return ns + int(round(odom_delay * NS)) if topic == "odom" else ns
    return policy


def rename_policy(old: str, new: str, gap: tuple[float, float]):
    """Tracks of `old` stamped in [gap) (scenario time) are lost; after it they come as `new`."""
    lo, hi = (int(round((START + t) * NS)) for t in gap)

    def policy(topic, msg, ns):
        if topic == "intruders" and msg.child_frame_id == old:
            if lo <= ns < hi:
                return None
            if ns >= hi:
                msg.child_frame_id = new
        return ns
    return policy


# ----------------------------------------------------------------------------- a flight

@contextmanager
def _private_domain(transports: str | None = None):
    """A reserved ROS domain, with localhost-only discovery for this process and its children;
    `transports`: Fast DDS's built-in transports for them (FASTDDS_BUILTIN_TRANSPORTS), when given."""
    with reserved_domain() as dom, pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_DOMAIN_ID", str(dom))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.delenv("ROS_LOCALHOST_ONLY", raising=False)
        mp.delenv("ROS_STATIC_PEERS", raising=False)
        if transports is not None:
            mp.setenv("FASTDDS_BUILTIN_TRANSPORTS", transports)
        yield dom


class Flight:
    """sim, avoider and mpc as processes (NodeProcesses), a Recorder and optionally a Relay in
    this process. Use as a context manager: leaving it destroys the nodes, shuts the context down
    and stops and reaps every process (also on failure)."""

    def __init__(self, domain: int, log_dir, policy=None, avoider_params: dict | None = None,
                 mpc_params: dict | None = None):
        self.domain, self.log_dir, self.policy = domain, Path(log_dir), policy
        self.avoider_params = {"scenario": str(HEAD_ON), "use_sim_time": True, **TOLERANT_AVOIDER,
                               **(avoider_params or {})}
        self.mpc_params = {"scenario": str(HEAD_ON), "use_sim_time": True, "require_tube": True,
                           **(mpc_params or {})}
        self.procs = NodeProcesses(domain, log_dir)
        self.executor = self.rec = self.relay = None
        self._probe = ExitStack()                        # the Recorder, its executor and context
        self.killed: set[str] = set()
        self.marks: dict[str, float] = {}                # name -> scenario time
        self.wall_marks: dict[str, float] = {}           # name -> monotonic wall time

    # -- lifecycle ------------------------------------------------------------------------------
    def __enter__(self):
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _start(self) -> None:
        relay = self.policy is not None
        remap_sim = ["-r", "odom:=raw/odom", "-r", "intruders:=raw/intruders"] if relay else []
        self.procs.start("sim", {"scenario": str(HEAD_ON), "publish_clock": True, "paused": True,
                                 "real_time_factor": 1.0, "start_time": START, "start_subscribers": 2},
                         extra_args=remap_sim)
        self.procs.start("avoider", self.avoider_params)
        self.procs.start("mpc", self.mpc_params, extra_args=["-r", "odom:=raw/odom"] if relay else [])
        self.rec, self.executor = self._probe.enter_context(
            probe_node(self.domain, lambda ctx: Recorder(context=ctx, max_messages=50000)))
        if relay:
            self.relay = Relay(self.policy, context=self.rec.context)
            self.executor.add_node(self.relay)
        rec = self.rec
        raw = "raw/odom" if relay else "odom"

        def ready() -> bool:
            ok = (rec.matched() and rec.count_publishers("truth/ego") >= 1 and rec.count_publishers("cmd") >= 1
                  and rec.count_subscribers("cmd") >= 2 and rec.shape is not None
                  and rec.count_subscribers("control_set") >= 2 and rec.count_subscribers(raw) >= 2
                  and rec.count_subscribers("intruders") >= 2)
            if relay:
                ok = ok and self.relay.matched() and rec.count_publishers("raw/intruders") >= 1
            return ok

        start_up(rec, self.executor, ready, ["/avoider", "/mpc"], timeout=STARTUP, check=self.check_alive)
        self.wall_marks["unpaused"] = time.monotonic()

    def close(self) -> None:
        if self.relay is not None:
            try:
                self.relay.destroy_node()
            except Exception:  # noqa: BLE001 - keep tearing down
                pass
        self._probe.close()
        self.exit_codes = self.procs.stop()
        self.logs = {name: self.procs.log_tail(name, 400) for name in self.procs.procs}

    # -- running --------------------------------------------------------------------------------
    def check_alive(self) -> None:
        for name, proc in self.procs.procs.items():
            if name not in self.killed and proc.poll() is not None:
                raise RuntimeError(f"node process {name!r} exited with code {proc.returncode}:\n"
                                   f"{self.procs.log_tail(name)}")

    def spin_until(self, predicate, timeout: float, what: str) -> None:
        spin_until(self.executor, predicate, timeout, what, check=self.check_alive)

    def set_sim(self, values: dict) -> None:
        results = set_remote_parameters(self.rec, self.executor, "/sim", values, timeout=30.0)
        assert results and results[0].successful, results

    @property
    def t(self) -> float:
        """The newest scenario time seen (truth stamps)."""
        return self.rec.latest_truth_time - START

    def fly_until(self, t: float, extra: float = 40.0) -> None:
        """Until the scenario time t (s); the wall deadline allows a slow, loaded machine."""
        self.spin_until(lambda: self.t >= t - 1e-9, 3.0 * max(t - self.t, 0.0) + extra, f"scenario time {t:g} s")

    def mark(self, name: str) -> None:
        self.marks[name] = self.t
        self.wall_marks[name] = time.monotonic()

    def finish(self, since: int = 0, timeout: float = 60.0) -> None:
        """Pause the world and collect what is still in flight: wait until the avoider has answered
        the newest ego odometry it was sent (a status naming it as the estimate planned on: that
        status also counts every track that came before it) and the tube of that answer has
        arrived (reliable and in order from a subscription matched before the flight: what was
        published before it is in too). `since`: statuses recorded before the running avoider
        process started (a restarted one's come after). The avoider's odometry queue keeps the
        last sample, so the newest one sent is the one it plans on last: stopping at an older one
        would lose that plan's status and counts."""
        self.set_sim({"paused": True})
        self.mark("end")
        sent = sorted(ns for ns, _ in self.relay.sent["odom"]) if self.relay is not None else sorted(self.rec.odom)
        newest = sent[-1] / NS if sent else 0.0

        def answer():
            """The status that planned on the newest estimate so far: (its estimate's stamp, status)."""
            planned = [(float(d["values"]["odometry stamp"]), d) for d in self.avoider_diagnostics()[since:]
                       if d["values"].get("odometry stamp")]
            return max(planned, key=lambda p: p[0], default=(float("nan"), None))

        def answered() -> bool:
            stamp, status = answer()
            if not stamp >= newest - 1e-6:
                return False
            start = status["values"].get("tube start stamp")
            return not start or any(abs(_ns(msg.header.stamp) - float(start) * NS) < 1e3 for _, msg in self.rec.tubes)

        try:
            self.spin_until(answered, timeout, "the avoider's answer to the newest odometry")
        except HarnessTimeout as exc:
            stamp, status = answer()
            raise HarnessTimeout(f"{exc}: newest sent {newest:.3f}, newest planned on {stamp:.3f}, its tube "
                                 f"{status['values'].get('tube start stamp') if status else None}, "
                                 f"{len(self.rec.tubes)} tubes received") from None

    # -- what was recorded ----------------------------------------------------------------------
    def avoider_diagnostics(self) -> list[dict]:
        return [d for d in self.rec.diagnostics if d["name"] == "avoider: control-set tube"]

    def mpc_diagnostics(self) -> list[dict]:
        return [d for d in self.rec.diagnostics if d["name"].startswith("mpc")]

    def tubes(self) -> list[tuple[float, float, object]]:
        """(wall receive time, start stamp s, msg) of every control_set received."""
        return [(w, stamp_to_seconds(m.header.stamp), m) for w, m in self.rec.tubes]

    def cost(self) -> str:
        """The cost of avoiding of the recorded flight (core.sim.cost) against the core loop's
        nominal flight of the scenario (no avoider), as one line."""
        from reach_ca.core.sim.closed_loop import FlightSettings, fly
        from reach_ca.core.sim.cost import avoidance_cost
        times, ego, intr, _ = self.rec.flight()
        keep = times >= START - 1e-9                 # the flight itself, from the sim's start on
        scenario = load_scenario(HEAD_ON)
        nominal = fly(scenario, FlightSettings(avoid=False))
        c = avoidance_cost(times[keep] - START, ego[keep], intr[:, keep], nominal.times, nominal.ego, scenario.goal,
                           scenario.settings.separation)
        return (f"closest {c.closest_ratio:.2f} separations, extra path {c.extra_path:.3f} m, deviation at most "
                f"{c.max_deviation:.3f} m, {c.away_from_goal:.3f} m away from the goal")

    def distance(self) -> tuple[float, float]:
        """(closest approach m, its scenario time s) over the recorded truth."""
        times, ego, intr, _ = self.rec.flight()
        d = np.linalg.norm(intr - ego[None], axis=2)
        k = np.unravel_index(np.argmin(d), d.shape)
        return float(d[k]), float(times[k[1]] - START)


def _last(diags: list[dict], key: str, default=0) -> int:
    """The value of `key` in the newest avoider diagnostics that has it (counts only grow)."""
    vals = [int(d["values"][key]) for d in diags if d["values"].get(key, "") != ""]
    return max(vals) if vals else default


def _assert_none_rejected(diags: list[dict]) -> None:
    """No message was refused, but for `no_clock` ones before the first accepted odometry (a node
    whose /clock subscription matched the sim's publisher later than its odometry's: the startup
    race of every sim-time system, named as such); a failure names the reasons counted."""
    reasons = {k: _last(diags, k) for d in diags for k in d["values"] if k.startswith("rejected ")}
    first = next((d for d in diags if int(d["values"].get("odometry accepted", 0) or 0) > 0), None)
    for topic in ("odom", "intruders"):
        startup = reasons.pop(f"rejected {topic} no_clock", 0)
        before = int(first["values"].get(f"rejected {topic} no_clock", 0) or 0) if first else 0
        assert startup == before, f"{topic} rejected for no_clock after the first accepted odometry: {reasons}"
        reasons[f"rejected {topic}"] = reasons.get(f"rejected {topic}", 0) - startup
    assert not any(reasons.values()), f"the avoider rejected messages: {reasons}"

def _assert_every_track_taken_and_errors_explained(diags, f) -> None:
    """Every track is accepted, none refused (the last status counts those that arrived before the
    last plan went out: a design still running at the end takes the last few with it), no planner
    fault, and every ERROR is about the odometry or an UNSAFE plan."""
    assert _last(diags, "tracks accepted") >= len(f.relay.sent["intruders"]) - 10
    _assert_none_rejected(diags)
    assert _last(diags, "planner faults") == 0
    for d in diags:
        if d["level"] == 2:
            assert "odometry" in d["message"] or "UNSAFE" in d["message"], d["message"]



def _startup_rejected(diags: list[dict], topic: str) -> int:
    """Messages of `topic` refused before the avoider's clock started (see _assert_none_rejected)."""
    return _last(diags, f"rejected {topic} no_clock")


def _assert_replanned_through(diags: list[dict], when: float, flight: float) -> None:
    """The flight covered the encounter and the avoider kept re-planning through it: the closest
    approach (`when`, s of scenario time) lies inside the `flight` (s) with a margin, and new
    designs went out both before and after it (so a kept separation is the avoider's doing, and
    a verdict on the closest approach is not about a flight cut short)."""
    assert 0.5 < when < flight - 0.5, f"closest approach at t = {when:.2f} s: not inside the {flight} s flight"
    designed = [d["stamp"] - START for d in diags if d["values"].get("source") == "designed"]
    assert any(s < when for s in designed) and any(s > when for s in designed), \
        f"designs at {designed}: not on both sides of the closest approach at {when:.2f} s"


def _log_dir(tmp_path_factory, name: str) -> Path:
    return tmp_path_factory.mktemp(name) / "logs"


# ============================================================================ (a) 30 percent loss

LOSS_TICKS = int(round(load_scenario(HEAD_ON).simulation.duration / PERIOD)) + 1   # the flight's ticks


@pytest.fixture(scope="module")
def lossy(tmp_path_factory):
    """The head-on flight with 30 percent of the odometry and of the track messages lost between
    the sim and the avoider (a seeded choice of ticks, separately for odometry and tracks)."""
    with _private_domain() as dom, Flight(dom, _log_dir(tmp_path_factory, "loss"), drop_policy(0.3, LOSS_TICKS)) as f:
        f.fly_until(load_scenario(HEAD_ON).simulation.duration)
        f.finish()
    yield f


def test_loss_keeps_one_tube_per_odometry_received(lossy, record_property):
    """Expected: the avoider plans on every ego odometry it receives (one tube each, stamped with
    that odometry's stamp), except the ones a newer odometry superseded while a design ran, and
    those whose design failed or overran (it then flies the previous tube shifted, WARN, or the
    fallback, ERROR, stamped otherwise). So tubes follow the rate of the odometry that arrives,
    not the rate that was sent, and the diagnostics' counts are the messages actually received:
    about 70 percent of what the sim sent, all of what the relay forwarded that the avoider's
    keep-last-1 queue kept. No message is rejected (but for the sim-time startup race, named
    `no_clock`, before the first accepted odometry)."""
    f = lossy
    diags = f.avoider_diagnostics()
    raw, sent = len(f.relay.raw["odom"]), len(f.relay.sent["odom"])
    raw_t, sent_t = len(f.relay.raw["intruders"]), len(f.relay.sent["intruders"])
    accepted, superseded = _last(diags, "odometry accepted"), _last(diags, "odometry superseded")
    tracks = _last(diags, "tracks accepted")
    odom_stamps = {ns / NS for ns, _ in f.relay.sent["odom"]}
    tube_stamps = {s for _, s, _ in f.tubes()}
    on_odometry = tube_stamps & odom_stamps
    other = sum(1 for d in diags if d["values"].get("source") in ("previous", "fallback"))
    duration = f.marks["end"]
    record_property("odom_sent_by_sim", raw)
    record_property("odom_forwarded", sent)
    record_property("odom_accepted", accepted)
    record_property("odom_superseded", superseded)
    record_property("tubes_on_odometry", len(on_odometry))
    record_property("tubes_previous_or_fallback", other)
    record_property("tubes_per_s", round(len(on_odometry) / duration, 2))
    record_property("accepted_per_s", round(accepted / duration, 2))
    print(f"loss: sim sent {raw} odometry, relay forwarded {sent} ({1 - sent / raw:.0%} lost), avoider accepted "
          f"{accepted}, superseded {superseded}; {len(on_odometry)} tubes on a received odometry "
          f"({len(on_odometry) / duration:.1f}/s, odometry {accepted / duration:.1f}/s), {other} previous/fallback; "
          f"tracks: sim {raw_t}, forwarded {sent_t}, accepted {tracks}")
    assert 0.25 <= 1.0 - sent / raw <= 0.35 and 0.25 <= 1.0 - sent_t / raw_t <= 0.35
    _assert_none_rejected(diags)
    # The counts are what was received: never more than forwarded (best effort, keep last 1: a
    # sample can be overwritten in the avoider's queue on a loaded machine, never invented).
    assert 0.75 * sent <= accepted <= sent < raw
    # Reliable: every forwarded track arrived (some perhaps before the avoider's clock started).
    assert tracks + _startup_rejected(diags, "intruders") == sent_t
    # One tube per odometry received and planned on; the newest estimate superseded the rest.
    assert on_odometry <= odom_stamps
    assert len(on_odometry) <= accepted
    assert len(on_odometry) + other >= accepted - superseded - 3
    assert _last(diags, "planner faults") == 0


def test_loss_keeps_separation_and_explains_every_error(lossy, record_property):
    """Expected: separation is kept (the core loop keeps it at 30 percent loss too); an ERROR
    appears only with its reason (odometry older than odom_timeout after several losses in a row,
    or UNSAFE with the margin); every published tube decodes inside the bound."""
    f = lossy
    closest, when = f.distance()
    record_property("closest_approach_m", round(closest, 4))
    print(f"loss: closest approach {closest:.3f} m at t = {when:.2f} s; cost of avoiding: {f.cost()}")
    assert closest >= SEPARATION
    for d in f.avoider_diagnostics():
        if d["level"] == 2:
            assert "odometry" in d["message"] or "UNSAFE" in d["message"], d["message"]
    hover = load_scenario(HEAD_ON).vehicle.hover_thrust
    for _, _, msg in f.tubes():
        _, tube = joint_trajectory_to_tube(msg, f.rec.shape, hover)
        assert np.all(np.isfinite(tube.centers)) and np.all(tube.alpha <= 1.0)
    assert f.exit_codes == {"sim": 0, "avoider": 0, "mpc": 0}, f.logs


class _PlanGate:
    """Stands in for the avoider core's `plan`: the plan on the ego estimate stamped `target` (s)
    waits, once it has started, until `release` is set (`started` says it has begun); every other
    plan (the watchdog's, the next estimate's) goes straight through. So "a newer odometry arrives
    while a design runs" is made to happen, not hoped for from pauses."""

    def __init__(self, core):
        self.core, self.real = core, core.plan
        self.target: float | None = None
        self.started, self.release = threading.Event(), threading.Event()

    def hold(self, stamp: float) -> None:
        self.target = stamp
        self.started.clear()
        self.release.clear()

    def __call__(self, now: float):
        ego = self.core.ego
        if self.target is not None and ego is not None and abs(ego.stamp - self.target) < 1e-6:
            self.target = None
            self.started.set()
            self.release.wait(60.0)
        return self.real(now)


def test_odometry_age_in_diagnostics_is_never_negative(ros_domain):
    """Expected: 'last odometry age s' is the age of an estimate, >= 0 up to the clock skew the
    stamps may have (none here: this test publishes /clock itself and stamps at or before it).
    Provoked six times over DDS, the avoider node in this process (its planner held by a gate): a
    design starts on the odometry of t, the clock moves to t + 0.2 s and the odometry of t + 0.2
    arrives while that design runs; the design's status then reads the newest estimate's stamp,
    which is newer than the clock the plan started with (so the age is read on the clock of the
    status: 0 here, -0.2 s on the plan's)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from reach_ca.core.tubes.tracks import Track
    from reach_ca.interface.convert import ego_to_odometry, track_to_odometry
    from reach_ca.interface.stamps import seconds_to_stamp
    from reach_ca.nodes.avoider import AvoiderNode

    params = {"scenario": str(HEAD_ON), "use_sim_time": True, **TOLERANT_AVOIDER}
    with probe_node(ros_domain, lambda ctx: Node("age_probe", context=ctx)) as (node, ex):
        avoider = AvoiderNode(context=node.context, parameter_overrides=[Parameter(k, value=v)
                                                                          for k, v in params.items()])
        try:
            ex.add_node(avoider)
            gate = _PlanGate(avoider.core)
            avoider.core.plan = gate
            clock_pub = node.create_publisher(Clock, "/clock", 10)
            odom_pub = node.create_publisher(Odometry, "odom", RELIABLE)
            track_pub = node.create_publisher(Odometry, "intruders", RELIABLE)
            diags = []
            node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: diags.extend(
                {kv.key: kv.value for kv in st.values} for st in m.status if st.name == "avoider: control-set tube"),
                RELIABLE)
            spin_until(ex, lambda: odom_pub.get_subscription_count() >= 1 and track_pub.get_subscription_count() >= 1
                       and clock_pub.get_subscription_count() >= 1, STARTUP, "the avoider's subscriptions")
            pose, twist = np.diag([1e-4] * 3 + [1e-8] * 3), np.diag([2.5e-5] * 3 + [4e-10] * 3)

            def ego(t):
                return ego_to_odometry(t, [-1.0, 0.5, 0.0], [0.2, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                       pose, twist, "map", "base_link")

            def clock_to(t):
                clock_pub.publish(Clock(clock=seconds_to_stamp(t)))
                spin_until(ex, lambda: avoider.now() >= t - 1e-9, 30.0, f"the avoider's clock at {t:g} s")

            def send_odometry(t):
                before = avoider.stats["odometry_accepted"]
                odom_pub.publish(ego(t))
                spin_until(ex, lambda: avoider.stats["odometry_accepted"] > before, 30.0, f"the odometry of {t:g} s")

            def status_on(t):
                return next((d for d in diags if abs(float(d.get("odometry stamp") or "nan") - t) < 1e-6), None)

            provoked = []
            for k in range(6):
                t = 10.0 + k
                clock_to(t)
                tracks = avoider.stats["tracks_accepted"]
                track = Track("intruder_1", t, [1.0, 0.0, 0.0], [-0.2, 0.0, 0.0], np.diag([1e-4] * 3 + [2.5e-5] * 3))
                track_pub.publish(track_to_odometry(track, "map"))
                spin_until(ex, lambda n=tracks: avoider.stats["tracks_accepted"] > n, 30.0, f"the track of {t:g} s")
                gate.hold(t)
                send_odometry(t)                                   # a design starts on this one ...
                spin_until(ex, gate.started.is_set, 60.0, f"the design on the odometry of {t:g} s")
                clock_to(t + 0.2)
                send_odometry(t + 0.2)                             # ... and this one arrives while it runs
                accepted = avoider.stats["odometry_accepted"]
                gate.release.set()
                spin_until(ex, lambda t=t: status_on(t) is not None and status_on(t + 0.2) is not None, 60.0,
                           f"the statuses of the plans on {t:g} s and {t + 0.2:g} s")
                provoked.append(int(status_on(t)["odometry accepted"]) == accepted)
        finally:
            ex.remove_node(avoider)
            avoider.destroy_node()
    ages = [float(d["last odometry age s"]) for d in diags if d.get("last odometry age s", "") != ""]
    print("odometry ages in the diagnostics:", ages)
    assert all(provoked), f"the newer odometry was not in when the design's status went out: {provoked}"
    assert ages and min(ages) >= -1e-6, sorted(ages)[:5]

# ============================================================================ (b) bursts and delays

BURST_EVERY = 4          # odometry ticks per burst (0.4 s)
BURST_FLIGHT = 8.0       # s: 20 bursts, past the closest approach (near 3 s with the avoider)


@pytest.fixture(scope="module")
def bursty(tmp_path_factory):
    """Eight seconds of the head-on flight with the odometry and the tracks held back and released
    together in bursts, every 0.4 s (each burst: the last four ticks, tracks first)."""
    with _private_domain() as dom, Flight(dom, _log_dir(tmp_path_factory, "burst"),
                                          burst_policy(BURST_EVERY, 0.0)) as f:
        f.fly_until(BURST_FLIGHT)
        f.finish()
    yield f


def test_bursts_the_newest_estimate_wins_and_no_backlog_grows(bursty, record_property):
    """Expected: a burst of ego estimates is not queued: the avoider's odometry queue keeps the
    newest (keep last 1) and an estimate that arrives during a design replaces the waiting one,
    so it plans about once per burst, on the burst's newest estimate, never working through the
    stale ones (no backlog: it is always planning on the newest input it has); the tracks of a
    burst all arrive (reliable, depth 20), in order, and are accepted (none refused as going
    backwards). Separation is kept, or else lost only after an UNSAFE plan said so: a burst holds
    the estimates back up to 0.4 s, so a tube starts up to 0.4 s in the past while the previous
    tube was being flown (the latency gap of README "Limits"); measured 1.16 to 1.21 m in three
    runs and 0.973 m once on a heavily loaded machine."""
    f = bursty
    diags = f.avoider_diagnostics()
    bursts = [r for r in f.relay.releases.values() if len(r) >= 2]
    newest = [max(r) / NS for r in bursts]
    tube_stamps = {s for _, s, _ in f.tubes()}
    odom_stamps = {ns / NS for ns, _ in f.relay.sent["odom"]}
    on_odometry = tube_stamps & odom_stamps
    hit = sum(1 for s in newest if s in tube_stamps)
    closest, when = f.distance()
    record_property("bursts", len(bursts))
    record_property("tubes_on_odometry", len(on_odometry))
    record_property("newest_of_burst_planned", hit)
    record_property("closest_approach_m", round(closest, 4))
    print(f"bursts: {len(bursts)} bursts of {len(f.relay.sent['odom'])} odometry; {len(on_odometry)} tubes on an "
          f"odometry, {hit} on the newest of its burst; accepted {_last(diags, 'odometry accepted')}, superseded "
          f"{_last(diags, 'odometry superseded')}; tracks forwarded {len(f.relay.sent['intruders'])}, accepted "
          f"{_last(diags, 'tracks accepted')}; closest approach {closest:.3f} m at t = {when:.2f} s")
    assert len(bursts) >= 15
    assert hit >= 0.8 * len(bursts)
    # No tube per message: the stale estimates of a burst are dropped, not worked through.
    assert len(on_odometry) <= 2 * len(bursts) and len(on_odometry) <= 0.6 * len(odom_stamps)
    _assert_every_track_taken_and_errors_explained(diags, f)
    _assert_replanned_through(diags, when, BURST_FLIGHT)
    unsafe = [d for d in diags if d["message"].startswith("UNSAFE") and d["stamp"] - START <= when]
    assert closest >= SEPARATION or unsafe, f"separation lost ({closest:.3f} m) with no UNSAFE plan before"
    assert f.exit_codes == {"sim": 0, "avoider": 0, "mpc": 0}, f.logs


TRACK_DELAY = 0.3        # s
LATE_TRACK_FLIGHT = 6.0  # s: past the closest approach


@pytest.fixture(scope="module")
def late_tracks(tmp_path_factory):
    """Six seconds of the head-on flight with every track reaching the avoider 0.3 s late (the
    odometry on time): the tracks are older than the ego estimates they are used with."""
    with _private_domain() as dom, Flight(dom, _log_dir(tmp_path_factory, "late_tracks"),
                                          burst_policy(1, TRACK_DELAY)) as f:
        f.fly_until(LATE_TRACK_FLIGHT)
        f.finish()
    yield f


def test_late_tracks_are_predicted_forward_and_never_lose_separation_silently(late_tracks, record_property):
    """Expected (as test_faults_core.py's delayed-track test, here with the DDS update latency on
    top): a track 0.3 s older than the ego estimate is predicted to the ego's time with its tube
    grown, not dropped (track_timeout is 1 s) and not refused; until the first track arrives the
    avoider knows no intruder and publishes the plain bound (OK, 'no intruder in range'); the
    designs then use the track. The ego flew unconstrained meanwhile, so the first designs may
    find no tube that keeps 1 m: they say so (ERROR, 'UNSAFE', the best worst margin) rather than
    pretend, and if separation is lost, an UNSAFE plan was published before the closest approach.
    Every other ERROR has its reason."""
    f = late_tracks
    diags = f.avoider_diagnostics()
    closest, when = f.distance()
    record_property("closest_approach_m", round(closest, 4))
    unsafe = [d for d in diags if d["message"].startswith("UNSAFE")]
    worst = min((float(d["values"]["verified margin m"]) for d in unsafe), default=math.nan)
    record_property("unsafe_plans", len(unsafe))
    print(f"late tracks: closest approach {closest:.3f} m at t = {when:.2f} s; {len(unsafe)} UNSAFE plans of "
          f"{len(diags)}, worst verified margin {worst:+.3f} m; cost of avoiding: {f.cost()}")
    first_track = min(ns for ns, _ in f.relay.sent["intruders"]) / NS
    bound = [d for d in diags if d["values"].get("source") == "bound"]
    assert all(d["level"] == 0 and "no intruder in range" in d["message"] for d in bound)
    assert all(float(d["values"]["tube start s"]) <= first_track + TRACK_DELAY + 0.2 for d in bound)
    designed = [d for d in diags if d["values"].get("source") == "designed"]
    assert designed and all(d["values"]["tracks used ids"] == "intruder_1" for d in designed)
    assert not [d for d in diags if "dropped intruder_1" in d["values"]]
    _assert_every_track_taken_and_errors_explained(diags, f)
    for d in unsafe:
        assert d["level"] == 2 and float(d["values"]["verified margin m"]) < 0
    _assert_replanned_through(diags, when, LATE_TRACK_FLIGHT)
    assert closest >= SEPARATION or [d for d in unsafe if d["stamp"] - START <= when], \
        f"separation lost ({closest:.3f} m) with no UNSAFE plan before"
    assert f.exit_codes == {"sim": 0, "avoider": 0, "mpc": 0}, f.logs


def test_late_tracks_diagnostics_report_the_age_of_each_track(late_tracks):
    """Expected: the diagnostics of a design name, per track used, its age relative to the ego
    estimate (here 0.3 s or more: the prediction forward is visible)."""
    diags = [d for d in late_tracks.avoider_diagnostics() if d["values"].get("source") == "designed"]
    assert diags
    ages = []
    for d in diags:
        keys = [k for k in d["values"] if "intruder_1" in k and "age" in k]
        assert keys, sorted(d["values"])
        ages.append(float(d["values"][keys[0]]))
    assert min(ages) >= TRACK_DELAY - 1e-3


ODOM_DELAY = 0.8         # s: more than odom_timeout (0.5 s)


@pytest.fixture(scope="module")
def late_odometry(tmp_path_factory):
    """Three seconds of the head-on flight with every ego odometry reaching the avoider 0.8 s
    late (more than odom_timeout); tracks on time."""
    with _private_domain() as dom, Flight(dom, _log_dir(tmp_path_factory, "late"),
                                          delay_policy(ODOM_DELAY)) as f:
        f.fly_until(3.0)
        f.finish()
    yield f


def test_odometry_older_than_odom_timeout_gets_only_the_fallback(late_odometry, record_property):
    """Expected: before the first ego odometry arrives nothing is published on control_set
    (diagnostics ERROR, 'no valid ego odometry yet'); afterwards every odometry is older than
    odom_timeout when planned on, so nothing permissive is ever published: only the declared
    fallback, hover-hold (every step's nominal input is hover, alpha = 0: the smallest set), at
    level ERROR, saying how old the odometry is."""
    f = late_odometry
    diags = f.avoider_diagnostics()
    tubes = f.tubes()
    scenario = load_scenario(HEAD_ON)
    hover = scenario.vehicle.hover_thrust
    first_odometry = min(ns for ns, _ in f.relay.sent["odom"]) / NS
    record_property("tubes", len(tubes))
    print(f"late odometry: {len(tubes)} tubes, {len(diags)} diagnostics, first odometry forwarded stamped "
          f"{first_odometry:.2f} s; levels {sorted({d['level'] for d in diags})}")
    assert tubes, "no fallback was published"
    for _, start, msg in tubes:
        _, tube = joint_trajectory_to_tube(msg, f.rec.shape, hover)
        assert np.all(tube.alpha == 0.0), f"a permissive set (alpha {tube.alpha.max():.3g}) at {start}"
        assert start >= first_odometry + ODOM_DELAY - 1e-6, "a tube before the first odometry arrived"
        np.testing.assert_allclose(tube.centers, np.tile(scenario.control_bound.center, (tube.steps, 1)), atol=0)
    before = [d for d in diags if d["values"].get("status", "").startswith("no output")]
    assert before and all(d["level"] == 2 and "no valid ego odometry" in d["message"] for d in before)
    planned = [d for d in diags if not d["values"].get("status", "").startswith("no output")]
    assert planned
    for d in planned:
        assert d["level"] == 2 and d["values"]["source"] == "fallback", d
        assert "ego odometry is" in d["message"] and "old" in d["message"] and "hover-hold" in d["message"]
        assert float(d["values"]["last odometry age s"]) > 0.5
    assert _last(diags, "odometry accepted") >= 10 and _last(diags, "tubes published") == len(tubes)
    assert f.exit_codes == {"sim": 0, "avoider": 0, "mpc": 0}, f.logs


# ============================================================================ (c) killed avoider

KILL_AT = 2.5            # s scenario time: mid-encounter (closest approach near 5 s)


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """The head-on flight with the avoider process killed (SIGKILL) at t = 2.5 s, kept down until
    the mpc has run out of its last tube and holds hover, then started again; flown until the
    restarted avoider has published three designed tubes again (and at least to the scenario's
    end)."""
    # UDP only: a process killed by SIGKILL leaves its shared-memory transport state behind, and
    # in 2 of 3 whole-suite runs the restarted avoider (same node name, same domain) then took no
    # message in 120 s; what is tested here is the avoider's restart, not Fast DDS's recovery.
    with _private_domain(transports="UDPv4") as dom, Flight(dom, _log_dir(tmp_path_factory, "kill")) as f:
        f.fly_until(KILL_AT)
        f.spin_until(lambda: any(d["values"].get("source") == "designed" for d in f.avoider_diagnostics()),
                     60.0, "a designed tube before the kill")
        proc = f.procs.procs["avoider"]
        f.killed.add("avoider")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30.0)
        f.mark("killed")
        f.spin_until(lambda: any(d["values"].get("status") == "hover" and d["stamp"] - START > f.marks["killed"]
                                 for d in f.mpc_diagnostics()), 60.0, "the mpc to hold hover")
        # Counted once the mpc holds hover: by then everything the dead process sent before it died
        # is in (the mpc could only run out of the tube after the last one arrived), and nothing
        # new came while it was down.
        f.n_tubes_at_kill = len(f.rec.tubes)
        f.n_avoider_diags_at_kill = len(f.avoider_diagnostics())
        f.fly_until(f.t + 1.0)
        f.mark("restarted")
        f.procs.start("avoider_restarted", f.avoider_params, program="avoider")

        def designed_after() -> list:
            return [d for d in f.avoider_diagnostics()[f.n_avoider_diags_at_kill:]
                    if d["values"].get("source") == "designed"]

        try:
            f.spin_until(lambda: len(designed_after()) >= 3, 120.0, "the restarted avoider to design again")
        except HarnessTimeout as exc:
            seen = f.avoider_diagnostics()[f.n_avoider_diags_at_kill:]
            raise HarnessTimeout(f"{exc}: {len(seen)} statuses since the restart, the last "
                                 f"{seen[-1]['message'] if seen else 'none'!r}") from None
        f.fly_until(max(f.t, load_scenario(HEAD_ON).simulation.duration))
        f.finish(since=f.n_avoider_diags_at_kill)
    yield f


def test_killed_avoider_the_mpc_flies_the_last_tube_then_holds_hover(killed, record_property):
    """Expected: while the avoider is down nothing new arrives; the mpc keeps flying the last tube
    it has (status tracking, the same tube start) while the tube lasts, then holds hover (status
    hover, WARN, 'the newest tube ended ... holding hover'), in its diagnostics and its log.
    Flying inside the last tube's sets keeps the vehicles as far apart as that tube's verified
    margin promises (distance >= separation + margin, 2 cm allowed for the verifier's sampling
    and the nonlinear vehicle): at least the separation when the tube was verified safe; less
    only if the avoider had published that tube as UNSAFE (ERROR) with that margin."""
    f = killed
    scenario = load_scenario(HEAD_ON)
    horizon = scenario.settings.steps * scenario.settings.dt
    last_start = max(s for _, s, _ in f.tubes()[:f.n_tubes_at_kill])
    last_plan = [d for d in f.avoider_diagnostics()[:f.n_avoider_diags_at_kill]
                 if d["values"].get("tube start s", "") != ""][-1]
    margin = float(last_plan["values"]["verified margin m"] or "nan")
    down = [d for d in f.mpc_diagnostics() if f.marks["killed"] < d["stamp"] - START < f.marks["restarted"]]
    tracking = [d for d in down if d["values"]["status"] == "tracking"]
    hover = [d for d in down if d["values"]["status"] == "hover"]
    times, ego, intr, _ = f.rec.flight()
    dist = np.linalg.norm(intr - ego[None], axis=2).min(axis=0)
    flown = (times >= START + f.marks["killed"]) & (times <= last_start + horizon)
    closest_down = float(dist[flown].min())
    closest, when = f.distance()
    record_property("closest_approach_m", round(closest, 4))
    record_property("closest_approach_while_down_m", round(closest_down, 4))
    record_property("last_tube_margin_m", margin)
    print(f"kill: killed at t = {f.marks['killed']:.2f} s, last tube from {last_start - START:.2f} s "
          f"({last_plan['values']['source']}, level {last_plan['level']}, verified margin {margin:+.3f} m), mpc hover "
          f"from {hover[0]['stamp'] - START if hover else math.nan:.2f} s, restarted at {f.marks['restarted']:.2f} s; "
          f"closest approach {closest:.3f} m at t = {when:.2f} s, {closest_down:.3f} m while flying the last tube")
    assert tracking and all(float(d["values"]["tube start s"]) == pytest.approx(last_start, abs=1e-4)
                            for d in tracking)
    assert hover and hover[0]["level"] == 1 and "the newest tube ended" in hover[0]["message"]
    assert hover[0]["stamp"] >= last_start + horizon - 1e-6
    assert all(d["stamp"] < hover[0]["stamp"] for d in tracking)
    assert "the newest tube ended" in f.logs["mpc"]
    assert math.isfinite(margin)
    if margin < 0:
        assert last_plan["level"] == 2 and last_plan["message"].startswith("UNSAFE"), last_plan
    assert closest_down >= SEPARATION + min(margin, 0.0) - 0.02


def test_killed_avoider_restarts_with_nothing_permissive_before_its_first_odometry(killed, record_property):
    """Expected: the restarted avoider republishes no old tube (its control_set history starts
    empty) and publishes nothing before its first valid odometry after the restart; its first
    tube is designed from an odometry stamped after the restart, and it then designs again
    (source designed, OK). The killed process exits by SIGKILL; the others shut down cleanly."""
    f = killed
    odom = set(f.rec.odom)
    after = f.tubes()[f.n_tubes_at_kill:]
    restarted = START + f.marks["restarted"]
    diags = f.avoider_diagnostics()[f.n_avoider_diags_at_kill:]
    record_property("tubes_after_restart", len(after))
    assert after
    assert all(start >= restarted - 1e-9 for _, start, _ in after), [s for _, s, _ in after][:5]
    assert int(round(after[0][1] * NS)) in odom
    first = next(d for d in diags if d["values"].get("tube start s", "") != "")
    assert first["values"]["source"] in ("designed", "bound")
    assert [d for d in diags if d["values"].get("source") == "designed" and d["level"] == 0]
    assert f.exit_codes["avoider"] == -signal.SIGKILL
    assert {k: v for k, v in f.exit_codes.items() if k != "avoider"} == {"sim": 0, "mpc": 0,
                                                                          "avoider_restarted": 0}, f.logs


# ============================================================================ (d) a track renamed

GAP = (1.5, 2.1)          # s: intruder_1 is lost, then comes back as intruder_9


@pytest.fixture(scope="module")
def renamed(tmp_path_factory):
    """The head-on flight in which the tracker loses intruder_1 from 1.5 s to 2.1 s and then
    reports it as intruder_9 (as in test_faults_core.py, here over DDS)."""
    with _private_domain() as dom, Flight(dom, _log_dir(tmp_path_factory, "rename"),
                                          rename_policy("intruder_1", "intruder_9", GAP)) as f:
        f.fly_until(load_scenario(HEAD_ON).simulation.duration)
        f.finish()
    yield f


def test_renamed_track_the_old_id_is_dropped_as_stale_with_the_reason(renamed, record_property):
    """Expected: the old id is kept and predicted forward until track_timeout (1 s) after its last
    message, then dropped, and the diagnostics of that plan say so ('dropped intruder_1': 'stale:
    ... old (track_timeout 1.0 s)', and in the message); the new id is designed against from its
    first message (a plan that falls in the 0.3 s between it and the drop uses both ids:
    conservative), then alone; separation is kept."""
    f = renamed
    diags = f.avoider_diagnostics()
    last_old = max(ns for ns, child in f.relay.sent["intruders"] if child == "intruder_1") / NS
    dropped = [d for d in diags if "dropped intruder_1" in d["values"]]
    both = [d for d in diags if d["values"].get("tracks used ids") == "intruder_1, intruder_9"]
    closest, when = f.distance()
    record_property("closest_approach_m", round(closest, 4))
    record_property("plans_with_both_ids", len(both))
    print(f"rename: last intruder_1 stamped {last_old - START:.2f} s, dropped at "
          f"{dropped[0]['stamp'] - START if dropped else math.nan:.2f} s; {len(both)} plans used both ids; "
          f"closest approach {closest:.3f} m at t = {when:.2f} s")
    assert dropped, "no diagnostics reported intruder_1 dropped"
    reason = dropped[0]["values"]["dropped intruder_1"]
    assert reason.startswith("stale") and "track_timeout" in reason
    assert "intruder_1" in dropped[0]["message"]
    assert dropped[0]["stamp"] >= last_old + 1.0 - 1e-6
    first_new = min(ns for ns, child in f.relay.sent["intruders"] if child == "intruder_9") / NS
    assert [d for d in diags if "intruder_9" in d["values"].get("tracks used ids", "")
            and d["stamp"] >= first_new]
    assert all(d["values"]["tracks used ids"] in ("intruder_1, intruder_9", "intruder_9")
               for d in diags if d["values"].get("source") == "designed" and d["stamp"] > first_new + 0.5)
    later = [d for d in diags if d["stamp"] > dropped[0]["stamp"] and d["values"].get("source") == "designed"]
    assert later and all(d["values"]["tracks used ids"] == "intruder_9" for d in later)
    assert closest >= SEPARATION
    assert f.exit_codes == {"sim": 0, "avoider": 0, "mpc": 0}, f.logs
