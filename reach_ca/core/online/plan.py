"""The values of the avoider's loop (core.online.receding): its settings, one plan, and the
independent check of a tube (docs/math.md section 9).

`AvoiderSettings` is the frozen snapshot one plan is made with; `Plan` is what one
`RecedingHorizonAvoider.plan(now)` returns (the tube to fly or None, its source and level, the
message an operator can act on, the check and what was designed against); `TubeCheck` is what
the independent check of a tube found. LEVELS and SOURCES name a plan's levels and sources.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from reach_ca.core.base.checks import as_positive
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.designer import Design, DesignSettings
from reach_ca.core.design.static import StaticReport
from reach_ca.core.design.verify import SeparationReport
from reach_ca.core.online.alerts import AlertSettings
from reach_ca.core.online.wind import WindSettings
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.tubes.reach import ReachTube

__all__ = ["AvoiderSettings", "Plan", "TubeCheck", "LEVELS", "SOURCES", "CHECK_EXACT_BELOW", "with_time",
           "static_note", "dropped_note", "row_directions", "drop_stale"]

LEVELS = ("OK", "WARN", "ERROR")
SOURCES = ("designed", "bound", "previous", "fallback", "committed")
# The tube check's margins are exact below this (m) and lower bounds above it: the search stops
# once it has proven a track that far clear, which is what a fleet's far peers cost otherwise.
CHECK_EXACT_BELOW = 1.0


@dataclass(frozen=True)
class AvoiderSettings:
    """design: the program's settings. confidence: mass of the ego's and tracks' initial sets.
    track_timeout (s): a track not refreshed for this long is dropped. odom_timeout (s): with no
    ego estimate for this long the avoider plans the fallback. deadline (s): wall-time budget of
    one design (the node's; None: no wall-clock reading decides anything, the core loop's).
    max_solves: the most program solves of one design, counted (core.design.refinement.Budget;
    30 = 1 + 5 + 4 x (1 + 5), every round and perpendicular start at the default 5 rounds).
    min_previous_steps: a previous tube is reused only while at least this many of
    its steps are left. verify_samples: verifier samples per step for the tube check.
    max_track_range (m): tracks farther than this from the ego are not designed against (and are
    reported as out of range). warm_refine_iterations: refinement rounds of an update that has the
    previous design to start from (the first update uses the design settings' rounds): such an
    update starts from the directions its tube check found for the previous tube (step 5 of the
    module docstring of core.online.receding), so the alternation of docs/math.md section 7 goes
    on across updates at one solve and one search each; a solve that then falls short of its rows
    gets one round anyway. alerts: the graded alerts' settings (core.alerts). wind: the
    in-flight disturbance estimator's settings (core.online.wind); estimate_wind: use its
    disturbance set for the tubes and its wind for the trim (False: the vehicle file's W and the
    ground speed, the estimator still runs and is reported)."""

    design: DesignSettings = field(default_factory=DesignSettings)
    confidence: float = 0.997
    track_timeout: float = 1.0
    odom_timeout: float = 0.5
    deadline: float | None = None
    max_solves: int = 30
    min_previous_steps: int = 4
    verify_samples: int = 2
    max_track_range: float = 150.0
    warm_refine_iterations: int = 0
    trim_resolution: float = 1.0
    alerts: AlertSettings = field(default_factory=AlertSettings)
    wind: WindSettings = field(default_factory=WindSettings)
    estimate_wind: bool = True

    def __post_init__(self):
        for name in ("track_timeout", "odom_timeout", "deadline", "max_track_range", "trim_resolution"):
            value = getattr(self, name)
            if not (name == "deadline" and value is None):      # None: no wall-clock deadline
                as_positive(value, name)
        if int(self.max_solves) < 1:
            raise InvalidInput(f"max_solves: expected an integer >= 1 (the first solve), got {self.max_solves}")
        if not 0 < self.confidence < 1:
            raise InvalidInput(f"confidence: expected a probability in (0, 1), got {self.confidence}")
        if int(self.min_previous_steps) < 1 or int(self.verify_samples) < 1:
            raise InvalidInput("min_previous_steps and verify_samples: expected integers >= 1")
        if int(self.warm_refine_iterations) < 0:
            raise InvalidInput(f"warm_refine_iterations: expected an integer >= 0, got {self.warm_refine_iterations}")


@dataclass(frozen=True)
class TubeCheck:
    """What the independent check of a tube found: finite numbers, containment in Ubar (largest
    ||z_k|| + a_k, <= 1 inside), the verifier's report (None when there was no intruder) and the
    static constraints' (None when there is none). full_bound: (the ego's initial set, the
    intruders' tubes, the verifier's report of the full bound Ubar's tube against them) when the
    alerts' full-bound check ran in the same search (None: it did not)."""

    finite: bool
    containment: float
    separation: SeparationReport | None
    static: StaticReport | None = None
    full_bound: tuple | None = None

    @property
    def inside_bound(self) -> bool:
        return self.containment <= 1.0 + 1e-6

    @property
    def safe(self) -> bool:
        sep_ok = self.separation is None or self.separation.safe
        static_ok = self.static is None or self.static.safe
        return self.finite and self.inside_bound and sep_ok and static_ok


@dataclass(frozen=True, eq=False)
class Plan:
    """One planning result. start: the tube's time origin (s, the ego estimate's stamp); tube:
    the ControlTube to fly (None: nothing to publish). source: one of SOURCES. level: one of
    LEVELS, message: one line an operator can act on. check: the independent TubeCheck.
    tracks_used: ids designed against; tracks_dropped: id -> reason. design: the Design when
    one was solved this time. ego_tube / intruder_tubes: for markers. update_time: wall time (s).
    settings: the AvoiderSettings snapshot the whole plan was made with (docs/math.md section 9).
    commitment: the core.commitment.Commitment a cooperating avoider publishes with this plan
    (None: nothing new to publish); rules: the cooperation rules that fired (core.cooperation).
    alerts: the graded alert shown per track (core.alerts.Alert), after hysteresis and persistence.
    disturbance_width_m: the metres the disturbance W (through the ancillary feedback's error set,
    or open loop when it is off) adds to the ego tube's half-width at 5 s (None: no disturbance);
    disturbance_width_open_loop_m: the same without the feedback, for comparison. feedback: the
    core.online.ancillary.AncillaryFeedback the tube assumes (None: none): the controller that flies
    it applies u = v + K (x - z); a previous tube flown on keeps its own.
    disturbance: the W (core.dynamics.disturbance.Disturbance, world frame) the plan was made with;
    wind: the wind estimate (core.online.wind.WindEstimate) at the plan, None without a vehicle;
    trim_note: why the attitude level's trim is not the airspeed's ('' when it is, or no trim).
    sense: the preferred sense the design was asked for (core.online.sense; '' with the size
    objective or without a goal)."""

    start: float
    tube: ControlTube | None
    source: str
    level: str
    message: str
    check: TubeCheck | None = None
    tracks_used: tuple = ()
    tracks_dropped: dict = field(default_factory=dict)
    design: Design | None = None
    ego_tube: ReachTube | None = None
    intruder_tubes: tuple = ()
    update_time: float = 0.0
    yaw: float = 0.0
    settings: AvoiderSettings | None = None
    commitment: object | None = None
    rules: tuple = ()
    alerts: tuple = ()
    disturbance_width_m: float | None = None
    disturbance_width_open_loop_m: float | None = None
    feedback: object | None = None
    disturbance: object | None = None
    wind: object | None = None
    trim_note: str = ""
    sense: str = ""

    @property
    def verified_margin(self) -> float | None:
        if self.check is None or self.check.separation is None:
            return None
        return self.check.separation.worst_margin



def with_time(plan: Plan, seconds: float, settings: AvoiderSettings) -> Plan:
    """`plan` with its update time (s, wall) and the settings snapshot it was made with."""
    return replace(plan, update_time=seconds, settings=settings)


def static_note(check: TubeCheck) -> str:
    """' leaves the static constraint ...' when the check found one left, else ''."""
    st = check.static
    if st is None or st.safe:
        return ""
    return (f" leaves the static constraint {st.worst_name} by {-st.worst_margin:.3f} m at "
            f"t+{st.worst_time:.2f} s")


def dropped_note(msg: str, dropped: dict) -> str:
    """`msg`, with the dropped tracks (id -> reason) named after it."""
    return msg if not dropped else f"{msg}; dropped {len(dropped)} track(s): " + ", ".join(sorted(dropped))


def row_directions(check: TubeCheck, rows: np.ndarray) -> np.ndarray | None:
    """The check's separating directions at the program's row times `rows` (F, N) s, as
    (F, N, J, 3), or None when the check did not sample every row time (verify_samples not a
    multiple of the rows per step) or did not run."""
    sep = check.separation
    if sep is None or not np.all(np.isfinite(sep.directions)):
        return None
    at = np.clip(np.searchsorted(sep.times, rows.ravel() - 1e-9), 0, len(sep.times) - 1)
    if np.any(np.abs(sep.times[at] - rows.ravel()) > 1e-9):
        return None
    return sep.directions[at].reshape(rows.shape + sep.directions.shape[1:])


def drop_stale(tracks: dict, s: AvoiderSettings, now: float) -> dict:
    """Remove from `tracks` (id -> Track) those older than s.track_timeout at `now` (s); returns
    id -> why, for the plan."""
    dropped = {}
    for tid, tr in list(tracks.items()):
        if now - tr.stamp > s.track_timeout:
            dropped[tid] = f"stale: {now - tr.stamp:.2f} s old (track_timeout {s.track_timeout} s)"
            del tracks[tid]
    return dropped
