"""The managed avoider (`managed:=true`) driven through its lifecycle over real DDS: the installed
`sim` and `avoider` executables as processes on a private domain, the transitions asked for
through the lifecycle_msgs ChangeState and GetState services from a node in this process, as a
lifecycle manager (or `ros2 lifecycle set`) would.

What a manager relies on: nothing on `control_set` before activate (not even while odometry
flows), tubes while active, exactly one hover-hold fallback on deactivate and silence after it,
the topics gone after cleanup, and a process that ends cleanly after shutdown. The unmanaged
mode (the default) is what every other DDS test runs.
"""

import math

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory

from reach_ca.harness.flight import (
    TOLERANT_AVOIDER,
    change_lifecycle_state,
    get_lifecycle_state,
    probe_node,
    set_remote_parameters,
    spin_until,
)

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one

STARTUP = 90.0        # s of wall time for a process to come up (and to configure) on a loaded machine


class Watcher(Node):
    """Everything the avoider publishes on control_set and its per-plan diagnostics, in order."""

    def __init__(self, **kwargs):
        super().__init__("lifecycle_watcher", **kwargs)
        self.tubes: list[JointTrajectory] = []
        self.statuses: list = []
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(JointTrajectory, "control_set", self.tubes.append, latched)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        # The sim's clock as its true state (not `odom`: the avoider's subscribers are counted there).
        self.sim_stamp = -math.inf          # s, the newest true state the sim published
        self.create_subscription(Odometry, "truth/ego", self._on_truth, 10)

    def _on_truth(self, msg: Odometry) -> None:
        self.sim_stamp = max(self.sim_stamp, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.statuses += [s for s in msg.status if s.name == "avoider: control-set tube"]


def _source(status) -> str:
    return {kv.key: kv.value for kv in status.values}.get("source", "")


def _odometry_for(ex, w: Watcher, seconds: float, check) -> None:
    """Spin until the sim has gone on `seconds` of simulated time past its newest state received
    now (after the first, if none yet), publishing odometry all along: the odometry a plan would
    have answered, and the time it had to answer it within (more than the deadline), have come."""
    spin_until(ex, lambda: w.sim_stamp > -math.inf, STARTUP, "the sim's state", check=check)
    since = w.sim_stamp
    spin_until(ex, lambda: w.sim_stamp >= since + seconds, 10.0 * seconds + 30.0,
               f"{seconds:g} s more of the sim's time", check=check)


def test_the_managed_avoider_publishes_only_while_active(node_processes, ros_domain, scenario_path):
    sc = scenario_path("head_on")
    node_processes.start("sim", {"scenario": sc, "publish_clock": True, "paused": True})
    node_processes.start("avoider", {"scenario": sc, "use_sim_time": True, "managed": True, **TOLERANT_AVOIDER})
    with probe_node(ros_domain, lambda ctx: Watcher(context=ctx)) as (w, ex):
        check = node_processes.check_alive
        spin_until(ex, lambda: "avoider" in w.get_node_names() and w.count_publishers("odom") >= 1, STARTUP,
                   "the avoider and the sim in the graph", check=check)
        assert get_lifecycle_state(w, ex, "/avoider", STARTUP) == "unconfigured"
        # Unconfigured: no programs built, no topics of its own.
        assert w.count_publishers("control_set") == 0 and w.count_subscribers("odom") == 0
        (r,) = set_remote_parameters(w, ex, "/sim", {"paused": False})
        assert r.successful, r.reason

        assert change_lifecycle_state(w, ex, "/avoider", "configure", STARTUP)
        assert get_lifecycle_state(w, ex, "/avoider") == "inactive"
        spin_until(ex, lambda: w.count_publishers("control_set") == 1 and w.count_subscribers("odom") == 1, 30.0,
                   "the configured avoider's topics", check=check)
        # Inactive, with odometry flowing: still nothing on control_set, no plan diagnosed.
        _odometry_for(ex, w, 2.0, check)
        assert w.tubes == [] and w.statuses == []

        assert change_lifecycle_state(w, ex, "/avoider", "activate")
        assert get_lifecycle_state(w, ex, "/avoider") == "active"
        spin_until(ex, lambda: sum(_source(s) == "designed" for s in w.statuses) >= 3, 60.0,
                   "three designed tubes", check=check)
        assert len(w.tubes) >= 3

        assert change_lifecycle_state(w, ex, "/avoider", "deactivate")
        assert get_lifecycle_state(w, ex, "/avoider") == "inactive"
        spin_until(ex, lambda: any("deactivated" in s.message for s in w.statuses), 30.0, "the fallback on deactivate",
                   check=check)
        _odometry_for(ex, w, 1.5, check)   # odometry keeps coming; a plan after this point would be a bug
        last = w.tubes[-1]
        values = {kv.key: kv.value for kv in w.statuses[-1].values}
        # The declared fallback, once, as the last word: hover thrust, level, the smallest set.
        assert values["source"] == "fallback" and "deactivated" in w.statuses[-1].message
        assert sum("deactivated" in s.message for s in w.statuses) == 1
        effort = np.array([p.effort for p in last.points])
        assert np.all(effort == 0.0), "the fallback is the single point of nominal hover"
        n_tubes, n_status = len(w.tubes), len(w.statuses)
        _odometry_for(ex, w, 1.0, check)
        assert (len(w.tubes), len(w.statuses)) == (n_tubes, n_status), "published while inactive"

        # Activate again: planning resumes on fresh odometry (the programs were kept).
        assert change_lifecycle_state(w, ex, "/avoider", "activate")
        spin_until(ex, lambda: any(_source(s) == "designed" for s in w.statuses[n_status:]), 60.0,
                   "a designed tube after re-activation", check=check)
        assert change_lifecycle_state(w, ex, "/avoider", "deactivate")

        assert change_lifecycle_state(w, ex, "/avoider", "cleanup")
        assert get_lifecycle_state(w, ex, "/avoider") == "unconfigured"
        spin_until(ex, lambda: w.count_publishers("control_set") == 0 and w.count_subscribers("odom") == 0, 30.0,
                   "the cleaned-up avoider's topics to go", check=check)

        assert change_lifecycle_state(w, ex, "/avoider", "shutdown")
        assert get_lifecycle_state(w, ex, "/avoider") == "finalized"
    assert node_processes.stop()["avoider"] == 0, node_processes.log_tail("avoider")
