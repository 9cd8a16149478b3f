"""Linear models as values: x' = A x + B u, with names and which states are positions.

The hover model is docs/math.md section 1: states x = (px, py, pz, vx, vy, vz, phi, theta, p, q) in
ENU (m, m/s, rad, rad/s), inputs u = (dF, tau_x, tau_y) (N, N m, N m) with dF = F - m g. The
constant-velocity model is the double integrator used to predict intruders: states
(px, py, pz, vx, vy, vz), inputs the accelerations (m/s^2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import expm

from .checks import as_matrix, as_positive, as_psd
from .errors import InvalidInput

__all__ = [
    "LinearModel",
    "Vehicle",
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


@dataclass(frozen=True, eq=False)
class Vehicle:
    """Rigid-body quadrotor parameters: mass (kg), inertia (3, 3) (kg m^2, body frame), g (m/s^2)."""

    mass: float
    inertia: np.ndarray
    g: float = 9.81
    name: str = "quadrotor"

    def __post_init__(self):
        object.__setattr__(self, "mass", as_positive(self.mass, "vehicle mass"))
        object.__setattr__(self, "g", as_positive(self.g, "vehicle g"))
        j = as_psd(self.inertia, "vehicle inertia", 3)
        if np.linalg.eigvalsh(j)[0] <= 0:
            raise InvalidInput("vehicle inertia: expected a positive definite matrix")
        j.setflags(write=False)
        object.__setattr__(self, "inertia", j)

    @property
    def hover_thrust(self) -> float:
        """m g (N): the thrust that holds hover; the hover model's dF is measured from it."""
        return self.mass * self.g

    @classmethod
    def from_dict(cls, data: dict) -> "Vehicle":
        """From the config/vehicle.yaml mapping: mass, inertia (3 numbers = diagonal, or 3x3), g."""
        try:
            inertia = np.asarray(data["inertia"], dtype=float)
            mass = data["mass"]
        except KeyError as exc:
            raise InvalidInput(f"vehicle: missing key {exc.args[0]!r} (expected mass, inertia, optional g)") from exc
        if inertia.shape == (3,):
            inertia = np.diag(inertia)
        return cls(mass=mass, inertia=inertia, g=data.get("g", 9.81), name=str(data.get("name", "quadrotor")))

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
