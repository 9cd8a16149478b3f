"""Graded alerts per track, from the tubes the avoider already has (docs/math.md section 14).

Levels, lowest first (ALERT_LEVELS), for one track at one plan:

- none:       the ego's tube under the full bound Ubar (the undesigned encounter) stays at least
              the separation from the track's tube over the whole horizon;
- preventive: that full-bound tube comes closer than the separation within the horizon: the
              sets must be designed around this track (time to loss of separation: the first
              time the full-bound margin is negative);
- corrective: as preventive, and the designed sets had to shrink below `corrective_fraction`
              of the bound to stay clear: their mean size (1/N) sum_k alpha_k. (Not the smallest
              alpha_k: the optimum shrinks the first steps to about 0 whenever any avoidance is
              needed, since early inputs have the most leverage, so the smallest one would make
              every preventive alert corrective.)
- warning:    no safe set exists: the verified margin of the best design against this track is
              negative (time to loss of separation: the first time it is, under that design).

`assess` computes the levels of one plan (the raw levels); `AlertFilter` turns the raw levels
into the ones shown, DAIDALUS-style: a higher level is shown once it has been computed for
`persistence` seconds without a break (0: at once), and the shown level is lowered only after
the computed level has stayed below it for `hysteresis` seconds, so a level does not flicker
from one update to the next. Times are on the plan clock (s).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.base.checks import as_positive
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.verify import SeparationReport, Verification, verify_many

__all__ = ["ALERT_LEVELS", "AlertSettings", "Assessment", "Alert", "assess", "AlertFilter", "level_rank",
           "full_bound_check", "full_bound_report"]

ALERT_LEVELS = ("none", "preventive", "corrective", "warning")


def level_rank(level: str) -> int:
    """0 (none) .. 3 (warning)."""
    return ALERT_LEVELS.index(level)


@dataclass(frozen=True)
class AlertSettings:
    """corrective_fraction in (0, 1]: a plan whose mean alpha_k is below it counts as
    corrective for the tracks its full-bound tube meets. hysteresis (s): how long the computed
    level must stay below the shown one before the shown one is lowered. persistence (s): how
    long a higher computed level must last before it is shown (0: at once)."""

    corrective_fraction: float = 0.5
    hysteresis: float = 1.0
    persistence: float = 0.0

    def __post_init__(self):
        if not 0 < float(self.corrective_fraction) <= 1:
            raise InvalidInput(f"corrective_fraction: expected a fraction in (0, 1], got {self.corrective_fraction}")
        as_positive(self.hysteresis, "alert hysteresis", allow_zero=True)
        as_positive(self.persistence, "alert persistence", allow_zero=True)


@dataclass(frozen=True)
class Assessment:
    """The raw level of one track at one plan: level (ALERT_LEVELS), time_to_loss (s from the
    plan's start to the first loss of separation the level refers to; None: none within the
    horizon), bound_margin (m, the full-bound tube's worst margin against the track), design_margin
    (m, the designed tube's verified worst margin; None: no design), mean_alpha (the designed
    sets' mean alpha_k; None: no design)."""

    track_id: str
    level: str
    time_to_loss: float | None
    bound_margin: float
    design_margin: float | None
    mean_alpha: float | None


@dataclass(frozen=True)
class Alert:
    """The level shown for one track: level (after hysteresis and persistence), computed (this
    plan's raw level), time_to_loss (s, of the raw assessment; None: no loss within the horizon
    or not assessed this plan), since (s, plan clock: when the shown level was raised)."""

    track_id: str
    level: str
    computed: str
    time_to_loss: float | None
    since: float

    @property
    def rank(self) -> int:
        return level_rank(self.level)

    def describe(self) -> str:
        ttl = "" if self.time_to_loss is None else f", loss of separation in {self.time_to_loss:.2f} s"
        held = "" if self.computed == self.level else f" (computed {self.computed}, held)"
        return f"{self.track_id}: {self.level}{held}{ttl}"


def _first_negative(times: np.ndarray, margins: np.ndarray, tol: float) -> np.ndarray:
    """Per column j of margins (S, J): the first time whose margin is below -tol, NaN if none."""
    below = margins < -tol
    first = np.argmax(below, axis=0)
    return np.where(below.any(axis=0), times[first], np.nan)


def assess(track_ids, bound_report, design_report=None, mean_alpha: float | None = None,
           settings: AlertSettings = AlertSettings(), tolerance: float = 1e-6) -> dict:
    """The raw levels {track id: Assessment} of one plan. bound_report: the verifier's report
    (core.verify.SeparationReport) of the full-bound tube against the tracks' tubes, columns in
    the order of track_ids; design_report: the same for the designed tube (None: no design this
    plan, e.g. a fallback, so no warning can be told from a failed design); mean_alpha: the
    designed sets' mean alpha_k."""
    ids = list(track_ids)
    if bound_report.margins.shape[1] != len(ids):
        raise InvalidInput(f"assess: {len(ids)} track ids for a report of {bound_report.margins.shape[1]} intruders")
    b_ttl = _first_negative(bound_report.times, bound_report.margins, tolerance)
    b_worst = bound_report.margins.min(axis=0)
    d_ttl = d_worst = None
    if design_report is not None:
        d_ttl = _first_negative(design_report.times, design_report.margins, tolerance)
        d_worst = design_report.margins.min(axis=0)
    out = {}
    for j, tid in enumerate(ids):
        ttl = None
        if d_worst is not None and d_worst[j] < -tolerance:
            level, ttl = "warning", float(d_ttl[j])
        elif b_worst[j] < -tolerance:
            shrunk = mean_alpha is not None and mean_alpha < settings.corrective_fraction
            level, ttl = ("corrective" if shrunk else "preventive"), float(b_ttl[j])
        else:
            level = "none"
        out[tid] = Assessment(tid, level, ttl, float(b_worst[j]), None if d_worst is None else float(d_worst[j]),
                              mean_alpha)
    return out


def full_bound_check(bound_tube, intruders) -> Verification:
    """The full-bound check of the levels (bound_tube: the ego's ReachTube under Ubar). Whether
    and when the full bound loses separation is all they need: no overlap restarts (an overlap's
    depth does not matter here; a positive margin is proven by its direction) and each margin's
    search stops once it is proven positive."""
    return Verification(bound_tube, list(intruders), overlap_starts=False, exact_below=0.0)


def full_bound_report(check, initial, intruders, separation: float, samples: int, bound_tube) -> SeparationReport:
    """The full-bound report of a plan: the one its tube check ran in the same search (check:
    core.online.plan.TubeCheck or None) when that was for this initial set and these very
    intruder tubes, else verified now (bound_tube: a callable giving the ego's tube under Ubar)."""
    held = None if check is None else check.full_bound
    if held is not None and held[0] is initial and len(held[1]) == len(intruders) \
            and all(a is b for a, b in zip(held[1], intruders)):
        return held[2]
    return verify_many([full_bound_check(bound_tube(), intruders)], separation, samples)[0]


@dataclass
class _TrackState:
    level: str = "none"
    since: float = 0.0
    above: tuple | None = None          # (first time, lowest level) of an unbroken run above `level`
    below_since: float | None = None


@dataclass
class AlertFilter:
    """Hysteresis and persistence per track (see the module docstring). `update` takes one
    plan's raw assessments and the ids still tracked; a track no longer tracked counts as
    computed none (and leaves once its shown level is none); a track still tracked but not
    assessed this plan (a fallback or a reused tube: no new tubes) keeps its state."""

    settings: AlertSettings = field(default_factory=AlertSettings)
    _state: dict = field(default_factory=dict)

    def update(self, now: float, assessments: dict, tracked=()) -> tuple:
        s = self.settings
        tracked = set(tracked) | set(assessments)
        out = []
        for tid in sorted(set(self._state) | set(assessments)):
            st = self._state.setdefault(tid, _TrackState(since=now))
            a = assessments.get(tid)
            if a is None and tid in tracked:
                out.append(Alert(tid, st.level, st.level, None, st.since))
                continue
            computed = "none" if a is None else a.level
            rank, shown = level_rank(computed), level_rank(st.level)
            if rank > shown:
                st.below_since = None
                if st.above is None:
                    st.above = (now, rank)
                first, low = st.above
                st.above = (first, min(low, rank))
                if now - first >= s.persistence - 1e-9:
                    st.level, st.since, st.above = ALERT_LEVELS[st.above[1]], now, None
            elif rank < shown:
                st.above = None
                if st.below_since is None:
                    st.below_since = now
                if now - st.below_since >= s.hysteresis - 1e-9:
                    st.level, st.since, st.below_since = computed, now, None
            else:
                st.above = st.below_since = None
            if a is None and st.level == "none":
                del self._state[tid]
                continue
            out.append(Alert(tid, st.level, computed, None if a is None else a.time_to_loss, st.since))
        return tuple(out)

    def reset(self) -> None:
        self._state.clear()
