"""Verification, independent of the optimiser (docs/math.md section 8).

`verify_separation` samples every step of [0, T] on a fine grid (the program only constrains the
grid points t_k) and at each time searches the sphere for the best separating direction. The
margin it reports is the distance between the ego's and the intruder's position sets minus the
separation: it uses no multiplier or status from the solver.

The search starts from the centre-to-centre direction (and, when given, hint directions such as
the program's: a start is only a start, the answer is the search's). Where it finds the sets
apart (a direction with positive gap) that maximum is the global one: the gap -rho(ell | E - I)
is concave and positively homogeneous, so on the part of the sphere where it is positive it has
no other local maximum. Only where the sets overlap is the landscape not concave; there the six
axes are added as starts, so the depth of an overlap is not underestimated by a poor start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.design.directions import SetBatch, axis_starts, maximise_margin_batch, unit_rows
from reach_ca.core.tubes.intruder import IntruderTube
from reach_ca.core.tubes.reach import ReachTube

__all__ = ["SeparationReport", "Verification", "verify_separation", "verify_many"]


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
                      horizon_steps: int | None = None, hints: dict | None = None,
                      overlap_starts: bool = True, exact_below: float = np.inf) -> SeparationReport:
    """Worst margin of `ego` against every intruder over [0, horizon], `samples_per_step` times
    per step (the step ends included). `hints`: {phase (s): (ks (T,), directions (T, J, 3))}
    extra starting directions at times k dt + phase. overlap_starts False skips the axis
    restarts where the search found no direction with a positive gap: a positive margin is still
    proven by its direction, but a negative one may be deeper (or, rarely, not negative) than
    reported, so the report can only err towards a loss of separation; enough for the alerts'
    full-bound check (whether and when separation is lost), not for the tube check.
    exact_below (m): a margin the search has proven above this stops there, so margins above it
    are lower bounds (each with its direction) and those below it exact; the worst margin is
    exact whenever it is below exact_below. 0 is enough to say whether separation holds."""
    return verify_many([Verification(ego, intruders, hints, overlap_starts, exact_below, horizon_steps)],
                       separation, samples_per_step, tolerance)[0]


@dataclass(frozen=True, eq=False)
class Verification:
    """One tube's check for `verify_many`: the ego tube, the intruders, and the arguments of
    verify_separation of the same names."""

    ego: ReachTube
    intruders: list
    hints: dict | None = None
    overlap_starts: bool = True
    exact_below: float = np.inf
    horizon_steps: int | None = None


def verify_many(checks: list[Verification], separation: float, samples_per_step: int = 8,
                tolerance: float = 1e-6) -> list[SeparationReport]:
    """verify_separation of several tubes in one batched search (each row's search is its own,
    so every report is what verify_separation gives for it alone): a plan's tube check and its
    alerts' full-bound check cost one search's overhead, not two."""
    parts = [_problem(c, samples_per_step) for c in checks]
    batch = SetBatch.join([p[0] for p in parts])
    starts = np.concatenate([p[1] if len(p[1]) == 2 else np.concatenate([p[1], np.full_like(p[1], np.nan)])
                             for p in parts], axis=1)
    if not any(c.hints for c in checks):
        starts = starts[:1]
    sizes = [p[0].size for p in parts]
    stop = np.repeat([separation + c.exact_below for c in checks], sizes)
    ell, f = maximise_margin_batch(batch, starts, stop_above=stop)
    restart = np.repeat([c.overlap_starts for c in checks], sizes)
    overlap = np.flatnonzero((f <= 0) & restart)
    if overlap.size:
        dim = ell.shape[1]
        more = np.concatenate([ell[None, overlap], axis_starts(overlap.size, dim)])
        ell[overlap], f[overlap] = maximise_margin_batch(batch.rows(overlap), more, stop_above=stop[overlap])
    out, at = [], 0
    for (_, _, times, count), size in zip(parts, sizes):
        out.append(_report(ell[at:at + size], f[at:at + size], times, count, separation, tolerance))
        at += size
    return out


def _problem(check: Verification, samples_per_step: int):
    """(SetBatch, starts (1 or 2, B, d), sample times per phase, intruder count) of one check:
    every (sample time, intruder) pair is one row, ordered (phase, intruder, time); the ego's
    input-term shapes are stored once per phase, and so are the intruders'."""
    ego, intruders, hints = check.ego, check.intruders, check.hints
    dt = ego.controls.dt
    steps = ego.controls.steps if check.horizon_steps is None else int(check.horizon_steps)
    rows = ego.model.C
    count = len(intruders)
    times, batches, toward, hinted = [], [], [], []
    for phase in np.arange(samples_per_step) * dt / samples_per_step:
        ks = np.arange(0, steps + 1) if phase == 0 else np.arange(0, steps)
        ego_parts = ego.sum_parts(phase, ks, rows)
        hint = _hint(hints, phase, ks, count)
        # An intruder's tube in parts (its classes shared in the batch); other sets (obstacles) stacked.
        parts = all(hasattr(intr, "sum_parts") for intr in intruders)
        isets = [intr.sum_parts(phase, ks) if parts else intr.stacked_sets(phase, ks) for intr in intruders]
        batches.append(SetBatch.ego_minus_intruders(ego_parts, isets))
        near = unit_rows(np.stack([s[0] for s in isets]) - ego_parts[0][None])           # (J, T, 3)
        toward.append(near.reshape(-1, near.shape[-1]))
        hinted.append(toward[-1] if hint is None else
                      np.where(np.isnan(hint), near.transpose(1, 0, 2), hint).transpose(1, 0, 2).reshape(-1, 3))
        times.append(ks * dt + phase)
    starts = np.stack([np.concatenate(toward), np.concatenate(hinted)])
    return SetBatch.join(batches), starts if hints else starts[:1], times, count


def _report(ell, f, times, count, separation, tolerance) -> SeparationReport:
    """The report of one check from its rows' directions and values, sorted by time."""
    margins, dirs, at = [], [], 0
    for ts in times:
        size = len(ts) * count
        margins.append(f[at:at + size].reshape(count, len(ts)).T - separation)
        dirs.append(ell[at:at + size].reshape(count, len(ts), -1).transpose(1, 0, 2))
        at += size
    times = np.concatenate(times)
    order = np.argsort(times, kind="stable")
    times, margins, dirs = times[order], np.concatenate(margins)[order], np.concatenate(dirs)[order]
    i, j = np.unravel_index(np.argmin(margins), margins.shape)
    return SeparationReport(times, margins, dirs, float(margins[i, j]), float(times[i]), int(j), tolerance)


def _hint(hints: dict | None, phase: float, ks: np.ndarray, count: int) -> np.ndarray | None:
    """Hint directions (T, J, 3) for these times, NaN where there is none."""
    if not hints:
        return None
    for ph, (hk, hd) in hints.items():
        if abs(ph - phase) < 1e-9 and hd.shape[1] == count:
            out = np.full((len(ks), count, hd.shape[2]), np.nan)
            hk = np.asarray(hk, dtype=int)
            row = np.full(max(int(ks.max(initial=0)), int(hk.max(initial=0))) + 1, -1)
            row[hk] = np.arange(len(hk))                  # row of each hinted time index, -1: none
            at = row[ks]
            out[at >= 0] = hd[at[at >= 0]]
            return out
    return None
