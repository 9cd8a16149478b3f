"""One design update: tubes in, control-set tube out (docs/math.md sections 6 and 7).

`ControlSetDesigner` owns what does not change between updates (the ego model's grid geometry,
the lift matrices, the convex programs, one per number of intruders) and on every call of
`design` rebuilds only the numbers: the separation rows for the new ego initial set, the
intruders' tubes and the directions.

Constraint times. The paper constrains the grid times t_k = k dt only. Between two grid points
the tubes move, and measured on the paper's head-on encounter the verified margin dips about
1.4 mm below zero between grid points that are exactly safe. `constraint_phases` F adds rows at
k dt + f dt / F (f = 1..F-1) as well. The default (0, automatic) places rows at most 0.125 s
apart: F = 2 (grid points and midpoints) at the paper's dt = 0.25 s, F = 1 from dt = 0.125 s
down, where the grid is already that fine and doubling the rows would double the solve time
(measured: N = 40, four intruders, 157 ms with F = 2 against 51 ms with F = 1). With a small
`buffer` on the separation that closes the gap, and the independent verifier checks the result
on a finer grid still.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.design.directions import SetBatch, maximise_margin_batch, unit_rows
from reach_ca.core.design.refinement import Budget, Refinement, Run
from reach_ca.core.design.settings import CONSTRAINT_SPACING, DIRECTION_MODES, Design, DesignSettings, ProgressGoal
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput, SolverFailure
from reach_ca.core.tubes.intruder import IntruderTube
from reach_ca.core.dynamics.models import LinearModel
from reach_ca.core.design.program import ControlSetProgram, ProgramSolution, ProgressTerms, static_rows
from reach_ca.core.tubes.disturbance_term import TubeDisturbance, tightening
from reach_ca.core.tubes.reach import (AffineSupport, ReachTube, affine_support, grid_centers, grid_geometry,
                                      grid_sum_parts)

__all__ = ["DesignSettings", "Design", "ControlSetDesigner", "DIRECTION_MODES", "CONSTRAINT_SPACING", "as_intruder"]


def as_intruder(tube, index: int = 0) -> IntruderTube:
    """An IntruderTube as given, or a ReachTube read from its start."""
    if isinstance(tube, IntruderTube):
        return tube
    if isinstance(tube, ReachTube):
        return IntruderTube(f"intruder_{index}", tube, 0.0)
    raise InvalidInput(f"intruder {index}: expected an IntruderTube or ReachTube, got {type(tube).__name__}")


class ControlSetDesigner:
    """Designs U_k = E(q_k, alpha_k Mbar) inside `ubar` for the ego `model` (docs/math.md section 6)."""

    def __init__(self, model: LinearModel, ubar: Ellipsoid, settings: DesignSettings, families: tuple = ()):
        """families: more constraint families for every program (functions Layout -> RowBlock,
        see core.program), their parametric numbers set with `write`."""
        if ubar.dim != model.m:
            raise InvalidInput(f"control bound has dimension {ubar.dim}, model has {model.m} inputs")
        if np.linalg.eigvalsh(ubar.shape)[0] <= 0:
            raise InvalidInput("control bound: Mbar must be positive definite (every input needs room)")
        self.model, self.ubar, self.settings = model, ubar, settings
        self.L = np.linalg.cholesky(ubar.shape)
        self.C = model.C
        s = settings
        self.geometries = [grid_geometry(model, s.dt, s.steps, float(ph), s.nodes) for ph in s.phases]
        # Row r of phase 0 is time (r+1) dt; of a phase > 0, r dt + phase.
        self.row_ks = [np.arange(1, s.steps + 1) if f == 0 else np.arange(s.steps) for f in range(len(s.phases))]
        self.lifts = [self._lift(g, ks) for g, ks in zip(self.geometries, self.row_ks)]
        self._bound: ControlTube | None = None
        self._programs: dict = {}
        self._last_program: ControlSetProgram | None = None
        self.families = tuple(families)
        self._written: dict[str, np.ndarray] = {}
        self._statics = None          # the static constraints of the design under way (design frame)
        self._progress = None         # the ProgressTerms of the design under way (objective 'progress')
        # The disturbance every design carries (use_disturbance) and the feedback's tightening.
        self.disturbance: TubeDisturbance | None = None
        self.beta = np.zeros(s.steps)

    def _lift(self, geom, ks) -> np.ndarray:
        """(N p, N m): z (row-major) -> position offset of the ego's mean at each row time."""
        steps, m, p = self.settings.steps, self.model.m, self.C.shape[0]
        lift = np.zeros((steps * p, steps * m))
        for r, k in enumerate(ks):
            for i in range(k):
                lift[r * p:(r + 1) * p, i * m:(i + 1) * m] = self.C @ geom.gain[k - 1 - i] @ self.L
            if geom.phase > 0 and k < steps:
                lift[r * p:(r + 1) * p, k * m:(k + 1) * m] = self.C @ geom.partial_gain @ self.L
        return lift

    def program(self, intruders: int, statics: int = 0) -> ControlSetProgram:
        """The program for this many intruders (and `statics` static rows per constraint time,
        core.static), built on first use and kept: a change in the number of tracks costs one
        build, every other update only new parameter values."""
        key = intruders if not statics else (intruders, int(statics))
        if key not in self._programs:
            s = self.settings
            extra = self.families + ((static_rows(int(statics)),) if statics else ())
            prog = ControlSetProgram(self.lifts, self.model.m, intruders, s.containment, s.penalty, s.backend, extra,
                                     s.objective, s.solver)
            for name, values in self._written.items():
                prog.write(name, values)
            if np.any(self.beta):
                prog.set_input_cap(1.0 - self.beta)
            self._programs[key] = prog
        return self._programs[key]

    def solver_values(self) -> dict:
        """For /diagnostics: the solver of the program solved last (program.solver_values), or of
        the one-intruder program before any solve."""
        last = self._last_program or self.program(1)
        return last.solver_values()

    def write(self, name: str, values) -> None:
        """Set the parametric numbers `name` of a constraint family in every program, built or
        yet to be built (kept until written again)."""
        values = np.asarray(values, dtype=float)
        for prog in self._programs.values():
            prog.write(name, values)
        self._written[name] = values.copy()

    def use_disturbance(self, disturbance: TubeDisturbance | None) -> None:
        """Carry `disturbance` (design frame; None: the calm model) in every design from now on:
        its term in every row, and with the ancillary feedback the inputs tightened to
        E(c, (1 - beta_k)^2 Mbar) (core.tubes.disturbance_term.tightening), a parameter of the built
        programs. InvalidInput when some beta_k >= 1: the feedback needs more than the bound has."""
        if disturbance is self.disturbance:
            return
        s = self.settings
        beta = np.zeros(s.steps) if disturbance is None else \
            tightening(self.model, disturbance, self.ubar.shape, s.dt, s.steps, s.nodes)
        if np.any(beta >= 1.0):
            k = int(np.argmax(beta >= 1.0))
            raise InvalidInput(f"disturbance: the ancillary feedback needs {beta[k]:.2f} of the control bound on step "
                               f"{k} (beta >= 1): no input is left to design; expected a smaller disturbance bound, a "
                               "larger control bound or a gentler feedback (feedback weights)")
        if np.any(beta != self.beta):
            for prog in self._programs.values():
                prog.set_input_cap(1.0 - beta)
            self._bound = None
        self.disturbance, self.beta = disturbance, beta
        self.beta.setflags(write=False)

    def ego_tube(self, ego_initial: Ellipsoid, controls: ControlTube) -> ReachTube:
        """The ego's tube under `controls` with the disturbance the designs carry."""
        return ReachTube(self.model, ego_initial, controls, self.settings.nodes, self.disturbance)

    # -- tubes ---------------------------------------------------------------------------
    def bound_tube(self) -> ControlTube:
        """Ubar held over the horizon, tightened to (1 - beta_k) Ubar's size with the feedback
        (read-only, built once per tightening)."""
        if self._bound is None:
            s = self.settings
            self._bound = ControlTube(s.dt, np.tile(self.ubar.center, (s.steps, 1)), (1.0 - self.beta) ** 2,
                                      self.ubar.shape)
        return self._bound

    def controls_from(self, z: np.ndarray, a: np.ndarray) -> ControlTube:
        q = self.ubar.center + z @ self.L.T
        return ControlTube(self.settings.dt, q, np.clip(a, 0, 1) ** 2, self.ubar.shape)

    def row_times(self) -> np.ndarray:
        """(F, N) the time (s) of every constraint row."""
        return np.stack([ks * self.settings.dt + g.phase for g, ks in zip(self.geometries, self.row_ks)])

    def nominal_directions(self, ego_initial: Ellipsoid, intruders: list) -> np.ndarray:
        """The paper's l*: from the ego's centre under cbar to each intruder's centre, (F, N, J, 3)."""
        intruders = [as_intruder(t, j) for j, t in enumerate(intruders)]
        bound = self.bound_tube()
        out = []
        for g, ks in zip(self.geometries, self.row_ks):
            ego = grid_centers(g, ego_initial, bound, self.C, ks)
            cols = [t.centers(g.phase, ks) for t in intruders]
            out.append(unit_rows(np.stack(cols, axis=1) - ego[:, None, :]))
        return np.stack(out)

    # -- one update ----------------------------------------------------------------------
    def design(self, ego_initial: Ellipsoid, intruders: list,
               directions: np.ndarray | None = None, warm: ControlTube | None = None,
               deadline: float | None = None, refine_iterations: int | None = None,
               refine_when_short: bool = False, statics=None, max_solves: int | None = None,
               goal: ProgressGoal | None = None) -> Design:
        """Solve for the control sets. `intruders`: IntruderTube (or ReachTube, read from its
        start) per intruder. `directions` (F, N, J, 3) replaces the paper's nominal ones (e.g. the
        previous update's, shifted). `warm`: a tube expected to be near the answer (the previous
        update's, shifted to this start); with directions 'refine' the first solve already uses
        the directions of largest margin for it, so in a receding horizon the alternation of
        docs/math.md section 7 goes on across updates and `refine_iterations` can be 0 online.
        The budget (core.design.refinement.Budget): `deadline` (s of wall time for the whole
        call, not counting the one-time build of the program for a new number of intruders; None:
        the clock decides nothing): the first solve gets what is left of it as its time limit
        (SolverFailure past it); `max_solves` (None: no count limit): the most solves of the call,
        the first included. Refinement stops early rather than overrun either, and the Design's
        `cut` says why. `refine_iterations` overrides the settings' for this call.
        `refine_when_short`: when the first solve cannot meet every row with the directions given
        (directions carried over from an earlier update go stale when the geometry jumps, e.g. a
        re-associated track), refine at least one round even if `refine_iterations` is 0.

        With directions 'refine' and no directions given (a first design, or the first with a
        new set of tracks), an alternation from the nominal directions that still falls short of
        its rows is run again from the directions perpendicular to the nominal ones (sideways
        both ways, then up and down across them), within the budget, until one meets every
        row; the design with the best objective is kept. Where the centres close head on the
        nominal directions point along the closing line, and the alternation from them can stall
        far from a design that exists (measured: head-on at zero offset, -1.78 m against +5.1 mm
        verified).

        `statics`: core.static.StaticConstraints in the design frame (geofence faces, altitude
        limits, obstacles), rows of every constraint time sharing the shortfall with the
        separation rows (docs/math.md section 13); the obstacles' directions are searched for
        the tube each solve starts from (the warm tube, the previous solve's, or Ubar held). With
        static constraints and no intruder, the sets are designed against the static constraints
        alone (`binding` then names intruder -1).

        `goal`: with objective 'progress', what the sets' centres are kept near (docs/math.md
        section 17; None: the bound's centre is the goal-directed input, no preferred sense)."""
        self._statics = statics if statics else None
        self._progress = self.progress_terms(ego_initial, goal) if self.settings.objective == "progress" else None
        try:
            if not intruders and self._statics is not None:
                return self._design_static_only(ego_initial, warm, deadline, max_solves)
            return self._design(ego_initial, intruders, directions, warm, refine_iterations, refine_when_short,
                                (deadline, max_solves))
        finally:
            self._statics = None
            self._progress = None

    def progress_terms(self, ego_initial: Ellipsoid, goal: ProgressGoal | None) -> ProgressTerms:
        """The progress objective's numbers (docs/math.md section 17) for a design from
        `ego_initial`: the goal-directed path is the straight line from the ego's mean position
        toward the goal at the cruise speed, stopping there (what the downstream MPC tracks when
        nothing is in the way), as offsets from the mean path under the bound's centre; the pull
        is sense_fraction of the weight to the preferred side and forward_fraction along the goal,
        and lag_fraction of the weight prices the mean lag behind the path along the goal."""
        s = self.settings
        rows = self.row_times()                                                          # (F, N)
        bound = self.bound_tube()
        centres = np.stack([grid_centers(g, ego_initial, bound, self.C, ks)
                            for g, ks in zip(self.geometries, self.row_ks)])                # (F, N, 3)
        if goal is None or goal.speed <= 0:
            return ProgressTerms(np.zeros_like(centres), s.progress_weight, np.zeros(3))
        p0 = self.C @ ego_initial.center
        to_goal = np.asarray(goal.goal) - p0
        dist = float(np.linalg.norm(to_goal))
        unit = to_goal / dist if dist > 1e-6 else np.zeros(3)
        along = np.minimum(goal.speed * rows, dist)
        y_nom = p0 + along[..., None] * unit - centres
        right = np.cross(unit, (0.0, 0.0, 1.0))
        norm = float(np.linalg.norm(right))
        right = right / norm if norm > 1e-6 else np.zeros(3)
        pull = s.progress_weight * (s.sense_fraction * goal.side * right + s.forward_fraction * unit)
        return ProgressTerms(y_nom, s.progress_weight, pull, s.progress_weight * s.lag_fraction, unit)

    def _design_static_only(self, ego_initial: Ellipsoid, warm: ControlTube | None, deadline, max_solves) -> Design:
        """No intruder, only static rows: one solve (from `warm` or Ubar held), and with
        obstacles one more from its own tube (their directions searched again), the better kept."""
        s = self.settings
        if ego_initial.dim != self.model.n:
            raise InvalidInput(f"design: ego initial set has dimension {ego_initial.dim}, expected {self.model.n}")
        self.program(0, self._statics.rows)
        budget = Budget(deadline, max_solves)
        shape = (len(s.phases), s.steps, 0)
        empty = np.zeros(shape + (3,))
        warm_za = None if warm is None else self._normalised(warm)
        sol, margins = self._solve(ego_initial, [], empty, warm_za, budget.time_left())
        budget.spent(sol)
        history = [sol.objective]
        if self._statics.obstacles and budget.room(1, sol.solve_time, "the obstacles' second solve"):
            try:
                again, _ = self._solve(ego_initial, [], empty, (sol.z, sol.a), budget.time_left())
                budget.spent(again)
                history.append(again.objective)
                if again.objective >= sol.objective - 1e-7 * max(1.0, abs(sol.objective)):
                    sol = again
            except SolverFailure as exc:
                budget.stop(f"the obstacles' second solve failed: {exc}")
        planned, dirs = sol.static
        f, r, _ = np.unravel_index(np.argmin(planned), planned.shape)
        return Design(self.controls_from(sol.z, sol.a), empty, margins, sol.shortfall,
                      (float(self.row_times()[f, r]), -1), history[0], sol.objective, tuple(history),
                      budget.solve_time, 0.0, budget.solves, 1, planned, dirs, budget.cut)

    def _checked(self, ego_initial: Ellipsoid, intruders: list, directions, warm) -> tuple[list, np.ndarray, bool]:
        """The design's inputs checked: the intruders as IntruderTubes, the first directions
        (F, N, J, 3) and whether they are the nominal ones (InvalidInput says what is wrong)."""
        s = self.settings
        intruders = [as_intruder(t, j) for j, t in enumerate(intruders)]
        if not intruders:
            raise InvalidInput("design: expected at least one intruder tube (with none, Ubar itself is the answer)")
        if len(intruders) > s.max_intruders:
            raise InvalidInput(f"design: {len(intruders)} intruders but max_intruders is {s.max_intruders}")
        if ego_initial.dim != self.model.n:
            raise InvalidInput(f"design: ego initial set has dimension {ego_initial.dim}, expected {self.model.n}")
        for t in intruders:
            if abs(t.tube.controls.dt - s.dt) > 1e-12 or t.tube.horizon < s.steps * s.dt + t.offset - 1e-9:
                raise InvalidInput(f"design: intruder {t.track_id} must use dt = {s.dt} s and cover the horizon")
        if warm is not None and (warm.steps != s.steps or warm.m != self.model.m):
            raise InvalidInput(f"design: warm tube must have {s.steps} steps of {self.model.m} inputs")
        want = (len(s.phases), s.steps, len(intruders), 3)
        if directions is None:
            return intruders, self.nominal_directions(ego_initial, intruders), True
        if np.shape(directions) != want:
            raise InvalidInput(f"design: expected directions of shape {want}, got {np.shape(directions)}")
        return intruders, unit_rows(np.asarray(directions, dtype=float)), False

    def _design(self, ego_initial, intruders, directions, warm, refine_iterations, refine_when_short, limits):
        """design() with intruders; `limits` = (deadline, max_solves) of the Budget."""
        self.program(len(intruders), 0 if self._statics is None else self._statics.rows)
        budget = Budget(*limits)
        s = self.settings
        intruders, ells, from_nominal = self._checked(ego_initial, intruders, directions, warm)
        nominal = ells if from_nominal else None
        intr_sets = None
        warm_za = None
        if warm is not None:
            warm_za = self._normalised(warm)
            if s.directions == "refine":
                t0 = time.perf_counter()
                intr_sets = self._intruder_sets(intruders)
                ells = self._best_directions(ego_initial, intr_sets, warm, ells)
                budget.refine_time += time.perf_counter() - t0
        sol, margins = self._solve(ego_initial, intruders, ells, warm_za, budget.time_left())
        budget.spent(sol)
        run = Run(sol, ells, margins, [sol.objective])
        objective_fixed = sol.objective
        rounds = s.refine_iterations if refine_iterations is None else int(refine_iterations)
        if refine_when_short and sol.shortfall > 1e-6:
            rounds = max(rounds, 1)
        starts = 1
        if s.directions == "refine" and rounds > 0:
            refinement = Refinement(self, ego_initial, intruders, intr_sets or self._intruder_sets(intruders), budget)
            refinement.alternate(run, rounds)
            if nominal is not None and run.sol.shortfall > 1e-6:
                run, starts = refinement.restart_across(run, nominal, rounds)
        sol, ells, margins = run.sol, run.ells, run.margins
        f, r, j = np.unravel_index(np.argmin(margins), margins.shape)
        static = sol.static
        return Design(self.controls_from(sol.z, sol.a), ells, margins, sol.shortfall,
                      (float(self.row_times()[f, r]), int(j)), objective_fixed, sol.objective, tuple(run.history),
                      budget.solve_time, budget.refine_time, budget.solves, starts,
                      None if static is None else static[0], None if static is None else static[1], budget.cut)

    # -- pieces ----------------------------------------------------------------------------
    def _normalised(self, controls: ControlTube) -> tuple[np.ndarray, np.ndarray]:
        z = np.linalg.solve(self.L, (controls.centers - self.ubar.center).T).T
        return z, controls.a

    def _rows(self, ego_initial: Ellipsoid, intruders: list, ells: np.ndarray):
        """Per phase: the ego's affine support along ells (F, N, J, 3) and each intruder's
        nearest point along them, -rho(-ell | intruder), (F, N, J) (m)."""
        egos, nears = [], []
        for f, (g, ks) in enumerate(zip(self.geometries, self.row_ks)):
            if not intruders:           # static rows only: no separation row
                t, n, m = len(ks), self.settings.steps, self.model.m
                egos.append(AffineSupport(ks, np.zeros((t, 0)), np.zeros((t, 0, n, m)), np.zeros((t, 0, n))))
                nears.append(np.zeros((t, 0)))
                continue
            egos.append(affine_support(g, ego_initial, self.ubar.shape, ells[f] @ self.C, ks, self.disturbance))
            nears.append(np.stack([-support_along(t, -ells[f, :, j], g.phase, ks)
                                   for j, t in enumerate(intruders)], axis=1))
        return egos, np.stack(nears)

    def _solve(self, ego_initial, intruders, ells, warm, time_limit=None) -> tuple[ProgramSolution, np.ndarray]:
        """Solve with directions ells; returns the solution and the margins it plans (F, N, J)."""
        s = self.settings
        egos, near = self._rows(ego_initial, intruders, ells)
        const = np.stack([e.const + np.einsum("tpim,m->tp", e.mean, self.ubar.center) for e in egos])
        spread = np.stack([e.spread for e in egos])
        b = near - s.separation - s.buffer - const
        if time_limit is not None and time_limit <= 0:
            raise SolverFailure("deadline passed before the solve started")
        statics = self._statics
        program = self._last_program = self.program(len(intruders), 0 if statics is None else statics.rows)
        static = None if statics is None else self._write_static(program, ego_initial, statics, warm)
        sol = program.solve(ells, spread, b, np.asarray(s.mu), s.smoothness, warm, time_limit, self._progress)
        q, a = self.ubar.center + sol.z @ self.L.T, np.sqrt(np.clip(sol.a, 0, 1) ** 2)
        margins = near - s.separation - np.stack([e.evaluate_at(q, a) for e in egos])
        if static is not None:
            affs, limits, dirs = static
            planned = limits - np.stack([e.evaluate_at(q, a) for e in affs])              # (F, N, K)
            sol = replace(sol, static=(planned, dirs))
        return sol, margins

    def _write_static(self, program: ControlSetProgram, ego_initial: Ellipsoid, statics, warm):
        """Write the static rows (core.program.static_rows) for this solve: per constraint time
        the face normals and, for each obstacle, the direction of largest margin for the tube
        the solve starts from (`warm` (z, a), else Ubar held). Returns the supports (per
        phase), the limits (F, N, K) the supports must stay below (clearance subtracted, no
        buffer) and the directions (F, N, K, 3)."""
        s = self.settings
        tube = self.bound_tube() if warm is None else self.controls_from(*warm)
        affs, limits, dirs = [], [], []
        for g, ks in zip(self.geometries, self.row_ks):
            d = np.broadcast_to(statics.normals, (len(ks), statics.faces, 3))
            lim = np.broadcast_to(statics.offsets, (len(ks), statics.faces))
            if statics.obstacles:
                od = self._obstacle_directions(g, ks, ego_initial, tube, statics.obstacles)      # (N, O, 3)
                near = -np.stack([o.support(-od[:, j]) for j, o in enumerate(statics.obstacles)], axis=1)
                d, lim = np.concatenate([d, od], axis=1), np.concatenate([lim, near], axis=1)
            affs.append(affine_support(g, ego_initial, self.ubar.shape, d @ self.C, ks, self.disturbance))
            limits.append(lim - statics.clearance)
            dirs.append(d)
        limits, dirs = np.stack(limits), np.stack(dirs)
        const = np.stack([e.const + np.einsum("tpim,m->tp", e.mean, self.ubar.center) for e in affs])
        tri_r, tri_i = np.tril_indices(s.steps)
        spread = np.stack([e.spread for e in affs])                                     # (F, N, K, N)
        program.write("static_ell", dirs.transpose(0, 2, 1, 3).ravel())                 # (f, k, r, p)
        program.write("static_spread", spread[:, tri_r, :, tri_i].transpose(1, 2, 0).ravel())
        program.write("static_b", (limits - s.buffer - const).transpose(0, 2, 1).ravel())
        return affs, limits, dirs

    def _obstacle_directions(self, geom, ks, ego_initial: Ellipsoid, controls: ControlTube, obstacles) -> np.ndarray:
        """(T, O, 3): per time of `ks` and obstacle, the direction of largest margin between the
        ego's position set under `controls` and the obstacle, searched from the direction to the
        obstacle's point nearest the ego's centre."""
        parts = grid_sum_parts(geom, ego_initial, controls, self.C, ks, self.disturbance)
        batch = SetBatch.ego_minus_intruders(parts, [o.stacked_sets(geom.phase, ks) for o in obstacles])
        centre = parts[0]
        toward = np.concatenate([unit_rows(o.nearest(centre) - centre) for o in obstacles])   # (O T, 3)
        best, _ = maximise_margin_batch(batch, toward[None])
        return best.reshape(len(obstacles), len(ks), 3).transpose(1, 0, 2)

    def _intruder_sets(self, intruders: list) -> list:
        return [[t.sum_parts(g.phase, ks) for t in intruders] for g, ks in zip(self.geometries, self.row_ks)]

    def _best_directions(self, ego_initial, intr_sets, controls: ControlTube, ells) -> np.ndarray:
        """For the tube `controls`, the direction of largest margin at every row (section 7),
        searched from `ells` (never worse than them)."""
        batch = SetBatch.join([SetBatch.ego_minus_intruders(grid_sum_parts(g, ego_initial, controls, self.C, ks,
                                                                           self.disturbance),
                                                            intr_sets[f])
                               for f, (g, ks) in enumerate(zip(self.geometries, self.row_ks))])
        # One batched search for every (phase, intruder, row), ordered that way.
        starts = ells.transpose(0, 2, 1, 3).reshape(1, -1, ells.shape[-1])
        best, _ = maximise_margin_batch(batch, starts)
        return best.reshape(ells.shape[0], ells.shape[2], ells.shape[1], -1).transpose(0, 2, 1, 3)


def support_along(intruder: IntruderTube, ells: np.ndarray, phase: float, ks) -> np.ndarray:
    """rho(ell_r | intruder position set at design time k_r dt + phase), ells (T, 3) -> (T,)."""
    geom, kk = intruder.grid(phase, ks)
    t = intruder.tube
    return affine_support(geom, t.initial, t.controls.shape, ells[:, None] @ t.model.C, kk,
                          t.disturbance).evaluate(t.controls)[:, 0]
