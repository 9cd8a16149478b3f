"""The avoider node as one cooperating vehicle of a fleet (core.cooperation over DDS).

Active when the avoider's `scenario` names a fleet member (FLEET_FILE#VEHICLE_ID), `cooperate`
is true and the fleet file enables cooperation. Then `FleetMember`:

- builds the member's `CooperativeAvoider` as core.fleet.fleet_avoider does (the fleet's
  allowance and link timeout; commitment generations 1 + ceil(latency / dt), the vehicle plans
  once per design step; the model error the node measured, sent with every commitment);
- plans only on estimates stamped on the design's grid (multiples of dt on the ROS clock): a
  commitment's steps are dt apart from its start, and a design that starts between two of them
  cannot nest in it. Other estimates are counted ("odometry off grid") and dropped;
- publishes each plan's commitment on `commitment` (nodes.commitment_msg) and feeds the peers'
  (`peers/commitments`, relayed by the fleet's sim) to `update_commitment`; a message that fails
  the contract is counted by reason and logged, never raised;
- moves the control bound's centre as core.fleet.fly_fleet does (core.fleet.GoalTrim): the
  cruise input re-aimed at the goal after a detour, hover within the braking distance (the mpc
  keeps flying to the goal inside whatever tube it gets);
- adds the rules that fired and the exchange's counters to /diagnostics.

Threading: the executor's callbacks run while the planner thread designs. A peer already known
is replaced in the core at once (one dict item assignment; the planner's reads of the dict see
the old or the new commitment, both valid), so a commitment arriving during a design is
rechecked against it before it is published ("recheck"). A first commitment of a new peer would
add a key while the planner may iterate the dict: it waits for the next plan's start.
"""

from __future__ import annotations

import threading
from collections import Counter

import numpy as np
from std_msgs.msg import Float64MultiArray

from reach_ca.core.online.commitment import ALIGNMENT
from reach_ca.core.online.cooperation import CooperativeAvoider
from reach_ca.core.sim.fleet import GoalTrim, cooperation_settings
from reach_ca.interface.commitment_msg import commitment_to_msg, msg_to_commitment
from reach_ca.interface.fleet_link import member_index
from reach_ca.interface.contract import COMMITMENT_QOS
from reach_ca.interface.validation import Rejected

__all__ = ["FleetMember", "RULE_SEPARATOR"]

RULE_SEPARATOR = " | "     # between the rules of one plan in the diagnostics' `rules` value


class FleetMember:
    """See the module docstring. `attach(node)` returns one, or None for a one-vehicle avoider."""

    def __init__(self, node, fleet, k: int):
        self.node = node
        self.fleet = fleet
        self.k = k
        member = fleet.members[k]
        self.vehicle_id = member.vehicle_id
        self.scenario = member.scenario
        cfg = node.config
        self.dt = cfg.settings.design.dt
        coop = cooperation_settings(fleet, k, self.dt, node.model_error.value)
        self.core = CooperativeAvoider.for_vehicle(cfg.vehicle, *cfg.bound, cfg.settings, coop,
                                                 statics=cfg.statics)
        self.trim = GoalTrim(fleet, k)
        self.stats = Counter()
        self.rejected = Counter()
        self._lock = threading.Lock()
        self._new_peers: dict = {}
        self.last_sequence = 0
        self._pub = node.create_publisher(Float64MultiArray, "commitment", COMMITMENT_QOS)
        node.create_subscription(Float64MultiArray, "peers/commitments", self._on_commitment, COMMITMENT_QOS)

    @classmethod
    def attach(cls, node) -> "FleetMember | None":
        path = node.config.source
        if "#" not in path or not bool(node.get_parameter("cooperate").value):
            return None
        fleet, k = member_index(path)
        if not fleet.cooperate:
            node.get_logger().info(f"{path}: the fleet file disables cooperation; predicting the peers from tracks")
            return None
        return cls(node, fleet, k)

    # ------------------------------------------------------------------ inputs
    def on_grid(self, stamp: float) -> bool:
        """Whether an estimate stamped `stamp` (s) may start a design (see the module docstring)."""
        s = stamp / self.dt
        if abs(s - round(s)) * self.dt <= ALIGNMENT:
            return True
        with self._lock:
            self.stats["odometry_off_grid"] += 1
        return False

    def _on_commitment(self, msg: Float64MultiArray) -> None:
        try:
            c = msg_to_commitment(msg)
        except Exception as exc:  # noqa: BLE001 - nothing may escape a callback
            reason = exc.reason if isinstance(exc, Rejected) else "internal_error"
            with self._lock:
                self.rejected[reason] += 1
            self.node.get_logger().warning(f"peers/commitments: rejected ({reason}): {exc}",
                                           throttle_duration_sec=2.0)
            return
        with self._lock:
            self.stats["commitments_received"] += 1
            if c.vehicle_id not in self.core.commitments:
                self._new_peers[c.vehicle_id] = c
                return
        if self.core.update_commitment(c):
            with self._lock:
                self.stats["commitments_kept"] += 1

    # ------------------------------------------------------------------ around a plan
    def before_plan(self) -> None:
        """In the planner thread, before core.plan: the new peers' first commitments, and the
        bound's centre moved as the goal requires (GoalTrim)."""
        with self._lock:
            new, self._new_peers = self._new_peers, {}
        for c in new.values():
            if self.core.update_commitment(c):
                with self._lock:
                    self.stats["commitments_kept"] += 1
        ego = self.core.ego
        done = None if ego is None else self.trim.update(self.core, ego.state[:3], ego.stamp)
        if done == "brake":
            self.node.get_logger().info(f"{self.vehicle_id}: within {self.trim.distance:.1f} m of the goal or past "
                                        "it: control bound centred on hover")
        elif done == "re-aim":
            self.node.get_logger().info(f"{self.vehicle_id}: the goal's bearing turned: cruise input re-aimed at it")

    def after_plan(self, plan) -> None:
        """Publish the plan's commitment (None while nothing new is committed)."""
        c = plan.commitment
        if c is None:
            return
        self._pub.publish(commitment_to_msg(c))
        with self._lock:
            self.stats["commitments_published"] += 1
        self.last_sequence = c.sequence

    def diagnostic_values(self, plan) -> dict:
        with self._lock:
            stats, rejected = dict(self.stats), dict(self.rejected)
        now = self.node.now()
        values = {
            "vehicle id": self.vehicle_id,
            "rules": RULE_SEPARATOR.join(plan.rules),
            "commitment sequence": self.last_sequence,
            "commitments published": stats.get("commitments_published", 0),
            "commitments received": stats.get("commitments_received", 0),
            "peers live": ", ".join(sorted(self.core.live(now))),
            "braking": self.trim.braking,
            "re-aims": self.trim.reaims,
            "goal distance m": ("" if self.core.ego is None else
                                float(np.linalg.norm(np.asarray(self.scenario.goal) - self.core.ego.state[:3]))),
            "odometry off grid": stats.get("odometry_off_grid", 0),
            "rejected commitments": sum(rejected.values()),
        }
        for reason, n in sorted(rejected.items()):
            values[f"rejected commitments {reason}"] = n
        return values
