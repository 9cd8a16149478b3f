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
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reach_ca.commands.replay_report import Comparison, ReplayReport, format_report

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
            dropped = {k[len("dropped "):] for k in values if k.startswith("dropped ")}
            out.append({"level": _LEVELS.get(int(level), str(level)), "source": values.get("source", ""),
                        "start": exact if exact is not None else _float(values.get("tube start s")),
                        "start_ns": None if exact is None else int(round(exact * _NS)), "tracks": tracks,
                        "dropped": dropped,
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


@dataclass
class _Recorded:
    """What the replay feeds and compares, read from the bag once (times in ns of ROS time)."""

    recording: object
    tubes: list                 # [(received, JointTrajectory)] on /control_set
    shapes: list                # [(received, Float64MultiArray)] on /control_set/shape
    clocks: list                # [(received, clock ns)]
    odometry: list              # [(received, Odometry)], by stamp
    tracks: list                # [(received, Odometry)], by stamp; fed ones are removed
    used: dict                  # a recorded plan's start ns -> ({track id: stamp ns it was made from},
                                #   {track ids it dropped})
    planned_on: set             # the stamps (ns) of the odometry the recorded avoider planned on


def _read_recorded(bag) -> _Recorded:
    """The bag's topics the replay needs; InvalidInput when it holds no tube to compare."""
    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.commands.recording import read_bag

    recording = read_bag(bag, topics={"/odom", "/intruders", "/clock", "/control_set", "/control_set/shape",
                                      "/diagnostics"})
    tubes = recording.on("/control_set")
    shapes = recording.on("/control_set/shape")
    if not tubes or not shapes:
        raise InvalidInput(f"{bag}: no control_set (or no control_set/shape) in the bag: nothing to compare")
    clocks = [(t, _stamp_ns(m.clock)) for t, m in recording.on("/clock")]
    odometry = sorted(recording.on("/odom"), key=lambda tm: (_stamp_ns(tm[1].header.stamp), tm[0]))
    tracks = sorted(recording.on("/intruders"), key=lambda tm: (_stamp_ns(tm[1].header.stamp), tm[0]))
    # The tracks each recorded plan was made from: DDS does not order two topics, so the recorded
    # avoider sometimes planned on an odometry before that instant's track had reached it.
    statuses = _recorded_statuses(recording)
    used = {st["start_ns"]: (st["tracks"], st["dropped"]) for st in statuses
            if st["start_ns"] is not None and st["source"] in ("designed", "bound")}
    # The odometry the recorded avoider planned on: one that arrived while a design ran was
    # replaced by the next before it was planned on, and feeding it would change the warm starts.
    planned_on = {st["odometry_ns"] for st in statuses if st["odometry_ns"] is not None}
    return _Recorded(recording, tubes, shapes, clocks, odometry, tracks, used, planned_on)


def _avoider_parameters(recorded: _Recorded, scenario_file: str, overrides: dict | None) -> dict:
    """The replayed avoider's parameters: the recorded ones, the replay's deadline, the overrides."""
    return {**recorded.recording.custom.get("avoider_parameters", {}), "deadline": REPLAY_DEADLINE,
            **(overrides or {}), "scenario": scenario_file, "use_sim_time": True, "markers": False,
            "managed": False}


class _Player:
    """A fresh AvoiderNode and a player node on one executor of a private context (see
    `_in_process`): publishes recorded messages to the avoider and waits for what it does with them."""

    def __init__(self, executor, avoider, pubs: dict, timeout: float):
        self.executor, self.avoider, self.pubs, self.timeout = executor, avoider, pubs, timeout

    def _taken(self, topic: str) -> int:
        key = "odometry_accepted" if topic == "/odom" else "tracks_accepted"
        return self.avoider.stats[key] + sum(self.avoider.rejected[topic.lstrip("/")].values())

    def feed(self, topic: str, msg) -> None:
        """Publish `msg` on `topic` (/odom or /intruders); wait until the avoider took or rejected it."""
        from reach_ca.harness.flight import spin_until

        before = self._taken(topic)
        self.pubs[topic].publish(msg)
        spin_until(self.executor, lambda: self._taken(topic) > before, self.timeout,
                   f"the avoider to take {topic} of t = {_stamp_ns(msg.header.stamp) / _NS:.3f} s")

    def wait_for_plan(self, stamp: float) -> None:
        """Wait until the avoider has published its plan on the odometry of `stamp` (s)."""
        from reach_ca.harness.flight import spin_until

        spin_until(self.executor, lambda: self.avoider.last_input_stamp == stamp, self.timeout,
                   f"the plan on the odometry of t = {stamp:.3f} s")


@contextmanager
def _in_process(params: dict, timeout: float):
    """The ROS set-up of a replay: a private domain and context, a fresh AvoiderNode with
    `params`, a player node publishing odom and intruders to it; yields the `_Player` once the
    avoider subscribes to both, and tears everything down after."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from reach_ca.harness.flight import reserved_domain, spin_until
    from reach_ca.interface.contract import INTRUDERS_PUB_QOS, ODOM_PUB_QOS

    with reserved_domain() as domain:
        ctx = Context()
        rclpy.init(args=[], context=ctx, domain_id=domain)
        nodes = []
        executor = None
        # Its start-up lines would bury the report; warnings and errors still show.
        log_level = rclpy.logging.get_logger_effective_level("avoider")
        rclpy.logging.set_logger_level("avoider", rclpy.logging.LoggingSeverity.WARN)
        try:
            avoider = _fresh_avoider(ctx, params)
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
            yield _Player(executor, avoider, pubs, timeout)
        finally:
            for node in nodes:
                node.destroy_node()
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            ctx.try_shutdown()
            rclpy.logging.set_logger_level("avoider", log_level)


def _fresh_avoider(ctx, params: dict):
    """An AvoiderNode in `ctx` with `params`; InvalidInput when it refuses them."""
    from rclpy.parameter import Parameter

    from reach_ca.core.base.errors import InvalidInput
    from reach_ca.nodes.avoider import AvoiderNode

    try:
        return AvoiderNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    except Exception as exc:
        raise InvalidInput(f"the avoider refused the recorded configuration: {type(exc).__name__}: {exc}") from exc


def _feed(player: _Player, recorded: _Recorded, report: ReplayReport) -> dict[int, tuple]:
    """Feed the recorded odometry (only what the recording planned on) and the tracks due before
    each, on the recording's clock; returns tube start ns -> (plan, JointTrajectory) replayed."""
    from rclpy.time import Time

    avoider = player.avoider
    clock = avoider.get_clock()
    clocks, planned_on = recorded.clocks, recorded.planned_on
    replayed: dict[int, tuple] = {}
    ci = 0
    for received, msg in recorded.odometry:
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
        _feed_tracks(player, recorded, s_ns, report)
        accepted = avoider.stats["odometry_accepted"]
        player.feed("/odom", msg)
        report.odometry_fed += 1
        if avoider.stats["odometry_accepted"] == accepted:
            continue                                   # rejected: nothing to plan on
        player.wait_for_plan(s_ns / _NS)
        plan = avoider.last_plan
        if plan.tube is not None and avoider.last_tube_msg is not None:
            replayed[_stamp_ns(avoider.last_tube_msg.header.stamp)] = (plan, avoider.last_tube_msg)
    return replayed


def _feed_tracks(player: _Player, recorded: _Recorded, s_ns: int, report: ReplayReport) -> None:
    """Feed the tracks due before the odometry of `s_ns`, as the recorded plan on it had them:
    a track it used up to the stamp it used (which may be newer than the odometry: a track that
    reached the avoider first), a track it dropped (stale, out of range) up to the odometry's
    stamp, and a track it names neither way none yet: it had not reached the recorded avoider
    (DDS does not order two topics, so a first plan may come before the first track, and flies
    the bound). Without a recorded status, every track up to the odometry's stamp."""
    if s_ns in recorded.used:
        stamps, dropped = recorded.used[s_ns]

        def limit(track_id: str) -> int:
            return stamps.get(track_id, s_ns if track_id in dropped else -1)
    else:
        def limit(track_id: str) -> int:
            return s_ns
    due = [(t, tr) for t, tr in recorded.tracks if _stamp_ns(tr.header.stamp) <= limit(tr.child_frame_id)]
    for item in due:
        player.feed("/intruders", item[1])
        recorded.tracks.remove(item)
        report.tracks_fed += 1


def replay(bag, *, tolerance: float = DEFAULT_TOLERANCE, scenario: str | None = None,
           overrides: dict | None = None, timeout: float = 60.0) -> ReplayReport:
    """Replay `bag` (see the module docstring) and return the comparison."""
    import hashlib

    t_wall = time.monotonic()
    recorded = _read_recorded(bag)
    recording = recorded.recording
    scenario_file = resolve_scenario(recording, scenario)
    report = ReplayReport(str(recording.path), scenario_file, float(tolerance), recording.counts)
    digest = recording.custom.get("scenario_sha256")
    if digest and scenario is None and hashlib.sha256(Path(scenario_file).read_bytes()).hexdigest() != digest:
        report.notes.append(f"the scenario file {scenario_file} changed since the recording (sha256 differs)")
    if not recorded.clocks:
        report.clock = "the messages' stamps (no /clock in the bag)"
    with _in_process(_avoider_parameters(recorded, scenario_file, overrides), timeout) as player:
        replayed = _feed(player, recorded, report)
        avoider = player.avoider
        report.replayed_plans = avoider.stats["plans"]
        report.rejected = {t: dict(c) for t, c in avoider.rejected.items() if c}
        shape, hover, joints = avoider.shape_msg, avoider.hover_thrust, avoider.joints
    _compare(report, recording, recorded.tubes, recorded.shapes[-1][1], replayed, shape, hover, joints)
    report.wall_time = time.monotonic() - t_wall
    return report


def _compare(report, recording, tubes, recorded_shape, replayed, shape, hover, joints) -> None:
    from reach_ca.interface.convert import joint_trajectory_to_tube, multiarray_to_shape
    from reach_ca.interface.feedback_msg import unmark_feedback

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
        (msg, had), (replayed_msg, has) = unmark_feedback(msg), unmark_feedback(replayed_msg)
        if had != has:      # one assumes the ancillary feedback, the other not: not the same tube
            report.comparisons.append(Comparison(start, recorded, (plan.level, plan.source), math.inf, math.inf))
            continue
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
