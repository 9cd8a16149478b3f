"""The nonlinear check of a tube (docs/math.md section 8, paper Figs. 2-3): the model error.

Trajectories of the nonlinear vehicle (`airframe`: the rigid body of Eq. 8, drag, and for the
attitude and acceleration levels the flight controller's inner loop at the physics rate) start on
the boundary of the tube's initial set and fly inputs on the boundary of the sets U_k; at every
sample time we measure how far each position lies outside the linear tube's position set (0 when
inside). The linear tube is a statement about the linear model, so this number is the modelling
error the tube carries. The tube is in the design frame (heading frame H), so the flights are
flown with yaw 0 in H. A tube that carries a disturbance W is flown in it: each flight draws w
on W's boundary every step (an acceleration on the airframe), and with the ancillary feedback
flies u = v + K (x - z), z the nominal linear model's state under the set inputs v and w_hat,
exactly as the controller that flies the tube does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from reach_ca.core.design.directions import maximise_margin, unit_rows
from reach_ca.core.dynamics import airframe
from reach_ca.core.dynamics.levels import bias_index
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation, from_hover_coordinates, rotation_from_euler_zyx
from reach_ca.core.tubes.reach import ReachTube, _psd_sqrt

# The inner loop's rate controller needs a physics step well below its time constants (rate P of
# 20 1/s: 0.05 s); the open-loop torque level keeps the paper's dt / 4.
MAX_PHYSICS_DT = 0.01

__all__ = ["NonlinearCheck", "check_nonlinear", "boundary_trajectories", "airframe_states"]


@dataclass(frozen=True, eq=False)
class NonlinearCheck:
    """times (T,) s; positions (S, T, 3) m of S trajectories; excursion (S, T) m outside the tube
    (0 inside); max_excursion its maximum."""

    times: np.ndarray
    positions: np.ndarray
    excursion: np.ndarray

    @property
    def max_excursion(self) -> float:
        return float(self.excursion.max())


def _sphere(rng, count: int, dim: int) -> np.ndarray:
    return unit_rows(rng.normal(size=(count, dim)))


def airframe_states(vehicle: Vehicle, model, x: np.ndarray, thrust: float | None = None) -> np.ndarray:
    """Airframe states (S, 19) for level states x (S, n) in the design frame (yaw 0).

    torque: the hover coordinates. attitude: position, velocity, roll and pitch (and their rates
    for the second-order inner loop), body rates otherwise zero. acceleration: the attitude and
    thrust whose thrust acceleration is the state's a. The actual thrust starts at `thrust` (N;
    default hover thrust) where the state does not fix it.
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    level = vehicle.input_level
    t0 = vehicle.hover_thrust if thrust is None else float(thrust)
    if level == "torque":
        body = np.stack([from_hover_coordinates(xi).as_vector() for xi in x])
        return np.concatenate([body, np.full((len(x), 1), t0)], 1)
    if level == "attitude":
        rot = rotation_from_euler_zyx(x[:, 6], x[:, 7], np.zeros(len(x)))
        rates = np.zeros((len(x), 3))
        if "phi_rate" in model.state_names:
            rates[:, 0:2] = x[:, 8:10]
        return np.concatenate([x[:, 0:6], rot.reshape(-1, 9), rates, np.full((len(x), 1), t0)], 1)
    f = x[:, 6:9] + np.array([0.0, 0.0, vehicle.g])
    st = airframe.initial_state(vehicle, x[:, 0:3], np.zeros((len(x), 3)))
    z = f / np.linalg.norm(f, axis=1, keepdims=True)
    st[:, 6:15] = airframe._rotation_with_z(z, np.zeros(len(x))).reshape(-1, 9)
    st[:, 3:6] = x[:, 3:6]
    st[:, airframe.STATE_DIM] = vehicle.mass * np.linalg.norm(f, axis=1)
    return st


def boundary_trajectories(vehicle: Vehicle, tube: ReachTube, samples: int = 16, per_step: int = 4,
                          seed: int = 0, wind=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Nonlinear flights from the boundary of tube.initial with inputs on the boundary of each U_k.

    Half the samples hold one boundary direction of the unit ball for the whole flight (these
    reach the extremes of the tube), half draw a new one every step. Positions are sampled
    `per_step` times a step; the physics runs at most MAX_PHYSICS_DT apart for the levels with an
    inner loop. `wind` (3,) m/s blows in the design frame. Returns times (T,) s and positions
    (samples, T, 3) m, T = steps per_step + 1.
    """
    rng = np.random.default_rng(seed)
    ctl = tube.controls
    model = tube.model
    one = bias_index(model)
    dirs = _sphere(rng, samples, model.n)
    if one is not None:
        dirs[:, one] = 0.0  # the constant state has no spread; keep it at exactly 1
    x0 = tube.initial.center + dirs @ _psd_sqrt(tube.initial.shape).T
    # The motor's thrust starts at the first set's nominal thrust (the attitude level's dT); the
    # other levels' states fix it themselves.
    thrust = vehicle.hover_thrust + ctl.centers[0][0] if vehicle.input_level == "attitude" else None
    state = airframe_states(vehicle, model, x0, thrust)
    lfac = _psd_sqrt(ctl.shape)
    held = _sphere(rng, samples, ctl.m)
    half = samples // 2
    h = ctl.dt / per_step
    inner = 1 if vehicle.input_level == "torque" else max(1, int(np.ceil(h / MAX_PHYSICS_DT - 1e-9)))
    times, pos = [0.0], [state[:, 0:3].copy()]
    dist = getattr(tube, "disturbance", None)      # None also for a tube-like value without one
    air = None if dist is None else _DisturbedFlight(vehicle, model, dist, x0, h / inner, rng)
    for k in range(ctl.steps):
        w = held.copy()
        w[half:] = _sphere(rng, samples - half, ctl.m)
        u = ctl.centers[k] + ctl.a[k] * w @ lfac.T
        accel = None if air is None else air.draw(k)
        for j in range(per_step):
            for _ in range(inner):
                cmd = u if air is None else air.command(state, u)
                state = airframe.step(vehicle, state, cmd, h / inner, 0.0, wind, substeps=2, accel=accel)
            times.append(k * ctl.dt + (j + 1) * h)
            pos.append(state[:, 0:3].copy())
    return np.array(times), np.stack(pos, axis=1)


class _DisturbedFlight:
    """The disturbance and the ancillary feedback of `boundary_trajectories`' flights: w drawn on
    the boundary of W each step (half the flights hold one direction, as the inputs do), and with
    the feedback the nominal z (the level's linear model from the flight's start under the set
    input v and w_hat, exact zero-order hold per physics step) and the command v + K (x - z)."""

    def __init__(self, vehicle: Vehicle, model, dist, x0: np.ndarray, h: float, rng):
        self.vehicle, self.model, self.dist, self.rng, self.z = vehicle, model, dist, rng, x0.copy()
        self.held = _sphere(rng, len(x0), dist.E.shape[1])
        n, m, d = model.n, model.m, dist.E.shape[1]
        aug = np.zeros((n + m + d,) * 2)
        aug[:n, :n], aug[:n, n:n + m], aug[:n, n + m:] = model.A, model.B, dist.E
        big = expm(aug * h)
        self.phi, self.gb, self.ge = big[:n, :n], big[:n, n:n + m], big[:n, n + m:]

    def draw(self, k: int) -> np.ndarray:
        """This step's w (S, 3) m/s^2 on the boundary of W (design frame)."""
        w = self.held.copy()
        half = len(w) // 2
        w[half:] = _sphere(self.rng, len(w) - half, w.shape[1])
        return self.dist.center + w @ _psd_sqrt(self.dist.shape).T

    def command(self, state: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The command (S, m) for set inputs v (S, m) at airframe states (S, 19); z moves on."""
        u = v if self.dist.gain is None else v + (level_states(self.vehicle, self.model, state) - self.z) @ self.dist.gain.T
        self.z = self.z @ self.phi.T + v @ self.gb.T + self.dist.center @ self.ge.T
        return u


def level_states(vehicle: Vehicle, model, state: np.ndarray) -> np.ndarray:
    """The level's states (S, n) of airframe states (S, 19) in the design frame (yaw 0): the
    inverse of `airframe_states` (the attitude level's rates as the body rates)."""
    x = np.zeros((len(state), model.n))
    x[:, 0:6] = state[:, 0:6]
    if vehicle.input_level == "acceleration":
        x[:, 6:9] = airframe.thrust_acceleration(vehicle, state)
        return x
    angles = euler_zyx_from_rotation(state[:, 6:15].reshape(-1, 3, 3))
    x[:, 6:8] = angles[:, 0:2]
    rates = 10 if vehicle.input_level == "torque" or "phi_rate" in model.state_names else 8
    x[:, 8:rates] = state[:, 15:15 + rates - 8]
    one = bias_index(model)
    if one is not None:
        x[:, one] = 1.0
    return x


def check_nonlinear(vehicle: Vehicle, tube: ReachTube, samples: int = 16, per_step: int = 4,
                    seed: int = 0, wind=(0.0, 0.0, 0.0)) -> NonlinearCheck:
    """Fly `boundary_trajectories` and measure their excursion outside the tube's position sets."""
    times, pos = boundary_trajectories(vehicle, tube, samples, per_step, seed, wind)
    dt = tube.controls.dt
    exc = np.zeros(pos.shape[:2])
    for j in range(per_step):
        phase = j * dt / per_step
        idx = np.arange(j, len(times), per_step)
        ks = np.rint((times[idx] - phase) / dt).astype(int)
        c, q, w = tube.stacked_sets(phase, ks, tube.model.C)
        s_count, t_count = pos.shape[0], len(idx)
        # distance of x outside R: max over ell of ell'x - rho(ell | R) = -rho(ell | R - x)
        cc = (c[None] - pos[:, idx]).reshape(-1, 3)
        qq = np.broadcast_to(q[None], (s_count,) + q.shape).reshape((-1,) + q.shape[1:])
        ww = np.broadcast_to(w[None], (s_count,) + w.shape).reshape(-1, w.shape[1])
        start = unit_rows(-cc)[None]
        _, f = maximise_margin(cc, qq, ww, start)
        exc[:, idx] = np.maximum(f.reshape(s_count, t_count), 0.0)
    return NonlinearCheck(times, pos, exc)
