"""The control-set program (MATH.md section 6, paper Problem 3.3), built once and re-solved.

Variables, in normalised control coordinates z = L^-1 (q - cbar) with L L' = Mbar (so Ubar is
the unit ball and U_k = E(z_k, a_k^2 I)):  z (N, m), a (N,), slack s >= 0 per separation row,
t >= 0 the worst shortfall, and for each constraint phase the position offsets y = Lift z that
the designed centres give the ego's mean (a constant lower block-triangular map).

  maximise   mu'a / N - w_smooth ||z_{k+1} - z_k||_F - penalty (t + 1e-3 mean(s))
  subject to ell_rj' y_r + sum_{i<=r} c_rji a_i - s_rj <= b_rj   (separation, per phase, row r, intruder j)
             s <= t
             containment of U_k in Ubar      (SOC: ||z_k|| <= 1 - a_k; or the paper's LMI)
             0 <= a_k <= 1

Rows live at the grid times t_k (phase 0, the paper's constraints) and, with more constraint
phases, also inside the steps, where the paper does not look and the tube can dip between two
safe grid points. ell, c (the spread coefficients, lower triangular in (r, i)), b, mu and w_smooth
are cvxpy Parameters (DPP): the problem is canonicalised once and every update pushes numbers.
Holding y as its own variable keeps each separation row at 3 + r nonzeros instead of a dense
row over all of z (measured: N = 20 with 80 dense rows took 18 ms in Clarabel, 3 ms with 20).

The slack is an exact penalty for the worst shortfall: with the penalty above the largest
separation multiplier the optimum has t = 0 whenever the hard program is feasible, and when it is
not, the first thing the optimum buys is the smallest worst shortfall (the largest worst margin).
The caller never trusts t alone: the independent verifier decides safe or unsafe.

In normalised coordinates ||W (q_{k+1} - q_k)||_F with W = diag(Mbar)^-1/2 is ||z_{k+1} - z_k||_F
exactly when Mbar is diagonal (the usual case); for a general Mbar we use the normalised form,
which weighs every direction of the input space by the bound it has.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from .errors import InvalidInput, SolverFailure

__all__ = ["ControlSetProgram", "ProgramSolution", "SOLVER", "CONTAINMENT_FORMS"]

SOLVER = cp.CLARABEL
CONTAINMENT_FORMS = ("soc", "lmi")
_TRUSTED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


@dataclass(frozen=True)
class ProgramSolution:
    """One solve. z (N, m) normalised centres, a (N,) in [0, 1], slack (F, N, J) >= 0 (m), worst
    shortfall (m), objective value, solver status, solve_time (s, wall clock including cvxpy's
    parameter update)."""

    z: np.ndarray
    a: np.ndarray
    slack: np.ndarray
    shortfall: float
    objective: float
    status: str
    solve_time: float


class ControlSetProgram:
    """The DPP program for `intruders` intruders and one constraint row set per entry of `lifts`.

    lifts: per constraint phase, the (N p, N m) matrix mapping the normalised centres z (row-major)
    to the position offsets of the ego's mean at that phase's N constraint times (p = 3).
    """

    def __init__(self, lifts: list[np.ndarray], m: int, intruders: int, containment: str = "soc",
                 penalty: float = 1e3):
        if containment not in CONTAINMENT_FORMS:
            raise InvalidInput(f"containment: expected one of {CONTAINMENT_FORMS}, got {containment!r}")
        steps = lifts[0].shape[1] // m
        if steps < 1 or intruders < 1:
            raise InvalidInput(f"ControlSetProgram: expected steps, intruders >= 1, got {steps}, {intruders}")
        p = lifts[0].shape[0] // steps
        self.steps, self.m, self.intruders, self.containment = steps, int(m), int(intruders), containment
        self.phases = len(lifts)
        tri_k, tri_i = np.tril_indices(steps)
        self._tri = (tri_k, tri_i)
        select = np.zeros((tri_k.size, steps))
        select[np.arange(tri_k.size), tri_i] = 1.0
        total = np.zeros((steps, tri_k.size))
        total[tri_k, np.arange(tri_k.size)] = 1.0

        self.ell = [[cp.Parameter((steps, p), name=f"ell_{f}_{j}") for j in range(intruders)] for f in range(self.phases)]
        self.c = [[cp.Parameter(tri_k.size, name=f"c_{f}_{j}") for j in range(intruders)] for f in range(self.phases)]
        self.b = [cp.Parameter((steps, intruders), name=f"b_{f}") for f in range(self.phases)]
        self.mu = cp.Parameter(steps, nonneg=True, name="mu")
        self.smooth = cp.Parameter(nonneg=True, name="w_smooth")
        self.z = cp.Variable((steps, m), name="z")
        self.a = cp.Variable(steps, name="a")
        self.s = cp.Variable((self.phases * steps, intruders), nonneg=True, name="slack")
        self.t = cp.Variable(nonneg=True, name="shortfall")
        zvec = cp.vec(self.z, order="C")
        a_low = select @ self.a
        cons = [self.a >= 0, self.a <= 1, self.s <= self.t]
        for f, lift in enumerate(lifts):
            y = cp.Variable((steps, p), name=f"position_offset_{f}")
            cons.append(cp.vec(y, order="C") == lift @ zvec)
            for j in range(intruders):
                mean = cp.sum(cp.multiply(self.ell[f][j], y), axis=1)
                spread = total @ cp.multiply(self.c[f][j], a_low)
                cons.append(mean + spread - self.s[f * steps:(f + 1) * steps, j] <= self.b[f][:, j])
        cons += self._containment()
        smooth = cp.norm(self.z[1:] - self.z[:-1], "fro") if steps > 1 else 0
        # The worst shortfall t first (exact penalty); the mean slack, weighted 1000 times less, only
        # decides among designs with the same worst shortfall (s <= t, so it is 0 whenever t is).
        objective = (self.mu @ self.a / steps - self.smooth * smooth
                     - penalty * (self.t + 1e-3 * cp.sum(self.s) / (self.phases * steps * intruders)))
        self.problem = cp.Problem(cp.Maximize(objective), cons)
        if not self.problem.is_dcp(dpp=True):
            raise AssertionError("control-set program must be DPP")
        self._compile()

    def _compile(self) -> None:
        """Canonicalise now (cvxpy caches the DPP reduction), so the first real update costs a
        re-solve like every later one instead of the compilation (~0.1 s)."""
        for param in self.problem.parameters():
            param.value = np.zeros(param.shape)
        self.problem.get_problem_data(SOLVER)

    def _containment(self) -> list:
        if self.containment == "soc":
            return [cp.norm(self.z, 2, axis=1) <= 1 - self.a]
        # The paper's S-procedure LMI in normalised coordinates (Mbar = I):
        # [[1 - lam, 0, z'], [0, lam I, a I], [z, a I, I]] >= 0, lam >= 0; a >= 0 is kept above
        # because the LMI sees a only through a I and would admit a < 0.
        m = self.m
        lam = cp.Variable(self.steps, nonneg=True, name="lambda")
        eye = np.eye(m)
        cons = []
        for k in range(self.steps):
            zk = cp.reshape(self.z[k], (m, 1), order="C")
            block = cp.bmat([
                [cp.reshape(1 - lam[k], (1, 1), order="C"), np.zeros((1, m)), zk.T],
                [np.zeros((m, 1)), lam[k] * eye, self.a[k] * eye],
                [zk, self.a[k] * eye, eye],
            ])
            cons.append(0.5 * (block + block.T) >> 0)
        return cons

    def solve(self, ells: np.ndarray, spread: np.ndarray, b: np.ndarray, mu: np.ndarray,
              smooth: float, warm: tuple[np.ndarray, np.ndarray] | None = None,
              time_limit: float | None = None) -> ProgramSolution:
        """Push new numbers and solve.

        ells (F, N, J, 3) unit directions per phase, row and intruder; spread (F, N, J, N) with
        spread[f, r, j, i] the coefficient of a_i in that row (only i <= r is read); b (F, N, J)
        right-hand sides (m); mu (N,) >= 0; smooth >= 0. `warm` = (z, a) seeds the solver where it
        supports warm starts; `time_limit` (s) bounds the solver's own time (past it the solve
        fails with SolverFailure). The returned slack is (F, N, J).
        """
        want = (self.phases, self.steps, self.intruders)
        if ells.shape[:3] != want or spread.shape != want + (self.steps,) or b.shape != want:
            raise InvalidInput(f"ControlSetProgram.solve: expected ells {want + (3,)}, spread {want + (self.steps,)}, "
                               f"b {want}; got {ells.shape}, {spread.shape}, {b.shape}")
        for name, arr in (("ells", ells), ("spread", spread), ("b", b), ("mu", mu)):
            if not np.all(np.isfinite(arr)):
                raise InvalidInput(f"ControlSetProgram: parameter {name} has non-finite entries")
        tri_k, tri_i = self._tri
        for f in range(self.phases):
            for j in range(self.intruders):
                self.ell[f][j].value = ells[f, :, j]
                self.c[f][j].value = spread[f, tri_k, j, tri_i]
            self.b[f].value = b[f]
        self.mu.value = np.asarray(mu, dtype=float)
        self.smooth.value = float(smooth)
        if warm is not None:
            self.z.value = np.asarray(warm[0], dtype=float)
            self.a.value = np.clip(np.asarray(warm[1], dtype=float), 0, 1)
        start = time.perf_counter()
        try:
            opts = {} if time_limit is None else {"time_limit": float(time_limit)}
            self.problem.solve(solver=SOLVER, warm_start=warm is not None, **opts)
        except cp.error.SolverError as exc:
            raise SolverFailure(f"{SOLVER} failed: {exc}") from exc
        elapsed = time.perf_counter() - start
        status = self.problem.status
        if status not in _TRUSTED or self.z.value is None:
            raise SolverFailure(f"{SOLVER} returned status {status!r} (expected optimal)")
        return ProgramSolution(
            z=np.array(self.z.value),
            a=np.clip(np.asarray(self.a.value), 0.0, 1.0),
            slack=np.maximum(np.asarray(self.s.value), 0.0).reshape(want),
            shortfall=max(float(self.t.value), 0.0),
            objective=float(self.problem.value),
            status=status,
            solve_time=elapsed,
        )
