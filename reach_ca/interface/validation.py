"""Validation of incoming odometry (ego estimates and tracks): the policy at the boundary.

Everything arriving from the wire is checked here once (finite, frames, stamps, quaternion,
covariance) and rejected with a `Rejected(reason, detail)`; the core behind it then only sees
valid values (reach_ca.interface.convert turns a ValidOdometry into core values). Every rejection
carries a machine-readable reason (REASONS, counted on /diagnostics) and says what was wrong and
what was expected.

Conventions (REP-103, REP-105, nav_msgs/Odometry): world frame ENU, z up; `pose` in
`header.frame_id` (the world), `twist` in `child_frame_id` (the body), so the world velocity is
R(q) v_body. Quaternions in core arrays are (w, x, y, z), unit, body to world. Covariances are
row-major 6x6 over (x, y, z, rot_x, rot_y, rot_z); the rotation block of the pose covariance is
read as the covariance of the ZYX Euler angles (roll, pitch, yaw), robot_localization's
convention; the twist covariance is in the child frame. An all-zero block means "unknown" (the
sensor_msgs convention) and is rejected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from nav_msgs.msg import Odometry

from reach_ca.core.base.checks import as_matrix, as_positive
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation, quat_to_rotation
from reach_ca.interface.stamps import NS as _NS

__all__ = ["REASONS", "ODOMETRY_REASONS", "TUBE_REASONS", "COMMITMENT_REASONS", "Rejected",
           "ValidOdometry", "OdometryValidator", "rotate_linear_block"]

ODOMETRY_REASONS = (
    "non_finite",                    # a NaN or inf in pose, twist or a covariance (or after rotation)
    "quaternion_norm",               # |q| differs from 1 by more than the tolerance
    "covariance_asymmetric",         # C != C' beyond rounding
    "covariance_negative_diagonal",  # a variance < 0
    "covariance_not_psd",            # an eigenvalue < 0 beyond rounding
    "covariance_zero",               # position or linear-velocity block all zero ("unknown")
    "covariance_too_large",          # a standard deviation beyond the configured maximum
    "frame_id",                      # header.frame_id is not the world frame
    "child_frame_id",                # child_frame_id empty or equal to the world frame
    "stamp_invalid",                 # sec < 0 or nanosec >= 1e9
    "stamp_zero",                    # stamp never set
    "no_clock",                      # the receiver's clock reads 0: on sim time, no /clock yet
    "stamp_future",                  # stamp later than now + max_future
    "stamp_backwards",               # older than the last accepted stamp of this child_frame_id
    "stamp_duplicate",               # equal to the last accepted stamp of this child_frame_id
)
TUBE_REASONS = (
    "joint_names",        # not exactly TUBE_JOINTS
    "trajectory_empty",   # no points
    "point_size",         # positions or effort not of length 3
    "time_from_start",    # not 0, dt, 2 dt, ... with dt > 0
    "effort_negative",    # a half-width < 0
    "alpha_mismatch",     # effort_i^2 / Mbar_ii disagree between axes
    "alpha_range",        # alpha_k > 1: the set would leave the physical bound
    "shape_layout",       # Float64MultiArray layout is not m x m row-major
    "feedback_layout",    # control_set/feedback: not the layout of interface.feedback_msg
    "feedback_version",   # the feedback convention's version is not one this reader knows
    "feedback_invalid",   # the feedback's numbers are not a valid convention (shapes, beta in [0, 1))
    "shape_invalid",      # Mbar not symmetric positive definite
)
# The cooperating vehicles' commitment message (reach_ca.interface.commitment_msg).
COMMITMENT_REASONS = (
    "commitment_layout",    # segments missing, unknown, out of order, of the wrong size, or gaps
    "commitment_format",    # the format tag is not commitment_msg.FORMAT
    "commitment_integer",   # sequence, nodes, renewed or C not whole numbers / 0-1 selectors
    "commitment_invalid",   # the core refused the numbers (not PSD, alpha outside [0, 1], ...)
)
REASONS = ODOMETRY_REASONS + TUBE_REASONS + COMMITMENT_REASONS

_SYM_RTOL = 1e-9   # asymmetry allowed, relative to the largest entry (rounding of R S R' etc.)
_PSD_RTOL = 1e-9   # negative eigenvalue allowed, relative to the largest one


class Rejected(InvalidInput):
    """A message that failed validation.

    reason: one of REASONS (short, machine-readable, for counters and diagnostics).
    detail: what was wrong and what was expected, for a human reading a log.
    """

    def __init__(self, reason: str, detail: str):
        if reason not in REASONS:
            raise ValueError(f"Rejected: unknown reason {reason!r}; expected one of {REASONS}")
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def _frozen(arr) -> np.ndarray:
    out = np.array(arr, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class ValidOdometry:
    """An Odometry that passed OdometryValidator.check, as arrays (all finite, read-only).

    stamp (s); frame_id (the world frame); child_frame_id (the body / track id).
    position (3,) m, world. quaternion (4,) (w, x, y, z), normalised, body to world; rotation (3, 3)
    the same as a matrix. velocity_body (3,) m/s in the child frame, as sent; velocity_world (3,)
    = rotation @ velocity_body. angular_velocity (3,) body rates (p, q, r) rad/s.
    pose_covariance (6, 6) world, over (x, y, z, roll, pitch, yaw); twist_covariance (6, 6) as
    sent, in the child frame; twist_covariance_world (6, 6) = T S T' with T = blockdiag(R, I): its
    linear block in the world frame, its angular block still over the body rates. Covariances are
    symmetric and positive semidefinite (projected onto the PSD cone if rounding made them not).
    """

    stamp: float
    frame_id: str
    child_frame_id: str
    position: np.ndarray
    quaternion: np.ndarray
    rotation: np.ndarray
    velocity_body: np.ndarray
    velocity_world: np.ndarray
    angular_velocity: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray
    twist_covariance_world: np.ndarray

    @property
    def euler_zyx(self) -> np.ndarray:
        """(roll, pitch, yaw) rad, R = Rz(yaw) Ry(pitch) Rx(roll)."""
        return euler_zyx_from_rotation(self.rotation)


def rotate_linear_block(cov6, rotation) -> np.ndarray:
    """T C T' with T = blockdiag(R, I3): re-express the linear part of a 6x6 (linear, angular)
    covariance in another frame (R maps the old frame to the new one); the angular part is kept."""
    c = as_matrix(cov6, "covariance", (6, 6))
    r = as_matrix(rotation, "rotation", (3, 3))
    t = np.eye(6)
    t[:3, :3] = r
    out = t @ c @ t.T
    return 0.5 * (out + out.T)


def _vec3(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _first_non_finite(fields: dict) -> str | None:
    for name, arr in fields.items():
        bad = ~np.isfinite(arr)
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            return f"{name}[{k}] = {float(arr.reshape(-1)[k])!r}"
    return None


def _checked_covariance(flat, name: str) -> np.ndarray:
    """A 6x6 covariance from a row-major 36-array: symmetric, variances >= 0, PSD. Returns it
    symmetrised (and projected onto the PSD cone when rounding left a tiny negative eigenvalue)."""
    c = np.asarray(flat, dtype=float).reshape(6, 6)
    with np.errstate(all="ignore"):
        scale = float(np.max(np.abs(c)))
        diff = np.abs(c - c.T)
        asym = float(np.max(diff))
        if not asym <= _SYM_RTOL * scale:
            i, j = np.unravel_index(int(np.argmax(np.where(np.isfinite(diff), diff, np.inf))), (6, 6))
            raise Rejected("covariance_asymmetric",
                           f"{name}: expected a symmetric row-major 6x6 matrix, but entry ({i}, {j}) = "
                           f"{c[i, j]:.6g} and ({j}, {i}) = {c[j, i]:.6g}")
        neg = np.flatnonzero(np.diag(c) < 0)
        if neg.size:
            k = int(neg[0])
            raise Rejected("covariance_negative_diagonal",
                           f"{name}: expected variances >= 0 on the diagonal, but entry ({k}, {k}) = {c[k, k]:.6g}")
        if scale == 0.0:
            return np.zeros((6, 6))
        sym = 0.5 * (c / scale + (c / scale).T)
        w, v = np.linalg.eigh(sym)
        if w[0] < -_PSD_RTOL * max(w[-1], 0.0):
            raise Rejected("covariance_not_psd",
                           f"{name}: expected a positive semidefinite matrix, but its smallest eigenvalue is "
                           f"{w[0] * scale:.6g} (largest {w[-1] * scale:.6g})")
        if w[0] < 0:
            sym = (v * np.maximum(w, 0.0)) @ v.T
            sym = 0.5 * (sym + sym.T)
        return sym * scale


def _check_block(cov: np.ndarray, block: slice, name: str, max_sigma: float | None, units: str) -> None:
    sub = cov[block, block]
    if max_sigma is not None:
        sigma = math.sqrt(float(np.max(np.diag(sub))))
        if sigma > max_sigma:
            raise Rejected("covariance_too_large",
                           f"{name}: largest standard deviation is {sigma:.6g} {units}; expected at most "
                           f"{max_sigma:.6g} {units} (the configured maximum)")


class OdometryValidator:
    """Checks nav_msgs/Odometry at the boundary and remembers the last accepted stamp per source.

    world_frame: the frame header.frame_id must name. max_future (s): how far a stamp may lie
    ahead of `now` (clock skew between machines). max_sigma_pos (m), max_sigma_vel (m/s): the
    largest standard deviation accepted on any axis of the position / linear-velocity blocks.
    quat_tolerance: how far |q| may be from 1 before the message is rejected (within it, q is
    normalised). Optional max_sigma_angle (rad) and max_sigma_rate (rad/s) bound the roll/pitch
    and roll/pitch-rate variances the same way (None: unbounded; a pure intruder tracker may not
    know them; yaw is not bounded: the hover model holds it at zero).

    `counts[reason]` counts rejections per reason (every ODOMETRY_REASONS key present), `accepted`
    the messages that passed. A rejection never changes the stored stamps.
    """

    def __init__(self, world_frame: str, max_future: float, max_sigma_pos: float, max_sigma_vel: float,
                 quat_tolerance: float, *, max_sigma_angle: float | None = None,
                 max_sigma_rate: float | None = None):
        if not isinstance(world_frame, str) or not world_frame:
            raise InvalidInput(f"OdometryValidator world_frame: expected a non-empty frame name, got {world_frame!r}")
        self.world_frame = world_frame
        self.max_future = as_positive(max_future, "OdometryValidator max_future (s)", allow_zero=True)
        self.max_sigma_pos = as_positive(max_sigma_pos, "OdometryValidator max_sigma_pos (m)")
        self.max_sigma_vel = as_positive(max_sigma_vel, "OdometryValidator max_sigma_vel (m/s)")
        self.max_sigma_angle = None if max_sigma_angle is None else as_positive(
            max_sigma_angle, "OdometryValidator max_sigma_angle (rad)")
        self.max_sigma_rate = None if max_sigma_rate is None else as_positive(
            max_sigma_rate, "OdometryValidator max_sigma_rate (rad/s)")
        tol = as_positive(quat_tolerance, "OdometryValidator quat_tolerance", allow_zero=True)
        if tol >= 1.0:
            raise InvalidInput(f"OdometryValidator quat_tolerance: expected a value in [0, 1), got {tol!r}")
        self.quat_tolerance = tol
        self.counts: dict[str, int] = dict.fromkeys(ODOMETRY_REASONS, 0)
        self.accepted = 0
        self._last_ns: dict[str, int] = {}

    @property
    def last_stamps(self) -> dict[str, float]:
        """A copy of the last accepted stamp (s) per child_frame_id."""
        return {k: ns / _NS for k, ns in self._last_ns.items()}

    def last_stamp(self, child_frame_id: str) -> float | None:
        """The last accepted stamp (s) of this source, or None."""
        ns = self._last_ns.get(child_frame_id)
        return None if ns is None else ns / _NS

    def reset(self, child_frame_id: str | None = None) -> None:
        """Forget the last stamp of one source (or of all): after a clock jump or a restart."""
        if child_frame_id is None:
            self._last_ns.clear()
        else:
            self._last_ns.pop(child_frame_id, None)

    def check(self, msg: Odometry, now: float) -> ValidOdometry:
        """The validated message, or Rejected (counted in `counts`). `now`: the clock (s)."""
        now = float(now)
        if not math.isfinite(now):
            raise InvalidInput(f"OdometryValidator.check now: expected a finite time in seconds, got {now!r}")
        try:
            valid, ns = self._validate(msg, now)
        except Rejected as exc:
            self.counts[exc.reason] += 1
            raise
        self._last_ns[valid.child_frame_id] = ns
        self.accepted += 1
        return valid

    def _validate(self, msg: Odometry, now: float) -> tuple[ValidOdometry, int]:
        frame, child = msg.header.frame_id, msg.child_frame_id
        if frame != self.world_frame:
            raise Rejected("frame_id", f"header.frame_id is {frame!r}; expected the world frame {self.world_frame!r} "
                                       "(pose in the world frame, REP-105)")
        if not child or child == frame:
            raise Rejected("child_frame_id", f"child_frame_id is {child!r}; expected the body frame or track id "
                                             f"(non-empty, not {frame!r}), the frame of the twist")
        ns = self._stamp(msg.header.stamp, child)
        pose, twist = msg.pose.pose, msg.twist.twist
        o = pose.orientation
        q = np.array([o.w, o.x, o.y, o.z], dtype=float)
        fields = {
            "pose.position": _vec3(pose.position), "pose.orientation (w, x, y, z)": q,
            "twist.linear": _vec3(twist.linear), "twist.angular": _vec3(twist.angular),
            "pose.covariance": np.asarray(msg.pose.covariance, dtype=float),
            "twist.covariance": np.asarray(msg.twist.covariance, dtype=float),
        }
        bad = _first_non_finite(fields)
        if bad is not None:
            raise Rejected("non_finite", f"{bad}; expected finite numbers everywhere")
        with np.errstate(all="ignore"):
            norm = float(np.linalg.norm(q))
        if not abs(norm - 1.0) <= self.quat_tolerance:
            raise Rejected("quaternion_norm", f"pose.orientation has norm {norm:.6g}; expected a unit quaternion "
                                              f"(|norm - 1| <= {self.quat_tolerance:g})")
        q = q / norm
        p_cov = _checked_covariance(fields["pose.covariance"], "pose.covariance")
        t_cov = _checked_covariance(fields["twist.covariance"], "twist.covariance")
        for cov, name in ((p_cov[:3, :3], "pose.covariance position block"),
                          (t_cov[:3, :3], "twist.covariance linear block")):
            if not np.any(cov):
                raise Rejected("covariance_zero", f"{name} is all zero, which ROS reads as 'unknown'; "
                                                  "expected the estimate's uncertainty")
        _check_block(p_cov, slice(0, 3), "pose.covariance position", self.max_sigma_pos, "m")
        _check_block(t_cov, slice(0, 3), "twist.covariance linear", self.max_sigma_vel, "m/s")
        # Roll, pitch and their rates only: the hover model uses them; yaw (and its rate) is held
        # at zero by the model, and a large yaw variance is how ROS says "yaw unknown".
        _check_block(p_cov, slice(3, 5), "pose.covariance roll/pitch", self.max_sigma_angle, "rad")
        _check_block(t_cov, slice(3, 5), "twist.covariance roll/pitch rate", self.max_sigma_rate, "rad/s")
        rot = quat_to_rotation(q)
        with np.errstate(all="ignore"):
            v_world = rot @ fields["twist.linear"]
            t_world = rotate_linear_block(t_cov, rot)
        if not (np.all(np.isfinite(v_world)) and np.all(np.isfinite(t_world))):
            raise Rejected("non_finite", "twist overflows when rotated to the world frame; expected magnitudes "
                                         "a vehicle can have")
        self._order(ns, now, child)
        valid = ValidOdometry(
            ns / _NS, frame, child, _frozen(fields["pose.position"]), _frozen(q), _frozen(rot),
            _frozen(fields["twist.linear"]), _frozen(v_world), _frozen(fields["twist.angular"]),
            _frozen(p_cov), _frozen(t_cov), _frozen(t_world))
        return valid, ns

    @staticmethod
    def _stamp(stamp, child: str) -> int:
        if stamp.sec < 0 or stamp.nanosec >= _NS:
            raise Rejected("stamp_invalid", f"header.stamp of {child!r} is sec={stamp.sec}, nanosec={stamp.nanosec}; "
                                            "expected sec >= 0 and 0 <= nanosec < 1e9")
        if stamp.sec == 0 and stamp.nanosec == 0:
            raise Rejected("stamp_zero", f"header.stamp of {child!r} is zero (never set); expected the time of "
                                         "validity of the estimate")
        return _stamp_ns(stamp)

    def _order(self, ns: int, now: float, child: str) -> None:
        t = ns / _NS
        if now <= 0.0:
            # A ROS clock at zero has never been set: use_sim_time with no /clock received yet.
            # Saying so beats calling every estimate "in the future".
            raise Rejected("no_clock", f"header.stamp of {child!r} is {t:.9f} s but this node's clock reads 0: "
                                       "it runs on sim time (use_sim_time) and no /clock message has arrived "
                                       "yet; expected the simulator's /clock before the estimates")
        if t - now > self.max_future:
            raise Rejected("stamp_future", f"header.stamp of {child!r} is {t:.9f} s, {t - now:.6g} s ahead of the "
                                           f"clock; expected at most {self.max_future:g} s ahead")
        last = self._last_ns.get(child)
        if last is not None and ns == last:
            raise Rejected("stamp_duplicate", f"header.stamp of {child!r} is {t:.9f} s, the same as the last "
                                              "accepted message; expected a newer stamp")
        if last is not None and ns < last:
            age = (last - ns) / _NS
            raise Rejected("stamp_backwards", f"header.stamp of {child!r} is {t:.9f} s, {age:.6g} s older than "
                                              f"the last accepted {last / _NS:.9f} s; expected a newer stamp")
