"""Replay a recorded flight into a fresh avoider and compare its tubes with the recorded ones.

    reach-ca replay BAG [--tolerance T] [--scenario FILE] [--set NAME=VALUE ...]

BAG is a rosbag2 bag (MCAP storage) as `reach-ca demo --record BAG` writes it (or its .mcap
file). A fresh `AvoiderNode` is built in this process from what the bag's metadata says was flown
(the scenario and the avoider's parameters; --scenario and --set override them), on a private
ROS domain. Its clock is driven by the recording: before each odometry it is set to the newest
recorded /clock, never behind that odometry's stamp (the stamp itself when the bag has no /clock). The recorded odometry and
tracks are then published to it one at a time, in the order they were received, and after each
odometry this waits for the avoider's plan on it. Every recorded tube the avoider designed (or
the full bound it published) is compared with the replayed plan on the same odometry:

* the plan's status: its level (OK / WARN / ERROR) and source (designed / bound / ...) must be
  the recorded ones;
* the tube: the largest difference of a nominal control q_k, as a fraction of the bound's
  semi-axis on that input, and of a size alpha_k, must be within the tolerance (default 1e-3).

The wall-clock deadline of a design is a property of the machine, not of the avoider, so the
replay lifts it (60 s) unless --set gives one; recorded plans that flew the previous tube or the
fallback (a design that overran, stale odometry) are listed, not compared.

Exit codes: 0 reproduced within the tolerance, 1 not (the report says where), 2 invalid input
(not a bag, no tubes in it, a bad option), 3 the replay could not run.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HELP = "replay a recorded flight (rosbag2 MCAP) into a fresh avoider; compare its tubes with the recorded ones"

EXIT_REPRODUCED, EXIT_DIFFERENT, EXIT_INVALID, EXIT_FAILURE = 0, 1, 2, 3
DEFAULT_TOLERANCE = 1e-3
REPLAY_DEADLINE = 60.0
TUBE_STATUS = "avoider: control-set tube"
_NS = 1_000_000_000
_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def add_arguments(parser) -> None:
    parser.add_argument("bag", metavar="BAG", help="the bag directory (or its .mcap file)")
    parser.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE, metavar="T",
                        help=f"largest tube difference accepted: |dq_k| / semi-axis and |d alpha_k| "
                             f"(default {DEFAULT_TOLERANCE:g})")
    parser.add_argument("--scenario", metavar="FILE", default=None,
                        help="the scenario to build the avoider from (default: the one the bag names)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="an avoider parameter for the replay (YAML value), e.g. warm_refine_iterations=2: "
                             "what the change does to the recorded flight; repeatable")


# ----------------------------------------------------------------------------- the result

@dataclass
class Comparison:
    """One recorded tube and the replayed plan on the same odometry (start s)."""

    start: float
    recorded: tuple            # (level, source)
    replayed: tuple | None     # (level, source); None: no replayed plan started there
    dq: float = math.nan       # max |q_k - q'_k| / semi-axis
    dalpha: float = math.nan   # max |alpha_k - alpha'_k|
    dmargin: float | None = None

    def agrees(self, tolerance: float) -> bool:
        return self.replayed == self.recorded and self.dq <= tolerance and self.dalpha <= tolerance


@dataclass
class ReplayReport:
    bag: str
    scenario: str
    tolerance: float
    counts: dict                              # topic -> messages in the bag
    odometry_fed: int = 0
    odometry_skipped: int = 0                 # superseded in the recording: not planned on there
    tracks_fed: int = 0
    clock: str = "/clock"
    comparisons: list = field(default_factory=list)
    not_compared: list = field(default_factory=list)   # [(start, level, source, message)]
    replayed_plans: int = 0
    rejected: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def max_dq(self) -> float:
        return max((c.dq for c in self.comparisons if c.replayed is not None), default=math.nan)

    @property
    def max_dalpha(self) -> float:
        return max((c.dalpha for c in self.comparisons if c.replayed is not None), default=math.nan)

    @property
    def disagreements(self) -> list:
        return [c for c in self.comparisons if not c.agrees(self.tolerance)]

    @property
    def reproduced(self) -> bool:
        return bool(self.comparisons) and not self.disagreements


# ----------------------------------------------------------------------------- the replay

def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def _recorded_statuses(recording) -> list[dict]:
    out = []
    for _, msg in recording.on("/diagnostics"):
        for st in msg.status:
            if st.name != TUBE_STATUS:
                continue
            values = {kv.key: kv.value for kv in st.values}
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            exact = _float(values.get("tube start stamp"))
            tracks = {k[len("track "):-len(" stamp")]: int(round(float(v) * _NS)) for k, v in values.items()
                      if k.startswith("track ") and k.endswith(" stamp") and _float(v) is not None}
            out.append({"level": _LEVELS.get(int(level), str(level)), "source": values.get("source", ""),
                        "start": exact if exact is not None else _float(values.get("tube start s")),
                        "start_ns": None if exact is None else int(round(exact * _NS)), "tracks": tracks,
                        "odometry_ns": (None if _float(values.get("odometry stamp")) is None
                                        else int(round(float(values["odometry stamp"]) * _NS))),
                        "message": st.message, "margin": _float(values.get("verified margin m"))})
    return out


def _float(text):
    try:
        x = float(text)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def resolve_scenario(recording, override: str | None) -> str:
    """The scenario file to build the avoider from: `override`, else the bag's (relative to the
    package root, where the shipped scenarios are, when it is not a path that exists)."""
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.interface.params import default_scenario_path

    if override:
        return str(Path(override).resolve())
    named = recording.custom.get("scenario")
    if not named:
        raise InvalidInput(f"{recording.path}: the bag does not say which scenario was flown (no "
                           "custom_data 'reach_ca'); give it with --scenario FILE")
    p = Path(named)
    if p.is_file():
        return str(p.resolve())
    root = Path(default_scenario_path()).parents[2]       # <root>/config/scenarios/head_on.yaml
    if (root / p).is_file():
        return str((root / p).resolve())
    raise InvalidInput(f"{recording.path}: the scenario it names, {named!r}, is neither a file nor under "
                       f"{root}; give it with --scenario FILE")


def replay(bag, *, tolerance: float = DEFAULT_TOLERANCE, scenario: str | None = None,
           overrides: dict | None = None, timeout: float = 60.0) -> ReplayReport:
    """Replay `bag` (see the module docstring) and return the comparison."""
    import hashlib

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.time import Time
    from nav_msgs.msg import Odometry

    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.nodes.avoider import AvoiderNode
    from reach_ca.interface.contract import INTRUDERS_PUB_QOS, ODOM_PUB_QOS
    from reach_ca.commands.recording import read_bag
    from reach_ca.harness.flight import reserved_domain, spin_until

    t_wall = time.monotonic()
    recording = read_bag(bag, topics={"/odom", "/intruders", "/clock", "/control_set", "/control_set/shape",
                                      "/diagnostics"})
    tubes = recording.on("/control_set")
    shapes = recording.on("/control_set/shape")
    if not tubes or not shapes:
        raise InvalidInput(f"{bag}: no control_set (or no control_set/shape) in the bag: nothing to compare")
    scenario_file = resolve_scenario(recording, scenario)
    report = ReplayReport(str(recording.path), scenario_file, float(tolerance), recording.counts)
    digest = recording.custom.get("scenario_sha256")
    if digest and scenario is None and hashlib.sha256(Path(scenario_file).read_bytes()).hexdigest() != digest:
        report.notes.append(f"the scenario file {scenario_file} changed since the recording (sha256 differs)")
    params = {**recording.custom.get("avoider_parameters", {}), "deadline": REPLAY_DEADLINE,
              **(overrides or {}), "scenario": scenario_file, "use_sim_time": True, "markers": False,
              "managed": False}
    clocks = [(t, _stamp_ns(m.clock)) for t, m in recording.on("/clock")]
    if not clocks:
        report.clock = "the messages' stamps (no /clock in the bag)"
    odometry = sorted(recording.on("/odom"), key=lambda tm: (_stamp_ns(tm[1].header.stamp), tm[0]))
    pending = sorted(recording.on("/intruders"), key=lambda tm: (_stamp_ns(tm[1].header.stamp), tm[0]))
    # The tracks each recorded plan was made from: DDS does not order two topics, so the recorded
    # avoider sometimes planned on an odometry before that instant's track had reached it.
    statuses = _recorded_statuses(recording)
    used = {st["start_ns"]: st["tracks"] for st in statuses
            if st["start_ns"] is not None and st["source"] in ("designed", "bound")}
    # The odometry the recorded avoider planned on: one that arrived while a design ran was
    # replaced by the next before it was planned on, and feeding it would change the warm starts.
    planned_on = {st["odometry_ns"] for st in statuses if st["odometry_ns"] is not None}

    replayed: dict[int, tuple] = {}
    with reserved_domain() as domain:
        ctx = Context()
        rclpy.init(args=[], context=ctx, domain_id=domain)
        nodes = []
        executor = None
        # Its start-up lines would bury the report; warnings and errors still show.
        log_level = rclpy.logging.get_logger_effective_level("avoider")
        rclpy.logging.set_logger_level("avoider", rclpy.logging.LoggingSeverity.WARN)
        try:
            try:
                avoider = AvoiderNode(context=ctx,
                                      parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
            except Exception as exc:  # noqa: BLE001 - a refused configuration is the user's input
                raise InvalidInput(f"the avoider refused the recorded configuration: {type(exc).__name__}: {exc}") \
                    from exc
            nodes.append(avoider)
            player = Node("replay_player", context=ctx)
            nodes.append(player)
            pubs = {"/odom": player.create_publisher(Odometry, "odom", ODOM_PUB_QOS),
                    "/intruders": player.create_publisher(Odometry, "intruders", INTRUDERS_PUB_QOS)}
            executor = SingleThreadedExecutor(context=ctx)
            for node in nodes:
                executor.add_node(node)
            spin_until(executor, lambda: player.count_subscribers("odom") >= 1
                       and player.count_subscribers("intruders") >= 1, timeout, "the avoider's subscriptions")
            clock = avoider.get_clock()

            def taken(topic: str) -> int:
                key = "odometry_accepted" if topic == "/odom" else "tracks_accepted"
                return avoider.stats[key] + sum(avoider.rejected[topic.lstrip("/")].values())

            def feed(topic: str, msg) -> None:
                before = taken(topic)
                pubs[topic].publish(msg)
                spin_until(executor, lambda: taken(topic) > before, timeout,
                           f"the avoider to take {topic} of t = {_stamp_ns(msg.header.stamp) / _NS:.3f} s")

            ci = 0
            for received, msg in odometry:
                s_ns = _stamp_ns(msg.header.stamp)
                if planned_on and s_ns not in planned_on:
                    report.odometry_skipped += 1
                    continue
                # The clock: the newest /clock the recording had received by then, but not behind
                # the odometry itself: on a loaded machine the recorder's /clock lags the avoider's,
                # and the replay must not refuse as "in the future" what the avoider accepted.
                while ci < len(clocks) and clocks[ci][0] <= received:
                    ci += 1
                clock.set_ros_time_override(Time(nanoseconds=max(clocks[ci - 1][1] if ci else s_ns, s_ns)))
                limit = used.get(s_ns) or {}
                # Up to the stamp the recorded plan used (which may be newer than the odometry:
                # a track that reached the avoider first), else up to the odometry's.
                due = [(t, tr) for t, tr in pending
                       if _stamp_ns(tr.header.stamp) <= limit.get(tr.child_frame_id, s_ns)]
                for item in due:
                    feed("/intruders", item[1])
                    pending.remove(item)
                    report.tracks_fed += 1
                accepted = avoider.stats["odometry_accepted"]
                feed("/odom", msg)
                report.odometry_fed += 1
                stamp = s_ns / _NS
                if avoider.stats["odometry_accepted"] == accepted:
                    continue                                   # rejected: nothing to plan on
                spin_until(executor, lambda: avoider.last_input_stamp == stamp, timeout,
                           f"the plan on the odometry of t = {stamp:.3f} s")
                plan = avoider.last_plan
                if plan.tube is not None and avoider.last_tube_msg is not None:
                    start = _stamp_ns(avoider.last_tube_msg.header.stamp)
                    replayed[start] = (plan, avoider.last_tube_msg)
            report.replayed_plans = avoider.stats["plans"]
            report.rejected = {t: dict(c) for t, c in avoider.rejected.items() if c}
            shape = avoider.shape_msg
            hover = avoider.hover_thrust
            joints = avoider.joints
        finally:
            for node in nodes:
                node.destroy_node()
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            ctx.try_shutdown()
            rclpy.logging.set_logger_level("avoider", log_level)
    _compare(report, recording, tubes, shapes[-1][1], replayed, shape, hover, joints)
    report.wall_time = time.monotonic() - t_wall
    return report


def _compare(report, recording, tubes, recorded_shape, replayed, shape, hover, joints) -> None:
    from reach_ca.interface.convert import joint_trajectory_to_tube, multiarray_to_shape

    statuses = _recorded_statuses(recording)
    semi = np.sqrt(np.diag(multiarray_to_shape(recorded_shape)))
    for _, msg in tubes:
        start_ns = _stamp_ns(msg.header.stamp)
        start = start_ns / _NS
        exact = [s for s in statuses if s["start_ns"] == start_ns]
        status = exact[-1] if exact else min(
            (s for s in statuses if s["start"] is not None and abs(s["start"] - start) < 1e-3),
            key=lambda s: abs(s["start"] - start), default=None)
        if status is None:
            report.notes.append(f"the recorded tube of t = {start:.3f} s has no status on /diagnostics")
            continue
        if status["source"] not in ("designed", "bound"):
            # The previous tube shifted, or the fallback: what the recorded machine's timing made
            # of that moment, not a design to reproduce (a shifted start may even fall on an
            # odometry's stamp).
            report.not_compared.append((start, status["level"], status["source"], status["message"]))
            continue
        recorded = (status["level"], status["source"])
        if start_ns not in replayed:
            report.comparisons.append(Comparison(start, recorded, None))
            continue
        plan, replayed_msg = replayed[start_ns]
        _, a = joint_trajectory_to_tube(msg, recorded_shape, hover, joints=joints)
        _, b = joint_trajectory_to_tube(replayed_msg, shape, hover, joints=joints)
        if a.centers.shape != b.centers.shape:
            report.comparisons.append(Comparison(start, recorded, (plan.level, plan.source), math.inf, math.inf))
            continue
        dq = float(np.max(np.abs(a.centers - b.centers) / semi))
        dalpha = float(np.max(np.abs(a.alpha - b.alpha)))
        margin = plan.verified_margin
        dmargin = (abs(margin - status["margin"]) if margin is not None and math.isfinite(margin)
                   and status["margin"] is not None else None)
        report.comparisons.append(Comparison(start, recorded, (plan.level, plan.source), dq, dalpha, dmargin))


# ----------------------------------------------------------------------------- the report

def format_report(r: ReplayReport) -> str:
    c = r.counts
    compared = [x for x in r.comparisons if x.replayed is not None]
    same_status = sum(x.replayed == x.recorded for x in compared)
    margins = [x.dmargin for x in compared if x.dmargin is not None]
    lines = [
        f"reach-ca replay: {r.bag}",
        f"  scenario           {r.scenario}",
        f"  in the bag         {c.get('/odom', 0)} odometry, {c.get('/intruders', 0)} tracks, "
        f"{c.get('/control_set', 0)} tubes, {c.get('/clock', 0)} clock",
        f"  replayed           {r.odometry_fed} odometry and {r.tracks_fed} tracks into a fresh avoider (in process, "
        f"its clock from {r.clock}): {r.replayed_plans} plans in {r.wall_time:.1f} s"
        + (f"; {r.odometry_skipped} odometry not fed (superseded in the recording while a design ran)"
           if r.odometry_skipped else ""),
        f"  compared           {len(r.comparisons)} recorded tubes (designed or the bound); "
        f"{len(r.not_compared)} not compared (previous tube or fallback in the recording)",
        f"  statuses           {same_status} of {len(compared)} equal (level and source)"
        + (f"; {len(r.comparisons) - len(compared)} recorded tubes without a replayed plan on their odometry"
           if len(compared) < len(r.comparisons) else ""),
    ]
    if compared:
        lines.append(f"  tubes              max |dq| {r.max_dq:.2e} of the bound's semi-axis, max |d alpha| "
                     f"{r.max_dalpha:.2e}  (tolerance {r.tolerance:g})")
    if margins:
        lines.append(f"  verified margin    max |d| {max(margins):.2e} m (the recorded one has 6 digits)")
    if r.rejected:
        lines.append(f"  rejected inputs    {r.rejected}")
    for note in r.notes:
        lines.append(f"  note               {note}")
    for x in r.disagreements[:10]:
        what = ("no replayed plan on this odometry" if x.replayed is None else
                f"recorded {x.recorded[0]}/{x.recorded[1]}, replayed {x.replayed[0]}/{x.replayed[1]}, "
                f"|dq| {x.dq:.2e}, |d alpha| {x.dalpha:.2e}")
        lines.append(f"    differs at t = {x.start:.3f} s: {what}")
    if len(r.disagreements) > 10:
        lines.append(f"    ... and {len(r.disagreements) - 10} more")
    verdict = ("REPRODUCED: every compared tube within the tolerance, every status equal" if r.reproduced else
               "DIFFERENT: " + (f"{len(r.disagreements)} of {len(r.comparisons)} tubes beyond the tolerance or "
                                "with another status" if r.comparisons else "no tube could be compared"))
    lines.append(f"  result             {verdict}")
    return "\n".join(lines)


def run(args) -> int:
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.commands.demo import parse_parameters

    if not (args.tolerance >= 0 and math.isfinite(args.tolerance)):
        print(f"error: --tolerance must be a finite number >= 0, got {args.tolerance}", file=sys.stderr)
        return EXIT_INVALID
    try:
        overrides = parse_parameters(args.set, option="--set")
        report = replay(args.bag, tolerance=args.tolerance, scenario=args.scenario, overrides=overrides)
    except InvalidInput as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INVALID
    except ImportError as exc:
        print(f"error: replay needs rclpy, the ROS messages and rosbags ({exc}); run `make venv`", file=sys.stderr)
        return EXIT_FAILURE
    except (TimeoutError, RuntimeError) as exc:
        print(f"error: the replay could not run: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    print(format_report(report))
    return EXIT_REPRODUCED if report.reproduced else EXIT_DIFFERENT
