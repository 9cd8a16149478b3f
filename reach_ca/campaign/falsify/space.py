"""The falsification's search space: a point z of R^d (standard normal coordinates) is one
encounter, through u = Phi(z) in the unit cube and the campaign's own inverse distribution
functions (docs/campaign.md, "Falsification").

Under z ~ N(0, I) the encounter is the campaign's realistic draw (its classes and their mix, the
counts, the in-class ranges, the overtaking speed rule) plus the dimensions the campaign does not
draw (steady wind, track delay and drop rate, an intruder manoeuvre), uniform on their bounds.
The start-range rule is applied to the whole encounter (an encounter with an intruder starting
closer than start_range_separations, against a straight ego path, is infeasible and not flown)
where the campaign redraws that intruder within its class. So the nominal distribution of the
search, the one the rare-event estimate's likelihood ratios are taken against, is N(0, I)
restricted to the feasible set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import norm

from reach_ca.core.base.errors import InvalidInput
from reach_ca.campaign.sampling import (
    COUNT_PROBS, KIND_PROBS, KINDS, MAX_INTRUDERS, EncounterSpec, IntruderSpec, _EgoPath, _wrap, distribution_of,
)

# Bounds of the dimensions the campaign does not draw (units in the names' docs below). A base
# scenario's `falsify: {bounds: {...}}` may narrow any of these and the campaign ones.
EXTRA_BOUNDS = {
    "wind_speed": (0.0, 5.0),          # m/s, a steady horizontal wind
    "wind_direction": (0.0, 360.0),    # deg, the direction the air moves toward, from +x counter-clockwise
    "track_delay": (0.0, 0.5),         # s, tracks arrive this late (stamped when measured)
    "drop_rate": (0.0, 0.2),           # probability that each estimate and each track is lost
    "manoeuvre_start": (0.0, 8.0),     # s, when each intruder starts to accelerate
    "manoeuvre_accel": (0.0, 0.3),     # m/s^2, its acceleration (the prediction's bound by default)
    "manoeuvre_azimuth": (0.0, 360.0),  # deg, world frame
    "manoeuvre_elevation": (-30.0, 30.0),  # deg
    "gust_sigma": (0.0, 2.0),          # m/s, isotropic Dryden gusts (simulation.gusts.sigma) on the wind
    "gust_seed": (0.0, 2.0**31 - 1),   # the gust field's own generator (simulation.gusts.seed), an integer
}
# Dimensions the encounter cannot carry yet (stated in the summary): none.
ABSENT: dict = {}

GLOBAL_DIMS = ("ego_speed", "n_intruders", "position_noise", "velocity_noise", "wind_speed", "wind_direction",
               "track_delay", "drop_rate", "gust_sigma", "gust_seed")
INTRUDER_DIMS = ("kind", "course", "climb", "speed", "cpa_time", "miss", "miss_angle", "manoeuvre_start",
                 "manoeuvre_accel", "manoeuvre_azimuth", "manoeuvre_elevation")


@dataclass(frozen=True)
class Manoeuvre:
    """From `start` (s) on the intruder accelerates at `accel` (3,) m/s^2 (world frame)."""

    start: float
    accel: tuple


@dataclass(frozen=True)
class Case:
    """One evaluation's encounter: spec (the campaign's EncounterSpec: ego, noise, intruders,
    the steady wind (3,) m/s and the gusts' sigma m/s), track_delay (s), drop (probability),
    manoeuvres (one per intruder), gust_seed (the gust field's generator), feasible (the
    start-range rule holds) and z (d,) the point it came from."""

    spec: EncounterSpec
    track_delay: float
    drop: float
    manoeuvres: tuple
    feasible: bool
    gust_seed: int = 0
    z: tuple = field(repr=False, default=())

    @property
    def wind(self) -> tuple:
        return self.spec.wind

    def describe(self) -> dict:
        """The case's parameters, JSON-ready (what a written scenario file records)."""
        return {"ego_speed": self.spec.ego_speed, "position_noise": self.spec.position_noise,
                "velocity_noise": self.spec.velocity_noise, "wind": list(self.wind),
                "gust_sigma": self.spec.gust_sigma, "gust_seed": self.gust_seed,
                "track_delay": self.track_delay, "drop": self.drop,
                "intruders": [{"kind": it.kind, "course": it.course, "climb": it.climb, "speed": it.speed,
                               "cpa_time": it.cpa_time, "miss": it.miss, "miss_angle": it.miss_angle,
                               "manoeuvre_start": m.start, "manoeuvre_accel": list(m.accel)}
                              for it, m in zip(self.spec.intruders, self.manoeuvres)]}


def _pick(u: float, lo: float, hi: float) -> float:
    return float(lo + (hi - lo) * u)


def _signed(u: float, lo: float, hi: float) -> float:
    """Uniform on [-hi, -lo] U [lo, hi] (a random side, as the campaign draws it)."""
    return -_pick(2.0 * u, lo, hi) if u < 0.5 else _pick(2.0 * u - 1.0, lo, hi)


def _category(u: float, probs) -> int:
    return min(int(np.searchsorted(np.cumsum(probs), u, side="right")), len(probs) - 1)


class SearchSpace:
    """The dimensions (names, bounds) of one base scenario and the map z -> Case."""

    def __init__(self, base: dict):
        self.separation = float(base["separation"])
        dist = distribution_of(base)
        self.distribution = dist
        ranges = {**dist.ranges, **EXTRA_BOUNDS}
        if dist.cpa is not None:
            ranges["cpa_time"] = dist.cpa
        ranges["manoeuvre_accel"] = (0.0, float(dist.accel_sigma))
        for key in ("wind_speed", "gust_sigma"):           # a base's campaign: air ranges
            if getattr(dist, key, None) is not None:
                ranges[key] = tuple(getattr(dist, key))
        self.bounds = _narrowed(ranges, base)
        self.names = GLOBAL_DIMS + tuple(f"{n}_{j + 1}" for j in range(MAX_INTRUDERS) for n in INTRUDER_DIMS)
        self.dim = len(self.names)

    def table(self) -> list[dict]:
        """Every dimension with its bounds (as in docs/campaign.md), for the manifest."""
        keys = {"kind": None, "n_intruders": None, "course": None, "climb": "vertical_climb", "miss": "miss_fraction"}
        out = []
        for name in self.names:
            stem = name.rsplit("_", 1)[0] if name[-1].isdigit() else name
            key = keys.get(stem, stem)
            out.append({"name": name, "bounds": None if key is None else list(self.bounds[key])})
        return out

    def case(self, z: np.ndarray, seed: int, index: int) -> Case:
        """The encounter of point z (d,) as evaluation `index` of search `seed` (whose flight
        noise is seeded by numpy SeedSequence([seed, index]))."""
        z = np.asarray(z, float)
        if z.shape != (self.dim,):
            raise InvalidInput(f"falsify point: expected {self.dim} coordinates, got shape {z.shape}")
        u = norm.cdf(z)
        b = self.bounds
        g = dict(zip(GLOBAL_DIMS, u[:len(GLOBAL_DIMS)]))
        ego = _pick(g["ego_speed"], *b["ego_speed"])
        count = 1 + _category(g["n_intruders"], COUNT_PROBS)
        per = u[len(GLOBAL_DIMS):].reshape(MAX_INTRUDERS, len(INTRUDER_DIMS))
        intruders, manoeuvres = [], []
        for j in range(count):
            it, m = self._intruder(dict(zip(INTRUDER_DIMS, per[j])), ego)
            intruders.append(it)
            manoeuvres.append(m)
        wind_dir = math.radians(_pick(g["wind_direction"], *b["wind_direction"]))
        w = _pick(g["wind_speed"], *b["wind_speed"])
        flight_seed = int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
        spec = EncounterSpec(int(index), int(seed), flight_seed, ego, _pick(g["position_noise"], *b["position_noise"]),
                             _pick(g["velocity_noise"], *b["velocity_noise"]), tuple(intruders),
                             (w * math.cos(wind_dir), w * math.sin(wind_dir), 0.0),
                             _pick(g["gust_sigma"], *b["gust_sigma"]))
        lo, hi = b["gust_seed"]
        gust_seed = int(lo) + min(int(g["gust_seed"] * (int(hi) - int(lo) + 1)), int(hi) - int(lo))
        return Case(spec, _pick(g["track_delay"], *b["track_delay"]), _pick(g["drop_rate"], *b["drop_rate"]),
                    tuple(manoeuvres), self.feasible(spec), gust_seed, tuple(float(v) for v in z))

    def _intruder(self, v: dict, ego: float) -> tuple[IntruderSpec, Manoeuvre]:
        """One intruder from its coordinates u (INTRUDER_DIMS) at the ego speed `ego` (m/s)."""
        b = self.bounds
        kind = KINDS[_category(v["kind"], KIND_PROBS)]
        climb = 0.0
        speed = _pick(v["speed"], *b["speed"])
        if kind == "head_on":
            course = _signed(v["course"], *b["head_on_course"])
        elif kind == "crossing":
            course = _signed(v["course"], *b["crossing_course"])
        elif kind == "overtaking":
            course = _signed(v["course"], *b["overtaking_course"])
            speed = _outside(v["speed"], b["speed"], ego, float(b["overtaking_speed_difference"]))
        else:
            course = _pick(v["course"], *b["vertical_course"])
            climb = _signed(v["climb"], *b["vertical_climb"])
        spec = IntruderSpec(kind, _wrap(float(course)), float(climb), float(speed),
                            _pick(v["cpa_time"], *b["cpa_time"]),
                            _pick(v["miss"], *b["miss_fraction"]) * self.separation,
                            _pick(v["miss_angle"], *b["miss_angle"]))
        a = _pick(v["manoeuvre_accel"], *b["manoeuvre_accel"])
        az = math.radians(_pick(v["manoeuvre_azimuth"], *b["manoeuvre_azimuth"]))
        el = math.radians(_pick(v["manoeuvre_elevation"], *b["manoeuvre_elevation"]))
        accel = (a * math.cos(el) * math.cos(az), a * math.cos(el) * math.sin(az), a * math.sin(el))
        return spec, Manoeuvre(_pick(v["manoeuvre_start"], *b["manoeuvre_start"]), accel)

    def feasible(self, spec: EncounterSpec) -> bool:
        """The campaign's start-range rule for every intruder, against a straight ego path."""
        path = _EgoPath.straight(spec.ego_speed, max(it.cpa_time for it in spec.intruders) + 1.0)
        limit = float(self.bounds["start_range_separations"]) * self.separation
        return all(path.start_distance(it) >= limit for it in spec.intruders)

    def feasible_fraction(self, samples: int = 20000, seed: int = 0) -> tuple[float, float]:
        """P(feasible) under z ~ N(0, I) by plain Monte Carlo (no flight needed), and its
        standard error."""
        rng = np.random.default_rng([int(seed), 0xFEA5])
        hits = sum(self.case(rng.standard_normal(self.dim), 0, 0).feasible for _ in range(samples))
        p = hits / samples
        return p, math.sqrt(max(p * (1 - p), 1e-300) / samples)


def _outside(u: float, rng: tuple, ego: float, gap: float) -> float:
    """Uniform on [lo, hi] without (ego - gap, ego + gap): the campaign's overtaking speed, which
    it redraws until it is at least `gap` from the ego's."""
    lo, hi = rng
    left = max(0.0, min(hi, ego - gap) - lo)
    right = max(0.0, hi - max(lo, ego + gap))
    if left + right <= 0.0:
        return _pick(u, lo, hi)   # no speed satisfies the rule: the plain range (the campaign would loop)
    x = u * (left + right)
    return lo + x if x < left else max(lo, ego + gap) + (x - left)


def _narrowed(ranges: dict, base: dict) -> dict:
    """The ranges with the base's `falsify: {bounds: {...}}` applied ([low, high] each;
    unknown names refused)."""
    sec = base.get("falsify") or {}
    if not isinstance(sec, dict) or not set(sec) <= {"bounds", "case"}:
        raise InvalidInput(f"base scenario falsify: expected a mapping with bounds (and case), got {sec!r}")
    out = dict(ranges)
    for key, value in (sec.get("bounds") or {}).items():
        if key not in ranges or not isinstance(ranges[key], tuple):
            raise InvalidInput(f"base scenario falsify.bounds: unknown dimension {key!r} (expected some of "
                               f"{sorted(k for k, v in ranges.items() if isinstance(v, tuple))})")
        try:
            lo, hi = (float(x) for x in value)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"base scenario falsify.bounds.{key}: expected [low, high], got {value!r}") from exc
        if not lo <= hi:
            raise InvalidInput(f"base scenario falsify.bounds.{key}: expected low <= high, got [{lo}, {hi}]")
        out[key] = (lo, hi)
    return out
