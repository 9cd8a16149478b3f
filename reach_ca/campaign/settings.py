"""How each campaign encounter is flown: CampaignSettings (the defaults and why: the package
docstring, "Campaign settings")."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CampaignSettings:
    """How each encounter is flown (the package docstring says why these defaults)."""

    rate: float = 4.0
    plan_every: int = 1
    refine_iterations: int = 1
    verify_samples: int = 2
    deadline: float | None = None   # s of wall time per design; None: none, the count below decides
    max_solves: int = 30            # program solves per design (counted: the same rows under any load)
    physics_dt: float = 0.05
    cpa_min: float = 3.5
    cpa_max: float = 5.0
    tail: float = 4.0               # nominal flight: s after the latest possible closest time
    extra: float = 6.0              # mitigated flight: at most this much longer than the nominal (the goal
    #                                 within the nominal time + 5 s must be seen)
    clear_margin: float = 1.0       # m beyond the separation: the end of a flight flown to the goal
    clear_time: float = 1.0         # s that clear condition must hold
    base: str = ""                  # base scenario path ('' = the default)
    shadow_alerts: bool = False     # also run the avoider on the nominal flight (not flown) for its alerts
    objective: str = ""             # the program's objective ('size' | 'progress' | 'lexicographic'; '' = the
    #                                 base's), or 'baseline': the DAIDALUS-like baseline flies instead of the avoider
    # The mitigated flight ends once the encounter is over (flight._EncounterOver); True: it flies on
    # until the ego reached its goal and every intruder is clear by clear_margin for clear_time, so
    # the cost_* columns (goal times, path lengths) are measured.
    # False by default: a campaign is for the classification, which the rest of the flight to the
    # goal does not change, and that rest is a third of the mitigated flight, an eighth of an
    # encounter's CPU time (docs/campaign.md).
    fly_to_goal: bool = False
