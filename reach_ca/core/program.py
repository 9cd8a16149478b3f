"""The control-set program (docs/math.md section 6, paper Problem 3.3), built once and re-solved.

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

Two implementations, one program. The SOC form, the one the avoider re-solves on every update,
is assembled here once as Clarabel's matrices (`_SocClarabel`): the sparsity pattern is fixed, and
an update writes the new ell, c, b, mu and w_smooth into the stored nonzeros at precomputed
positions and hands them to the same Clarabel solver object (its data update keeps the symbolic
factorisation). The LMI form (the paper's) is stated in CVXPY (`_CvxpyProgram`, DPP) and can state
the SOC form too, which the tests use to check the assembly. Measured on the head-on update
(bench/bench_update.py, one run): the assembled solve takes 4.0 ms, the same program through
CVXPY 8.3 ms (its parameter update and unpacking, and Clarabel's iterative refinement, which the
assembled backend turns on only to retry a solve that did not end Solved).

In normalised coordinates ||W (q_{k+1} - q_k)||_F with W = diag(Mbar)^-1/2 is ||z_{k+1} - z_k||_F
exactly when Mbar is diagonal (the usual case); for a general Mbar we use the normalised form,
which weighs every direction of the input space by the bound it has.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from .errors import InvalidInput, SolverFailure

__all__ = ["ControlSetProgram", "ProgramSolution", "SOLVER", "CONTAINMENT_FORMS", "BACKENDS"]

SOLVER = cp.CLARABEL
CONTAINMENT_FORMS = ("soc", "lmi")
BACKENDS = ("auto", "clarabel", "cvxpy")   # auto: assembled Clarabel for soc, CVXPY for lmi
_TRUSTED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
_CLARABEL_TRUSTED = ("Solved", "AlmostSolved")


@dataclass(frozen=True)
class ProgramSolution:
    """One solve. z (N, m) normalised centres, a (N,) in [0, 1] (raw_a: as the solver returned
    it, before clipping to [0, 1]), slack (F, N, J) >= 0 (m), worst shortfall (m), objective
    value, solver status, solve_time (s, wall clock including pushing the numbers)."""

    z: np.ndarray
    a: np.ndarray
    raw_a: np.ndarray
    slack: np.ndarray
    shortfall: float
    objective: float
    status: str
    solve_time: float


class ControlSetProgram:
    """The program for `intruders` intruders and one constraint row set per entry of `lifts`.

    lifts: per constraint phase, the (N p, N m) matrix mapping the normalised centres z (row-major)
    to the position offsets of the ego's mean at that phase's N constraint times (p = 3).
    containment: 'soc' | 'lmi'. backend: 'auto' (assembled Clarabel for soc, CVXPY for lmi),
    'clarabel' (soc only) or 'cvxpy' (either form). Built once; `solve` pushes new numbers.
    """

    def __init__(self, lifts: list[np.ndarray], m: int, intruders: int, containment: str = "soc",
                 penalty: float = 1e3, backend: str = "auto"):
        if containment not in CONTAINMENT_FORMS:
            raise InvalidInput(f"containment: expected one of {CONTAINMENT_FORMS}, got {containment!r}")
        if backend not in BACKENDS:
            raise InvalidInput(f"backend: expected one of {BACKENDS}, got {backend!r}")
        if backend == "clarabel" and containment != "soc":
            raise InvalidInput("backend 'clarabel' assembles the SOC form only; the LMI form needs backend 'cvxpy'")
        steps = lifts[0].shape[1] // m
        if steps < 1 or intruders < 1:
            raise InvalidInput(f"ControlSetProgram: expected steps, intruders >= 1, got {steps}, {intruders}")
        self.steps, self.m, self.intruders, self.containment = steps, int(m), int(intruders), containment
        self.phases = len(lifts)
        self.backend = "clarabel" if backend == "auto" and containment == "soc" else \
            ("cvxpy" if backend == "auto" else backend)
        impl = _SocClarabel if self.backend == "clarabel" else _CvxpyProgram
        self._impl = impl(lifts, int(m), int(intruders), containment, float(penalty))

    def solve(self, ells: np.ndarray, spread: np.ndarray, b: np.ndarray, mu: np.ndarray,
              smooth: float, warm: tuple[np.ndarray, np.ndarray] | None = None,
              time_limit: float | None = None) -> ProgramSolution:
        """Push new numbers and solve.

        ells (F, N, J, 3) unit directions per phase, row and intruder; spread (F, N, J, N) with
        spread[f, r, j, i] the coefficient of a_i in that row (only i <= r is read); b (F, N, J)
        right-hand sides (m); mu (N,) >= 0; smooth >= 0. `warm` = (z, a) seeds the solver where it
        supports warm starts (Clarabel, an interior-point method, does not: the assembled backend
        ignores it); `time_limit` (s) bounds the solver's own time (past it the solve fails with
        SolverFailure). The returned slack is (F, N, J).
        """
        want = (self.phases, self.steps, self.intruders)
        ells, spread, b = (np.asarray(x, dtype=float) for x in (ells, spread, b))
        mu = np.asarray(mu, dtype=float)
        if ells.shape != want + (3,) or spread.shape != want + (self.steps,) or b.shape != want:
            raise InvalidInput(f"ControlSetProgram.solve: expected ells {want + (3,)}, spread {want + (self.steps,)}, "
                               f"b {want}; got {ells.shape}, {spread.shape}, {b.shape}")
        if mu.shape != (self.steps,) or np.any(mu < 0) or not (np.isfinite(smooth) and smooth >= 0):
            raise InvalidInput(f"ControlSetProgram.solve: expected mu ({self.steps},) >= 0 and smooth >= 0, "
                               f"got mu {mu.shape}, smooth {smooth}")
        for name, arr in (("ells", ells), ("spread", spread), ("b", b), ("mu", mu)):
            if not np.all(np.isfinite(arr)):
                raise InvalidInput(f"ControlSetProgram: parameter {name} has non-finite entries")
        start = time.perf_counter()
        z, raw_a, slack, shortfall, objective, status = self._impl.solve(ells, spread, b, mu, float(smooth), warm,
                                                                         time_limit)
        return ProgramSolution(
            z=z,
            a=np.clip(raw_a, 0.0, 1.0),
            raw_a=raw_a,
            slack=np.maximum(slack, 0.0).reshape(want),
            shortfall=max(shortfall, 0.0),
            objective=objective,
            status=status,
            solve_time=time.perf_counter() - start,
        )


class _SocClarabel:
    """The SOC form as Clarabel's  min q'x  s.t.  A x + s = b,  s in K  (see the module docstring).

    x = [z (N m, row-major), a (N), s (F N J, row f N + r, column j), t, y (F N 3), r], with r the
    epigraph of ||z_{k+1} - z_k||_F. Rows, in Clarabel's cone order: y_f - Lift_f z = 0 (zero
    cone); the separation rows, s <= t, s >= 0, t >= 0, a >= 0, a <= 1, r >= 0 (nonnegative cone);
    (1 - a_k, z_k) per step and (r, z_{k+1} - z_k, k = 0..N-2) (second-order cones).
    """

    def __init__(self, lifts, m, intruders, containment, penalty):
        steps, phases = lifts[0].shape[1] // m, len(lifts)
        p = lifts[0].shape[0] // steps
        self.steps, self.m, self.intruders, self.phases = steps, m, intruders, phases
        rows_sep = phases * steps * intruders
        iz = np.arange(steps * m).reshape(steps, m)
        ia = steps * m + np.arange(steps)
        islack = ia[-1] + 1 + np.arange(rows_sep)                  # index of s[(f N + r), j] = f N J + r J + j
        it = islack[-1] + 1
        iy = it + 1 + np.arange(phases * steps * p).reshape(phases, steps, p)
        ir = iy.size + it + 1
        self.nx = ir + 1
        self._iz, self._ia, self._islack, self._it = iz, ia, islack, it
        rows, cols, vals = [], [], []
        row = 0

        def put(r, c, v):
            rows.append(np.broadcast_to(r, np.shape(c)).ravel())
            cols.append(np.asarray(c).ravel())
            vals.append(np.broadcast_to(v, np.shape(c)).astype(float).ravel())

        # zero cone: y_f - Lift_f z = 0
        for f, lift in enumerate(lifts):
            r_idx, c_idx = np.nonzero(lift)
            put(row + r_idx, iz.ravel()[c_idx], -lift[r_idx, c_idx])
            put(row + np.arange(steps * p), iy[f].ravel(), 1.0)
            row += steps * p
        zero_rows = row
        # separation rows (f, r, j): ell'y_fr + sum_{i<=r} c_ri a_i - s <= b; the ell and c entries
        # are placeholders (tagged below) overwritten on every solve.
        tri_r, tri_i = np.tril_indices(steps)
        self._tri = (tri_r, tri_i)
        sep = row + np.arange(rows_sep).reshape(phases, steps, intruders)
        self._sep_rows = sep.ravel()
        tag_rows, tag_cols = [], []
        for f in range(phases):
            for j in range(intruders):
                tag_rows.append(np.repeat(sep[f, :, j], p))
                tag_cols.append(iy[f].ravel())
        for f in range(phases):
            for j in range(intruders):
                tag_rows.append(sep[f, tri_r, j])
                tag_cols.append(ia[tri_i])
        tag_rows, tag_cols = np.concatenate(tag_rows), np.concatenate(tag_cols)
        put(sep.ravel(), islack, -1.0)
        row += rows_sep
        put(row + np.arange(rows_sep), islack, 1.0)                  # s - t <= 0
        put(row + np.arange(rows_sep), np.full(rows_sep, it), -1.0)
        row += rows_sep
        put(row + np.arange(rows_sep), islack, -1.0)                 # -s <= 0
        row += rows_sep
        put(row, [it], -1.0)                                          # -t <= 0
        row += 1
        put(row + np.arange(steps), ia, -1.0)                         # -a <= 0
        row += steps
        put(row + np.arange(steps), ia, 1.0)                          # a <= 1
        ones_rows = row + np.arange(steps)
        row += steps
        put(row, [ir], -1.0)                                          # -r <= 0
        row += 1
        nonneg_rows = row - zero_rows
        # (1 - a_k, z_k) in SOC(m + 1)
        soc_one = []
        for k in range(steps):
            put(row, [ia[k]], 1.0)
            soc_one.append(row)
            put(row + 1 + np.arange(m), iz[k], -1.0)
            row += m + 1
        # (r, z_{k+1} - z_k) in SOC(1 + (N - 1) m)
        smooth_dim = 1 + (steps - 1) * m if steps > 1 else 0
        if smooth_dim:
            put(row, [ir], -1.0)
            diff_rows = row + 1 + np.arange((steps - 1) * m)
            put(diff_rows, iz[1:].ravel(), -1.0)
            put(diff_rows, iz[:-1].ravel(), 1.0)
            row += smooth_dim
        n_rows = row
        # Number every entry (1..nnz) to find where each lands in the CSC data: the parametric
        # ones (ell, c) are written there on every solve, the rest are fixed.
        all_rows = np.concatenate(rows + [tag_rows])
        all_cols = np.concatenate(cols + [tag_cols])
        values = np.concatenate(vals + [np.zeros(len(tag_rows))])
        order = sp.csc_matrix((np.arange(1.0, len(all_rows) + 1), (all_rows, all_cols)), shape=(n_rows, self.nx))
        if order.nnz != len(all_rows):
            raise AssertionError("control-set program assembly: two entries share a position")
        entry = order.data.astype(int) - 1
        self.A = order.copy()
        self.A.data = values[entry]                                   # explicit zeros kept: a fixed pattern
        where = np.empty(len(all_rows), dtype=int)
        where[entry] = np.arange(len(all_rows))
        n_ell = phases * intruders * steps * p
        self._pos_ell = where[len(values) - len(tag_rows):][:n_ell]
        self._pos_c = where[len(values) - len(tag_rows):][n_ell:]
        self.b = np.zeros(n_rows)
        self.b[ones_rows] = 1.0
        self.b[soc_one] = 1.0
        self.q = np.zeros(self.nx)
        self.q[islack] = penalty * 1e-3 / rows_sep
        self.q[it] = penalty
        self._ir = ir
        self.cones = [clarabel.ZeroConeT(zero_rows), clarabel.NonnegativeConeT(nonneg_rows)]
        self.cones += [clarabel.SecondOrderConeT(m + 1) for _ in range(steps)]
        if smooth_dim:
            self.cones.append(clarabel.SecondOrderConeT(smooth_dim))
        self.P = sp.csc_matrix((self.nx, self.nx))
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.presolve_enable = False      # data updates need the problem as given
        self.settings.input_sparse_dropzeros = False
        # Iterative refinement of the KKT solves is off for speed (measured on the head-on
        # update: 4.4 ms with it, 2.7 ms without, same iterations, optimum equal to 3e-10) and on
        # again for one retry when a solve ends in anything but Solved / AlmostSolved.
        self.settings.iterative_refinement_enable = False
        self.solver = clarabel.DefaultSolver(self.P, self.q, self.A, self.b, self.cones, self.settings)

    def solve(self, ells, spread, b, mu, smooth, warm, time_limit):
        started = time.perf_counter()
        tri_r, tri_i = self._tri
        self.A.data[self._pos_ell] = ells.transpose(0, 2, 1, 3).ravel()                   # (f, j, r, p)
        self.A.data[self._pos_c] = spread[:, tri_r, :, tri_i].transpose(1, 2, 0).ravel()  # (f, j, tri)
        self.b[self._sep_rows] = b.ravel()
        self.q[self._ia] = -mu / self.steps
        self.q[self._ir] = smooth
        self.solver.update(q=self.q, A=self.A.data, b=self.b, settings=self._with(time_limit, refine=False))
        result = self.solver.solve()
        status = str(result.status)
        if status not in _CLARABEL_TRUSTED:
            left = None if time_limit is None else time_limit - (time.perf_counter() - started)
            if left is not None and left <= 0:
                raise SolverFailure(f"Clarabel returned status {status!r} (expected Solved) and no time is left "
                                    "for a retry")
            self.solver.update(settings=self._with(left, refine=True))
            result = self.solver.solve()
            retried = str(result.status)
            if retried not in _CLARABEL_TRUSTED:
                raise SolverFailure(f"Clarabel returned status {status!r}, and {retried!r} when retried with "
                                    "iterative refinement (expected Solved)")
            status = f"{retried} (retried with iterative refinement after {status})"
        x = np.asarray(result.x)
        z = x[self._iz.ravel()].reshape(self.steps, self.m)
        return z, x[self._ia], x[self._islack], float(x[self._it]), -float(result.obj_val), status

    def _with(self, time_limit, refine: bool):
        self.settings.time_limit = float("inf") if time_limit is None else float(time_limit)
        self.settings.iterative_refinement_enable = refine
        return self.settings


class _CvxpyProgram:
    """The program stated in CVXPY with Parameters (DPP): canonicalised once, re-solved with new
    parameter values. Either containment form."""

    def __init__(self, lifts, m, intruders, containment, penalty):
        steps = lifts[0].shape[1] // m
        p = lifts[0].shape[0] // steps
        self.steps, self.m, self.intruders, self.containment = steps, m, intruders, containment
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

    def solve(self, ells, spread, b, mu, smooth, warm, time_limit):
        tri_k, tri_i = self._tri
        for f in range(self.phases):
            for j in range(self.intruders):
                self.ell[f][j].value = ells[f, :, j]
                self.c[f][j].value = spread[f, tri_k, j, tri_i]
            self.b[f].value = b[f]
        self.mu.value = mu
        self.smooth.value = smooth
        if warm is not None:
            self.z.value = np.asarray(warm[0], dtype=float)
            self.a.value = np.clip(np.asarray(warm[1], dtype=float), 0, 1)
        try:
            opts = {} if time_limit is None else {"time_limit": float(time_limit)}
            self.problem.solve(solver=SOLVER, warm_start=warm is not None, **opts)
        except cp.error.SolverError as exc:
            raise SolverFailure(f"{SOLVER} failed: {exc}") from exc
        status = self.problem.status
        if status not in _TRUSTED or self.z.value is None:
            raise SolverFailure(f"{SOLVER} returned status {status!r} (expected optimal)")
        return (np.array(self.z.value), np.array(self.a.value, dtype=float), np.asarray(self.s.value).ravel(),
                float(self.t.value), float(self.problem.value), status)
