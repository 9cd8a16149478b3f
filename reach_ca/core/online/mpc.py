"""The downstream controller (the paper's step 2): fly toward a goal with every input inside U_k.

A linear MPC on the input level's model (at hover: its tracking, not its safety, depends on
that model, since every input it may fly lies inside the published sets), built once as a DPP program (cvxpy, Clarabel) and re-solved with
new numbers: x_{i+1} = Phi x_i + Gamma u_i over `horizon` steps of the tube's dt, each u_i in the
set U_{k0+i} of the published tube (the exact ellipsoid, in normalised coordinates a second-order
cone), minimising position error to the goal, speed and input effort. Only u_0 is flown; it is
held for `hold` seconds, so when that interval runs into the next step it must also lie in the
next set (the intersection of two ellipsoids, still a cone constraint), else the held input would
leave U_k at the step boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from scipy.linalg import solve_discrete_are

from reach_ca.core.base.checks import as_positive
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.dynamics.levels import bias_index
from reach_ca.core.dynamics.models import LinearModel, discretise
from reach_ca.core.design.program import SOLVER

__all__ = ["MPCSettings", "MPCCommand", "ControlSetMPC"]


@dataclass(frozen=True)
class MPCSettings:
    """horizon: steps of the tube's dt; weights of the stage cost on squared position error
    (1/m^2), velocity (s^2/m^2), tilt (1/rad^2), body rate (s^2/rad^2) and normalised input
    (dimensionless). The terminal cost is the infinite-horizon LQR cost-to-go of the same
    weights (discrete Riccati equation), which makes the short horizon behave like the long one
    wherever the sets do not bind. cruise_speed (m/s): 0 regulates straight to the goal (the
    paper's setting); above 0 the MPC tracks a reference that flies toward the goal at that
    speed (slowing down within 1 s of it), as a waypoint follower does, instead of a pure
    position error whose size would set the speed."""

    horizon: int = 8
    position_weight: float = 1.0
    velocity_weight: float = 4.0
    tilt_weight: float = 10.0
    rate_weight: float = 1.0
    effort_weight: float = 1.0
    cruise_speed: float = 0.0

    def __post_init__(self):
        as_positive(self.cruise_speed, "cruise_speed (m/s)", allow_zero=True)


@dataclass(frozen=True)
class MPCCommand:
    """u (m,) the input to fly (hover-model units: dF N, tau_x, tau_y N m); set_index: the tube
    step whose set holds it (None without a tube); status: 'tracking', 'hover' (no tube) or
    'nominal' (solver failed: the set's centre, which is always inside); message; solve_time s."""

    u: np.ndarray
    set_index: int | None
    status: str
    message: str
    solve_time: float = 0.0


class ControlSetMPC:
    """See the module docstring. `ubar` fixes the normalisation (U_k are homothetic to it)."""

    def __init__(self, model: LinearModel, ubar: Ellipsoid, dt: float, settings: MPCSettings = MPCSettings()):
        as_positive(dt, "dt")
        self._bias = bias_index(model)
        model = _without_bias(model)
        self.model, self.ubar, self.dt, self.settings = model, ubar, float(dt), settings
        phi, gamma = discretise(model, dt)
        n, m, h = model.n, model.m, int(settings.horizon)
        self.L = np.linalg.cholesky(ubar.shape)
        linv = np.linalg.inv(self.L)
        self.x0 = cp.Parameter(n, name="x0")
        self.zc = cp.Parameter((h, m), name="set_centres")          # normalised centres of U_{k0+i}
        self.a = cp.Parameter(h, nonneg=True, name="set_scales")
        self.zc_next = cp.Parameter(m, name="next_centre")
        self.a_next = cp.Parameter(nonneg=True, name="next_scale")
        self.w = cp.Variable((h, m), name="w")                        # normalised inputs
        x = cp.Variable((h + 1, n), name="x")
        u = self.ubar.center + self.w @ self.L.T
        cons = [x[0] == self.x0, x[1:] == x[:-1] @ phi.T + u @ gamma.T,
                cp.norm(self.w - self.zc, 2, axis=1) <= self.a,
                cp.norm(self.w[0] - self.zc_next, 2) <= self.a_next]
        q_diag = self._state_weights(model)
        gl = gamma @ self.L
        p_term = solve_discrete_are(phi, gl, np.diag(q_diag), settings.effort_weight * np.eye(m))
        p_half = np.linalg.cholesky(0.5 * (p_term + p_term.T) + 1e-12 * np.eye(n)).T
        # Error from the reference: positions and velocities of states 0..5, everything else zero.
        self.reference = cp.Parameter((h, n), name="reference")
        err = x[1:] - self.reference
        cost = (cp.sum_squares(err @ np.diag(np.sqrt(q_diag))) + settings.effort_weight * cp.sum_squares(self.w)
                + cp.sum_squares(p_half @ err[h - 1]))
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        assert self.problem.is_dcp(dpp=True)
        self._linv = linv

    def _state_weights(self, model: LinearModel) -> np.ndarray:
        """By state name: positions, velocities, tilts (phi, theta; the acceleration level's
        horizontal a as the tilt g tan(angle) it needs, so tilt_weight / g^2, and az alike) and
        rates (body or Euler)."""
        s = self.settings
        g2 = 9.81**2
        by_name = {"vx": s.velocity_weight, "vy": s.velocity_weight, "vz": s.velocity_weight,
                   "phi": s.tilt_weight, "theta": s.tilt_weight, "p": s.rate_weight, "q": s.rate_weight,
                   "phi_rate": s.rate_weight, "theta_rate": s.rate_weight,
                   "ax": s.tilt_weight / g2, "ay": s.tilt_weight / g2, "az": s.tilt_weight / g2}
        w = np.array([by_name.get(name, 0.0) for name in model.state_names])
        w[list(model.position)] = s.position_weight
        return w

    def _reference(self, x0: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """(h, n): the goal held (cruise_speed 0), or positions and velocities flying toward it at
        the cruise speed, arriving at the goal and stopping there; every other state zero."""
        h, v = self.settings.horizon, self.settings.cruise_speed
        ref = np.zeros((h, self.model.n))
        if v <= 0:
            ref[:, 0:3] = goal
            return ref
        to_goal = goal - x0[0:3]
        dist = float(np.linalg.norm(to_goal))
        speed = min(v, dist / 1.0)
        unit = to_goal / dist if dist > 1e-9 else np.zeros(3)
        t = self.dt * np.arange(1, h + 1)
        along = np.minimum(speed * t, dist)
        ref[:, 0:3] = x0[0:3] + along[:, None] * unit
        ref[:, 3:6] = np.where((along < dist)[:, None], speed * unit, 0.0)
        return ref

    def _normalised(self, tube: ControlTube, k: int) -> tuple[np.ndarray, float]:
        k = int(np.clip(k, 0, tube.steps - 1))
        return self._linv @ (tube.centers[k] - self.ubar.center), float(tube.a[k])

    def command(self, x0: np.ndarray, goal: np.ndarray, tube: ControlTube | None, start: float,
                now: float, hold: float) -> MPCCommand:
        """The input to fly from `now` for `hold` seconds, given the state estimate x0 (n,) and the
        tube published with time origin `start` (s). Beyond the tube's end its last set is used."""
        if tube is None:
            return MPCCommand(np.zeros(self.model.m), None, "hover", "no control-set tube: holding hover thrust, level")
        k0 = tube.index_at(now - start)
        k_end = tube.index_at(now + hold - start - 1e-9)
        h = self.settings.horizon
        zc, a = zip(*(self._normalised(tube, k0 + i) for i in range(h)))
        x0 = np.asarray(x0, dtype=float)
        if self._bias is not None and x0.shape == (self.model.n + 1,):
            x0 = np.delete(x0, self._bias)
        self.x0.value = x0
        self.reference.value = self._reference(x0, np.asarray(goal, dtype=float))
        self.zc.value, self.a.value = np.array(zc), np.array(a)
        nz, na = self._normalised(tube, k_end)
        self.zc_next.value, self.a_next.value = nz, na
        try:
            # The SciPy canonicaliser takes every shape of this problem (the C++ one not all of them).
            self.problem.solve(solver=SOLVER, canon_backend=cp.SCIPY_CANON_BACKEND)
            ok = self.problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self.w.value is not None
            why = self.problem.status
        except cp.error.SolverError as exc:
            ok, why = False, f"solver error: {exc}"
        t = self.problem.solver_stats.solve_time if ok and self.problem.solver_stats else 0.0
        if not ok:
            # The centre of U_k is inside U_k; if the hold runs into the next step and the two
            # sets do not meet, the centre of the later set is the safe choice for most of it.
            k = k_end if k_end != k0 else k0
            return MPCCommand(tube.centers[min(k, tube.steps - 1)].copy(), k, "nominal",
                              f"MPC solve failed ({why}): flying the centre of U_{k}")
        w0 = np.asarray(self.w.value)[0]
        u0 = self.ubar.center + self.L @ w0
        return MPCCommand(u0, k0, "tracking", f"tracking the goal inside U_{k0}", float(t or 0.0))


def _without_bias(model: LinearModel) -> LinearModel:
    """The model without its constant state `one` (the attitude level's trim offset, zero at
    hover): an uncontrollable mode on the unit circle that the Riccati equation cannot take."""
    i = bias_index(model)
    if i is None:
        return model
    keep = [j for j in range(model.n) if j != i]
    return LinearModel(model.A[np.ix_(keep, keep)], model.B[keep], tuple(model.state_names[j] for j in keep),
                       model.input_names, model.position, model.name)
