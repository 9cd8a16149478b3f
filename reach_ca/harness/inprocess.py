"""avoider, sim and mpc in this process, stepped deterministically (most node tests use it).

The three nodes run in a fresh rclpy Context on a private domain, on one executor. Every node
runs on sim time and the loop *is* the clock: it sets the nodes' ROS time override itself (no
/clock messages, so no ordering races), calls `SimNode.advance` for one command period, spins
until the avoider has planned on the new odometry and the mpc holds the new tube, then calls
`MpcNode.step` and spins until the sim has the command. Fast and repeatable.
"""

from __future__ import annotations

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time

from reach_ca.harness.processes import TOLERANT_AVOIDER
from reach_ca.harness.ros import spin_until
from reach_ca.interface.stamps import stamp_to_seconds

__all__ = ["InProcessLoop"]

_NS = 1_000_000_000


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
                self.spin_until(lambda s=s: self.avoider.last_input_stamp is not None
                                and abs(self.avoider.last_input_stamp - s) < 1e-9, f"the avoider to plan on t = {s}")
                plan = self.avoider.last_plan
                if plan.tube is not None and self.avoider.last_tube_msg is not None:
                    start = stamp_to_seconds(self.avoider.last_tube_msg.header.stamp)
                    self.spin_until(lambda start=start: self.mpc.tube_start is not None
                                    and abs(self.mpc.tube_start - start) < 1e-9, "the mpc to receive the tube")
            self.spin_until(lambda s=s: self.mpc.estimate is not None and abs(self.mpc.estimate.stamp - s) < 1e-9,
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
