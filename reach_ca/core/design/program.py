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
Holding y as its own variable keeps each separation row at 3 + r nonzeros instead of a dense row
over all of z (measured: N = 20 with 80 dense rows took 18 ms in Clarabel, 3 ms with 20).

The slack is an exact penalty for the worst shortfall: with the penalty above the largest
separation multiplier the optimum has t = 0 whenever the hard program is feasible, and when it is
not, the first thing the optimum buys is the smallest worst shortfall (the largest worst margin).
The caller never trusts t alone: the independent verifier decides safe or unsafe.

Two implementations, one program. The SOC form, the one the avoider re-solves on every update,
is assembled once as Clarabel's matrices (`_SocClarabel`) by core.design.assembly (a `Layout` of
x, one `RowBlock` builder per constraint family, `assemble` in cone order). The pattern is fixed:
an update writes the new ell, c, b, mu and w_smooth into the stored nonzeros and hands them to the
same solver object (Clarabel's data update keeps the symbolic factorisation; with `solver:
generated`, core.design.solver_generated's solver made for the pattern, Clarabel the fallback).
The LMI form (the paper's) is stated in CVXPY (`_CvxpyProgram`, DPP), which can state the SOC
form too (the tests check the assembly against it). Measured on the head-on update
(bench/bench_update.py, one run): the assembled solve 4.0 ms, through CVXPY 8.3 ms (its parameter
update and unpacking, and iterative refinement, which the assembled form uses only for a retry).

In normalised coordinates ||W (q_{k+1} - q_k)||_F with W = diag(Mbar)^-1/2 is ||z_{k+1} - z_k||_F exactly
when Mbar is diagonal (the usual case); for a general Mbar the normalised form weighs every input direction by its bound.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from reach_ca.core.base.errors import InvalidInput, SolverFailure
# The assembly's pieces are named here too, where callers of the program look for them.
from reach_ca.core.design.solver_generated import SOLVED as GENERATED_SOLVED, Dispatch
from reach_ca.core.design.assembly import (Layout, RowBlock, assemble, containment_rows, deviation_bound_rows,
                                           lift_rows, progress_rows, separation_rows, shortfall_rows,
                                           size_bound_rows, smoothness_rows, static_rows)

__all__ = ["ControlSetProgram", "ProgramSolution", "ProgressTerms", "SOLVER", "SOLVERS", "CONTAINMENT_FORMS", "BACKENDS",
           "OBJECTIVES", "Layout", "RowBlock", "assemble", "static_rows"]

SOLVER = cp.CLARABEL
CONTAINMENT_FORMS = ("soc", "lmi")
# 'size': the paper's objective (the sets as large as possible); 'progress': the size less the
# deviation of the ego's mean path from the goal-directed one (docs/math.md section 17).
OBJECTIVES = ("size", "progress")
BACKENDS = ("auto", "clarabel", "cvxpy")   # auto: assembled Clarabel for soc, CVXPY for lmi
SOLVERS = ("clarabel", "generated")   # the assembled form's: Clarabel, or one made for its structure
_TRUSTED, _CLARABEL_TRUSTED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE), ("Solved", "AlmostSolved")


@dataclass(frozen=True)
class ProgressTerms:
    """The progress objective's numbers for one solve (docs/math.md section 17).

    y_nominal (F, N, 3) m: where the goal-directed input puts the ego's mean at every row time,
    as an offset from the mean under the bound's centre (the program's y). weight (1/m): the cost
    of one metre of RMS deviation ||y - y_nominal||_F / sqrt(F N), against the size term mu'a / N
    (about 1 for full sets). pull (3,) 1/m: a reward per metre of mean displacement along it
    (the preferred sense: lateral to the chosen side, forward along the goal), ||pull|| < weight
    so the nominal stays the optimum when nothing is in the way. lag_weight (1/m) on the mean lag
    behind the goal-directed path along `direction` (3,) unit (the goal's; zeros: none), so that
    flying backwards costs more than stepping aside and flying ahead earns nothing."""

    y_nominal: np.ndarray
    weight: float
    pull: np.ndarray
    lag_weight: float = 0.0
    direction: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        pull = np.asarray(self.pull, dtype=float)
        if pull.shape != (3,) or not np.all(np.isfinite(pull)) or not (np.isfinite(self.weight) and self.weight >= 0):
            raise InvalidInput(f"ProgressTerms: expected pull (3,) finite and weight >= 0, got {pull.shape}, "
                               f"{self.weight}")
        direction = np.asarray(self.direction, dtype=float)
        if direction.shape != (3,) or not np.all(np.isfinite(direction)) or not self.lag_weight >= 0:
            raise InvalidInput(f"ProgressTerms: expected direction (3,) finite and lag_weight >= 0, got "
                               f"{direction.shape}, {self.lag_weight}")
        if np.linalg.norm(pull) > self.weight * (1 + 1e-12):
            raise InvalidInput(f"ProgressTerms: |pull| {np.linalg.norm(pull):.4g} must not exceed the weight "
                               f"{self.weight:.4g} (the nominal path would stop being the optimum)")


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
    static: tuple | None = None     # filled by the designer: (planned margins, directions) of static rows


class ControlSetProgram:
    """The program for `intruders` intruders and one constraint row set per entry of `lifts`.

    lifts: per constraint phase, the (N p, N m) matrix mapping the normalised centres z (row-major)
    to the position offsets of the ego's mean at that phase's N constraint times (p = 3).
    containment: 'soc' | 'lmi'. backend: 'auto' (assembled Clarabel for soc, CVXPY for lmi),
    'clarabel' (soc only) or 'cvxpy' (either form). Built once; `solve` pushes new numbers.
    objective: one of OBJECTIVES; 'progress' adds the deviation cone (assembled form only), whose
    numbers (ProgressTerms) every solve pushes like the others.
    extra_rows: more constraint families for the assembled form (functions Layout -> RowBlock
    or a list of them, see `separation_rows` for one with parametric entries); their parametric
    numbers are set with `write` and kept until written again. solver (SOLVERS, assembled form):
    'clarabel' or 'generated' (see solver_generated.Dispatch; `solver_values` says which solved).
    """

    def __init__(self, lifts: list[np.ndarray], m: int, intruders: int, containment: str = "soc",
                 penalty: float = 1e3, backend: str = "auto", extra_rows=(), objective: str = "size",
                 solver: str = "clarabel"):
        if objective not in OBJECTIVES:
            raise InvalidInput(f"objective: expected one of {OBJECTIVES}, got {objective!r}")
        if solver not in SOLVERS:
            raise InvalidInput(f"solver: expected one of {SOLVERS}, got {solver!r}")
        if containment not in CONTAINMENT_FORMS:
            raise InvalidInput(f"containment: expected one of {CONTAINMENT_FORMS}, got {containment!r}")
        if backend not in BACKENDS:
            raise InvalidInput(f"backend: expected one of {BACKENDS}, got {backend!r}")
        if backend == "clarabel" and containment != "soc":
            raise InvalidInput("backend 'clarabel' assembles the SOC form only; the LMI form needs backend 'cvxpy'")
        steps = lifts[0].shape[1] // m
        if steps < 1 or intruders < (0 if extra_rows else 1):
            raise InvalidInput(f"ControlSetProgram: expected steps >= 1 and intruders >= 1 (>= 0 with extra rows), "
                               f"got {steps}, {intruders}")
        self.steps, self.m, self.intruders, self.containment = steps, int(m), int(intruders), containment
        self.phases = len(lifts)
        self.backend = "clarabel" if backend == "auto" and containment == "soc" else \
            ("cvxpy" if backend == "auto" else backend)
        if extra_rows and self.backend != "clarabel":
            raise InvalidInput("extra_rows: constraint families are assembled for the 'clarabel' backend only")
        if objective != "size" and self.backend != "clarabel":
            raise InvalidInput(f"objective {objective!r}: assembled for the 'clarabel' backend only")
        self.objective = objective
        if self.backend == "clarabel":
            self._impl = _SocClarabel(lifts, int(m), int(intruders), containment, float(penalty), tuple(extra_rows),
                                      objective == "progress", solver)
        else:
            self._impl = _CvxpyProgram(lifts, int(m), int(intruders), containment, float(penalty))

    def solver_values(self) -> dict:
        """The solver asked for, the one that solved last and any fallback (solver_generated.Dispatch)."""
        cvxpy = {"solver requested": "cvxpy", "solver": "cvxpy", "solver fallback": "", "solver fallback solves": 0}
        return self._impl.dispatch.values() if self.backend == "clarabel" else cvxpy

    def write(self, name: str, values) -> None:
        """Set the parametric numbers `name` of an extra constraint family (assembled form)."""
        if self.backend != "clarabel":
            raise InvalidInput("write: parametric rows of extra families exist in the 'clarabel' backend only")
        self._impl.write(name, np.asarray(values, dtype=float))

    def set_input_cap(self, cap) -> None:
        """Keep U_k inside E(c, cap_k^2 Mbar) (cap (N,) in (0, 1]; 1: inside Ubar) from the next
        solve on: the ancillary feedback's tightening 1 - beta_k, a parameter, not a rebuild."""
        cap = np.asarray(cap, dtype=float).reshape(-1)
        if cap.shape != (self.steps,) or not np.all((cap > 0) & (cap <= 1)):
            raise InvalidInput(f"set_input_cap: expected {self.steps} numbers in (0, 1], got {cap}")
        self._impl.set_input_cap(cap)

    def solve(self, ells: np.ndarray, spread: np.ndarray, b: np.ndarray, mu: np.ndarray,
              smooth: float, warm: tuple[np.ndarray, np.ndarray] | None = None,
              time_limit: float | None = None, progress: ProgressTerms | None = None) -> ProgramSolution:
        """Push new numbers and solve.

        ells (F, N, J, 3) unit directions per phase, row and intruder; spread (F, N, J, N) with
        spread[f, r, j, i] the coefficient of a_i in that row (only i <= r is read); b (F, N, J)
        right-hand sides (m); mu (N,) >= 0; smooth >= 0. `warm` = (z, a) seeds the solver where it
        supports warm starts (Clarabel, an interior-point method, does not: the assembled backend
        ignores it); `time_limit` (s) bounds the solver's own time (past it the solve fails with
        SolverFailure). The returned slack is (F, N, J). `progress`: the progress objective's
        numbers (a program built with objective 'progress'; None there keeps only a 1e-6 weight
        on the deviation, so the size decides).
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
        if progress is not None:
            if self.objective != "progress":
                raise InvalidInput("ControlSetProgram.solve: progress terms given to a program built with objective "
                                   f"{self.objective!r}")
            if np.shape(progress.y_nominal) != (self.phases, self.steps, 3) or \
                    not np.all(np.isfinite(progress.y_nominal)):
                raise InvalidInput(f"ControlSetProgram.solve: expected finite y_nominal {(self.phases, self.steps, 3)}, "
                                   f"got {np.shape(progress.y_nominal)}")
        start = time.perf_counter()
        args = (progress,) if self.backend == "clarabel" else ()
        z, raw_a, slack, shortfall, objective, status = self._impl.solve(ells, spread, b, mu, float(smooth), warm,
                                                                         time_limit, *args)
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

    x as in `Layout`; rows from one builder per constraint family (lift, separation, shortfall,
    size bounds, containment, smoothness, then `extra`: functions Layout -> RowBlock or a list of
    them), placed by `assemble`. A family's parametric numbers are written with `write`.
    """

    def __init__(self, lifts, m, intruders, containment, penalty, extra=(), progress: bool = False,
                 solver: str = "clarabel"):
        steps = lifts[0].shape[1] // m
        lay = self.layout = Layout.of(steps, m, len(lifts), intruders, lifts[0].shape[0] // steps, progress)
        self.steps, self.m, self.intruders, self.phases, self.nx = steps, m, intruders, lay.phases, lay.size
        blocks = [lift_rows(lay, lifts), separation_rows(lay), shortfall_rows(lay), size_bound_rows(lay),
                  containment_rows(lay), smoothness_rows(lay)]
        blocks += ([deviation_bound_rows(lay, True)] + progress_rows(lay) if progress else [])
        blocks += [family(lay) for family in extra]
        self.progress = progress
        asm = assemble(lay.size, blocks)
        self.A, self.b, self.cones, self._positions, self._slots = asm.A, asm.b, asm.cones, asm.positions, asm.slots
        self.q = np.zeros(lay.size)
        self.q[lay.slack.ravel()] = penalty * 1e-3 / max(lay.slack.size, 1)
        self.q[lay.t] = penalty
        self.P = sp.csc_matrix((lay.size, lay.size))
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.presolve_enable = False      # data updates need the problem as given
        self.settings.input_sparse_dropzeros = False
        # Iterative refinement of the KKT solves is off for speed (measured on the head-on
        # update: 4.4 ms with it, 2.7 ms without, same iterations, optimum equal to 3e-10) and on
        # again for one retry when a solve ends in anything but Solved / AlmostSolved.
        self.settings.iterative_refinement_enable = False
        self.solver = clarabel.DefaultSolver(self.P, self.q, self.A, self.b, self.cones, self.settings)
        self.dispatch = Dispatch(solver, self.A, self.cones)

    def set_input_cap(self, cap: np.ndarray) -> None:
        self.write("containment_cap", cap)

    def write(self, name: str, values: np.ndarray) -> None:
        """Store a parametric entry's values (A entries or b rows, in its RowBlock's order) for
        the next solve."""
        if name in self._positions:
            self.A.data[self._positions[name]] = values
        elif name in self._slots:
            self.b[self._slots[name]] = values
        else:
            raise InvalidInput(f"control-set program: no parametric entry {name!r}")

    def _progress(self, progress: ProgressTerms | None) -> float:
        """Write the progress objective's numbers (section 17); returns the constant its linear
        part leaves out of q'x (-pull' mean(y_nominal)), to add to the objective's value."""
        lay = self.layout
        self.q[lay.y.ravel()] = 0.0
        if not self.progress:
            return 0.0
        rows = lay.y.size // lay.p
        if progress is None:
            self.q[lay.d], self.q[lay.lag.ravel()] = 1e-6, 0.0
            return 0.0
        y_nom = np.asarray(progress.y_nominal, dtype=float)
        self.write("y_nominal", -y_nom.ravel())
        self.q[lay.d] = progress.weight / np.sqrt(rows)
        pull = np.asarray(progress.pull, dtype=float)
        self.q[lay.y.ravel()] = np.tile(-pull / rows, rows)
        g = np.asarray(progress.direction, dtype=float)
        self.write("lag_dir", np.tile(-g, rows))
        self.write("lag_b", -(y_nom.reshape(-1, lay.p) @ g))
        self.q[lay.lag.ravel()] = progress.lag_weight / rows
        return -float(pull @ y_nom.reshape(-1, lay.p).mean(axis=0))

    def solve(self, ells, spread, b, mu, smooth, warm, time_limit, progress=None):
        started = time.perf_counter()
        lay = self.layout
        offset = self._progress(progress)
        tri_r, tri_i = lay.tri
        self.write("ell", ells.transpose(0, 2, 1, 3).ravel())                       # (f, j, r, p)
        self.write("spread", spread[:, tri_r, :, tri_i].transpose(1, 2, 0).ravel())  # (f, j, tri)
        self.write("b", b.ravel())
        self.q[lay.a] = -mu / self.steps
        self.q[lay.r] = smooth
        generated = self.dispatch.ready(self.q, self.A.data, self.b)
        if generated is not None:
            status, x, _, _ = generated.solve(self.q, self.A.data, self.b)
            if status in GENERATED_SOLVED:
                self.dispatch.name = "generated"
                return (x[lay.z], x[lay.a], x[lay.slack.ravel()], float(x[lay.t]), -float(self.q @ x) + offset,
                        f"{status} (generated)")
            self.dispatch.handed_back(status)
        self.dispatch.name = "clarabel"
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
        return (x[lay.z], x[lay.a], x[lay.slack.ravel()], float(x[lay.t]), -float(result.obj_val) + offset, status)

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
        self.cap = cp.Parameter(steps, nonneg=True, name="input_cap")     # 1 - beta_k (1: no tightening)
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
        self.cap.value = np.ones(self.steps)

    def set_input_cap(self, cap: np.ndarray) -> None:
        self.cap.value = cap

    def _containment(self) -> list:
        if self.containment == "soc":
            return [cp.norm(self.z, 2, axis=1) <= self.cap - self.a]
        # The paper's S-procedure LMI in normalised coordinates (Mbar = I), for E(z, a^2 I) in
        # E(0, c^2 I) (c = cap: 1, or 1 - beta with the feedback; the c = 1 LMI scaled by c):
        # [[c - lam, 0, z'], [0, lam I, a I], [z, a I, c I]] >= 0, lam >= 0; a >= 0 is kept above
        # because the LMI sees a only through a I and would admit a < 0.
        m = self.m
        lam = cp.Variable(self.steps, nonneg=True, name="lambda")
        eye = np.eye(m)
        cons = []
        for k in range(self.steps):
            zk = cp.reshape(self.z[k], (m, 1), order="C")
            block = cp.bmat([
                [cp.reshape(self.cap[k] - lam[k], (1, 1), order="C"), np.zeros((1, m)), zk.T],
                [np.zeros((m, 1)), lam[k] * eye, self.a[k] * eye],
                [zk, self.a[k] * eye, self.cap[k] * eye],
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
