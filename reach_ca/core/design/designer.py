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
from dataclasses import dataclass, replace

import numpy as np

from reach_ca.core.base.checks import as_positive
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.design.directions import SetBatch, maximise_margin_batch, unit_rows
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput, SolverFailure
from reach_ca.core.tubes.intruder import IntruderTube
from reach_ca.core.dynamics.models import LinearModel
from reach_ca.core.design.program import BACKENDS, CONTAINMENT_FORMS, ControlSetProgram, ProgramSolution, static_rows
from reach_ca.core.tubes.reach import (DEFAULT_NODES, AffineSupport, ReachTube, affine_support, grid_centers, grid_geometry,
                    grid_sum_parts)

__all__ = ["DesignSettings", "Design", "ControlSetDesigner", "DIRECTION_MODES", "as_intruder"]

DIRECTION_MODES = ("fixed", "refine")
CONSTRAINT_SPACING = 0.125  # s: the largest gap between separation rows when chosen automatically


@dataclass(frozen=True)
class DesignSettings:
    """dt (s), steps N, separation (m, between the two vehicles' position sets), buffer (m, added
    to the separation in the program only; the verifier checks the plain separation), mu (N,)
    the size weights (paper's mu_k), smoothness (w_smooth), containment 'soc' | 'lmi', directions
    'fixed' (paper: from the nominal trajectories) | 'refine' (alternate, section 7),
    refine_iterations (max), refine_tol (relative objective gain to stop), constraint_phases
    (rows per step: 1 = the paper's grid points only; 0 = automatic, rows at most
    CONSTRAINT_SPACING apart), nodes (Gauss-Legendre points per step),
    max_intruders (the most intruders one design takes), penalty (exact-penalty weight per metre
    of shortfall), backend (the program's implementation, program.BACKENDS: 'auto' assembles the
    SOC form for Clarabel and states the LMI form in CVXPY)."""

    dt: float = 0.25
    steps: int = 20
    separation: float = 1.0
    buffer: float = 0.005
    mu: tuple = ()
    smoothness: float = 0.1
    containment: str = "soc"
    directions: str = "refine"
    refine_iterations: int = 5
    refine_tol: float = 1e-4
    constraint_phases: int = 0
    nodes: int = DEFAULT_NODES
    max_intruders: int = 8
    penalty: float = 1e3
    backend: str = "auto"

    def __post_init__(self):
        as_positive(self.dt, "dt")
        as_positive(self.separation, "separation", allow_zero=True)
        as_positive(self.buffer, "buffer", allow_zero=True)
        as_positive(self.smoothness, "smoothness", allow_zero=True)
        as_positive(self.penalty, "penalty")
        if int(self.constraint_phases) < 0:
            raise InvalidInput(f"constraint_phases: expected 0 (automatic) or an integer >= 1, got {self.constraint_phases}")
        object.__setattr__(self, "constraint_phases", int(self.constraint_phases))
        for name in ("steps", "max_intruders", "nodes"):
            if int(getattr(self, name)) < 1:
                raise InvalidInput(f"{name}: expected an integer >= 1, got {getattr(self, name)}")
            object.__setattr__(self, name, int(getattr(self, name)))
        if int(self.refine_iterations) < 0:
            raise InvalidInput(f"refine_iterations: expected an integer >= 0, got {self.refine_iterations}")
        if self.containment not in CONTAINMENT_FORMS:
            raise InvalidInput(f"containment: expected one of {CONTAINMENT_FORMS}, got {self.containment!r}")
        if self.backend not in BACKENDS:
            raise InvalidInput(f"backend: expected one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "clarabel" and self.containment != "soc":
            raise InvalidInput("backend 'clarabel' assembles the SOC form only; containment 'lmi' needs 'cvxpy' or 'auto'")
        if self.directions not in DIRECTION_MODES:
            raise InvalidInput(f"directions: expected one of {DIRECTION_MODES}, got {self.directions!r}")
        mu = np.ones(self.steps) if len(self.mu) == 0 else np.asarray(self.mu, dtype=float)
        if mu.shape != (self.steps,) or np.any(mu < 0) or not np.all(np.isfinite(mu)):
            raise InvalidInput(f"mu: expected {self.steps} finite weights >= 0, got shape {np.shape(self.mu)}")
        object.__setattr__(self, "mu", tuple(float(v) for v in mu))

    @property
    def rows_per_step(self) -> int:
        """F: constraint_phases, or when 0 the fewest that keep rows CONSTRAINT_SPACING apart
        (derived, not stored, so dataclasses.replace(settings, dt=...) re-derives it)."""
        if self.constraint_phases > 0:
            return self.constraint_phases
        return max(1, int(np.ceil(self.dt / CONSTRAINT_SPACING - 1e-9)))

    @property
    def phases(self) -> np.ndarray:
        """The constraint phases (s) within a step: 0, dt/F, ..., (F-1) dt/F."""
        f = self.rows_per_step
        return np.arange(f) * self.dt / f


@dataclass(frozen=True, eq=False)
class Design:
    """The result of one update.

    controls: the designed ControlTube (physical input units). directions (F, N, J, 3): the unit
    separating directions of the last solve, per constraint phase, row and intruder (row r of
    phase 0 is t = (r+1) dt; of phase f > 0, t = r dt + f dt / F). planned_margin (F, N, J):
    distance minus separation along them (m; the program's view, not the verifier's).
    shortfall: the largest slack (m), 0 when the program found a design meeting every row.
    binding: (time s, intruder index) of the smallest planned margin. objective_fixed: the
    optimum with the first directions; objective: after refinement; history: the objective of
    every solve along the alternation kept, in order. solve_time: solver wall time of all solves
    (s); refine_time: direction searches (s); solutions: the number of solves. starts: the
    direction starts alternated from (1: the given or nominal ones; more when a design from the
    nominal ones fell short and the perpendicular starts were tried, see `design`).
    static_margin (F, N, K): with static constraints (core.static), the planned margin of every
    face and obstacle row (m, clearance subtracted; the program's view, not the verifier's), and
    static_directions (F, N, K, 3) the rows' directions (the face normals, the obstacles' searched
    directions); None without.
    """

    controls: ControlTube
    directions: np.ndarray
    planned_margin: np.ndarray
    shortfall: float
    binding: tuple
    objective_fixed: float
    objective: float
    history: tuple
    solve_time: float
    refine_time: float
    solutions: int
    starts: int = 1
    static_margin: np.ndarray | None = None
    static_directions: np.ndarray | None = None

    @property
    def refinement_gain(self) -> float:
        return self.objective - self.objective_fixed

    @property
    def feasible(self) -> bool:
        """The program met every separation row without slack."""
        return self.shortfall <= 1e-6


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
        self.families = tuple(families)
        self._written: dict[str, np.ndarray] = {}
        self._statics = None          # the static constraints of the design under way (design frame)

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
            prog = ControlSetProgram(self.lifts, self.model.m, intruders, s.containment, s.penalty, s.backend, extra)
            for name, values in self._written.items():
                prog.write(name, values)
            self._programs[key] = prog
        return self._programs[key]

    def write(self, name: str, values) -> None:
        """Set the parametric numbers `name` of a constraint family in every program, built or
        yet to be built (kept until written again)."""
        values = np.asarray(values, dtype=float)
        for prog in self._programs.values():
            prog.write(name, values)
        self._written[name] = values.copy()

    # -- tubes ---------------------------------------------------------------------------
    def bound_tube(self) -> ControlTube:
        """Ubar held over the horizon (read-only, built once)."""
        if self._bound is None:
            self._bound = ControlTube.constant(self.ubar, self.settings.dt, self.settings.steps)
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
               refine_when_short: bool = False, statics=None) -> Design:
        """Solve for the control sets. `intruders`: IntruderTube (or ReachTube, read from its
        start) per intruder. `directions` (F, N, J, 3) replaces the paper's nominal ones (e.g. the
        previous update's, shifted). `warm`: a tube expected to be near the answer (the previous
        update's, shifted to this start); with directions 'refine' the first solve already uses
        the directions of largest margin for it, so in a receding horizon the alternation of
        docs/math.md section 7 goes on across updates and `refine_iterations` can be 0 online.
        `deadline` (s of wall time for the whole call, not counting the one-time build of the
        program for a new number of intruders): the first solve gets what is left of it as its
        time limit (SolverFailure past it); refinement stops early rather than overrun it.
        `refine_iterations` overrides the settings' for this call. `refine_when_short`: when the
        first solve cannot meet every row with the directions given (directions carried over from
        an earlier update go stale when the geometry jumps, e.g. a re-associated track), refine
        at least one round even if `refine_iterations` is 0.

        With directions 'refine' and no directions given (a first design, or the first with a
        new set of tracks), an alternation from the nominal directions that still falls short of
        its rows is run again from the directions perpendicular to the nominal ones (sideways
        both ways, then up and down across them), within the deadline, until one meets every
        row; the design with the best objective is kept. Where the centres close head on the
        nominal directions point along the closing line, and the alternation from them can stall
        far from a design that exists (measured: head-on at zero offset, -1.78 m against +5.1 mm
        verified).

        `statics`: core.static.StaticConstraints in the design frame (geofence faces, altitude
        limits, obstacles), rows of every constraint time sharing the shortfall with the
        separation rows (docs/math.md section 13); the obstacles' directions are searched for
        the tube each solve starts from (the warm tube, the previous solve's, or Ubar held). With
        static constraints and no intruder, the sets are designed against the static constraints
        alone (`binding` then names intruder -1)."""
        self._statics = statics if statics else None
        try:
            if not intruders and self._statics is not None:
                return self._design_static_only(ego_initial, warm, deadline)
            return self._design(ego_initial, intruders, directions, warm, deadline, refine_iterations,
                                refine_when_short)
        finally:
            self._statics = None

    def _design_static_only(self, ego_initial: Ellipsoid, warm: ControlTube | None, deadline) -> Design:
        """No intruder, only static rows: one solve (from `warm` or Ubar held), and with
        obstacles one more from its own tube (their directions searched again), the better kept."""
        s = self.settings
        if ego_initial.dim != self.model.n:
            raise InvalidInput(f"design: ego initial set has dimension {ego_initial.dim}, expected {self.model.n}")
        self.program(0, self._statics.rows)
        started = time.perf_counter()
        shape = (len(s.phases), s.steps, 0)
        empty = np.zeros(shape + (3,))
        warm_za = None if warm is None else self._normalised(warm)
        sol, margins = self._solve(ego_initial, [], empty, warm_za, deadline)
        history, solves, solve_time = [sol.objective], 1, sol.solve_time
        if self._statics.obstacles:
            left = None if deadline is None else deadline - (time.perf_counter() - started)
            if left is None or left > 2 * sol.solve_time:
                try:
                    again, _ = self._solve(ego_initial, [], empty, (sol.z, sol.a), left)
                    solves, solve_time = 2, solve_time + again.solve_time
                    history.append(again.objective)
                    if again.objective >= sol.objective - 1e-7 * max(1.0, abs(sol.objective)):
                        sol = again
                except SolverFailure:
                    pass
        planned, dirs = sol.static
        f, r, _ = np.unravel_index(np.argmin(planned), planned.shape)
        return Design(self.controls_from(sol.z, sol.a), empty, margins, sol.shortfall,
                      (float(self.row_times()[f, r]), -1), history[0], sol.objective, tuple(history), solve_time,
                      0.0, solves, 1, planned, dirs)

    def _design(self, ego_initial, intruders, directions, warm, deadline, refine_iterations, refine_when_short):
        self.program(len(intruders), 0 if self._statics is None else self._statics.rows)
        started = time.perf_counter()

        def left() -> float | None:
            return None if deadline is None else deadline - (time.perf_counter() - started)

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
        nominal = None
        if directions is None:
            ells = nominal = self.nominal_directions(ego_initial, intruders)
        elif np.shape(directions) != want:
            raise InvalidInput(f"design: expected directions of shape {want}, got {np.shape(directions)}")
        else:
            ells = unit_rows(np.asarray(directions, dtype=float))
        intr_sets = None
        refine_time = 0.0
        warm_za = None
        if warm is not None:
            warm_za = self._normalised(warm)
            if s.directions == "refine":
                t0 = time.perf_counter()
                intr_sets = self._intruder_sets(intruders)
                ells = self._best_directions(ego_initial, intr_sets, warm, ells)
                refine_time += time.perf_counter() - t0

        sol, margins = self._solve(ego_initial, intruders, ells, warm_za, left())
        run = _Run(sol, ells, margins, [sol.objective])
        totals = {"solve": sol.solve_time, "refine": refine_time, "solves": 1}
        objective_fixed = sol.objective
        rounds = s.refine_iterations if refine_iterations is None else int(refine_iterations)
        if refine_when_short and sol.shortfall > 1e-6:
            rounds = max(rounds, 1)
        starts = 1
        if s.directions == "refine" and rounds > 0:
            intr_sets = intr_sets or self._intruder_sets(intruders)
            self._alternate(run, ego_initial, intruders, intr_sets, rounds, left, totals)
            if nominal is not None and run.sol.shortfall > 1e-6:
                run, starts = self._restart_across(run, nominal, ego_initial, intruders, intr_sets, rounds, left,
                                                   totals)
        sol, ells, margins = run.sol, run.ells, run.margins
        f, r, j = np.unravel_index(np.argmin(margins), margins.shape)
        binding = (float(self.row_times()[f, r]), int(j))
        static = sol.static
        return Design(self.controls_from(sol.z, sol.a), ells, margins, sol.shortfall, binding, objective_fixed,
                      sol.objective, tuple(run.history), totals["solve"], totals["refine"], totals["solves"], starts,
                      None if static is None else static[0], None if static is None else static[1])

    def _restart_across(self, run: "_Run", nominal, ego_initial, intruders, intr_sets, rounds: int, left,
                        totals: dict) -> tuple["_Run", int]:
        """From the paper's directions the alternation can stall short of the rows where the
        centres close head on along them; the escape is across. Alternate again from each
        direction set perpendicular to `nominal` while the deadline allows, until one meets every
        row; returns the run with the best objective and the number of starts used."""
        starts, first_time = 1, run.sol.solve_time
        for other in _across(nominal):
            budget = left()
            if budget is not None and budget < 2 * (rounds + 1) * first_time:
                break
            try:
                first, first_margins = self._solve(ego_initial, intruders, other, None, left())
            except SolverFailure:
                break
            starts += 1
            totals["solve"] += first.solve_time
            totals["solves"] += 1
            alt = _Run(first, other, first_margins, [first.objective])
            self._alternate(alt, ego_initial, intruders, intr_sets, rounds, left, totals)
            if alt.sol.objective > run.sol.objective + 1e-7 * max(1.0, abs(run.sol.objective)):
                run = alt
            if run.sol.shortfall <= 1e-6:
                break
        return run, starts

    def _alternate(self, run: "_Run", ego_initial, intruders, intr_sets, rounds: int, left, totals: dict) -> None:
        """Up to `rounds` of docs/math.md section 7 from `run`: directions of largest margin for its
        tube, then a solve with them; stops at the refine tolerance, a solver failure or the
        deadline. Updates `run` (kept only where the objective did not drop) and `totals`."""
        s = self.settings
        for _ in range(rounds):
            budget = left()
            if budget is not None and budget < 2 * run.sol.solve_time:
                break
            t0 = time.perf_counter()
            new_ells = self._best_directions(ego_initial, intr_sets, self.controls_from(run.sol.z, run.sol.a), run.ells)
            totals["refine"] += time.perf_counter() - t0
            try:
                new, new_margins = self._solve(ego_initial, intruders, new_ells, (run.sol.z, run.sol.a), left())
            except SolverFailure:
                break  # keep the solution we have; refinement is an improvement, not a need
            totals["solves"] += 1
            totals["solve"] += new.solve_time
            run.history.append(new.objective)
            gain = new.objective - run.sol.objective
            # The old solution is feasible for the new directions, so a drop is solver noise.
            if gain >= -1e-7 * max(1.0, abs(run.sol.objective)):
                run.sol, run.ells, run.margins = new, new_ells, new_margins
            if gain <= s.refine_tol * max(1.0, abs(run.sol.objective)):
                break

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
            egos.append(affine_support(g, ego_initial, self.ubar.shape, ells[f] @ self.C, ks))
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
        program = self.program(len(intruders), 0 if statics is None else statics.rows)
        static = None if statics is None else self._write_static(program, ego_initial, statics, warm)
        sol = program.solve(ells, spread, b, np.asarray(s.mu), s.smoothness, warm, time_limit)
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
            affs.append(affine_support(g, ego_initial, self.ubar.shape, d @ self.C, ks))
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
        parts = grid_sum_parts(geom, ego_initial, controls, self.C, ks)
        batch = SetBatch.ego_minus_intruders(parts, [o.stacked_sets(geom.phase, ks) for o in obstacles])
        centre = parts[0]
        toward = np.concatenate([unit_rows(o.nearest(centre) - centre) for o in obstacles])   # (O T, 3)
        best, _ = maximise_margin_batch(batch, toward[None])
        return best.reshape(len(obstacles), len(ks), 3).transpose(1, 0, 2)

    def _intruder_sets(self, intruders: list) -> list:
        return [[t.stacked_sets(g.phase, ks) for t in intruders] for g, ks in zip(self.geometries, self.row_ks)]

    def _best_directions(self, ego_initial, intr_sets, controls: ControlTube, ells) -> np.ndarray:
        """For the tube `controls`, the direction of largest margin at every row (section 7),
        searched from `ells` (never worse than them)."""
        batch = SetBatch.join([SetBatch.ego_minus_intruders(grid_sum_parts(g, ego_initial, controls, self.C, ks),
                                                            intr_sets[f])
                               for f, (g, ks) in enumerate(zip(self.geometries, self.row_ks))])
        # One batched search for every (phase, intruder, row), ordered that way.
        starts = ells.transpose(0, 2, 1, 3).reshape(1, -1, ells.shape[-1])
        best, _ = maximise_margin_batch(batch, starts)
        return best.reshape(ells.shape[0], ells.shape[2], ells.shape[1], -1).transpose(0, 2, 1, 3)


@dataclass(eq=False)
class _Run:
    """One alternation: its current solution, directions (F, N, J, 3), planned margins and the
    objective of every solve along it."""

    sol: ProgramSolution
    ells: np.ndarray
    margins: np.ndarray
    history: list


def _across(ells: np.ndarray) -> list[np.ndarray]:
    """Directions perpendicular to `ells` (..., 3): +-h with h = unit(e_z x ell) (sideways), and
    +-v with v = unit(ell x h) (up or down across ell)."""
    up = np.array([0.0, 0.0, 1.0])
    h = unit_rows(np.cross(up, ells))
    v = unit_rows(np.cross(ells, h))
    return [h, -h, v, -v]


def support_along(intruder: IntruderTube, ells: np.ndarray, phase: float, ks) -> np.ndarray:
    """rho(ell_r | intruder position set at design time k_r dt + phase), ells (T, 3) -> (T,)."""
    geom, kk = intruder.grid(phase, ks)
    t = intruder.tube
    return affine_support(geom, t.initial, t.controls.shape, ells[:, None] @ t.model.C, kk).evaluate(t.controls)[:, 0]
