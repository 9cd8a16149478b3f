"""Input levels: which inputs the avoider designs sets for, and the linear model of each level.

A flight stack takes setpoints at one of three levels (docs/levels.md maps each to PX4, MAVROS and
Crazyswarm2); the method (support functions, the program, verification) is the same for any linear
model, so a level is only data: a `LinearModel`, the frame it is written in, and how an estimate
becomes its state. docs/math.md section 11 derives them.

- ``torque``: the paper's hover model (docs/math.md section 1), unchanged. States
  (px, py, pz, vx, vy, vz, phi, theta, p, q), inputs (dF N from hover thrust, tau_x, tau_y N m).
- ``attitude``: the flight controller closes the attitude loop. States (px, py, pz, vx, vy, vz,
  phi, theta[, phi_rate, theta_rate], one), inputs (dT N from hover thrust m g, phi_c, theta_c rad).
  The inner loop per axis is first order, phi' = (k phi_c - phi) / tau, or second order,
  phi'' = omega_n^2 (k phi_c - phi) - 2 zeta omega_n phi'. Drag v' = ... - D v is in the model, and
  the thrust direction is linearised about the *trim* that holds the current velocity against drag
  (not about hover): the affine part of that linearisation is carried by the constant state `one`
  (one' = 0, one(0) = 1 exactly), so the model stays x' = A x + B u.
- ``acceleration``: world-frame acceleration setpoints. States (px, py, pz, vx, vy, vz, ax, ay, az),
  inputs (ax_c, ay_c, az_c) m/s^2; a' = (a_c - a) / tau_a per axis, v' = a - D v. Exact for linear
  drag: no trim needed.

Frames. ``torque`` and ``attitude`` are designed in the ego's heading frame H: x along the yaw psi
measured at the tube's start, z up. The avoider rotates the ego estimate and every track by
Rz(-psi) before the design (distances do not change), and the published sets need no rotation:
roll and pitch setpoints are heading-relative Euler angles with the yaw held. ``acceleration`` is
yaw-free and designed in the world frame (psi = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.models import HOVER_STATES, LinearModel, Vehicle, quadrotor_hover_model
from reach_ca.core.dynamics.quadrotor import rotation_from_euler_zyx

__all__ = [
    "LEVELS", "Trim", "level_model", "trim", "trim_attitude", "trim_point", "control_bound", "heading_rotation",
    "level_state",
    "input_units", "UNIT_OF_INPUT", "bias_index", "world_tube", "rotate_track", "tilt_of", "envelope_problem",
    "disturbance_input", "design_disturbance",
]

LEVELS = ("torque", "attitude", "acceleration")
ATTITUDE_INPUTS = ("dT", "phi_c", "theta_c")
ACCELERATION_INPUTS = ("ax_c", "ay_c", "az_c")
_UNITS = {
    "torque": ("N (dF from hover thrust)", "N m", "N m"),
    "attitude": ("N (dT from hover thrust)", "rad", "rad"),
    "acceleration": ("m/s^2", "m/s^2", "m/s^2"),
}


# The unit of every input name of every level (tables, figures, JSON).
UNIT_OF_INPUT = {"dF": "N", "tau_x": "N m", "tau_y": "N m", "dT": "N", "phi_c": "rad", "theta_c": "rad",
                 "ax_c": "m/s^2", "ay_c": "m/s^2", "az_c": "m/s^2"}


def input_units(level: str) -> tuple[str, ...]:
    """Units of the level's three inputs, for tables and JSON."""
    return _UNITS[_checked(level)]


def _checked(level: str) -> str:
    if level not in LEVELS:
        raise InvalidInput(f"input_level: expected one of {LEVELS}, got {level!r}")
    return level


@dataclass(frozen=True)
class Trim:
    """The steady flight that holds `velocity` (3,) m/s (heading frame) against drag, no wind:
    thrust (N) and the roll/pitch (rad) whose thrust direction b = R e3 = (cos phi sin theta,
    -sin phi, cos phi cos theta) balances gravity and drag: thrust b = m (g e3 + D v)."""

    velocity: tuple
    thrust: float
    phi: float
    theta: float

    @property
    def tilt(self) -> float:
        """The angle (rad) between the trim thrust direction and the vertical."""
        return float(np.arccos(np.clip(np.cos(self.phi) * np.cos(self.theta), -1.0, 1.0)))


def trim(vehicle: Vehicle, velocity=(0.0, 0.0, 0.0)) -> Trim:
    """The trim of `vehicle` at `velocity` (3,) m/s in the heading frame (see Trim)."""
    v = np.asarray(velocity, dtype=float).reshape(3)
    f = np.array([0.0, 0.0, vehicle.g]) + np.asarray(vehicle.drag) * v
    norm = float(np.linalg.norm(f))
    if f[2] <= 0:
        raise InvalidInput(f"trim: no level-attitude trim at velocity {v.tolist()} m/s (drag exceeds gravity "
                           "in the vertical); expected a climb or descent rate the vehicle can hold")
    b = f / norm
    phi = float(np.arcsin(np.clip(-b[1], -1.0, 1.0)))
    theta = float(np.arctan2(b[0], b[2]))
    return Trim(tuple(float(x) for x in v), vehicle.mass * norm, phi, theta)


def trim_attitude(vehicle: Vehicle, velocity=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(roll, pitch) (2,) rad of steady flight at `velocity` (m/s, the vehicle's heading frame);
    level for the torque level, whose model is the hover linearisation."""
    if vehicle.input_level == "torque":
        return np.zeros(2)
    tr = trim(vehicle, velocity)
    return np.array([tr.phi, tr.theta])


def trim_point(forward_speed: float, resolution: float) -> np.ndarray:
    """The attitude level's operating point (3,) m/s: the speed along the heading rounded to
    `resolution`, no lateral or vertical part (the avoider's trim rule, core.receding)."""
    return np.array([np.round(forward_speed / resolution) * resolution + 0.0, 0.0, 0.0])


def tilt_of(phi, theta):
    """Tilt (rad) of the thrust direction for roll phi and pitch theta (ZYX Euler, rad)."""
    return np.arccos(np.clip(np.cos(phi) * np.cos(theta), -1.0, 1.0))


def bias_index(model: LinearModel) -> int | None:
    """Index of the constant state `one` in `model`, or None when it has none."""
    return model.state_names.index("one") if "one" in model.state_names else None


def level_model(vehicle: Vehicle, trim_velocity=(0.0, 0.0, 0.0)) -> LinearModel:
    """The linear model of `vehicle` at its `input_level` (module docstring).

    trim_velocity (3,) m/s, heading frame: the operating point of the attitude level (ignored by
    the other two, whose models do not depend on it). Cached: equal arguments give the same
    object, so designers built on it share their geometry.
    """
    level = _checked(vehicle.input_level)
    if level == "attitude":
        return _attitude_model(vehicle, tuple(float(x) for x in np.asarray(trim_velocity, dtype=float).reshape(3)))
    if level == "acceleration":
        return _acceleration_model(vehicle)
    return _torque_model(vehicle)


@lru_cache(maxsize=64)
def _torque_model(vehicle: Vehicle) -> LinearModel:
    return quadrotor_hover_model(vehicle.mass, vehicle.inertia, vehicle.g)


@lru_cache(maxsize=256)
def _attitude_model(vehicle: Vehicle, trim_velocity: tuple) -> LinearModel:
    loop = vehicle.inner_loop
    tr = trim(vehicle, trim_velocity)
    second = loop.order == 2
    names = HOVER_STATES[:8] + (("phi_rate", "theta_rate") if second else ()) + ("one",)
    n = len(names)
    one = n - 1
    m, g = vehicle.mass, vehicle.g
    cf, sf, ct, st = np.cos(tr.phi), np.sin(tr.phi), np.cos(tr.theta), np.sin(tr.theta)
    b0 = np.array([cf * st, -sf, cf * ct])
    # d b / d(phi, theta) at the trim: the linear part of the thrust direction.
    jb = np.array([[-sf * st, cf * ct], [-cf, 0.0], [-sf * ct, -cf * st]])
    att0 = np.array([tr.phi, tr.theta])
    a = np.zeros((n, n))
    b = np.zeros((n, 3))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 3:6] = -np.diag(vehicle.drag)
    a[3:6, 6:8] = (tr.thrust / m) * jb
    # Thrust dT is measured from m g; the trim's constant part (zero at hover) rides on `one`.
    a[3:6, one] = g * (b0 - np.array([0.0, 0.0, 1.0])) - (tr.thrust / m) * jb @ att0
    b[3:6, 0] = b0 / m
    k = np.asarray(loop.gain)
    if second:
        wn2 = np.asarray(loop.omega_n) ** 2
        a[6:8, 8:10] = np.eye(2)
        a[8:10, 6:8] = -np.diag(wn2)
        a[8:10, 8:10] = -np.diag(2.0 * np.asarray(loop.zeta) * np.asarray(loop.omega_n))
        b[8:10, 1:3] = np.diag(wn2 * k)
    else:
        tau = np.asarray(loop.tau)
        a[6:8, 6:8] = -np.diag(1.0 / tau)
        b[6:8, 1:3] = np.diag(k / tau)
    return LinearModel(a, b, names, ATTITUDE_INPUTS, (0, 1, 2), f"attitude_order{loop.order}")


@lru_cache(maxsize=64)
def _acceleration_model(vehicle: Vehicle) -> LinearModel:
    tau = np.asarray(vehicle.inner_loop.accel_tau)
    a = np.zeros((9, 9))
    b = np.zeros((9, 3))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 3:6] = -np.diag(vehicle.drag)
    a[3:6, 6:9] = np.eye(3)
    a[6:9, 6:9] = -np.diag(1.0 / tau)
    b[6:9, :] = np.diag(1.0 / tau)
    names = HOVER_STATES[:6] + ("ax", "ay", "az")
    return LinearModel(a, b, names, ACCELERATION_INPUTS, (0, 1, 2), "acceleration")


def control_bound(vehicle: Vehicle, center, semi_axes, trim_velocity=(0.0, 0.0, 0.0)):
    """Ubar = E(c, diag(semi_axes^2)) in the level's input units.

    For the attitude level `center` is an offset from the trim (the setpoints that hold
    `trim_velocity`: thrust - m g and phi_0 / k, theta_0 / k), so the bound is the authority left
    for avoidance around steady flight; the part of the tilt budget drag uses is not in it. The
    largest tilt the bound asks for (trim plus semi-axes) must stay within the vehicle's
    `max_tilt`, and its thrust within [min_thrust, max_thrust]: otherwise InvalidInput names the
    speed and the limit (see `envelope_problem`).
    """
    c = np.asarray(center, dtype=float).reshape(3)
    s = np.asarray(semi_axes, dtype=float).reshape(3)
    if np.any(~np.isfinite(s)) or np.any(s <= 0):
        raise InvalidInput(f"control_bound.semi_axes: expected three numbers > 0 in "
                           f"{input_units(vehicle.input_level)}, got {s.tolist()}")
    if vehicle.input_level == "attitude":
        problem = envelope_problem(vehicle, c, s, trim_velocity)
        if problem:
            raise InvalidInput(problem)
        tr = trim(vehicle, trim_velocity)
        k = np.asarray(vehicle.inner_loop.gain)
        c = c + np.array([tr.thrust - vehicle.hover_thrust, tr.phi / k[0], tr.theta / k[1]])
    return Ellipsoid(c, np.diag(s**2))


def envelope_problem(vehicle: Vehicle, center, semi_axes, trim_velocity=(0.0, 0.0, 0.0)) -> str:
    """Why the attitude-level bound at this trim leaves the vehicle's limits ('' when it does not)."""
    if vehicle.input_level != "attitude":
        return ""
    fc = vehicle.controller
    tr = trim(vehicle, trim_velocity)
    k = np.asarray(vehicle.inner_loop.gain)
    c = np.asarray(center, dtype=float).reshape(3)
    s = np.asarray(semi_axes, dtype=float).reshape(3)
    worst = float(np.hypot(abs(tr.phi) + k[0] * (abs(c[1]) + s[1]), abs(tr.theta) + k[1] * (abs(c[2]) + s[2])))
    speed = float(np.linalg.norm(tr.velocity))
    if worst > fc.max_tilt + 1e-9:
        return (f"control bound at {speed:.1f} m/s: trim tilt {np.degrees(tr.tilt):.1f} deg plus the roll/pitch "
                f"semi-axes reaches {np.degrees(worst):.1f} deg, beyond the vehicle's max_tilt "
                f"{np.degrees(fc.max_tilt):.1f} deg; expected smaller semi-axes or a lower speed")
    hi = tr.thrust + c[0] + s[0]
    lo = tr.thrust + c[0] - s[0]
    if hi > fc.max_thrust + 1e-9 or lo < fc.min_thrust - 1e-9:
        return (f"control bound at {speed:.1f} m/s: thrust {lo:.2f} to {hi:.2f} N leaves the vehicle's "
                f"[{fc.min_thrust:.2f}, {fc.max_thrust:.2f}] N; expected a smaller thrust semi-axis")
    return ""


def heading_rotation(psi: float) -> np.ndarray:
    """Rz(psi) (3, 3): heading frame H to world."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def frame_yaw(vehicle: Vehicle, yaw: float) -> float:
    """The yaw (rad) of the design frame: the vehicle's yaw for torque and attitude, 0 for the
    world-frame acceleration level."""
    return 0.0 if vehicle.input_level == "acceleration" else float(yaw)


def level_state(vehicle: Vehicle, model: LinearModel, hover10, covariance10, yaw: float = 0.0,
                accel_sigma_z: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """The level's state (n,) and covariance (n, n) from an estimate in hover coordinates.

    hover10 (10,) = (p, v world, phi, theta, p_rate, q_rate) and its covariance (10, 10), yaw psi
    (rad). torque and attitude: positions and velocities rotated into the heading frame by
    Rz(-psi); the attitude level's rates are the body rates (heading-frame Euler rates for small
    angles), `one` = 1 with no variance. acceleration (world frame): the thrust acceleration
    a = g b / b_z - g e3 from the attitude (the thrust that holds height; its vertical part is not
    measured by odometry, so az = 0 with standard deviation `accel_sigma_z` m/s^2), its
    horizontal covariance from the attitude's (first order, a_xy ~ g (theta, -phi) rotated).
    """
    x10 = np.asarray(hover10, dtype=float)
    c10 = np.asarray(covariance10, dtype=float)
    level = vehicle.input_level
    psi = frame_yaw(vehicle, yaw)
    rot = heading_rotation(psi).T
    t = np.zeros((model.n, 10))
    t[0:3, 0:3] = rot
    t[3:6, 3:6] = rot
    x = np.zeros(model.n)
    if level == "acceleration":
        b = rotation_from_euler_zyx(x10[6], x10[7], yaw)[:, 2]
        x[0:6] = x10[0:6]
        x[6:9] = vehicle.g * b / b[2] - np.array([0.0, 0.0, vehicle.g])
        # a_xy = g Rz(yaw) (theta, -phi) to first order.
        t[6:8, 6:8] = vehicle.g * heading_rotation(yaw)[:2, :2] @ np.array([[0.0, 1.0], [-1.0, 0.0]])
        cov = t @ c10 @ t.T
        cov[8, 8] += accel_sigma_z**2
        return x, cov
    x[0:6] = np.concatenate([rot @ x10[0:3], rot @ x10[3:6]])
    k = min(model.n, 10) if level == "torque" else (10 if "phi_rate" in model.state_names else 8)
    x[6:k] = x10[6:k]
    t[6:k, 6:k] = np.eye(k - 6)
    cov = t @ c10 @ t.T
    one = bias_index(model)
    if one is not None:
        x[one] = 1.0
    return x, cov


def disturbance_input(model: LinearModel) -> np.ndarray:
    """E (n, 3): where an acceleration disturbance w (m/s^2, design-frame axes) enters the level's
    model, x' = A x + B u + E w. Every level carries the velocities as states 3..5 (v' = ... + w),
    so E is the identity on them and zero elsewhere (docs/math.md, "Disturbances and ancillary
    feedback")."""
    names = model.state_names[3:6]
    if names != ("vx", "vy", "vz"):
        raise InvalidInput(f"disturbance_input: expected the velocities (vx, vy, vz) as states 3..5 of model "
                           f"{model.name!r}, got {names}")
    e = np.zeros((model.n, 3))
    e[3:6, :] = np.eye(3)
    return e


def design_disturbance(disturbance: Disturbance, psi: float) -> Disturbance:
    """W (world axes) seen in the design frame of yaw psi (rad): rotated by Rz(-psi), as tracks
    are (`rotate_track`). psi = 0 returns it as it is."""
    if psi == 0.0:
        return disturbance
    out = disturbance.rotated(heading_rotation(psi).T)
    # A shape the rotation leaves as it is (the usual one: the same bound in x and y) is kept to
    # the bit, so the tube's cached disturbance geometry serves every heading.
    scale = max(float(np.max(np.abs(disturbance.shape))), 1e-300)
    if np.max(np.abs(out.shape - disturbance.shape)) <= 1e-12 * scale:
        out = Disturbance(out.center, disturbance.shape, disturbance.quantile)
    return out


def rotate_track(track, psi: float):
    """The track seen in the heading frame of yaw psi (rad): position, velocity and covariance
    rotated by Rz(-psi). psi = 0 returns the track itself."""
    if psi == 0.0:
        return track
    rot = heading_rotation(psi).T
    t = np.kron(np.eye(2), rot)
    return replace(track, position=rot @ track.position, velocity=rot @ track.velocity,
                   covariance=t @ track.covariance @ t.T)


def world_tube(tube, psi: float):
    """The ReachTube `tube` of the design frame of yaw psi (rad) seen in the world: the similarity
    x_w = T x_H, T = blockdiag(Rz(psi), Rz(psi), I) on (p, v, the rest), applied to the model, the
    initial set and nothing else (the inputs are frame-free), so every support function and set
    of the result is the original's rotated. psi = 0 returns the tube itself."""
    if psi == 0.0:
        return tube

    m = tube.model
    t = np.eye(m.n)
    rot = heading_rotation(psi)
    t[0:3, 0:3] = rot
    t[3:6, 3:6] = rot
    model = LinearModel(t @ m.A @ t.T, t @ m.B, m.state_names, m.input_names, m.position, m.name)
    initial = Ellipsoid(t @ tube.initial.center, t @ tube.initial.shape @ t.T)
    # type(tube): the dynamics layer knows no tubes; any ReachTube-like value is rotated alike,
    # its disturbance term (input map E, W and the feedback gain) by the same similarity.
    dist = getattr(tube, "disturbance", None)
    extra = {} if dist is None else {"disturbance": dist.transformed(t, rot)}
    return type(tube)(model, initial, tube.controls, tube.nodes, **extra)
