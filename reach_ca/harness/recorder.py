"""The recorders of a flight over DDS, nodes in this process: `Recorder` (one vehicle: truth,
odometry, tracks, tubes, commands, diagnostics) and `FleetRecorder` (a fleet: every vehicle's
truth and commands, the avoiders' plans, the commitments on the wire).

Both say when they are ready for the sim to be unpaused (`matched()`): their own subscriptions
to what the sim and the mpcs publish are matched.
"""

from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from reach_ca.interface.contract import COMMAND_TYPES, COMMITMENT_QOS, SHAPE_QOS
from reach_ca.nodes.avoider import TUBE_STATUS
from reach_ca.interface.convert import multiarray_to_shape
from reach_ca.interface.stamps import stamp_to_seconds

__all__ = ["Recorder", "FleetRecorder", "reliable"]

_NS = 1_000_000_000


def reliable(depth: int, transient: bool = False) -> QoSProfile:
    """Reliable, keep last `depth`, volatile or (transient) transient local."""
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
        self.last_cmd_stamp = -math.inf          # s, the newest command's stamp (the mpc's sim clock)
        truth = self.create_subscription(Odometry, "truth/ego", self._on_truth_ego, reliable(200))
        self.create_subscription(Odometry, "truth/intruders", self._on_truth_intruder, reliable(200))
        self.create_subscription(Odometry, "odom", self._on_odom, reliable(50))
        self.create_subscription(Odometry, "intruders", self._on_intruder, reliable(50))
        # Keep last 50 (not 1): the recorder must see every tube, not only the newest.
        self.create_subscription(JointTrajectory, "control_set", self._on_tube, reliable(50, transient=True))
        self.create_subscription(Float64MultiArray, "control_set/shape", self._on_shape, SHAPE_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable(50))
        # The type of the input level's command (interface.COMMAND_TYPES): another type on the
        # same topic would leave two types in the graph, which a recording cannot take.
        cmd = self.create_subscription(command_type, "cmd", self._on_cmd, reliable(50))
        self._needed = (truth, cmd)       # matched(): the sim's truth and the mpc's commands

    def matched(self) -> bool:
        """Every subscription the flight's record needs has matched a publisher."""
        return all(sub.get_publisher_count() >= 1 for sub in self._needed)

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
        self.last_cmd_stamp = max(self.last_cmd_stamp, stamp_to_seconds(msg.header.stamp))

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


class FleetRecorder(Node):
    """Records the fleet's truth and commands, the avoiders' plans and the commitments on the
    wire. `levels`: each vehicle's input level (its command type, interface.COMMAND_TYPES)."""

    def __init__(self, ids, levels, node_name: str = "fleet_recorder", **kwargs):
        super().__init__(node_name, **kwargs)
        self.ids = tuple(ids)
        self.truth: dict[str, dict[int, np.ndarray]] = {v: {} for v in self.ids}
        self.truth_intruders: dict[int, dict[str, np.ndarray]] = {}
        self.diagnostics: dict[str, list] = {v: [] for v in self.ids}
        self.commitments = {v: 0 for v in self.ids}
        self.last_cmd_stamp = {v: -math.inf for v in self.ids}
        self._needed = []
        for v, level in zip(self.ids, levels):
            self._needed.append(self.create_subscription(Odometry, f"/{v}/truth/ego",
                                                         lambda m, v=v: self._on_truth(v, m), reliable(200)))
            self._needed.append(self.create_subscription(COMMAND_TYPES[level], f"/{v}/cmd",
                                                         lambda m, v=v: self._on_cmd(v, m), reliable(50)))
            self.create_subscription(Float64MultiArray, f"/{v}/commitment", lambda m, v=v: self._on_commitment(v),
                                     COMMITMENT_QOS)
        self.create_subscription(Odometry, "/truth/intruders", self._on_truth_intruder, reliable(200))
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, reliable(200))

    def matched(self) -> bool:
        """Every vehicle's truth and command subscription has matched a publisher."""
        return all(sub.get_publisher_count() >= 1 for sub in self._needed)

    def _on_truth(self, vid: str, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.truth[vid][_ns(msg.header.stamp)] = np.array([p.x, p.y, p.z])

    def _on_cmd(self, vid: str, msg) -> None:
        self.last_cmd_stamp[vid] = max(self.last_cmd_stamp[vid], stamp_to_seconds(msg.header.stamp))

    def _on_truth_intruder(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.truth_intruders.setdefault(_ns(msg.header.stamp), {})[msg.child_frame_id] = np.array([p.x, p.y, p.z])

    def _on_commitment(self, vid: str) -> None:
        self.commitments[vid] += 1

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        stamp = stamp_to_seconds(msg.header.stamp)
        for st in msg.status:
            name, _, what = st.name.partition(": ")
            # Only the tube status: the same message carries the input-publisher status and the
            # per-track alerts.
            if not name.startswith("avoider_") or what != TUBE_STATUS:
                continue
            vid = name[len("avoider_"):]
            if vid in self.diagnostics:
                self.diagnostics[vid].append((stamp, st.message, {kv.key: kv.value for kv in st.values}))

    @property
    def latest_truth_time(self) -> float:
        """The newest time every vehicle's truth has reached (s)."""
        return min((max(d) / _NS if d else -math.inf) for d in self.truth.values())
