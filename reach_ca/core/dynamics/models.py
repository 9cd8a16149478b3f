"""Linear models as values: x' = A x + B u, with names and which states are positions.

The hover model is docs/math.md section 1: states x = (px, py, pz, vx, vy, vz, phi, theta, p, q) in
ENU (m, m/s, rad, rad/s), inputs u = (dF, tau_x, tau_y) (N, N m, N m) with dF = F - m g. The
constant-velocity model is the double integrator used to predict intruders: states
(px, py, pz, vx, vy, vz), inputs the accelerations (m/s^2).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.base.checks import as_matrix, as_positive, as_psd, check_keys, mapping_for
from reach_ca.core.base.errors import InvalidInput

__all__ = [
    "LinearModel",
    "Vehicle",
    "InnerLoop",
    "FlightController",
    "INPUT_LEVELS",
    "quadrotor_hover_model",
    "constant_velocity_model",
    "discretise",
    "HOVER_STATES",
    "HOVER_INPUTS",
]

HOVER_STATES = ("px", "py", "pz", "vx", "vy", "vz", "phi", "theta", "p", "q")
HOVER_INPUTS = ("dF", "tau_x", "tau_y")
CV_STATES = ("px", "py", "pz", "vx", "vy", "vz")
CV_INPUTS = ("ax", "ay", "az")


@dataclass(frozen=True, eq=False)
class LinearModel:
    """x' = A x + B u.  A (n, n), B (n, m); `position` lists the indices of (px, py, pz) in x."""

    A: np.ndarray
    B: np.ndarray
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    position: tuple[int, ...] = (0, 1, 2)
    name: str = "linear"

    def __post_init__(self):
        a = as_matrix(self.A, "LinearModel A")
        if a.shape[0] != a.shape[1]:
            raise InvalidInput(f"LinearModel A: expected a square matrix, got shape {a.shape}")
        b = as_matrix(self.B, "LinearModel B", (a.shape[0], None))
        for arr in (a, b):
            arr.setflags(write=False)
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "B", b)
        n, m = b.shape
        if not self.state_names:
            object.__setattr__(self, "state_names", tuple(f"x{i}" for i in range(n)))
        if not self.input_names:
            object.__setattr__(self, "input_names", tuple(f"u{i}" for i in range(m)))
        if len(self.state_names) != n or len(self.input_names) != m:
            raise InvalidInput(f"LinearModel: {n} states and {m} inputs but names {self.state_names}, {self.input_names}")
        if any(not 0 <= i < n for i in self.position):
            raise InvalidInput(f"LinearModel position: indices {self.position} outside 0..{n - 1}")

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def C(self) -> np.ndarray:
        """The (len(position), n) matrix that picks the position states."""
        c = np.zeros((len(self.position), self.n))
        c[np.arange(len(self.position)), list(self.position)] = 1.0
        return c

    def transition(self, t) -> np.ndarray:
        """Phi(t) = expm(A t) for a scalar t (n, n) or an array of times (..., n, n)."""
        ts = np.asarray(t, dtype=float)
        out = np.stack([expm(self.A * ti) for ti in ts.reshape(-1)])
        return out.reshape(ts.shape + (self.n, self.n))

    def input_gain(self, t) -> np.ndarray:
        """G(t) = integral_0^t expm(A s) B ds for scalar t (n, m) or an array of times (..., n, m).

        Van Loan: expm([[A, B], [0, 0]] t) = [[Phi(t), G(t)], [0, I]].
        """
        ts = np.asarray(t, dtype=float)
        n, m = self.n, self.m
        aug = np.zeros((n + m, n + m))
        aug[:n, :n] = self.A
        aug[:n, n:] = self.B
        out = np.stack([expm(aug * ti)[:n, n:] for ti in ts.reshape(-1)])
        return out.reshape(ts.shape + (n, m))


def discretise(model: LinearModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: x+ = Phi x + Gamma u over a step dt (s)."""
    dt = as_positive(dt, "dt")
    return model.transition(dt), model.input_gain(dt)


INPUT_LEVELS = ("torque", "attitude", "acceleration")


def _pair(value, name: str, positive: bool = True) -> tuple:
    """A per-axis (roll, pitch) pair from one number or two."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.shape == (1,):
        arr = np.repeat(arr, 2)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise InvalidInput(f"{name}: expected one number or two (roll, pitch) > 0, got {value!r}")
    return tuple(float(x) for x in arr)


def _triple(value, name: str, allow_zero: bool = False) -> tuple:
    """A per-axis (x, y, z) triple from one number or three."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.shape == (1,):
        arr = np.repeat(arr, 3)
    low_ok = np.all(arr >= 0) if allow_zero else np.all(arr > 0)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or not low_ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidInput(f"{name}: expected one number or three (x, y, z) {bound}, got {value!r}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class InnerLoop:
    """How the flight controller's attitude loop responds, as the attitude and acceleration
    levels' linear models see it (docs/math.md section 11).

    order: 1 (phi' = (k phi_c - phi) / tau) or 2 (phi'' = omega_n^2 (k phi_c - phi) -
    2 zeta omega_n phi'). tau (s), gain k (-), omega_n (rad/s), zeta (-): (roll, pitch) pairs.
    accel_tau (s): (x, y, z) time constants of the acceleration level's a' = (a_c - a) / tau_a.
    The defaults are those of the simulated vehicle's flight controller (`FlightController`
    defaults: attitude P 4.5 1/s, rate P 20 1/s, so omega_n = sqrt(90), zeta = 20 / (2 omega_n)
    exactly, and a first-order fit of its step response); a real vehicle's identified values go
    in its vehicle file.
    """

    order: int = 1
    tau: tuple = (0.23, 0.23)
    gain: tuple = (1.0, 1.0)
    omega_n: tuple = (9.486833, 9.486833)
    zeta: tuple = (1.0540926, 1.0540926)
    accel_tau: tuple = (0.22, 0.22, 0.05)

    def __post_init__(self):
        if self.order not in (1, 2):
            raise InvalidInput(f"inner_loop.order: expected 1 or 2, got {self.order!r}")
        for name in ("tau", "gain", "omega_n", "zeta"):
            object.__setattr__(self, name, _pair(getattr(self, name), f"inner_loop.{name}"))
        object.__setattr__(self, "accel_tau", _triple(self.accel_tau, "inner_loop.accel_tau"))

    @classmethod
    def from_dict(cls, data: dict | None) -> "InnerLoop":
        data = mapping_for(cls, data, "vehicle.inner_loop")
        if "order" in data:
            data["order"] = int(data["order"])
        return cls(**data)


@dataclass(frozen=True)
class FlightController:
    """The simulated flight controller and the vehicle's real limits (the sim's, not the model's).

    Cascaded attitude control at the physics rate, as PX4 and Betaflight do it: attitude P
    (attitude_p (3,) 1/s on roll, pitch, yaw) gives body-rate setpoints, rate P (rate_p (3,) 1/s)
    gives torques J rate_p (rate_sp - omega) + omega x J omega, saturated at max_torque (3,) N m.
    Thrust in [min_thrust, max_thrust] N with a first-order motor lag thrust_tau (s). max_tilt
    (rad): the tilt the acceleration level's attitude mapping and the attitude bound may ask for.
    """

    attitude_p: tuple = (4.5, 4.5, 2.0)
    rate_p: tuple = (20.0, 20.0, 10.0)
    max_torque: tuple = (0.15, 0.15, 0.03)
    max_thrust: float = 12.0
    min_thrust: float = 0.5
    thrust_tau: float = 0.03
    max_tilt: float = 0.6109

    def __post_init__(self):
        for name in ("attitude_p", "rate_p", "max_torque"):
            object.__setattr__(self, name, _triple(getattr(self, name), f"flight_controller.{name}"))
        for name in ("max_thrust", "min_thrust", "max_tilt"):
            object.__setattr__(self, name, as_positive(getattr(self, name), f"flight_controller.{name}"))
        object.__setattr__(self, "thrust_tau", as_positive(self.thrust_tau, "flight_controller.thrust_tau", True))
        if self.min_thrust >= self.max_thrust:
            raise InvalidInput(f"flight_controller: min_thrust {self.min_thrust} N must be below max_thrust "
                               f"{self.max_thrust} N")
        if self.max_tilt >= np.pi / 2:
            raise InvalidInput(f"flight_controller.max_tilt: expected an angle below pi/2 rad, got {self.max_tilt}")

    @classmethod
    def from_dict(cls, data: dict | None) -> "FlightController":
        data = mapping_for(cls, data, "vehicle.flight_controller", ("max_tilt_deg",))
        if "max_tilt_deg" in data:
            data["max_tilt"] = np.radians(float(data.pop("max_tilt_deg")))
        return cls(**data)


@dataclass(frozen=True, eq=False)
class Vehicle:
    """A quadrotor as data: rigid body (mass kg, inertia (3, 3) kg m^2 body frame, g m/s^2), the
    input level the avoider designs for (INPUT_LEVELS), linear drag (3,) 1/s (world axes x, y, z:
    v' = ... - D (v - wind)), the attitude response the linear models use (InnerLoop) and the
    simulated flight controller with the vehicle's real limits (FlightController), and the
    acceleration its model does not explain (Disturbance, world axes; none by default).

    Compared by identity (eq=False): models and designers built on one Vehicle are cached on it.
    """

    mass: float
    inertia: np.ndarray
    g: float = 9.81
    name: str = "quadrotor"
    input_level: str = "torque"
    drag: tuple = (0.0, 0.0, 0.0)
    inner_loop: InnerLoop = field(default_factory=InnerLoop)
    controller: FlightController = field(default_factory=FlightController)
    disturbance: Disturbance = field(default_factory=Disturbance.none)

    def __post_init__(self):
        object.__setattr__(self, "mass", as_positive(self.mass, "vehicle mass"))
        object.__setattr__(self, "g", as_positive(self.g, "vehicle g"))
        j = as_psd(self.inertia, "vehicle inertia", 3)
        if np.linalg.eigvalsh(j)[0] <= 0:
            raise InvalidInput("vehicle inertia: expected a positive definite matrix")
        j.setflags(write=False)
        object.__setattr__(self, "inertia", j)
        if self.input_level not in INPUT_LEVELS:
            raise InvalidInput(f"vehicle input_level: expected one of {INPUT_LEVELS}, got {self.input_level!r}")
        object.__setattr__(self, "drag", _triple(self.drag, "vehicle drag (1/s)", allow_zero=True))
        if not isinstance(self.disturbance, Disturbance):
            raise InvalidInput(f"vehicle disturbance: expected a Disturbance, got {type(self.disturbance).__name__}")

    @property
    def hover_thrust(self) -> float:
        """m g (N): the thrust that holds hover; dF and dT are measured from it."""
        return self.mass * self.g

    @classmethod
    def from_dict(cls, data: dict) -> "Vehicle":
        """From a vehicle file mapping: mass, inertia (3 numbers = diagonal, or 3x3), optional g,
        name, input_level, drag, inner_loop {...}, flight_controller {...}, disturbance {...}
        (docs/scenarios.md; the last in core.dynamics.disturbance)."""
        if not isinstance(data, dict):
            raise InvalidInput(f"vehicle: expected a mapping, got {type(data).__name__}")
        known = {"name", "mass", "inertia", "g", "input_level", "drag", "inner_loop", "flight_controller",
                 "disturbance"}
        check_keys(data, known, "vehicle")
        try:
            inertia = np.asarray(data["inertia"], dtype=float)
            mass = data["mass"]
        except KeyError as exc:
            raise InvalidInput(f"vehicle: missing key {exc.args[0]!r} (expected mass, inertia, optional g)") from exc
        if inertia.shape == (3,):
            inertia = np.diag(inertia)
        return cls(mass=mass, inertia=inertia, g=data.get("g", 9.81), name=str(data.get("name", "quadrotor")),
                   input_level=str(data.get("input_level", "torque")), drag=data.get("drag", 0.0),
                   inner_loop=InnerLoop.from_dict(data.get("inner_loop")),
                   controller=FlightController.from_dict(data.get("flight_controller")),
                   disturbance=Disturbance.from_dict(data.get("disturbance")))

    def hover_model(self) -> LinearModel:
        return quadrotor_hover_model(self.mass, self.inertia, self.g)


def quadrotor_hover_model(mass: float, inertia, g: float = 9.81) -> LinearModel:
    """The paper's 10-state hover linearisation (yaw held at zero), docs/math.md section 1.

    vx' = g theta, vy' = -g phi (R e3 ~ (theta, -phi, 1) for small ZYX angles), vz' = dF/m,
    phi' = p, theta' = q, p' = tau_x/Jxx, q' = tau_y/Jyy. `inertia` is (3, 3) or its diagonal (3,).
    """
    mass = as_positive(mass, "mass")
    j = np.asarray(inertia, dtype=float)
    j = as_psd(np.diag(j) if j.shape == (3,) else j, "inertia", 3)
    if np.linalg.eigvalsh(j)[0] <= 0:
        raise InvalidInput(f"inertia: expected a positive definite matrix, got eigenvalues {np.linalg.eigvalsh(j).tolist()}")
    jinv = np.linalg.inv(j)
    a = np.zeros((10, 10))
    a[0:3, 3:6] = np.eye(3)
    a[3, 7] = g
    a[4, 6] = -g
    a[6, 8] = 1.0
    a[7, 9] = 1.0
    b = np.zeros((10, 3))
    b[5, 0] = 1.0 / mass
    # Rows of J^-1 for the roll and pitch rates, columns for tau_x and tau_y (I_{2x3} J^-1).
    b[8:10, 1:3] = jinv[0:2, 0:2]
    return LinearModel(a, b, HOVER_STATES, HOVER_INPUTS, (0, 1, 2), "quadrotor_hover")


@lru_cache(maxsize=None)
def constant_velocity_model(dim: int = 3) -> LinearModel:
    """Double integrator p' = v, v' = a in `dim` dimensions (states p then v, inputs a)."""
    a = np.zeros((2 * dim, 2 * dim))
    a[:dim, dim:] = np.eye(dim)
    b = np.zeros((2 * dim, dim))
    b[dim:, :] = np.eye(dim)
    names = CV_STATES if dim == 3 else tuple(f"p{i}" for i in range(dim)) + tuple(f"v{i}" for i in range(dim))
    inputs = CV_INPUTS if dim == 3 else tuple(f"a{i}" for i in range(dim))
    return LinearModel(a, b, names, inputs, tuple(range(dim)), "constant_velocity")
