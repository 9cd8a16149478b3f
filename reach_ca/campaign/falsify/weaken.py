"""A deliberately weakened avoider, to test the search itself (docs/campaign.md, "A weakened
avoider"): does the search find losses that are there?

Two factors, each in (0, 1] (1: as shipped):
- separation: the avoider designs for this times its separation (after the model-error
  inflation);
- prediction: the tracks the avoider receives carry this times the intruders' acceleration bound
  (accel_sigma), so its intruder tubes leave out most of the manoeuvres the intruders do fly (the
  search's manoeuvre dimensions keep their bounds).
The objective is always measured against the scenario's own separation, so a weakened avoider
reports safe encounters that lose separation. Only `reach-ca falsify --weaken` (and the tests)
sets it: it is no scenario or campaign key, a search with it writes no campaign rows, and every
file and summary it writes says so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from reach_ca.core.base.errors import InvalidInput

FACTORS = ("separation", "prediction")


@dataclass(frozen=True)
class Weakening:
    """separation, prediction: the factors of the module docstring, each in (0, 1]."""

    separation: float = 1.0
    prediction: float = 1.0

    def __post_init__(self):
        for name in FACTORS:
            f = getattr(self, name)
            if not (isinstance(f, (int, float)) and 0.0 < float(f) <= 1.0):
                raise InvalidInput(f"--weaken {name}: expected a factor in (0, 1] (1: as shipped), got {f!r}")

    @property
    def active(self) -> bool:
        return self.separation < 1.0 or self.prediction < 1.0

    def describe(self) -> str:
        return ", ".join(f"{n} times {getattr(self, n)}" for n in FACTORS if getattr(self, n) < 1.0) or "none"

    @classmethod
    def parse(cls, text: str) -> "Weakening":
        """'separation=0.5,prediction=0.1' (either or both)."""
        out = {}
        for part in filter(None, (p.strip() for p in text.split(","))):
            name, eq, value = part.partition("=")
            if not eq or name.strip() not in FACTORS:
                raise InvalidInput(f"--weaken: expected NAME=FACTOR[,NAME=FACTOR] with NAME in {FACTORS}, got {part!r}")
            try:
                out[name.strip()] = float(value)
            except ValueError as exc:
                raise InvalidInput(f"--weaken {name.strip()}: expected a number in (0, 1], got {value!r}") from exc
        return cls(**out)


NONE = Weakening()


def weakened_scenario_dict(d: dict, weakening: Weakening) -> dict:
    """The mitigated flight's scenario mapping with the intruders' accel_sigma scaled (the tracks
    take it from there; the intruders' own motion does not depend on it)."""
    if weakening.prediction == 1.0:
        return d
    d = dict(d)
    d["intruders"] = [{**it, "accel_sigma": float(it["accel_sigma"]) * weakening.prediction} for it in d["intruders"]]
    return d


def weakened_design(scenario, weakening: Weakening):
    """The design settings with the separation scaled (None: the scenario's own, unchanged)."""
    if weakening.separation == 1.0:
        return None
    from reach_ca.core.sim.closed_loop import inflated_design
    design, _ = inflated_design(scenario)
    return replace(design, separation=design.separation * weakening.separation)
