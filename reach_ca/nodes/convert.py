"""ROS messages <-> core values: the one place where message fields become numpy arrays.

Everything arriving from the wire is checked here once (finite, frames, stamps, quaternion,
covariance) and rejected with a `Rejected(reason, detail)`; the core behind it then only sees
valid values. Builders (core values -> messages) raise `InvalidInput` on bad arguments, since those
are programming errors of the caller, not bad data on a topic.

Conventions (REP-103, REP-105, nav_msgs/Odometry):
- World frame ENU, z up. `pose` is in `header.frame_id` (the world frame); `twist` is in
  `child_frame_id` (the body), so the world velocity is R(q) v_body and twist.angular are the body
  rates (p, q, r).
- Quaternions in core arrays are (w, x, y, z), unit, body to world (reach_ca.core.quadrotor);
  geometry_msgs/Quaternion stores them as fields x, y, z, w.
- Covariances are row-major 6x6 over (x, y, z, rot_x, rot_y, rot_z). The rotation block of the pose
  covariance is read as the covariance of the ZYX Euler angles (roll, pitch, yaw), the convention
  of robot_localization; the twist covariance is in the child frame.
- An all-zero covariance block means "unknown" (the sensor_msgs convention) and is rejected.
- Times are float seconds on the ROS clock; messages carry them as integer (sec, nanosec), so any
  time that crosses a message is quantised to 1 ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, WrenchStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from reach_ca.core.checks import as_matrix, as_positive, as_psd, as_vector
from reach_ca.core.control_tube import ControlTube
from reach_ca.core.errors import InvalidInput
from reach_ca.core.quadrotor import euler_zyx_from_rotation, quat_to_rotation
from reach_ca.core.tracks import EgoEstimate, Track

__all__ = [
    "REASONS", "ODOMETRY_REASONS", "TUBE_JOINTS", "Rejected",
    "stamp_to_seconds", "seconds_to_stamp", "duration_to_seconds", "seconds_to_duration",
    "ValidOdometry", "OdometryValidator", "odometry_to_ego", "odometry_to_track",
    "ego_to_odometry", "track_to_odometry", "rotate_linear_block",
    "tube_to_joint_trajectory", "shape_to_multiarray", "multiarray_to_shape", "joint_trajectory_to_tube",
    "wrench_to_hover_inputs", "hover_inputs_to_wrench", "diagnostic_status", "outline_markers",
]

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
    "shape_invalid",      # Mbar not symmetric positive definite
)
REASONS = ODOMETRY_REASONS + TUBE_REASONS

TUBE_JOINTS = ("thrust", "torque_x", "torque_y")

_NS = 1_000_000_000
_SYM_RTOL = 1e-9   # asymmetry allowed, relative to the largest entry (rounding of R S R' etc.)
_PSD_RTOL = 1e-9   # negative eigenvalue allowed, relative to the largest one
_TIME_TOL_NS = 2   # jitter allowed in time_from_start: each k dt is rounded to 1 ns
_ALPHA_TOL = 1e-9  # disagreement allowed between the per-axis alpha_k (alpha is in [0, 1])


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


# ---------------------------------------------------------------------------------------- time

def _split_ns(t: float, name: str, allow_negative: bool) -> tuple[int, int]:
    """Float seconds -> (sec, nanosec) with 0 <= nanosec < 1e9, rounded to the nearest ns."""
    t = float(t)
    if not math.isfinite(t) or (t < 0 and not allow_negative):
        bound = "finite" if allow_negative else "finite and >= 0"
        raise InvalidInput(f"{name}: expected a time in seconds, {bound}, got {t!r}")
    sec = math.floor(t)
    nsec = round((t - sec) * _NS)  # t - floor(t) is exact in floating point
    if nsec >= _NS:
        sec, nsec = sec + 1, nsec - _NS
    if not -2**31 <= sec < 2**31:
        raise InvalidInput(f"{name}: {t!r} s does not fit a ROS time (int32 seconds)")
    return int(sec), int(nsec)


def stamp_to_seconds(stamp: Time) -> float:
    """builtin_interfaces/Time -> float seconds (sec + nanosec / 1e9)."""
    return stamp.sec + stamp.nanosec / _NS


def seconds_to_stamp(t: float) -> Time:
    """Float seconds (finite, >= 0) -> builtin_interfaces/Time, rounded to the nearest ns."""
    sec, nsec = _split_ns(t, "stamp", allow_negative=False)
    return Time(sec=sec, nanosec=nsec)


def duration_to_seconds(d: Duration) -> float:
    """builtin_interfaces/Duration -> float seconds."""
    return d.sec + d.nanosec / _NS


def seconds_to_duration(t: float) -> Duration:
    """Float seconds (finite, may be negative) -> builtin_interfaces/Duration, nearest ns."""
    sec, nsec = _split_ns(t, "duration", allow_negative=True)
    return Duration(sec=sec, nanosec=nsec)


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


# ------------------------------------------------------------------------------------ odometry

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


def odometry_to_ego(valid: ValidOdometry) -> EgoEstimate:
    """The ego's hover-model estimate x (10,) = (p, v_world, phi, theta, p_rate, q_rate).

    p (m) and v (m/s) in the world frame; phi, theta the ZYX roll and pitch of the quaternion
    (rad); p_rate, q_rate = twist.angular.x, .y (rad/s, body). The hover model holds yaw at zero
    (docs/math.md section 1): phi, theta are world-axis tilts only when yaw ~ 0; `valid.euler_zyx[2]`
    gives the yaw for the caller to check.

    Covariance (10, 10): from the pose covariance, the position block, the roll/pitch block and
    their cross terms; from the twist covariance rotated to the world (T S T', T = blockdiag(R, I)),
    the velocity block, the (rot_x, rot_y) body-rate block and their cross terms. The blocks
    between pose and twist are zero: Odometry carries no pose-twist correlation. The attitude
    uncertainty's effect on R v_body is not added (the twist covariance is taken as given the
    published attitude).
    """
    x = np.concatenate([valid.position, valid.velocity_world, valid.euler_zyx[:2], valid.angular_velocity[:2]])
    cov = np.zeros((10, 10))
    pose_idx, pose_src = [0, 1, 2, 6, 7], [0, 1, 2, 3, 4]
    twist_idx, twist_src = [3, 4, 5, 8, 9], [0, 1, 2, 3, 4]
    cov[np.ix_(pose_idx, pose_idx)] = valid.pose_covariance[np.ix_(pose_src, pose_src)]
    cov[np.ix_(twist_idx, twist_idx)] = valid.twist_covariance_world[np.ix_(twist_src, twist_src)]
    return EgoEstimate(valid.stamp, x, cov)


def odometry_to_track(valid: ValidOdometry, model: str = "constant_velocity", accel_sigma: float = 0.05,
                      beta: float = 1.0) -> Track:
    """An intruder Track: id = child_frame_id, position and world velocity, covariance (6, 6)
    = blockdiag(pose position block, world-frame twist linear block) (Odometry carries no
    position-velocity correlation). model, accel_sigma (m/s^2), beta: as in Track.
    A tracker that does not estimate attitude should publish the identity quaternion, so that
    its twist (child frame) is the world velocity."""
    cov = np.zeros((6, 6))
    cov[:3, :3] = valid.pose_covariance[:3, :3]
    cov[3:, 3:] = valid.twist_covariance_world[:3, :3]
    return Track(valid.child_frame_id, valid.stamp, valid.position, valid.velocity_world, cov,
                 model=model, accel_sigma=accel_sigma, beta=beta)


def _set_vec3(target, v: np.ndarray) -> None:
    target.x, target.y, target.z = float(v[0]), float(v[1]), float(v[2])


def ego_to_odometry(stamp: float, position, velocity_world, quaternion, body_rates, pose_covariance,
                    twist_covariance, frame_id: str, child_frame_id: str) -> Odometry:
    """An Odometry for a vehicle (used by the simulator).

    stamp (s); position (3,) m and velocity_world (3,) m/s in the world frame `frame_id`;
    quaternion (4,) (w, x, y, z) body to world (normalised here); body_rates (3,) (p, q, r) rad/s.
    pose_covariance (6, 6) in the world frame over (x, y, z, roll, pitch, yaw); twist_covariance
    (6, 6) in the child frame (use rotate_linear_block(C, R.T) to bring a world-frame linear block
    there). The twist written is v_body = R' v_world and the body rates, in `child_frame_id`.
    """
    if not frame_id or not child_frame_id:
        raise InvalidInput(f"ego_to_odometry: expected non-empty frame ids, got {frame_id!r}, {child_frame_id!r}")
    p = as_vector(position, "ego_to_odometry position", 3)
    v = as_vector(velocity_world, "ego_to_odometry velocity_world", 3)
    q = as_vector(quaternion, "ego_to_odometry quaternion (w, x, y, z)", 4)
    w = as_vector(body_rates, "ego_to_odometry body_rates", 3)
    pc = as_psd(pose_covariance, "ego_to_odometry pose_covariance", 6)
    tc = as_psd(twist_covariance, "ego_to_odometry twist_covariance", 6)
    rot = quat_to_rotation(q)  # refuses a zero quaternion
    q = q / np.linalg.norm(q)
    msg = Odometry()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    _set_vec3(msg.pose.pose.position, p)
    o = msg.pose.pose.orientation
    o.w, o.x, o.y, o.z = (float(c) for c in q)
    with np.errstate(all="ignore"):
        v_body = rot.T @ v
    if not np.all(np.isfinite(v_body)):
        raise InvalidInput(f"ego_to_odometry: velocity {v.tolist()} overflows in the body frame; expected a "
                           "vehicle's speed")
    _set_vec3(msg.twist.twist.linear, v_body)
    _set_vec3(msg.twist.twist.angular, w)
    msg.pose.covariance = pc.reshape(36)
    msg.twist.covariance = tc.reshape(36)
    return msg


def track_to_odometry(track: Track, frame_id: str, quaternion=(1.0, 0.0, 0.0, 0.0), body_rates=(0.0, 0.0, 0.0),
                      rotation_covariance=None, rate_covariance=None) -> Odometry:
    """An Odometry for an intruder Track: child_frame_id = track_id, stamp = track.stamp.

    quaternion (w, x, y, z) body to world (identity when attitude is not estimated); body_rates
    (3,) rad/s. The track's velocity covariance (world) is rotated into the child frame
    (R' S R). rotation_covariance, rate_covariance (3, 3): the (roll, pitch, yaw) and body-rate
    blocks, zero when not given (odometry_to_track ignores them). Odometry has no place for
    position-velocity correlation, so a track with a non-zero cross block is refused.
    """
    cov = track.covariance
    if np.max(np.abs(cov[:3, 3:])) > 1e-12 * np.max(np.abs(cov)):
        raise InvalidInput(f"track_to_odometry {track.track_id}: Odometry carries no position-velocity "
                           "correlation; expected a block-diagonal covariance (inflate it if you drop the cross block)")
    rc = np.zeros((3, 3)) if rotation_covariance is None else as_psd(rotation_covariance, "rotation_covariance", 3)
    wc = np.zeros((3, 3)) if rate_covariance is None else as_psd(rate_covariance, "rate_covariance", 3)
    rot = quat_to_rotation(as_vector(quaternion, "track_to_odometry quaternion (w, x, y, z)", 4))
    pose = np.zeros((6, 6))
    pose[:3, :3], pose[3:, 3:] = cov[:3, :3], rc
    twist = np.zeros((6, 6))
    twist[:3, :3], twist[3:, 3:] = cov[3:, 3:], wc
    return ego_to_odometry(track.stamp, track.position, track.velocity, quaternion, body_rates, pose,
                           rotate_linear_block(twist, rot.T), frame_id, track.track_id)


# ---------------------------------------------------------------------------------------- tube

def shape_to_multiarray(shape) -> Float64MultiArray:
    """Mbar (m, m) -> Float64MultiArray, row-major, layout dims [rows (size m, stride m*m),
    cols (size m, stride m)], data_offset 0 (the std_msgs/MultiArrayLayout convention)."""
    mbar = as_psd(shape, "shape_to_multiarray Mbar")
    m = mbar.shape[0]
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="rows", size=m, stride=m * m),
                      MultiArrayDimension(label="cols", size=m, stride=m)]
    msg.layout.data_offset = 0
    msg.data = mbar.reshape(-1)
    return msg


def multiarray_to_shape(msg: Float64MultiArray, m: int = 3) -> np.ndarray:
    """Float64MultiArray (as written by shape_to_multiarray) -> Mbar (m, m), symmetric positive
    definite; Rejected('shape_layout' | 'non_finite' | 'shape_invalid') otherwise."""
    dims = [(d.size, d.stride) for d in msg.layout.dim]
    data = np.asarray(msg.data, dtype=float)
    if dims != [(m, m * m), (m, m)] or msg.layout.data_offset != 0 or data.size != m * m:
        raise Rejected("shape_layout", f"layout (size, stride) {dims}, data_offset {msg.layout.data_offset}, "
                                       f"{data.size} numbers; expected [({m}, {m * m}), ({m}, {m})], 0, {m * m} "
                                       "(row-major m x m)")
    return _checked_shape(data.reshape(m, m), m)


def _checked_shape(value, m: int) -> np.ndarray:
    mbar = np.asarray(value, dtype=float)
    if mbar.shape != (m, m):
        raise Rejected("shape_layout", f"Mbar has shape {mbar.shape}; expected ({m}, {m})")
    if not np.all(np.isfinite(mbar)):
        raise Rejected("non_finite", "Mbar has non-finite entries; expected finite numbers")
    if np.max(np.abs(mbar - mbar.T)) > _SYM_RTOL * np.max(np.abs(mbar)):
        raise Rejected("shape_invalid", "Mbar is not symmetric; expected a symmetric positive definite matrix")
    mbar = 0.5 * (mbar + mbar.T)
    eig = np.linalg.eigvalsh(mbar)
    if not eig[0] > 0:
        raise Rejected("shape_invalid", f"Mbar has smallest eigenvalue {eig[0]:.6g}; expected a positive "
                                        "definite matrix (the physical control bound)")
    return mbar


def tube_to_joint_trajectory(tube: ControlTube, start_stamp: float, hover_thrust: float,
                             frame_id: str) -> JointTrajectory:
    """The `control_set` message: header.stamp = start of step 0, joint_names = TUBE_JOINTS.

    Point k (0-based): time_from_start = k dt; positions = q_k with thrust absolute
    (dF + hover_thrust, N; torques N m); effort = half-widths of the axis-aligned box that holds
    U_k, sqrt(alpha_k diag Mbar); velocities and accelerations empty. With Mbar
    (shape_to_multiarray) the effort gives alpha_k exactly. hover_thrust = m g (N).
    """
    if tube.m != len(TUBE_JOINTS):
        raise InvalidInput(f"tube_to_joint_trajectory: expected a tube over {TUBE_JOINTS}, got m = {tube.m}")
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    msg = JointTrajectory()
    msg.header.stamp = seconds_to_stamp(start_stamp)
    msg.header.frame_id = frame_id
    msg.joint_names = list(TUBE_JOINTS)
    offset = np.array([hover, 0.0, 0.0])
    widths = tube.half_widths()
    for k in range(tube.steps):
        point = JointTrajectoryPoint()
        point.positions = (tube.centers[k] + offset).tolist()
        point.effort = widths[k].tolist()
        point.time_from_start = seconds_to_duration(k * tube.dt)
        msg.points.append(point)
    return msg


def _tube_times(points, dt: float | None) -> float:
    """dt (s) from the points' time_from_start, which must be 0, dt, 2 dt, ... (1 ns rounding)."""
    t = np.array([_stamp_ns(p.time_from_start) for p in points], dtype=float)
    if dt is None:
        if t.size < 2:
            raise Rejected("time_from_start", "a single point does not give the step length; expected at least "
                                              "2 points (or pass dt)")
        dt_ns = t[-1] / (t.size - 1)
    else:
        dt_ns = as_positive(dt, "dt (s)") * _NS
    err = np.abs(t - dt_ns * np.arange(t.size))
    if not dt_ns > 0 or np.max(err) > _TIME_TOL_NS:
        k = int(np.argmax(err))
        raise Rejected("time_from_start", f"point {k} has time_from_start {t[k] / _NS:.9f} s; expected "
                                          f"k dt = {k * dt_ns / _NS:.9f} s (uniform steps from 0, dt > 0)")
    return dt_ns / _NS


def joint_trajectory_to_tube(msg: JointTrajectory, shape, hover_thrust: float,
                             dt: float | None = None) -> tuple[float, ControlTube]:
    """The `control_set` message back to (start_stamp (s), ControlTube in hover-model units).

    shape: the `control_set/shape` Float64MultiArray or Mbar as a (3, 3) array. q_k = positions
    minus (hover_thrust, 0, 0); alpha_k = effort_i^2 / Mbar_ii, which must agree over i.
    dt (s): only needed for a one-point tube; otherwise read from time_from_start.
    """
    mbar = multiarray_to_shape(shape) if isinstance(shape, Float64MultiArray) else _checked_shape(shape, 3)
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    if list(msg.joint_names) != list(TUBE_JOINTS):
        raise Rejected("joint_names", f"joint_names are {list(msg.joint_names)}; expected {list(TUBE_JOINTS)}")
    if not msg.points:
        raise Rejected("trajectory_empty", "no points; expected one point per step of the tube")
    for k, p in enumerate(msg.points):
        if len(p.positions) != 3 or len(p.effort) != 3:
            raise Rejected("point_size", f"point {k} has {len(p.positions)} positions and {len(p.effort)} efforts; "
                                         "expected 3 of each (thrust, torque_x, torque_y)")
    q = np.array([p.positions for p in msg.points], dtype=float)
    e = np.array([p.effort for p in msg.points], dtype=float)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(e))):
        raise Rejected("non_finite", "positions or effort contain non-finite numbers; expected finite numbers")
    if np.any(e < 0):
        k = int(np.argwhere(e < 0)[0, 0])
        raise Rejected("effort_negative", f"point {k} has effort {e[k].tolist()}; expected half-widths >= 0")
    step = _tube_times(msg.points, dt)
    with np.errstate(all="ignore"):
        alphas = e**2 / np.diag(mbar)
        spread = alphas.max(axis=1) - alphas.min(axis=1)
    if not np.all(spread <= _ALPHA_TOL):  # NaN (inf - inf) counts as disagreement
        k = int(np.argmax(~(spread <= _ALPHA_TOL)))
        raise Rejected("alpha_mismatch", f"point {k}: effort^2 / diag(Mbar) = {alphas[k].tolist()}; expected one "
                                         "alpha_k for all three axes (the set is alpha_k Mbar)")
    alpha = alphas.mean(axis=1)
    if np.max(alpha) > 1.0 + _ALPHA_TOL:
        k = int(np.argmax(alpha))
        raise Rejected("alpha_range", f"point {k}: alpha_k = {alpha[k]:.9g}; expected alpha_k in [0, 1] "
                                      "(U_k inside the physical bound)")
    q[:, 0] -= hover
    return stamp_to_seconds(msg.header.stamp), ControlTube(step, q, np.clip(alpha, 0.0, 1.0), mbar)


# -------------------------------------------------------------------------------------- wrench

def wrench_to_hover_inputs(msg: WrenchStamped, hover_thrust: float) -> np.ndarray:
    """`cmd` -> hover-model inputs (3,) = (dF = force.z - hover_thrust (N), torque.x, torque.y (N m)).

    The wrench is in the body frame; force.x, force.y and torque.z are ignored (a quadrotor
    produces thrust along body z only, and the hover model holds yaw)."""
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    u = np.array([msg.wrench.force.z, msg.wrench.torque.x, msg.wrench.torque.y], dtype=float)
    if not np.all(np.isfinite(u)):
        raise Rejected("non_finite", f"wrench (force.z, torque.x, torque.y) = {u.tolist()}; expected finite numbers")
    u[0] -= hover
    return u


def hover_inputs_to_wrench(u3, hover_thrust: float, stamp: float, frame_id: str) -> WrenchStamped:
    """Hover-model inputs (dF, tau_x, tau_y) -> `cmd`: force = (0, 0, dF + hover_thrust) N,
    torque = (tau_x, tau_y, 0) N m, in the body frame `frame_id`, stamped `stamp` (s)."""
    u = as_vector(u3, "hover inputs (dF, tau_x, tau_y)", 3)
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    msg = WrenchStamped()
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.wrench.force.z = float(u[0] + hover)
    msg.wrench.torque.x, msg.wrench.torque.y = float(u[1]), float(u[2])
    return msg


# ---------------------------------------------------------------------------- diagnostics, rviz

def _render(value) -> str:
    """A KeyValue string: floats to 6 significant digits, bools as true/false, sequences in [ ]."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.6g}"
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_render(v) for v in np.asarray(value, dtype=object).reshape(-1)) + "]"
    return str(value)


def diagnostic_status(name: str, hardware_id: str, level, message: str, values: dict) -> DiagnosticStatus:
    """A DiagnosticStatus. level: DiagnosticStatus.OK/WARN/ERROR/STALE (bytes) or 0..3; values: a
    mapping rendered as KeyValue strings (floats to 6 significant digits), in its order."""
    lvl = level[0] if isinstance(level, (bytes, bytearray)) and len(level) == 1 else level
    if not isinstance(lvl, (int, np.integer)) or not 0 <= int(lvl) <= 3:
        raise InvalidInput(f"diagnostic_status level: expected OK, WARN, ERROR or STALE (0..3), got {level!r}")
    return DiagnosticStatus(level=bytes([int(lvl)]), name=str(name), message=str(message),
                            hardware_id=str(hardware_id),
                            values=[KeyValue(key=str(k), value=_render(v)) for k, v in values.items()])


def outline_markers(outlines, frame_id: str, stamp: float, line_width: float = 0.02) -> MarkerArray:
    """A MarkerArray: one DELETEALL (so stale outlines vanish), then one LINE_STRIP per outline.

    outlines: iterable of (ns, id, points (k, 3) in m in `frame_id`, rgba (4,) in [0, 1]).
    line_width (m). Non-finite points are refused (InvalidInput)."""
    width = as_positive(line_width, "line_width (m)")
    header_stamp = seconds_to_stamp(stamp)
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id, clear.header.stamp = frame_id, header_stamp
    out = MarkerArray(markers=[clear])
    for ns, ident, points, rgba in outlines:
        pts = as_matrix(points, f"outline {ns}/{ident} points", (None, 3))
        color = as_vector(rgba, f"outline {ns}/{ident} rgba", 4)
        if np.any(color < 0) or np.any(color > 1):
            raise InvalidInput(f"outline {ns}/{ident} rgba: expected values in [0, 1], got {color.tolist()}")
        m = Marker(ns=str(ns), id=int(ident), type=Marker.LINE_STRIP, action=Marker.ADD)
        m.header.frame_id, m.header.stamp = frame_id, header_stamp
        m.pose.orientation.w = 1.0
        m.scale.x = width
        m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in color)
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in pts]
        out.markers.append(m)
    return out
