"""The ancillary feedback a published tube assumes, at the message boundary (docs/ros.md,
"control_set/feedback"; docs/math.md section 15).

A tube designed with the disturbance's feedback is flown as u = v + K (x - z): v inside the
published sets, z the tube's nominal model integrated from its start. Two things go out with it:

- `control_set` gains one more joint, FEEDBACK_JOINT = "ancillary_feedback/v1", after the level's
  three, with position FEEDBACK_VERSION (1.0) and effort 0 at every point. A reader that knows
  nothing of it rejects the message by its joint names (loudly), never flies the sets without the
  feedback they assume.
- `control_set/feedback` (std_msgs/Float64MultiArray, the tube's QoS): the convention's numbers,
  published before the tube, one dimension labelled FEEDBACK_LABEL + ";states=" + the model's state
  names (comma separated), size the data length. data = [version, tube (s: the header.stamp of the
  control_set it goes with), start (s: z's time origin, the stamp of the tube it was designed
  for; earlier than `tube` when a previous tube is flown on, shifted), yaw (rad, the design
  frame's), dt (s), n, m, N, A (n n), B (n m), E (n 3),
  w_hat (3), K (m n), z0 (n), beta (N), ubar_center (m), Mbar (m m)], matrices row-major.
  A controller integrates z' = A z + B v + E w_hat from z(start) = z0 with the set inputs v it
  flies, maps its estimate into the model's states in the design frame (positions and velocities
  rotated by Rz(-yaw); the attitude level's `one` = 1) and adds K (x - z); ||L^-1 K (x - z)|| <=
  beta_k (L L' = Mbar) on step k keeps the command inside Ubar.
"""

from __future__ import annotations

import copy

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.online.ancillary import AncillaryFeedback
from reach_ca.interface.validation import Rejected

__all__ = ["FEEDBACK_JOINT", "FEEDBACK_VERSION", "FEEDBACK_LABEL", "feedback_to_multiarray",
           "multiarray_to_feedback", "mark_feedback", "unmark_feedback"]

FEEDBACK_JOINT = "ancillary_feedback/v1"
FEEDBACK_VERSION = 1.0
FEEDBACK_LABEL = "ancillary_feedback/v1"


def feedback_to_multiarray(fb: AncillaryFeedback, tube_start: float) -> Float64MultiArray:
    """The `control_set/feedback` message of `fb` for the control_set stamped `tube_start` (s)."""
    n, m = fb.B.shape
    data = np.concatenate([[FEEDBACK_VERSION, tube_start, fb.start, fb.yaw, fb.dt, n, m, len(fb.beta)], fb.A.ravel(),
                           fb.B.ravel(), fb.E.ravel(), fb.w_hat, fb.gain.ravel(), fb.z0, fb.beta, fb.ubar_center,
                           fb.ubar_shape.ravel()])
    if not np.all(np.isfinite(data)):
        raise InvalidInput("control_set/feedback: non-finite values; refusing to publish")
    msg = Float64MultiArray()
    label = FEEDBACK_LABEL + ";states=" + ",".join(fb.state_names)
    msg.layout.dim = [MultiArrayDimension(label=label, size=int(data.size), stride=int(data.size))]
    msg.layout.data_offset = 0
    msg.data = data.tolist()
    return msg


def multiarray_to_feedback(msg: Float64MultiArray) -> tuple[float, AncillaryFeedback]:
    """(the stamp of the control_set it goes with, the AncillaryFeedback) of a `control_set/feedback`
    message; Rejected('feedback_layout' | 'feedback_version' | 'feedback_invalid') saying what
    was wrong."""
    dims = list(msg.layout.dim)
    data = np.asarray(msg.data, dtype=float)
    if len(dims) != 1 or not dims[0].label.startswith(FEEDBACK_LABEL + ";states=") or dims[0].size != data.size:
        raise Rejected("feedback_layout", f"layout {[(d.label, d.size) for d in dims]} for {data.size} numbers; "
                                          f"expected one dimension labelled '{FEEDBACK_LABEL};states=...' of the "
                                          "data's size")
    if data.size < 8 or data[0] != FEEDBACK_VERSION:
        raise Rejected("feedback_version", f"version {data[0] if data.size else None}; expected {FEEDBACK_VERSION}")
    n, m, steps = (int(x) for x in data[5:8])
    sizes = [n * n, n * m, n * 3, 3, m * n, n, steps, m, m * m]
    if n < 1 or m < 1 or steps < 1 or data.size != 8 + sum(sizes):
        raise Rejected("feedback_layout", f"n = {n}, m = {m}, N = {steps} need {8 + sum(sizes)} numbers, got "
                                          f"{data.size}")
    parts = np.split(data[8:], np.cumsum(sizes)[:-1])
    names = tuple(x for x in dims[0].label.split(";states=", 1)[1].split(",") if x)
    if len(names) not in (0, n):
        raise Rejected("feedback_layout", f"{len(names)} state names for {n} states")
    try:
        return float(data[1]), AncillaryFeedback(
            float(data[2]), float(data[3]), parts[0].reshape(n, n), parts[1].reshape(n, m), parts[2].reshape(n, 3),
            parts[3], parts[4].reshape(m, n), parts[5], float(data[4]), parts[6], parts[7], parts[8].reshape(m, m), names)
    except InvalidInput as exc:
        raise Rejected("feedback_invalid", str(exc)) from exc


def mark_feedback(msg: JointTrajectory) -> JointTrajectory:
    """`msg` (a control_set) marked as assuming the feedback: FEEDBACK_JOINT appended, with
    position FEEDBACK_VERSION and effort 0 at every point (in place; returned)."""
    msg.joint_names = list(msg.joint_names) + [FEEDBACK_JOINT]
    for p in msg.points:
        p.positions = list(p.positions) + [FEEDBACK_VERSION]
        p.effort = list(p.effort) + [0.0]
    return msg


def unmark_feedback(msg: JointTrajectory) -> tuple[JointTrajectory, bool]:
    """(the control_set without the feedback marker, whether it had one). Rejected
    ('feedback_version') when a marked point's version is not FEEDBACK_VERSION."""
    names = list(msg.joint_names)
    if not names or names[-1] != FEEDBACK_JOINT:
        return msg, False
    out = copy.deepcopy(msg)
    out.joint_names = names[:-1]
    for k, p in enumerate(out.points):
        if len(p.positions) != len(names) or p.positions[-1] != FEEDBACK_VERSION:
            raise Rejected("feedback_version", f"point {k} carries feedback version "
                                               f"{list(p.positions)[-1:] or None}; expected {FEEDBACK_VERSION}")
        p.positions = list(p.positions)[:-1]
        p.effort = list(p.effort)[:-1]
    return out, True
