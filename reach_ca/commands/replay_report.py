"""What `reach-ca replay` found (commands.replay): one comparison per recorded tube, the
report of a whole replay, and its printed form."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["Comparison", "ReplayReport", "format_report"]


# ----------------------------------------------------------------------------- the result

@dataclass
class Comparison:
    """One recorded tube and the replayed plan on the same odometry (start s)."""

    start: float
    recorded: tuple            # (level, source)
    replayed: tuple | None     # (level, source); None: no replayed plan started there
    dq: float = math.nan       # max |q_k - q'_k| / semi-axis
    dalpha: float = math.nan   # max |alpha_k - alpha'_k|
    dmargin: float | None = None

    def agrees(self, tolerance: float) -> bool:
        return self.replayed == self.recorded and self.dq <= tolerance and self.dalpha <= tolerance


@dataclass
class ReplayReport:
    bag: str
    scenario: str
    tolerance: float
    counts: dict                              # topic -> messages in the bag
    odometry_fed: int = 0
    odometry_skipped: int = 0                 # superseded in the recording: not planned on there
    tracks_fed: int = 0
    clock: str = "/clock"
    comparisons: list = field(default_factory=list)
    not_compared: list = field(default_factory=list)   # [(start, level, source, message)]
    replayed_plans: int = 0
    rejected: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def max_dq(self) -> float:
        return max((c.dq for c in self.comparisons if c.replayed is not None), default=math.nan)

    @property
    def max_dalpha(self) -> float:
        return max((c.dalpha for c in self.comparisons if c.replayed is not None), default=math.nan)

    @property
    def disagreements(self) -> list:
        return [c for c in self.comparisons if not c.agrees(self.tolerance)]

    @property
    def reproduced(self) -> bool:
        return bool(self.comparisons) and not self.disagreements


# ----------------------------------------------------------------------------- the report

def format_report(r: ReplayReport) -> str:
    c = r.counts
    compared = [x for x in r.comparisons if x.replayed is not None]
    same_status = sum(x.replayed == x.recorded for x in compared)
    margins = [x.dmargin for x in compared if x.dmargin is not None]
    lines = [
        f"reach-ca replay: {r.bag}",
        f"  scenario           {r.scenario}",
        f"  in the bag         {c.get('/odom', 0)} odometry, {c.get('/intruders', 0)} tracks, "
        f"{c.get('/control_set', 0)} tubes, {c.get('/clock', 0)} clock",
        f"  replayed           {r.odometry_fed} odometry and {r.tracks_fed} tracks into a fresh avoider (in process, "
        f"its clock from {r.clock}): {r.replayed_plans} plans in {r.wall_time:.1f} s"
        + (f"; {r.odometry_skipped} odometry not fed (superseded in the recording while a design ran)"
           if r.odometry_skipped else ""),
        f"  compared           {len(r.comparisons)} recorded tubes (designed or the bound); "
        f"{len(r.not_compared)} not compared (previous tube or fallback in the recording)",
        f"  statuses           {same_status} of {len(compared)} equal (level and source)"
        + (f"; {len(r.comparisons) - len(compared)} recorded tubes without a replayed plan on their odometry"
           if len(compared) < len(r.comparisons) else ""),
    ]
    if compared:
        lines.append(f"  tubes              max |dq| {r.max_dq:.2e} of the bound's semi-axis, max |d alpha| "
                     f"{r.max_dalpha:.2e}  (tolerance {r.tolerance:g})")
    if margins:
        lines.append(f"  verified margin    max |d| {max(margins):.2e} m (the recorded one has 6 digits)")
    if r.rejected:
        lines.append(f"  rejected inputs    {r.rejected}")
    for note in r.notes:
        lines.append(f"  note               {note}")
    for x in r.disagreements[:10]:
        what = ("no replayed plan on this odometry" if x.replayed is None else
                f"recorded {x.recorded[0]}/{x.recorded[1]}, replayed {x.replayed[0]}/{x.replayed[1]}, "
                f"|dq| {x.dq:.2e}, |d alpha| {x.dalpha:.2e}")
        lines.append(f"    differs at t = {x.start:.3f} s: {what}")
    if len(r.disagreements) > 10:
        lines.append(f"    ... and {len(r.disagreements) - 10} more")
    verdict = ("REPRODUCED: every compared tube within the tolerance, every status equal" if r.reproduced else
               "DIFFERENT: " + (f"{len(r.disagreements)} of {len(r.comparisons)} tubes beyond the tolerance or "
                                "with another status" if r.comparisons else "no tube could be compared"))
    lines.append(f"  result             {verdict}")
    return "\n".join(lines)
