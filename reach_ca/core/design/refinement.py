"""Direction refinement of one design (docs/math.md section 7) and what it may spend.

`Refinement` alternates from a first solve: the directions of largest margin for the tube of the
current solution, then a solve with them, until the refine tolerance, the rounds, a solver failure
or the budget stops it; when the paper's nominal directions stall short of the rows, it starts
again from the directions across them (`restart_across`).

`Budget` is what one design may spend, in two independent limits: program solves, counted
(`max_solves`; the core loop's limit: a count decides the same on any machine under any load),
and wall time (`deadline` s; the avoider node's, where real time matters; the clock is read for a
decision only when a deadline is given). Either stops the refinement before it would overrun, and
says why (`Budget.cut`, carried to Design.cut). The solve and search times are measured in any
case, for the record only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from reach_ca.core.base.errors import InvalidInput, SolverFailure
from reach_ca.core.design.directions import unit_rows
from reach_ca.core.design.program import ProgramSolution

__all__ = ["Budget", "Run", "Refinement", "across"]


class Budget:
    """What one design may still spend, and what it spent.

    deadline: s of wall time from this budget's creation (None: no wall-clock reading decides
    anything). max_solves: the most program solves of the design, its first included (None: no
    count limit beyond the rounds and starts). Totals: solves, solve_time and refine_time (s,
    measured, recorded only); cut: the first reason the refinement stopped early ('' when none)."""

    def __init__(self, deadline: float | None = None, max_solves: int | None = None):
        if max_solves is not None and int(max_solves) < 1:
            raise InvalidInput(f"max_solves: expected an integer >= 1 (the first solve) or None, got {max_solves}")
        self.deadline = None if deadline is None else float(deadline)
        self.max_solves = None if max_solves is None else int(max_solves)
        self._started = None if deadline is None else time.perf_counter()
        self.solves, self.solve_time, self.refine_time = 0, 0.0, 0.0
        self.cut = ""

    def time_left(self) -> float | None:
        """Wall seconds left (the solver's time limit), None without a deadline."""
        if self._started is None:
            return None
        return self.deadline - (time.perf_counter() - self._started)

    def spent(self, sol: ProgramSolution) -> None:
        """Count one solve that returned."""
        self.solves += 1
        self.solve_time += sol.solve_time

    def room(self, solves: int, per_solve: float, what: str) -> bool:
        """Whether `solves` more solves, of about `per_solve` s each, fit (the wall rule keeps
        twice that time: a solve can take longer than the last one). When they do not, `cut`
        says so (`what`: what they were for)."""
        if self.max_solves is not None and self.solves + solves > self.max_solves:
            return self.stop(f"solve budget: {self.solves} of {self.max_solves} solves spent, {what} needs {solves}")
        left = self.time_left()
        if left is not None and left < 2 * solves * per_solve:
            return self.stop(f"deadline: {1e3 * max(left, 0.0):.1f} ms of {1e3 * self.deadline:.0f} ms left, "
                             f"{what} needs about {1e3 * 2 * solves * per_solve:.1f} ms")
        return True

    def stop(self, why: str) -> bool:
        """Note why the refinement stops (the first reason is kept); returns False."""
        self.cut = self.cut or why
        return False


@dataclass(eq=False)
class Run:
    """One alternation: its current solution, directions (F, N, J, 3), planned margins (F, N, J)
    and the objective of every solve along it."""

    sol: ProgramSolution
    ells: np.ndarray
    margins: np.ndarray
    history: list


class Refinement:
    """The alternation of one design (docs/math.md section 7). `designer`: the ControlSetDesigner
    (its `_solve`, `_best_directions` and `controls_from`); ego_initial, intruders and their
    stacked sets `intr_sets` are the design's; `budget` is shared with the design's first solve."""

    def __init__(self, designer, ego_initial, intruders: list, intr_sets: list, budget: Budget):
        self.designer, self.ego_initial, self.intruders, self.intr_sets = designer, ego_initial, intruders, intr_sets
        self.budget = budget

    def alternate(self, run: Run, rounds: int) -> None:
        """Up to `rounds` of section 7 from `run`: directions of largest margin for its tube, then
        a solve with them; stops at the refine tolerance, a solver failure or the budget. Updates
        `run` (kept only where the objective did not drop) and the budget's totals."""
        d, b = self.designer, self.budget
        for done in range(rounds):
            if not b.room(1, run.sol.solve_time, f"refinement round {done + 1} of {rounds}"):
                break
            t0 = time.perf_counter()
            new_ells = d._best_directions(self.ego_initial, self.intr_sets, d.controls_from(run.sol.z, run.sol.a),
                                          run.ells)
            b.refine_time += time.perf_counter() - t0
            try:
                new, new_margins = d._solve(self.ego_initial, self.intruders, new_ells, (run.sol.z, run.sol.a),
                                            b.time_left())
            except SolverFailure as exc:
                # Keep the solution we have; refinement is an improvement, not a need.
                b.stop(f"refinement round {done + 1} of {rounds} failed: {exc}")
                break
            b.spent(new)
            run.history.append(new.objective)
            gain = new.objective - run.sol.objective
            # The old solution is feasible for the new directions, so a drop is solver noise.
            if gain >= -1e-7 * max(1.0, abs(run.sol.objective)):
                run.sol, run.ells, run.margins = new, new_ells, new_margins
            if gain <= d.settings.refine_tol * max(1.0, abs(run.sol.objective)):
                break

    def restart_across(self, run: Run, nominal: np.ndarray, rounds: int) -> tuple[Run, int]:
        """From the paper's directions the alternation can stall short of the rows where the
        centres close head on along them; the escape is across. Alternate again from each
        direction set perpendicular to `nominal` while the budget allows, until one meets every
        row; returns the run with the best objective and the number of starts used."""
        b, starts, first_time = self.budget, 1, run.sol.solve_time
        others = across(nominal)
        for i, other in enumerate(others):
            if not b.room(rounds + 1, first_time, f"perpendicular start {i + 1} of {len(others)}"):
                break
            try:
                first, first_margins = self.designer._solve(self.ego_initial, self.intruders, other, None,
                                                            b.time_left())
            except SolverFailure as exc:
                b.stop(f"perpendicular start {i + 1} of {len(others)} failed: {exc}")
                break
            starts += 1
            b.spent(first)
            alt = Run(first, other, first_margins, [first.objective])
            self.alternate(alt, rounds)
            if alt.sol.objective > run.sol.objective + 1e-7 * max(1.0, abs(run.sol.objective)):
                run = alt
            if run.sol.shortfall <= 1e-6:
                break
        return run, starts


def across(ells: np.ndarray) -> list[np.ndarray]:
    """Directions perpendicular to `ells` (..., 3): +-h with h = unit(e_z x ell) (sideways), and
    +-v with v = unit(ell x h) (up or down across ell)."""
    up = np.array([0.0, 0.0, 1.0])
    h = unit_rows(np.cross(up, ells))
    v = unit_rows(np.cross(ells, h))
    return [h, -h, v, -v]
