"""The downstream controller (the paper's step 2): fly toward a goal with every input inside U_k.

A linear MPC on the input level's model (at hover: its tracking, not its safety, depends on that
model, since every input it may fly lies inside the published sets), built once and re-solved
with new numbers (`CondensedMPCProblem`: the states eliminated, a dense quadratic in the inputs
under one second-order cone per set, handed to Clarabel directly; the data update is a vector
product, so a command costs the solve and little else): x_{i+1} = Phi x_i + Gamma u_i over `horizon` steps
of the tube's dt, each u_i in the set U_{k0+i} of the published tube (the exact ellipsoid, in
normalised coordinates a second-order cone), minimising position error to the goal, speed and input
effort. Only u_0 is flown; it is held for `hold` seconds, so when that interval runs into the next
step it must also lie in the next set (the intersection of two ellipsoids, still a cone constraint),
else the held input would leave U_k at the step boundary.

Whatever the solver returns, the input flown is inside those sets: in the normalised coordinates
w = L^-1 (u - c) (Mbar = L L^T, c the centre of Ubar) every U_k = E(q_k, alpha_k Mbar) is the
ball of radius a_k = sqrt(alpha_k) about L^-1 (q_k - c), so the check and the projection are
exact (`project_onto_balls`, closed form, nearest in that metric). `MPCCommand.source` says which
happened: 'solved' (the solver's input, inside to INSIDE_TOLERANCE, left as it gave it),
'projected' (outside, e.g. a status OPTIMAL_INACCURATE: moved to the nearest point of the sets),
'fallback' (no usable solution: the point of the sets nearest the later set's centre), 'none'
(no tube: nothing to be inside). A tube that assumes the ancillary feedback (docs/math.md section
15) is flown with core.online.ancillary on top: the set input chosen here plus K (x - z), inside
Ubar by the tightening; 'feedback_clipped' says the correction had to be scaled back to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.linalg import solve_discrete_are

from reach_ca.core.base.checks import as_positive
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.dynamics.levels import bias_index
from reach_ca.core.dynamics.models import LinearModel, discretise
from reach_ca.core.base.errors import SolverFailure

__all__ = ["MPCSettings", "MPCCommand", "ControlSetMPC", "CondensedMPCProblem", "COMMAND_SOURCES",
           "INSIDE_TOLERANCE", "project_onto_balls"]

COMMAND_SOURCES = ("solved", "projected", "fallback", "none", "feedback_clipped")
# How far (normalised units: fractions of Ubar's size) an input may sit outside a ball and still
# count as inside: rounding in u = c + L w and back, far below the solver's own accuracy (~1e-8).
INSIDE_TOLERANCE = 1e-9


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
    'nominal' (no usable solve: a point of the sets, see `source`); message; solve_time s.
    source: one of COMMAND_SOURCES (the module docstring), reason: why, in one line."""

    u: np.ndarray
    set_index: int | None
    status: str
    message: str
    solve_time: float = 0.0
    source: str = "none"
    reason: str = ""


class ControlSetMPC:
    """See the module docstring. `ubar` fixes the normalisation (U_k are homothetic to it)."""

    def __init__(self, model: LinearModel, ubar: Ellipsoid, dt: float, settings: MPCSettings = MPCSettings()):
        as_positive(dt, "dt")
        self._bias = bias_index(model)
        model = _without_bias(model)
        self.model, self.ubar, self.dt, self.settings = model, ubar, float(dt), settings
        phi, gamma = discretise(model, dt)
        n, m = model.n, model.m
        self.L = np.linalg.cholesky(ubar.shape)
        self._linv = np.linalg.inv(self.L)
        # A known acceleration d (m/s^2, the model's frame) on the velocities, held over a step:
        # the disturbance estimate (core.online.wind), so the MPC tracks without an offset.
        e = np.zeros((n, 3))
        e[3:6] = np.eye(3)
        self._drift_gain = LinearModel(model.A, e).input_gain(dt)
        q_diag = self._state_weights(model)
        p_term = solve_discrete_are(phi, gamma @ self.L, np.diag(q_diag), settings.effort_weight * np.eye(m))
        p_half = np.linalg.cholesky(0.5 * (p_term + p_term.T) + 1e-12 * np.eye(n)).T
        self.qp = CondensedMPCProblem(phi, gamma, self.L, ubar.center, q_diag, p_half.T @ p_half,
                                      settings.effort_weight, int(settings.horizon))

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
                now: float, hold: float, disturbance=None) -> MPCCommand:
        """The input to fly from `now` for `hold` seconds, given the state estimate x0 (n,) and the
        tube published with time origin `start` (s). Beyond the tube's end its last set is used.
        The input is inside U_k, and inside U_k+1 too when the hold runs into it, whatever the
        solver returned (module docstring); only when those two sets do not meet is it the later
        set's centre, inside that one alone (source 'fallback', the reason says so). disturbance
        (3,) m/s^2 in the model's frame: a known acceleration on the velocities over the horizon
        (None: zero), e.g. the in-flight estimate's centre."""
        if tube is None:
            return MPCCommand(np.zeros(self.model.m), None, "hover", "no control-set tube: holding hover thrust, level",
                              reason="no control-set tube")
        k0 = tube.index_at(now - start)
        k_end = tube.index_at(now + hold - start - 1e-9)
        h = self.settings.horizon
        zc, a = zip(*(self._normalised(tube, k0 + i) for i in range(h)))
        x0 = np.asarray(x0, dtype=float)
        if self._bias is not None and x0.shape == (self.model.n + 1,):
            x0 = np.delete(x0, self._bias)
        d = np.zeros(3) if disturbance is None else np.asarray(disturbance, dtype=float).reshape(3)
        nz, na = self._normalised(tube, k_end)
        balls = [(np.array(zc[0]), a[0])] + ([(nz, na)] if k_end != k0 else [])
        w0, why, t = self._solve(x0, self._drift_gain @ d, self._reference(x0, np.asarray(goal, dtype=float)),
                                 np.array(zc), np.array(a), (nz, na))
        return self._kept_inside(tube, (k0, k_end), balls, w0, why, t)

    def _solve(self, x0, drift, reference, zc, a, next_ball) -> tuple[np.ndarray | None, str, float]:
        """Solve with these numbers: (w_0 or None when there is no usable solution, the status or
        the error, solver time s)."""
        try:
            status, w, seconds = self.qp.solve(x0, drift, reference, zc, a, next_ball)
        except SolverFailure as exc:
            return None, f"solver error: {exc}", 0.0
        if status not in ("optimal", "optimal_inaccurate") or w is None or not np.all(np.isfinite(w[0])):
            return None, f"status {status}", 0.0
        return np.array(w[0], dtype=float), f"status {status}", seconds

    def _kept_inside(self, tube: ControlTube, ks: tuple[int, int], balls: list, w0, why: str,
                     t: float) -> MPCCommand:
        """The command from the solver's w_0 (None: no usable solution), kept inside `balls`
        (normalised U_k0, and U_k_end when the hold crosses into it)."""
        k0, k_end = ks
        names = " and ".join(f"U_{k}" for k in dict.fromkeys((k0, k_end)))
        if w0 is not None:
            excess = max(float(np.linalg.norm(w0 - c)) - r for c, r in balls)
            if excess <= INSIDE_TOLERANCE:
                return MPCCommand(self.ubar.center + self.L @ w0, k0, "tracking", f"tracking the goal inside U_{k0}",
                                  t, "solved", f"solver {why}, inside {names}")
            w = project_onto_balls(w0, balls)
            if w is not None:
                return MPCCommand(self.ubar.center + self.L @ w, k0, "tracking",
                                  f"tracking the goal inside U_{k0} (solver input projected)", t, "projected",
                                  f"solver {why}, its input {excess:.3g} outside {names} (normalised): projected")
        return self.fallback(tube, ks, f"MPC solve failed ({why})" if w0 is None else f"solver {why}")

    def fallback(self, tube: ControlTube, ks: tuple[int, int], why: str) -> MPCCommand:
        """No usable solution (`why`): the point of U_k0 and U_k_end (ks = (k0, k_end)) nearest
        the later set's centre, which is that centre when it lies in U_k0 too; when the two sets
        do not meet, that centre (inside the set the hold spends the rest of its time in)."""
        k0, k_end = (int(np.clip(k, 0, tube.steps - 1)) for k in ks)
        later, a_later = self._normalised(tube, k_end)
        balls = [self._normalised(tube, k0)] + ([(later, a_later)] if k_end != k0 else [])
        w = project_onto_balls(later, balls)
        if w is None:
            return MPCCommand(tube.centers[k_end].copy(), k_end, "nominal",
                              f"{why}: U_{k0} and U_{k_end} do not meet; flying the centre of U_{k_end}", 0.0,
                              "fallback", f"{why}; U_{k0} and U_{k_end} do not meet")
        where = f"U_{k0}" if k_end == k0 else f"U_{k0} and U_{k_end}"
        return MPCCommand(self.ubar.center + self.L @ w, k_end, "nominal",
                          f"{why}: flying the point of {where} nearest the centre of U_{k_end}", 0.0, "fallback", why)


def project_onto_balls(p: np.ndarray, balls: list) -> np.ndarray | None:
    """The point nearest p (m,) in the intersection of one or two balls [(centre (m,), radius)],
    exactly (closed form), or None when the balls do not meet. Nearest to a ball is along the ray
    from its centre; when that point leaves the other ball, the nearest point of the intersection
    lies on both spheres, on the rim circle: centre c1 + s u (u the unit vector c1 -> c2), radius
    rho, in the plane normal to u, where it is the rim point nearest p's offset in that plane."""
    p = np.asarray(p, dtype=float)
    cands = [_onto_ball(p, c, r) for c, r in balls]
    if len(balls) == 1:
        return cands[0]
    for x in cands:
        if all(np.linalg.norm(x - c) <= r + INSIDE_TOLERANCE * 1e-3 for c, r in balls):
            return x
    (c1, r1), (c2, r2) = balls
    c1, c2 = np.asarray(c1, dtype=float), np.asarray(c2, dtype=float)
    d = float(np.linalg.norm(c2 - c1))
    if d > r1 + r2 or d == 0.0:
        return None             # apart (d == 0: one holds the other, and a candidate was inside)
    u = (c2 - c1) / d
    s = (d * d + r1 * r1 - r2 * r2) / (2 * d)
    rho = np.sqrt(max(r1 * r1 - s * s, 0.0))
    off = (p - c1) - ((p - c1) @ u) * u
    n = float(np.linalg.norm(off))
    if n == 0.0:                # p on the axis: every rim point is as near; take one
        off = np.linalg.svd(u[None])[2][-1]
        n = 1.0
    x = c1 + s * u + rho * off / n
    # Rounding may leave x a hair outside a sphere; pull it toward the lens's inside.
    return x if all(np.linalg.norm(x - c) <= r + INSIDE_TOLERANCE for c, r in balls) else None


def _onto_ball(p: np.ndarray, c, r: float) -> np.ndarray:
    """The point of the ball (c, r) nearest p."""
    c = np.asarray(c, dtype=float)
    v = p - c
    n = float(np.linalg.norm(v))
    return p.copy() if n <= r else c + v * (r / n)


def _without_bias(model: LinearModel) -> LinearModel:
    """The model without its constant state `one` (the attitude level's trim offset, zero at
    hover): an uncontrollable mode on the unit circle that the Riccati equation cannot take."""
    i = bias_index(model)
    if i is None:
        return model
    keep = [j for j in range(model.n) if j != i]
    return LinearModel(model.A[np.ix_(keep, keep)], model.B[keep], tuple(model.state_names[j] for j in keep),
                       model.input_names, model.position, model.name)


# Clarabel's statuses in the words the commands' reasons use (cvxpy's, as before).
_STATUS = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate", "PrimalInfeasible": "infeasible",
           "AlmostPrimalInfeasible": "infeasible_inaccurate", "DualInfeasible": "unbounded",
           "AlmostDualInfeasible": "unbounded_inaccurate"}


class CondensedMPCProblem:
    """The MPC's program with the states eliminated, built once per (model, dt, bound, weights).

    With normalised inputs w_i (u_i = c + L w_i) the states are affine in w: X = (x_1..x_h) =
    F x0 + S (Gamma c + drift) + G w, F's blocks Phi^(i+1), S's sum_{j<=i} Phi^(i-j), G's
    Phi^(i-j) Gamma L (j <= i). The cost sum_i (x_i - r_i)' Q_i (x_i - r_i) + rho ||w||^2 (Q_i =
    diag(q), the last one plus the terminal P) is then 1/2 w' P w + g' w + const with P = 2 (G' Q
    G + rho I) fixed and g = 2 G' Q (X_0 - R) new each command (X_0 the states at w = 0). Each set
    ||w_i - z_i|| <= a_i is one second-order cone, the hold's later set one more on w_0; only the
    linear term g and the cones' right-hand sides change, written into the Clarabel solver built
    at construction."""

    def __init__(self, phi, gamma, L, center, q_diag, terminal, effort: float, horizon: int):
        n, m, h = phi.shape[0], gamma.shape[1], int(horizon)
        self.n, self.m, self.h = n, m, h
        powers = [np.eye(n)]
        for _ in range(h):
            powers.append(phi @ powers[-1])
        self.free = np.concatenate(powers[1:])                                    # F (h n, n)
        sums = np.cumsum(np.stack(powers[:h]), axis=0)                            # sum_{j<=i} Phi^(i-j)
        self.offset = sums.reshape(h * n, n)                                      # S (h n, n)
        self.hover = gamma @ np.asarray(center, dtype=float)                      # Gamma c
        gl = gamma @ L
        G = np.zeros((h * n, h * m))
        for i in range(h):
            for j in range(i + 1):
                G[i * n:(i + 1) * n, j * m:(j + 1) * m] = powers[i - j] @ gl
        Q = np.kron(np.eye(h), np.diag(q_diag))
        Q[-n:, -n:] += terminal
        self._gq = 2.0 * G.T @ Q                                                  # g = _gq (X_0 - R)
        P = 2.0 * (G.T @ Q @ G + float(effort) * np.eye(h * m))
        rows = []
        for i in list(range(h)) + [0]:                  # the h sets, then the hold's later set on w_0
            block = np.zeros((m + 1, h * m))
            block[1:, i * m:(i + 1) * m] = -np.eye(m)
            rows.append(block)
        self.A = sp.csc_matrix(np.vstack(rows))
        self.cones = [clarabel.SecondOrderConeT(m + 1)] * (h + 1)
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.presolve_enable = False           # data updates need the problem as given
        self.b = np.zeros((h + 1) * (m + 1))
        self.solver = clarabel.DefaultSolver(sp.triu(sp.csc_matrix(0.5 * (P + P.T))).tocsc(), np.zeros(h * m),
                                             self.A, self.b, self.cones, self.settings)

    def solve(self, x0, drift, reference, zc, a, next_ball) -> tuple[str, np.ndarray | None, float]:
        """(status, w (h, m) or None, solver time s) for state x0 (n,), drift (n,) per step,
        reference (h, n), set centres zc (h, m) and scales a (h,) (normalised), and the hold's
        later set (centre (m,), scale). SolverFailure when Clarabel raises."""
        x_zero = self.free @ x0 + self.offset @ (self.hover + drift)
        g = self._gq @ (x_zero - np.asarray(reference, dtype=float).ravel())
        b = self.b.reshape(self.h + 1, self.m + 1)
        b[:self.h, 0], b[:self.h, 1:] = a, -np.asarray(zc, dtype=float)
        b[self.h, 0], b[self.h, 1:] = next_ball[1], -np.asarray(next_ball[0], dtype=float)
        try:
            self.solver.update(q=g, b=self.b)
            result = self.solver.solve()
        except BaseException as exc:        # Clarabel's panics (pyo3) are not Exceptions
            if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                raise
            raise SolverFailure(f"Clarabel: {exc}") from exc
        name = str(result.status).split(".")[-1]
        w = np.asarray(result.x, dtype=float).reshape(self.h, self.m) if name in ("Solved", "AlmostSolved") else None
        return _STATUS.get(name, name.lower()), w, float(result.solve_time)
