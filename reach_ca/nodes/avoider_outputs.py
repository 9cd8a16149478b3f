"""The avoider's control_set message, checked at the boundary: a tube is published only if every
number in it is finite (on top of the core's own check); `NonFinite` says which part was not.
"""

from __future__ import annotations

import numpy as np
from trajectory_msgs.msg import JointTrajectory

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.online.receding import Plan
from reach_ca.interface.convert import tube_to_joint_trajectory
from reach_ca.interface.feedback_msg import feedback_to_multiarray, mark_feedback

__all__ = ["NonFinite", "finite_or_raise", "tube_message"]


class NonFinite(InvalidInput):
    """A number about to be published is not finite (never published)."""


def finite_or_raise(name: str, values) -> None:
    """NonFinite naming `name` unless every number of `values` is finite."""
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise NonFinite(f"{name}: non-finite values; refusing to publish")


def tube_message(plan: Plan, frame: str, hover_thrust: float, joints, feedback_pub=None) -> JointTrajectory:
    """The control_set message of `plan`'s tube (interface.convert.tube_to_joint_trajectory) in
    `frame`, with hover thrust `hover_thrust` (N) and the level's `joints`; NonFinite when its
    centres, sizes, start or any point of the message is not finite. When the plan's tube assumes
    the ancillary feedback, its control_set/feedback message goes out on `feedback_pub` first and
    the tube is marked (interface.feedback_msg), so only a reader that applies it flies it."""
    tube = plan.tube
    finite_or_raise("tube centers", tube.centers)
    finite_or_raise("tube alpha", tube.alpha)
    finite_or_raise("tube start", [plan.start])
    msg = tube_to_joint_trajectory(tube, plan.start, hover_thrust, frame, joints)
    for p in msg.points:
        finite_or_raise("control_set point", list(p.positions) + list(p.effort))
    if plan.feedback is not None and feedback_pub is not None:
        feedback_pub.publish(feedback_to_multiarray(plan.feedback, plan.start))
        mark_feedback(msg)
    return msg
