"""The nonlinear 12-state quadrotor of the paper's Eq. 8, as pure functions over values.

Frames (docs/math.md section 1): world ENU, z up, gravity -g e3. Position xi (m) and velocity v (m/s)
in the world frame; R (3, 3) rotates body to world; body rates Omega = (p, q, r) (rad/s).
Inputs: total thrust F (N) along body z, body torques tau = (tau_x, tau_y, tau_z) (N m).

    xi' = v,   v' = -g e3 + (F/m) R e3,   R' = R hat(Omega),   Omega' = J^-1 (-Omega x J Omega + tau)

A state as a vector is (18,) = (xi (3), v (3), R row-major (9), Omega (3)); every function on
vectors broadcasts over leading axes (..., 18), so a batch of vehicles integrates in one call.
Euler angles are ZYX (yaw psi, pitch theta, roll phi): R = Rz(psi) Ry(theta) Rx(phi). Quaternions
are (w, x, y, z), unit, body to world. The hover coordinates (10,) = (px, py, pz, vx, vy, vz, phi,
theta, p, q) are the states of `models.quadrotor_hover_model`, whose inputs (dF, tau_x, tau_y) map
to this model's by `hover_inputs`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.base.checks import as_positive
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import Vehicle

__all__ = [
    "QuadrotorState",
    "derivative",
    "integrate",
    "step",
    "to_hover_coordinates",
    "from_hover_coordinates",
    "hover_inputs",
    "quat_to_rotation",
    "rotation_to_quat",
    "euler_zyx_from_rotation",
    "rotation_from_euler_zyx",
]

STATE_DIM = 18


def _array(value, name: str, tail: tuple[int, ...], what: str) -> np.ndarray:
    """A finite float array whose trailing shape is `tail` (leading axes are a batch)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name}: expected {what}, got {value!r}") from exc
    if arr.ndim < len(tail) or arr.shape[arr.ndim - len(tail):] != tail:
        want = ", ".join(map(str, tail))
        raise InvalidInput(f"{name}: expected {what} of shape (..., {want}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name}: expected {what} with finite entries, got non-finite values")
    return arr


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class QuadrotorState:
    """One vehicle: position (3,) m, velocity (3,) m/s (world ENU), rotation (3, 3) body to world,
    omega (3,) body rates (p, q, r) rad/s."""

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray
    omega: np.ndarray

    def __post_init__(self):
        for name, tail in (("position", (3,)), ("velocity", (3,)), ("rotation", (3, 3)), ("omega", (3,))):
            what = "a 3x3 matrix" if len(tail) == 2 else "a 3-vector"
            arr = _array(getattr(self, name), f"QuadrotorState {name}", tail, what)
            if arr.shape != tail:
                raise InvalidInput(f"QuadrotorState {name}: expected shape {tail}, got {arr.shape}")
            object.__setattr__(self, name, _frozen(arr))
        r = self.rotation
        err = float(np.max(np.abs(r.T @ r - np.eye(3))))
        if err > 1e-6 or np.linalg.det(r) <= 0:
            raise InvalidInput("QuadrotorState rotation: expected a rotation matrix (R'R = I, det +1), "
                               f"|R'R - I| is {err:.3g}")

    def as_vector(self) -> np.ndarray:
        """(18,) = (position, velocity, rotation row-major, omega)."""
        return np.concatenate([self.position, self.velocity, self.rotation.reshape(9), self.omega])

    @classmethod
    def from_vector(cls, x) -> "QuadrotorState":
        x = _array(x, "state vector", (STATE_DIM,), "an 18-vector (xi, v, R row-major, Omega)")
        if x.ndim != 1:
            raise InvalidInput(f"state vector: expected shape (18,), got {x.shape}")
        return cls(x[0:3], x[3:6], x[6:15].reshape(3, 3), x[15:18])

    @classmethod
    def hover(cls, position, velocity=(0.0, 0.0, 0.0)) -> "QuadrotorState":
        """Level attitude (R = I, yaw 0), zero body rates; velocity is kept (steady flight)."""
        return cls(position, velocity, np.eye(3), np.zeros(3))


def _hat(w: np.ndarray) -> np.ndarray:
    """hat(w) (..., 3, 3) with hat(w) y = w x y."""
    z = np.zeros_like(w[..., 0])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1),
                     np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def _f(x: np.ndarray, thrust: np.ndarray, torque: np.ndarray, mass: float, g: float,
       j: np.ndarray, jinv: np.ndarray) -> np.ndarray:
    """Eq. 8 on validated arrays: x (..., 18), thrust (...), torque (..., 3)."""
    rot = x[..., 6:15].reshape(x.shape[:-1] + (3, 3))
    w = x[..., 15:18]
    acc = (thrust / mass)[..., None] * rot[..., :, 2]
    acc[..., 2] -= g
    rdot = rot @ _hat(w)
    wdot = (torque - np.cross(w, w @ j.T)) @ jinv.T
    return np.concatenate([x[..., 3:6], acc, rdot.reshape(x.shape[:-1] + (9,)), wdot], axis=-1)


def _inputs(state_vec, thrust, torque):
    x = _array(state_vec, "state vector", (STATE_DIM,), "an 18-vector (xi, v, R row-major, Omega)")
    f = _array(thrust, "thrust", (), "a thrust in N")
    tau = _array(torque, "torque", (3,), "body torques (tau_x, tau_y, tau_z) in N m")
    batch = np.broadcast_shapes(x.shape[:-1], f.shape, tau.shape[:-1])
    return (np.broadcast_to(x, batch + (STATE_DIM,)), np.broadcast_to(f, batch),
            np.broadcast_to(tau, batch + (3,)))


def derivative(state_vec, thrust, torque, vehicle: Vehicle) -> np.ndarray:
    """d/dt of the state vector (..., 18) under thrust F (...) N and body torque (..., 3) N m."""
    x, f, tau = _inputs(state_vec, thrust, torque)
    j = vehicle.inertia
    return _f(x, f, tau, vehicle.mass, vehicle.g, j, np.linalg.inv(j))


def _orthonormalise(x: np.ndarray) -> np.ndarray:
    """Replace R by its polar factor U V' (the nearest rotation in Frobenius norm)."""
    rot = x[..., 6:15].reshape(x.shape[:-1] + (3, 3))
    u, _, vt = np.linalg.svd(rot)
    out = x.copy()
    out[..., 6:15] = (u @ vt).reshape(x.shape[:-1] + (9,))
    return out


def integrate(state_vec, thrust, torque, dt: float, vehicle: Vehicle, substeps: int = 4) -> np.ndarray:
    """State vectors (..., 18) after dt (s) with inputs held constant: `substeps` RK4 steps of
    dt/substeps, R projected back onto SO(3) after each."""
    x, f, tau = _inputs(state_vec, thrust, torque)
    dt = as_positive(dt, "dt")
    substeps = int(substeps)
    if substeps < 1:
        raise InvalidInput(f"substeps: expected an integer >= 1, got {substeps}")
    h = dt / substeps
    j = vehicle.inertia
    args = (f, tau, vehicle.mass, vehicle.g, j, np.linalg.inv(j))
    for _ in range(substeps):
        k1 = _f(x, *args)
        k2 = _f(x + 0.5 * h * k1, *args)
        k3 = _f(x + 0.5 * h * k2, *args)
        k4 = _f(x + h * k3, *args)
        x = _orthonormalise(x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4))
    return x


def step(state: QuadrotorState, thrust: float, torque, dt: float, vehicle: Vehicle,
         substeps: int = 4) -> QuadrotorState:
    """The state after dt (s) with thrust (N) and body torque (3,) (N m) held constant (RK4)."""
    return QuadrotorState.from_vector(integrate(state.as_vector(), thrust, torque, dt, vehicle, substeps))


def rotation_from_euler_zyx(roll, pitch, yaw) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (..., 3, 3), body to world; angles in rad."""
    a = np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (roll, pitch, yaw))), -1)
    a = _array(a, "Euler angles", (3,), "roll, pitch, yaw in rad")
    (cf, ct, cp), (sf, st, sp) = np.moveaxis(np.cos(a), -1, 0), np.moveaxis(np.sin(a), -1, 0)
    return np.stack([np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], -1),
                     np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], -1),
                     np.stack([-st, ct * sf, ct * cf], -1)], -2)


def euler_zyx_from_rotation(rotation) -> np.ndarray:
    """(roll phi, pitch theta, yaw psi) (..., 3) rad with R = Rz(psi) Ry(theta) Rx(phi).

    phi, psi in (-pi, pi], theta in [-pi/2, pi/2]. Yaw is recovered given roll (M. Day's method:
    sin psi = s R02 - c R01, cos psi = c R11 - s R12 with c, s of phi), so the angles reproduce R
    even at gimbal lock (theta = +-pi/2), where only phi -+ psi is defined and the split is arbitrary.
    """
    r = _array(rotation, "rotation", (3, 3), "a 3x3 rotation matrix")
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 0, 0], r[..., 1, 0]))
    c, s = np.cos(roll), np.sin(roll)
    yaw = np.arctan2(s * r[..., 0, 2] - c * r[..., 0, 1], c * r[..., 1, 1] - s * r[..., 1, 2])
    return np.stack([roll, pitch, yaw], -1)


def quat_to_rotation(quat) -> np.ndarray:
    """Quaternion (..., 4) = (w, x, y, z), body to world -> R (..., 3, 3). Normalised first."""
    q = _array(quat, "quaternion", (4,), "a quaternion (w, x, y, z)")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise InvalidInput("quaternion: expected a non-zero quaternion (w, x, y, z), got norm ~ 0")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def rotation_to_quat(rotation) -> np.ndarray:
    """R (..., 3, 3), body to world -> unit quaternion (..., 4) = (w, x, y, z) with w >= 0.

    Shepperd's method: of the four expressions 4 q_k q (k = w, x, y, z), use the one with the
    largest pivot q_k^2, so no division by a small number.
    """
    r = _array(rotation, "rotation", (3, 3), "a 3x3 rotation matrix")
    err = np.max(np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)))
    if err > 1e-6 or np.any(np.linalg.det(r) <= 0):
        raise InvalidInput(f"rotation: expected a rotation matrix (R'R = I, det +1), |R'R - I| is {err:.3g}")
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = np.moveaxis(r.reshape(r.shape[:-2] + (9,)), -1, 0)
    cand = np.stack([
        np.stack([1 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01], -1),
        np.stack([r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20], -1),
        np.stack([r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21], -1),
        np.stack([r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22], -1)], -2)
    pivot = np.argmax(np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22,
                                1 - r00 - r11 + r22], -1), axis=-1)
    q = np.take_along_axis(cand, pivot[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def to_hover_coordinates(state) -> np.ndarray:
    """(..., 10) = (px, py, pz, vx, vy, vz, phi, theta, p, q) of a QuadrotorState or (..., 18).

    Yaw and r are dropped: the hover model holds them at zero.
    """
    x = state.as_vector() if isinstance(state, QuadrotorState) else _array(
        state, "state vector", (STATE_DIM,), "an 18-vector (xi, v, R row-major, Omega)")
    angles = euler_zyx_from_rotation(x[..., 6:15].reshape(x.shape[:-1] + (3, 3)))
    return np.concatenate([x[..., 0:6], angles[..., 0:2], x[..., 15:17]], axis=-1)


def from_hover_coordinates(x10, yaw: float = 0.0, r: float = 0.0) -> QuadrotorState:
    """The state with hover coordinates x10 (10,), yaw psi (rad) and yaw rate r (rad/s)."""
    x = _array(x10, "hover coordinates", (10,), "(px, py, pz, vx, vy, vz, phi, theta, p, q)")
    if x.ndim != 1:
        raise InvalidInput(f"hover coordinates: expected shape (10,), got {x.shape}")
    rot = rotation_from_euler_zyx(x[6], x[7], yaw)
    return QuadrotorState(x[0:3], x[3:6], rot, np.array([x[8], x[9], float(r)]))


def hover_inputs(u3, vehicle: Vehicle) -> tuple[np.ndarray | float, np.ndarray]:
    """Hover-model inputs (..., 3) = (dF N, tau_x N m, tau_y N m) -> (thrust = m g + dF,
    torque (..., 3) = (tau_x, tau_y, 0))."""
    u = _array(u3, "hover inputs", (3,), "(dF, tau_x, tau_y)")
    thrust = vehicle.hover_thrust + u[..., 0]
    torque = np.concatenate([u[..., 1:3], np.zeros(u.shape[:-1] + (1,))], axis=-1)
    return (float(thrust) if u.ndim == 1 else thrust), torque
