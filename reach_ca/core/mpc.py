"""The downstream controller (the paper's step 2): fly toward a goal with every input inside U_k.

A linear MPC on the hover model, built once as a DPP program (cvxpy, Clarabel) and re-solved with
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

from .checks import as_positive
from .control_tube import ControlTube
from .ellipsoid import Ellipsoid
from .models import LinearModel, discretise
from .program import SOLVER

__all__ = ["MPCSettings", "MPCCommand", "ControlSetMPC"]


@dataclass(frozen=True)
class MPCSettings:
    """horizon: steps of the tube's dt; weights of the stage cost on squared position error
    (1/m^2), velocity (s^2/m^2), tilt (1/rad^2), body rate (s^2/rad^2) and normalised input
    (dimensionless). The terminal cost is the infinite-horizon LQR cost-to-go of the same
    weights (discrete Riccati equation), which makes the short horizon behave like the long one
    wherever the sets do not bind."""

    horizon: int = 8
    position_weight: float = 1.0
    velocity_weight: float = 4.0
    tilt_weight: float = 10.0
    rate_weight: float = 1.0
    effort_weight: float = 1.0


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
        self.model, self.ubar, self.dt, self.settings = model, ubar, float(dt), settings
        phi, gamma = discretise(model, dt)
        n, m, h = model.n, model.m, int(settings.horizon)
        self.L = np.linalg.cholesky(ubar.shape)
        linv = np.linalg.inv(self.L)
        self.x0 = cp.Parameter(n, name="x0")
        self.goal = cp.Parameter(3, name="goal")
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
        # Error from the goal state (goal position, everything else zero).
        target = cp.hstack([self.goal, np.zeros(n - 3)])
        err = x[1:] - np.ones((h, 1)) @ cp.reshape(target, (1, n), order="C")
        cost = (cp.sum_squares(err @ np.diag(np.sqrt(q_diag))) + settings.effort_weight * cp.sum_squares(self.w)
                + cp.sum_squares(p_half @ err[h - 1]))
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        assert self.problem.is_dcp(dpp=True)
        self._linv = linv

    def _state_weights(self, model: LinearModel) -> np.ndarray:
        s = self.settings
        w = np.zeros(model.n)
        w[list(model.position)] = s.position_weight
        w[3:6] = s.velocity_weight
        w[6:8] = s.tilt_weight
        w[8:] = s.rate_weight
        return w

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
        self.x0.value = np.asarray(x0, dtype=float)
        self.goal.value = np.asarray(goal, dtype=float)
        self.zc.value, self.a.value = np.array(zc), np.array(a)
        nz, na = self._normalised(tube, k_end)
        self.zc_next.value, self.a_next.value = nz, na
        try:
            self.problem.solve(solver=SOLVER)
            ok = self.problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self.w.value is not None
        except cp.error.SolverError:
            ok = False
        t = self.problem.solver_stats.solve_time if ok and self.problem.solver_stats else 0.0
        if not ok:
            # The centre of U_k is inside U_k; if the hold runs into the next step and the two
            # sets do not meet, the centre of the later set is the safe choice for most of it.
            k = k_end if k_end != k0 else k0
            return MPCCommand(tube.centers[min(k, tube.steps - 1)].copy(), k, "nominal",
                              f"MPC solve failed ({self.problem.status}): flying the centre of U_{k}")
        w0 = np.asarray(self.w.value)[0]
        u0 = self.ubar.center + self.L @ w0
        return MPCCommand(u0, k0, "tracking", f"tracking the goal inside U_{k0}", float(t or 0.0))
