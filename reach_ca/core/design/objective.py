"""The program's objectives (docs/math.md section 17) and the numbers a solve pushes for them.

'size' is the paper's: the sets as large as possible. 'progress' weighs the size against the
deviation of the ego's mean path from the goal-directed one (one weight, progress_weight, states
the trade). 'lexicographic' asks first for the largest sets and then for the smallest deviation:
two solves of the same compiled program, the first with the size objective alone, the second
with the progress objective and every step's size held at least (1 - floor_tolerance) of what the
first found (the size rows' right-hand sides, 'size_floor', written between the two and put back
after). No weight is needed, at the price of a second solve per design solve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from reach_ca.core.base.errors import InvalidInput, SolverFailure

__all__ = ["OBJECTIVES", "ProgressTerms", "lexicographic_solve"]

# 'size': the paper's objective (the sets as large as possible); 'progress': the size less the
# deviation of the ego's mean path from the goal-directed one; 'lexicographic': the largest sets
# first, then the smallest deviation among them.
OBJECTIVES = ("size", "progress", "lexicographic")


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
    flying backwards costs more than stepping aside and flying ahead earns nothing.
    floor_tolerance: None for the weighted form; a number in [0, 1) for the lexicographic one
    (the share of each step's largest size the deviation may take back)."""

    y_nominal: np.ndarray
    weight: float
    pull: np.ndarray
    lag_weight: float = 0.0
    direction: tuple = (0.0, 0.0, 0.0)
    floor_tolerance: float | None = None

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
        if self.floor_tolerance is not None and not 0.0 <= self.floor_tolerance < 1.0:
            raise InvalidInput(f"ProgressTerms floor_tolerance: expected None or a number in [0, 1), got "
                               f"{self.floor_tolerance}")


def lexicographic_solve(impl, ells, spread, b, mu, smooth, warm, time_limit, progress: ProgressTerms):
    """The lexicographic form on the assembled program `impl` (core.design.program's
    _SocClarabel): the size objective alone, then the progress objective with a_k >= (1 - tol)
    a*_k. Returns what impl.solve returns, for the second solve; the time limit covers both."""
    started = time.perf_counter()
    first = impl.solve(ells, spread, b, mu, smooth, warm, time_limit, None)
    floor = (1.0 - progress.floor_tolerance) * np.clip(first[1], 0.0, 1.0)
    left = None if time_limit is None else time_limit - (time.perf_counter() - started)
    if left is not None and left <= 0:
        raise SolverFailure("lexicographic objective: no time left for the deviation's solve after the size's")
    impl.write("size_floor", -floor)
    try:
        return impl.solve(ells, spread, b, mu, smooth, warm, left, replace(progress, floor_tolerance=None))
    finally:
        impl.write("size_floor", np.zeros_like(floor))
