"""Core values <-> ROS messages: the one place where message fields become numpy arrays and back.

Incoming odometry is validated first (reach_ca.interface.validation: a ValidOdometry); here it
becomes an EgoEstimate or a Track. The tube (`control_set`, `control_set/shape`) and the commands
(`cmd`) are built and parsed here with the contract of reach_ca.interface.contract; a parse that
fails raises validation.Rejected with its reason. Builders (core values -> messages) raise
`InvalidInput` on bad arguments, since those are programming errors of the caller, not bad data
on a topic.

Conventions (REP-103, REP-105, nav_msgs/Odometry): world frame ENU, z up; `pose` in the world
frame, `twist` in the body; quaternions in core arrays are (w, x, y, z), unit, body to world.
Times: reach_ca.interface.stamps.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, Point, WrenchStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from reach_ca.core.base.checks import as_matrix, as_positive, as_psd, as_vector
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.quadrotor import quat_to_rotation
from reach_ca.core.tubes.tracks import EgoEstimate, Track
from reach_ca.interface.contract import ATTITUDE_JOINTS, LEVEL_JOINTS, TUBE_JOINTS
from reach_ca.interface.stamps import NS as _NS, seconds_to_duration, seconds_to_stamp, stamp_to_seconds
from reach_ca.interface.validation import _SYM_RTOL, Rejected, ValidOdometry, _stamp_ns, rotate_linear_block

__all__ = [
    "odometry_to_ego", "odometry_to_track", "ego_to_odometry", "track_to_odometry",
    "tube_to_joint_trajectory", "shape_to_multiarray", "multiarray_to_shape", "joint_trajectory_to_tube",
    "wrench_to_hover_inputs", "hover_inputs_to_wrench", "command_to_msg", "msg_to_command",
    "diagnostic_status", "outline_markers",
]

_TIME_TOL_NS = 2   # jitter allowed in time_from_start: each k dt is rounded to 1 ns
_ALPHA_TOL = 1e-9  # disagreement allowed between the per-axis alpha_k (alpha is in [0, 1])



def odometry_to_ego(valid: ValidOdometry) -> EgoEstimate:
    """The ego's hover-model estimate x (10,) = (p, v_world, phi, theta, p_rate, q_rate).

    p (m) and v (m/s) in the world frame; phi, theta the ZYX roll and pitch of the quaternion
    (rad); p_rate, q_rate = twist.angular.x, .y (rad/s, body). The hover model holds yaw at zero
    (docs/math.md section 1); the estimate carries the yaw, and each input level maps it into its
    design frame (core.levels.level_state): phi, theta are heading-frame tilts.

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
    return EgoEstimate(valid.stamp, x, cov, float(valid.euler_zyx[2]))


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
                             frame_id: str, joints: tuple = TUBE_JOINTS) -> JointTrajectory:
    """The `control_set` message: header.stamp = start of step 0, joint_names = `joints` (the
    input level's, LEVEL_JOINTS; TUBE_JOINTS for the torque level).

    Point k (0-based): time_from_start = k dt; positions = q_k with thrust absolute when the
    first joint is "thrust" (dF or dT + hover_thrust, N; then torques N m or roll/pitch rad;
    the acceleration level's three m/s^2 as they are); effort = half-widths of the axis-aligned
    box that holds U_k, sqrt(alpha_k diag Mbar); velocities and accelerations empty. With Mbar
    (shape_to_multiarray) the effort gives alpha_k exactly. hover_thrust = m g (N).
    """
    if tube.m != len(joints):
        raise InvalidInput(f"tube_to_joint_trajectory: expected a tube over {joints}, got m = {tube.m}")
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    msg = JointTrajectory()
    msg.header.stamp = seconds_to_stamp(start_stamp)
    msg.header.frame_id = frame_id
    msg.joint_names = list(joints)
    offset = np.array([hover if joints[0] == "thrust" else 0.0, 0.0, 0.0])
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
                             dt: float | None = None, joints: tuple = TUBE_JOINTS) -> tuple[float, ControlTube]:
    """The `control_set` message back to (start_stamp (s), ControlTube in the level's units).

    shape: the `control_set/shape` Float64MultiArray or Mbar as a (3, 3) array. joints: the
    level's joint names (LEVEL_JOINTS), which the message must carry exactly. q_k = positions
    minus (hover_thrust, 0, 0) when the first joint is "thrust"; alpha_k = effort_i^2 / Mbar_ii,
    which must agree over i. dt (s): only needed for a one-point tube; otherwise read from
    time_from_start.
    """
    mbar = multiarray_to_shape(shape) if isinstance(shape, Float64MultiArray) else _checked_shape(shape, 3)
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    if list(msg.joint_names) != list(joints):
        raise Rejected("joint_names", f"joint_names are {list(msg.joint_names)}; expected {list(joints)}")
    if not msg.points:
        raise Rejected("trajectory_empty", "no points; expected one point per step of the tube")
    for k, p in enumerate(msg.points):
        if len(p.positions) != 3 or len(p.effort) != 3:
            raise Rejected("point_size", f"point {k} has {len(p.positions)} positions and {len(p.effort)} efforts; "
                                         f"expected 3 of each ({', '.join(joints)})")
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
    if joints[0] == "thrust":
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




def command_to_msg(level: str, u3, hover_thrust: float, stamp: float, frame_id: str, yaw: float = 0.0):
    """The `cmd` message for the level's inputs u3 (3,) (core units: thrust from hover).

    torque: WrenchStamped (hover_inputs_to_wrench), frame_id the body. attitude: JointState with
    name ATTITUDE_JOINTS and position (thrust N absolute, roll, pitch, yaw rad; ZYX, yaw the one
    the flight controller holds), frame_id the body. acceleration: AccelStamped with accel.linear
    the world-frame setpoint (m/s^2), frame_id the world.
    """
    if level == "torque":
        return hover_inputs_to_wrench(u3, hover_thrust, stamp, frame_id)
    u = as_vector(u3, f"{level} inputs", 3)
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    if level == "attitude":
        msg = JointState(name=list(ATTITUDE_JOINTS), position=[float(u[0] + hover), float(u[1]), float(u[2]),
                                                                   float(yaw)])
    elif level == "acceleration":
        msg = AccelStamped()
        msg.accel.linear.x, msg.accel.linear.y, msg.accel.linear.z = (float(v) for v in u)
    else:
        raise InvalidInput(f"command_to_msg: expected a level in {tuple(LEVEL_JOINTS)}, got {level!r}")
    msg.header.stamp = seconds_to_stamp(stamp)
    msg.header.frame_id = frame_id
    return msg


def msg_to_command(level: str, msg, hover_thrust: float) -> tuple[np.ndarray, float | None]:
    """A `cmd` message back to (u (3,) in core units, the commanded yaw rad or None); Rejected
    with what was wrong (wrong joint names, sizes, non-finite numbers)."""
    if level == "torque":
        return wrench_to_hover_inputs(msg, hover_thrust), None
    hover = as_positive(hover_thrust, "hover_thrust (N)")
    if level == "attitude":
        if list(msg.name) != list(ATTITUDE_JOINTS) or len(msg.position) != len(ATTITUDE_JOINTS):
            raise Rejected("joint_names", f"cmd names {list(msg.name)} with {len(msg.position)} positions; expected "
                                          f"{list(ATTITUDE_JOINTS)} with one position each")
        vals = np.array(msg.position, dtype=float)
        if not np.all(np.isfinite(vals)):
            raise Rejected("non_finite", f"cmd positions {vals.tolist()}; expected finite numbers")
        return np.array([vals[0] - hover, vals[1], vals[2]]), float(vals[3])
    a = msg.accel.linear
    u = np.array([a.x, a.y, a.z], dtype=float)
    if not np.all(np.isfinite(u)):
        raise Rejected("non_finite", f"cmd accel.linear {u.tolist()}; expected finite numbers")
    return u, None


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
