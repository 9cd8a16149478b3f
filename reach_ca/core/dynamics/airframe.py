"""The nonlinear vehicle as a flight controller flies it: what the simulator and the model-error
measurement integrate. Nothing of the linear models is used here.

State (..., 19) = the rigid body of `quadrotor` (18: xi, v, R row-major, Omega) plus the actual
thrust T (N), which follows the commanded thrust with the motor lag `thrust_tau`. Forces: thrust
along body z, gravity, and linear drag against the air, -m D (v - wind) (docs/math.md section 11).
Every function broadcasts over leading batch axes, so many vehicles fly in one call.

Commands are at the vehicle's `input_level`:
- ``torque`` (dF N, tau_x, tau_y N m): thrust m g + dF and the torques applied directly, no motor
  lag (the paper's vehicle, unchanged);
- ``attitude`` (dT N, phi_c, theta_c rad): thrust m g + dT, and the attitude setpoint
  R_sp = Rz(psi_hold) Ry(theta_c) Rx(phi_c) tracked by the cascaded controller (FlightController);
- ``acceleration`` (ax, ay, az m/s^2, world): the multirotor position controller's mapping: the
  thrust vector m (a_c + g e3), its tilt limited to max_tilt, gives the thrust and the body z
  axis; with the yaw held this is R_sp, tracked by the same controller.
The controller runs once per `step` call (zero-order hold over dt), as a flight controller's
fixed-rate loop does; call `step` at the physics rate (100 Hz or faster).
"""

from __future__ import annotations

import numpy as np

from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.dynamics.quadrotor import STATE_DIM, _orthonormalise

__all__ = ["AIRFRAME_DIM", "initial_state", "attitude_setpoint", "controller_inputs", "step", "thrust_acceleration"]

AIRFRAME_DIM = STATE_DIM + 1


def _vee(m: np.ndarray) -> np.ndarray:
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], -1)


def initial_state(vehicle: Vehicle, position, velocity, yaw=0.0, wind=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(..., 19): steady flight at `velocity` (m/s, world): the attitude and thrust that hold it
    against gravity and drag (for a vehicle without drag: level, hover thrust), yaw psi (rad)."""
    p = np.asarray(position, dtype=float)
    v = np.asarray(velocity, dtype=float)
    batch = np.broadcast_shapes(p.shape[:-1], v.shape[:-1], np.shape(yaw))
    p, v = np.broadcast_to(p, batch + (3,)), np.broadcast_to(v, batch + (3,))
    f = np.asarray(vehicle.drag) * (v - np.asarray(wind, dtype=float))
    f = f + np.array([0.0, 0.0, vehicle.g])
    rot = _rotation_with_z(f / np.linalg.norm(f, axis=-1, keepdims=True), np.broadcast_to(yaw, batch))
    thrust = vehicle.mass * np.linalg.norm(f, axis=-1)
    return np.concatenate([p, v, rot.reshape(batch + (9,)), np.zeros(batch + (3,)), thrust[..., None]], -1)


def _rotation_with_z(z: np.ndarray, yaw) -> np.ndarray:
    """The rotation whose body z is `z` (..., 3, unit) and whose heading is `yaw` (rad)."""
    yaw = np.asarray(yaw, dtype=float)
    xc = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
    y = np.cross(z, xc)
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], -1)


def _euler_zyx(roll, pitch, yaw) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll) (..., 3, 3) on validated numbers (quadrotor's checked form costs
    more than the controller step it serves)."""
    cf, sf, ct, st, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    r = np.empty(np.shape(cf) + (3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = -st, ct * sf, ct * cf
    return r


def _reorthonormalise(x: np.ndarray) -> np.ndarray:
    """R moved back onto SO(3) by one step of the polar iteration R <- (3 R - R R' R) / 2, which
    converges quadratically from the tiny drift of one RK4 step (far cheaper than an SVD)."""
    rot = x[..., 6:15].reshape(x.shape[:-1] + (3, 3))
    rot = 1.5 * rot - 0.5 * rot @ np.swapaxes(rot, -1, -2) @ rot
    x[..., 6:15] = rot.reshape(x.shape[:-1] + (9,))
    return x


def attitude_setpoint(vehicle: Vehicle, command, yaw_hold) -> tuple[np.ndarray, np.ndarray]:
    """(commanded thrust (...) N, R_sp (..., 3, 3)) for an attitude or acceleration command."""
    u = np.asarray(command, dtype=float)
    fc = vehicle.controller
    if vehicle.input_level == "attitude":
        thrust = vehicle.hover_thrust + u[..., 0]
        return thrust, _euler_zyx(u[..., 1], u[..., 2], np.broadcast_to(yaw_hold, u.shape[:-1]))
    f = u + np.array([0.0, 0.0, vehicle.g])
    # Limit the tilt as a position controller does: keep the vertical part, shorten the horizontal.
    f[..., 2] = np.maximum(f[..., 2], 1e-3 * vehicle.g)
    horiz = np.linalg.norm(f[..., :2], axis=-1)
    limit = f[..., 2] * np.tan(fc.max_tilt)
    scale = np.where(horiz > limit, limit / np.maximum(horiz, 1e-12), 1.0)
    f[..., :2] *= scale[..., None]
    norm = np.linalg.norm(f, axis=-1)
    return vehicle.mass * norm, _rotation_with_z(f / norm[..., None], np.broadcast_to(yaw_hold, u.shape[:-1]))


def controller_inputs(vehicle: Vehicle, state, command, yaw_hold=0.0) -> tuple[np.ndarray, np.ndarray]:
    """(commanded thrust (...) N, torque (..., 3) N m) the flight controller applies now."""
    x = np.asarray(state, dtype=float)
    u = np.asarray(command, dtype=float)
    fc = vehicle.controller
    if vehicle.input_level == "torque":
        torque = np.concatenate([u[..., 1:3], np.zeros(u.shape[:-1] + (1,))], -1)
        return vehicle.hover_thrust + u[..., 0], torque
    thrust, r_sp = attitude_setpoint(vehicle, u, yaw_hold)
    rot = x[..., 6:15].reshape(x.shape[:-1] + (3, 3))
    w = x[..., 15:18]
    err = 0.5 * _vee(np.swapaxes(r_sp, -1, -2) @ rot - np.swapaxes(rot, -1, -2) @ r_sp)
    rate_sp = -np.asarray(fc.attitude_p) * err
    j = vehicle.inertia
    torque = (np.asarray(fc.rate_p) * (rate_sp - w)) @ j.T + _cross(w, w @ j.T)
    lim = np.asarray(fc.max_torque)
    return np.clip(thrust, fc.min_thrust, fc.max_thrust), np.clip(torque, -lim, lim)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis, written out: np.cross's axis handling costs more than the
    arithmetic for the one or few vehicles a step integrates."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _derivative(x, thrust_cmd, torque, vehicle: Vehicle, jinv, wind, lag: float, accel=None) -> np.ndarray:
    """d/dt of the airframe state (..., 19): Eq. 8 with linear drag and the motor lag."""
    out = np.empty(x.shape)
    rot = x[..., 6:15].reshape(x.shape[:-1] + (3, 3))
    w = x[..., 15:18]
    out[..., 0:3] = x[..., 3:6]
    out[..., 3:6] = (x[..., STATE_DIM] / vehicle.mass)[..., None] * rot[..., :, 2]
    out[..., 5] -= vehicle.g
    out[..., 3:6] -= np.asarray(vehicle.drag) * (x[..., 3:6] - wind)
    if accel is not None:
        out[..., 3:6] += accel
    # R' = R hat(w): column j of R hat(w) is R (e_j x w)... written as the three cross products.
    rdot = np.empty(rot.shape)
    rdot[..., :, 0] = w[..., 2:3] * rot[..., :, 1] - w[..., 1:2] * rot[..., :, 2]
    rdot[..., :, 1] = w[..., 0:1] * rot[..., :, 2] - w[..., 2:3] * rot[..., :, 0]
    rdot[..., :, 2] = w[..., 1:2] * rot[..., :, 0] - w[..., 0:1] * rot[..., :, 1]
    out[..., 6:15] = rdot.reshape(x.shape[:-1] + (9,))
    out[..., 15:18] = (torque - _cross(w, w @ vehicle.inertia.T)) @ jinv.T
    out[..., STATE_DIM] = (thrust_cmd - x[..., STATE_DIM]) / lag if lag > 0 else 0.0
    return out


def step(vehicle: Vehicle, state, command, dt: float, yaw_hold=0.0, wind=(0.0, 0.0, 0.0),
         substeps: int = 2, accel=None) -> np.ndarray:
    """State (..., 19) after dt (s): the controller's inputs computed once from `state` and held,
    then RK4 in `substeps`, R projected back onto SO(3). Without a motor lag (or at the torque
    level) the thrust state jumps to the commanded thrust at once. accel (..., 3) m/s^2: an
    acceleration disturbance added to v' (world axes; None: none), what the model's E w is."""
    x = np.array(state, dtype=float)
    thrust_cmd, torque = controller_inputs(vehicle, x, command, yaw_hold)
    lag = 0.0 if vehicle.input_level == "torque" else vehicle.controller.thrust_tau
    if lag == 0.0:
        x[..., STATE_DIM] = thrust_cmd
    jinv = np.linalg.inv(vehicle.inertia)
    wind = np.asarray(wind, dtype=float)
    h = dt / substeps
    args = (thrust_cmd, torque, vehicle, jinv, wind, lag, None if accel is None else np.asarray(accel, dtype=float))
    for _ in range(substeps):
        k1 = _derivative(x, *args)
        k2 = _derivative(x + 0.5 * h * k1, *args)
        k3 = _derivative(x + 0.5 * h * k2, *args)
        k4 = _derivative(x + h * k3, *args)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if lag == 0.0 and vehicle.input_level == "torque":
            x[..., :STATE_DIM] = _orthonormalise(x[..., :STATE_DIM])    # the paper's vehicle, as before
        else:
            x = _reorthonormalise(x)
    return x


def thrust_acceleration(vehicle: Vehicle, state) -> np.ndarray:
    """(..., 3) m/s^2: (T/m) R e3 - g e3, the acceleration the acceleration level's state `a` is."""
    x = np.asarray(state, dtype=float)
    rot = x[..., 6:15].reshape(x.shape[:-1] + (3, 3))
    return (x[..., STATE_DIM] / vehicle.mass)[..., None] * rot[..., :, 2] - np.array([0.0, 0.0, vehicle.g])

