"""The ROS interface contract of the three nodes: QoS profiles, the clock-jump policy, and what
`control_set` and `cmd` carry at every input level. Topic names and meanings: docs/ros.md.

One place for what both ends of a topic must agree on: the avoider and the mpc, the mpc and the
sim, and any node of a user's stack that reads `control_set` or writes `cmd`.
"""

from __future__ import annotations

from geometry_msgs.msg import AccelStamped, WrenchStamped
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

__all__ = [
    "ODOM_QOS", "INTRUDERS_QOS", "TUBE_QOS", "SHAPE_QOS", "MARKERS_QOS", "DIAGNOSTICS_QOS", "BACKWARD_JUMP",
    "CMD_OUT_QOS", "ODOM_PUB_QOS", "INTRUDERS_PUB_QOS", "TRUTH_QOS", "CMD_IN_QOS", "CLOCK_QOS",
    "TUBE_JOINTS", "ATTITUDE_JOINTS", "LEVEL_JOINTS", "COMMAND_TYPES", "COMMITMENT_QOS", "CMD_FLOWN_QOS",
]

# ------------------------------------------------------------------------- subscribed by the avoider (and mpc)

# Ego odometry: sensor data (best effort, keep last 1). A newer estimate supersedes an older one,
# so a lost or dropped sample costs nothing and there is never a backlog of stale states; a
# best-effort subscription also matches any publisher (reliable or not).
ODOM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
# Intruder tracks: reliable, keep last 20. One topic carries every track, one message per track:
# keep-last-1 would let track B's message overwrite track A's in a burst, so the depth is the most
# tracks expected per burst. Reliable, because each message is the only news of its track.
INTRUDERS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
# The tube: reliable, keep last 1, transient local. The newest tube is the only one that matters
# (keep last 1: no stale tubes queue up at a slow consumer), it must arrive (reliable), and a
# controller that starts or restarts late gets the newest one at once (transient local; it is
# stamped, so the consumer sees its age). A volatile subscriber is compatible too.
TUBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Mbar: published once at start and constant; latched (transient local) so late joiners get it.
SHAPE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# RViz: RViz's default subscription is reliable/volatile; keep last 1 since only the newest
# outlines are drawn (each array starts with DELETEALL).
MARKERS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
# /diagnostics: what diagnostic_updater and the aggregator use (reliable, depth 10).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

# Any backward jump of the node's clock, and a change of its source (e.g. /clock appearing).
BACKWARD_JUMP = JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=True)

# ------------------------------------------------------------------------------- the mpc's commands

# Commands out: reliable, keep last 1 (the newest wrench is the one to apply; nothing stale queues).
CMD_OUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)

# The commands flown, as the avoider takes them (its wind estimator): reliable, keep last 20.
# Unlike the sim, which flies the newest, the estimator integrates every command over the time
# it was held, so none may be dropped between two plans (at 10 to 50 Hz, 20 is a plan's worth).
CMD_FLOWN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)

# ------------------------------------------------------------------------------------- the sim

# Odometry out: reliable, keep last 1. Keep last 1 because only the newest estimate matters (the
# avoider and the mpc subscribe best effort, depth 1); reliable because a reliable writer matches
# every reader (a best-effort writer would not match a reliable reader such as a default echo).
ODOM_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
# Tracks out: one topic for every intruder, so the depth must hold one burst (one per track).
INTRUDERS_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
# Truth: a recorder must get every sample (it measures the closest approach), so a deep queue.
TRUTH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Commands in: the newest wrench wins and is held; reliable keep last 1 never queues stale ones.
CMD_IN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
# /clock: as rclpy's TimeSource subscribes (best effort, depth 1); a reliable writer matches it.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# --------------------------------------------------------------- what control_set and cmd carry

# The torque level's joint names (the paper's inputs).
TUBE_JOINTS = ("thrust", "torque_x", "torque_y")
ATTITUDE_JOINTS = ("thrust", "roll", "pitch", "yaw")
# The `control_set` joint names of each input level (core.levels): thrust absolute (N), torques
# (N m), roll and pitch setpoints (rad, heading-relative ZYX), world-frame accelerations (m/s^2).
LEVEL_JOINTS = {
    "torque": TUBE_JOINTS,
    "attitude": ("thrust", "roll", "pitch"),
    "acceleration": ("accel_x", "accel_y", "accel_z"),
}
# The `cmd` message of each input level.
COMMAND_TYPES = {"torque": WrenchStamped, "attitude": JointState, "acceleration": AccelStamped}

# ------------------------------------------------------------------- a fleet's committed tubes

# commitment (an avoider's, to the link) and peers/commitments (the link's, to an avoider):
# reliable, keep last 10, volatile. Every commitment is news (a receiver keeps the newest per
# peer by sequence), and one burst may carry one per peer, so more than one must queue; volatile,
# because a commitment is only valid near its start and one a late joiner missed is stale.
COMMITMENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
