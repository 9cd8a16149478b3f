"""Verification, independent of the optimiser (MATH.md section 8).

`verify_separation` samples every step of [0, T] on a fine grid (the program only constrains the
grid points t_k) and at each time searches the sphere for the best separating direction, starting
from the centre-to-centre direction and the six axes. The margin it reports is the distance
between the ego's and the intruder's position sets minus the separation: it uses no direction,
multiplier or status from the solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .directions import axis_starts, difference, maximise_margin, unit_rows
from .intruder import IntruderTube
from .reach import ReachTube

__all__ = ["SeparationReport", "verify_separation"]


@dataclass(frozen=True, eq=False)
class SeparationReport:
    """times (S,) s; margins (S, J) m (set distance minus separation; < 0: too close or overlap);
    worst_margin, worst_time, worst_intruder: the minimum over both axes; directions (S, J, 3)
    the separating directions found. `safe` is worst_margin >= -tolerance."""

    times: np.ndarray
    margins: np.ndarray
    directions: np.ndarray
    worst_margin: float
    worst_time: float
    worst_intruder: int
    tolerance: float

    @property
    def safe(self) -> bool:
        return self.worst_margin >= -self.tolerance


def verify_separation(ego: ReachTube, intruders: list[IntruderTube], separation: float,
                      samples_per_step: int = 8, tolerance: float = 1e-6,
                      horizon_steps: int | None = None) -> SeparationReport:
    """Worst margin of `ego` against every intruder over [0, horizon], `samples_per_step` times
    per step (the step ends included)."""
    dt = ego.controls.dt
    steps = ego.controls.steps if horizon_steps is None else int(horizon_steps)
    rows = ego.model.C
    times, margins, dirs = [], [], []
    for phase in np.arange(samples_per_step) * dt / samples_per_step:
        ks = np.arange(0, steps + 1) if phase == 0 else np.arange(0, steps)
        ego_sets = ego.stacked_sets(phase, ks, rows)
        cols_m, cols_d = [], []
        for intr in intruders:
            isets = intr.stacked_sets(phase, ks)
            c, q, w = difference(ego_sets, isets)
            toward = unit_rows(isets[0] - ego_sets[0])
            starts = np.concatenate([toward[None], axis_starts(len(ks), rows.shape[0])])
            ell, f = maximise_margin(c, q, w, starts)
            cols_m.append(f - separation)
            cols_d.append(ell)
        times.append(ks * dt + phase)
        margins.append(np.stack(cols_m, axis=1))
        dirs.append(np.stack(cols_d, axis=1))
    times = np.concatenate(times)
    order = np.argsort(times, kind="stable")
    times, margins, dirs = times[order], np.concatenate(margins)[order], np.concatenate(dirs)[order]
    i, j = np.unravel_index(np.argmin(margins), margins.shape)
    return SeparationReport(times, margins, dirs, float(margins[i, j]), float(times[i]), int(j), tolerance)
