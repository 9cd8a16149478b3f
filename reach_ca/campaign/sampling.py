"""The encounter distribution: draws an EncounterSpec per (seed, index) and turns it into a
scenario against the ego's nominal path (the package docstring states the distribution)."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reach_ca.campaign.settings import CampaignSettings


KINDS = ("head_on", "crossing", "overtaking", "vertical")


KIND_PROBS = (0.25, 0.40, 0.15, 0.20)


COUNT_PROBS = (0.5, 0.3, 0.2)          # J = 1, 2, 3


MAX_INTRUDERS = len(COUNT_PROBS)


#: The documented ranges (the package docstring); the tests check the sampler against them.
RANGES = {
    "ego_speed": (0.1, 0.3),
    "speed": (0.1, 0.6),
    "head_on_course": (165.0, 180.0),      # |chi|, deg
    "crossing_course": (15.0, 165.0),
    "overtaking_course": (0.0, 15.0),
    "vertical_course": (-180.0, 180.0),    # chi itself
    "vertical_climb": (15.0, 45.0),        # |gamma|, deg
    "overtaking_speed_difference": 0.15,   # m/s, minimum |v_i - v_e|
    "miss_fraction": (0.0, 1.5),           # r / separation
    "miss_angle": (0.0, 360.0),
    "position_noise": (0.005, 0.03),
    "velocity_noise": (0.002, 0.01),
    "start_range_separations": 1.5,
}


MAX_REDRAWS = 200


#: The realistic distribution's ranges (a base scenario's `campaign:` section may change any of
#: them): small drones at real speeds, tracks as a cooperative broadcast or a good onboard tracker
#: gives them, climbs a multirotor flies.
REALISTIC_RANGES = {
    **RANGES,
    "ego_speed": (3.0, 8.0),
    "speed": (2.0, 10.0),
    "vertical_climb": (10.0, 30.0),
    "overtaking_speed_difference": 2.0,
    "position_noise": (0.05, 0.3),
    "velocity_noise": (0.02, 0.15),
}


@dataclass(frozen=True)
class Distribution:
    """What the sampler draws from, besides the classes and their mix (the package docstring).

    ranges: as RANGES. cpa: (min, max) s of the nominal closest time, or None for the campaign
    settings' (--cpa-min, --cpa-max). accel_sigma (m/s^2): the intruders' prediction bound.
    attitude_sigma (rad) and rate_sigma (rad/s): the ego estimate's, beside the drawn position and
    velocity noise. goal_time (s): the ego's goal lies this far ahead at its speed. altitude (m)
    of the ego's start. cruise: the MPC flies toward the goal at the drawn ego speed (else it
    regulates to the goal, the paper's setting). wind_speed ((low, high) m/s or None: calm air):
    the steady wind, from a direction uniform over the horizon; gust_sigma ((low, high) m/s or
    None: none): the intensity of isotropic Dryden gusts on top of it, of integral scale
    gust_scale (m; None: MIL-HDBK-1797's L_u at the altitude), seeded with the flight's seed."""

    name: str
    ranges: dict
    cpa: tuple | None = None
    accel_sigma: float = 0.01
    attitude_sigma: float = 1.0e-4
    rate_sigma: float = 2.0e-5
    goal_time: float = 10.0
    altitude: float = 0.0
    cruise: bool = False
    wind_speed: tuple | None = None
    gust_sigma: tuple | None = None
    gust_scale: float | None = None


PAPER = Distribution("paper", RANGES)


def distribution_of(base: dict) -> Distribution:
    """The paper's distribution for a base without a `campaign:` section, else the realistic one
    with that section's values (keys: those of REALISTIC_RANGES as [low, high] or a number, and
    cpa_time, accel_sigma, attitude_sigma, rate_sigma, goal_time, altitude; the air: wind_speed
    and gust_sigma as [low, high], gust_scale)."""
    from reach_ca.core.base.errors import InvalidInput

    sec = base.get("campaign")
    if not sec:
        return PAPER
    if not isinstance(sec, dict):
        raise InvalidInput(f"base scenario campaign: expected a mapping, got {sec!r}")
    ranges = dict(REALISTIC_RANGES)
    fields = {"cpa_time": "cpa", "accel_sigma": "accel_sigma", "attitude_sigma": "attitude_sigma",
              "rate_sigma": "rate_sigma", "goal_time": "goal_time", "altitude": "altitude",
              "wind_speed": "wind_speed", "gust_sigma": "gust_sigma", "gust_scale": "gust_scale"}
    extra = {}
    for key, value in sec.items():
        if key in ("wind_speed", "gust_sigma"):
            extra[key] = _air_range(value, key)
        elif key in fields:
            extra[fields[key]] = tuple(float(v) for v in value) if key == "cpa_time" else float(value)
        elif key in ranges:
            ranges[key] = tuple(float(v) for v in value) if isinstance(value, (list, tuple)) else float(value)
        else:
            raise InvalidInput(f"base scenario campaign: unknown key {key!r} (expected some of "
                               f"{sorted(set(ranges) | set(fields))})")
    return Distribution("realistic", ranges, cruise=True, **{"cpa": (5.0, 8.0), "accel_sigma": 0.3,
                                                              "attitude_sigma": 0.0175, "rate_sigma": 0.02,
                                                              **extra})


def _air_range(value, key: str) -> tuple:
    """A campaign section's [low, high] for the air (m/s, 0 <= low <= high), refused otherwise."""
    from reach_ca.core.base.errors import InvalidInput

    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InvalidInput(f"base scenario campaign.{key}: expected [low, high] in m/s, got {value!r}") from None
    if not (0.0 <= low <= high and math.isfinite(high)):
        raise InvalidInput(f"base scenario campaign.{key}: expected 0 <= low <= high (m/s), got {value!r}")
    return low, high


_DISTRIBUTIONS: dict = {}


def distribution_for(settings: CampaignSettings) -> Distribution:
    """The distribution of the campaign's base scenario (read once per base)."""
    if settings.base not in _DISTRIBUTIONS:
        _DISTRIBUTIONS[settings.base] = distribution_of(_base_dict(settings.base)[0])
    return _DISTRIBUTIONS[settings.base]


def cpa_range(settings: CampaignSettings) -> tuple:
    """(min, max) s of the nominal closest time: the distribution's, or the settings'."""
    d = distribution_for(settings)
    return d.cpa if d.cpa is not None else (settings.cpa_min, settings.cpa_max)


@dataclass(frozen=True)
class IntruderSpec:
    """One intruder's draw: kind (KINDS), course (deg, chi: its course minus the ego's, in
    (-180, 180]), climb (deg, gamma), speed (m/s), cpa_time (s), miss (m), miss_angle (deg, psi)."""

    kind: str
    course: float
    climb: float
    speed: float
    cpa_time: float
    miss: float
    miss_angle: float


@dataclass(frozen=True)
class EncounterSpec:
    """One encounter's draw. flight_seed seeds both flights' estimate noise (and their gusts).
    wind (3,) m/s, world: the steady wind; gust_sigma (m/s): the gusts' intensity (0: none)."""

    index: int
    seed: int
    flight_seed: int
    ego_speed: float
    position_noise: float
    velocity_noise: float
    intruders: tuple
    wind: tuple = (0.0, 0.0, 0.0)
    gust_sigma: float = 0.0

    @property
    def wind_speed(self) -> float:
        return float(math.hypot(self.wind[0], self.wind[1]))

    @property
    def wind_direction_deg(self) -> float:
        """The azimuth the wind blows toward (deg in [0, 360), ENU, 0 = +x)."""
        return float(math.degrees(math.atan2(self.wind[1], self.wind[0])) % 360.0)


def _wrap(deg: float) -> float:
    """An angle in (-180, 180]."""
    d = (deg + 180.0) % 360.0 - 180.0
    return 180.0 if d == -180.0 else d


def _draw_intruder(rng: np.random.Generator, ego_speed: float, separation: float,
                   settings: CampaignSettings, path: "_EgoPath", ranges: dict = RANGES) -> IntruderSpec:
    """One intruder: its class, then its parameters, redrawn within the class until it starts
    at least start_range_separations from the ego on `path` (at most MAX_REDRAWS times; then the
    class is drawn again)."""
    while True:
        kind = KINDS[int(rng.choice(len(KINDS), p=KIND_PROBS))]
        for _ in range(MAX_REDRAWS):
            spec = _draw_in_class(rng, kind, ego_speed, separation, settings, ranges)
            if path.start_distance(spec) >= ranges["start_range_separations"] * separation:
                return spec


def _draw_in_class(rng: np.random.Generator, kind: str, ego_speed: float, separation: float,
                   settings: CampaignSettings, ranges: dict = RANGES) -> IntruderSpec:
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    climb = 0.0
    speed = float(rng.uniform(*ranges["speed"]))
    if kind == "head_on":
        course = side * rng.uniform(*ranges["head_on_course"])
    elif kind == "crossing":
        course = side * rng.uniform(*ranges["crossing_course"])
    elif kind == "overtaking":
        course = side * rng.uniform(*ranges["overtaking_course"])
        while abs(speed - ego_speed) < ranges["overtaking_speed_difference"]:
            speed = float(rng.uniform(*ranges["speed"]))
    else:
        course = rng.uniform(*ranges["vertical_course"])
        climb = side * rng.uniform(*ranges["vertical_climb"])
    return IntruderSpec(kind, _wrap(float(course)), float(climb), speed,
                        float(rng.uniform(*cpa_range(settings))),
                        float(rng.uniform(*ranges["miss_fraction"]) * separation),
                        float(rng.uniform(*ranges["miss_angle"])))


class _EgoPath:
    """The ego's nominal path, times (T,) s and positions (T, 3) m, with its velocity."""

    def __init__(self, times: np.ndarray, ego: np.ndarray):
        self.times, self.ego = np.asarray(times, float), np.asarray(ego, float)
        self.vel = np.gradient(self.ego, self.times, axis=0)

    @classmethod
    def straight(cls, speed: float, until: float, dt: float = 0.025) -> "_EgoPath":
        times = np.arange(int(np.ceil(until / dt)) + 1) * dt
        return cls(times, np.outer(times, [speed, 0.0, 0.0]))

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        p = np.array([np.interp(t, self.times, self.ego[:, i]) for i in range(3)])
        v = np.array([np.interp(t, self.times, self.vel[:, i]) for i in range(3)])
        return p, v

    def start(self, spec: IntruderSpec) -> tuple[np.ndarray, np.ndarray, float]:
        """Initial position and velocity of the intruder and its relative speed at cpa_time."""
        p_e, v_e = self.at(spec.cpa_time)
        v_i = _intruder_velocity(spec, v_e)
        return p_e + _miss_vector(spec, v_i - v_e) - v_i * spec.cpa_time, v_i, float(np.linalg.norm(v_i - v_e))

    def start_distance(self, spec: IntruderSpec) -> float:
        return float(np.linalg.norm(self.start(spec)[0] - self.ego[0]))


def sample_encounter(seed: int, index: int, separation: float = 1.0,
                     settings: CampaignSettings = CampaignSettings(),
                     ego_path: tuple | None = None) -> EncounterSpec:
    """Draw encounter `index` of the campaign with `seed` (the package docstring). The ego's speed,
    the number of intruders and the noise are drawn first and do not depend on `ego_path`
    ((times, positions) of the ego's nominal flight; None: a straight path at the drawn speed),
    against which the start-range rule is applied to the intruders drawn next."""
    ranges = distribution_for(settings).ranges
    rng = np.random.default_rng([int(seed), int(index)])
    ego_speed = float(rng.uniform(*ranges["ego_speed"]))
    j = 1 + int(rng.choice(MAX_INTRUDERS, p=COUNT_PROBS))
    pos = float(rng.uniform(*ranges["position_noise"]))
    vel = float(rng.uniform(*ranges["velocity_noise"]))
    path = _EgoPath.straight(ego_speed, cpa_range(settings)[1] + 1.0) if ego_path is None else _EgoPath(*ego_path)
    intruders = [_draw_intruder(rng, ego_speed, separation, settings, path, ranges) for _ in range(j)]
    flight_seed = int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
    wind, gust = _draw_air(distribution_for(settings), seed, index)
    return EncounterSpec(int(index), int(seed), flight_seed, ego_speed, pos, vel, tuple(intruders), wind, gust)


#: The stream of the air's draws: its own generator (default_rng([seed, index, AIR_STREAM])), so
#: a base with wind draws every other value as one without (and the same on both calls of
#: sample_encounter, whatever the intruders' redraws took).
AIR_STREAM = 1


def _draw_air(dist: Distribution, seed: int, index: int) -> tuple[tuple, float]:
    """(wind (3,) m/s, gust sigma m/s) of encounter `index`: speed and sigma uniform in the
    distribution's ranges, the direction uniform over the horizon; calm without ranges."""
    if dist.wind_speed is None and dist.gust_sigma is None:
        return (0.0, 0.0, 0.0), 0.0
    rng = np.random.default_rng([int(seed), int(index), AIR_STREAM])
    speed = float(rng.uniform(*dist.wind_speed)) if dist.wind_speed is not None else 0.0
    toward = float(rng.uniform(0.0, 2.0 * math.pi))
    gust = float(rng.uniform(*dist.gust_sigma)) if dist.gust_sigma is not None else 0.0
    return (speed * math.cos(toward), speed * math.sin(toward), 0.0), gust


def _intruder_velocity(spec: IntruderSpec, ego_velocity: np.ndarray) -> np.ndarray:
    heading = math.atan2(ego_velocity[1], ego_velocity[0])
    course = heading + math.radians(spec.course)
    g = math.radians(spec.climb)
    return spec.speed * np.array([math.cos(g) * math.cos(course), math.cos(g) * math.sin(course), math.sin(g)])


def _miss_vector(spec: IntruderSpec, v_rel: np.ndarray) -> np.ndarray:
    """r (cos psi n1 + sin psi n2), n1 horizontal and to the right of v_rel, n2 = v_rel x n1
    normalised (above for a level v_rel)."""
    u = v_rel / max(np.linalg.norm(v_rel), 1e-12)
    n1 = np.cross(u, [0.0, 0.0, 1.0])
    if np.linalg.norm(n1) < 1e-6:  # a vertical relative velocity: any horizontal axis
        n1 = np.array([0.0, -1.0, 0.0])
    n1 /= np.linalg.norm(n1)
    n2 = np.cross(n1, u)
    n2 /= np.linalg.norm(n2)
    psi = math.radians(spec.miss_angle)
    return spec.miss * (math.cos(psi) * n1 + math.sin(psi) * n2)


def place_intruders(spec: EncounterSpec, times: np.ndarray, ego: np.ndarray) -> list[dict]:
    """Initial position and velocity of every intruder against the ego's nominal path (times (T,),
    ego (T, 3)): at cpa_time the intruder is at the ego's position plus the miss vector, the miss
    vector perpendicular to the relative velocity at that time."""
    path = _EgoPath(times, ego)
    out = []
    for k, it in enumerate(spec.intruders):
        p0, v_i, rel = path.start(it)
        out.append({"id": f"{it.kind}_{k + 1}", "position": p0.tolist(), "velocity": v_i.tolist(),
                    "relative_speed": rel, "start_distance": float(np.linalg.norm(p0 - ego[0]))})
    return out


def _placeholders(count: int) -> list[dict]:
    """Stand-ins far away, as many as the encounter has intruders: the closed loop draws every
    track's noise from the flight's generator, so the same count keeps the ego's noise identical."""
    return [{"id": f"placeholder_{k + 1}", "position": [1.0e3 + 10.0 * k, 1.0e3, 0.0],
             "velocity": [0.0, 0.0, 0.0]} for k in range(count)]


DEFAULT_BASE = "realistic_head_on.yaml"


def _default_base() -> Path:
    root = Path(__file__).resolve().parents[2]                        # reach_ca/campaign/ -> the checkout
    candidates = [root / "config" / "scenarios" / DEFAULT_BASE,
                  Path(sys.prefix) / "share" / "reach_ca" / "config" / "scenarios" / DEFAULT_BASE]
    for c in candidates:
        if c.exists():
            return c
    return candidates[0]


def _base_dict(path: str) -> tuple[dict, Path]:
    import yaml
    from reach_ca.core.base.errors import InvalidInput
    p = Path(path) if path else _default_base()
    try:
        with open(p, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise InvalidInput(f"base scenario {p}: cannot read it ({exc.strerror or exc})") from exc
    if not isinstance(data, dict):
        raise InvalidInput(f"base scenario {p}: expected a mapping")
    return data, p.parent


def scenario_level(base: dict, base_dir: Path) -> str:
    """The input level of the base scenario's vehicle (its own key, else its vehicle file's)."""
    import yaml

    if "input_level" in base:
        return str(base["input_level"])
    vehicle = base.get("vehicle")
    if vehicle is None and "vehicle_file" in base:
        path = Path(base["vehicle_file"])
        with open(path if path.is_absolute() else base_dir / path, encoding="utf-8") as fh:
            vehicle = yaml.safe_load(fh)
    return str((vehicle or {}).get("input_level", "torque"))


def scenario_for(spec: EncounterSpec, intruders: list[dict], base: dict, base_dir: Path,
                 duration: float, settings: CampaignSettings):
    """The Scenario of an encounter: the base scenario with the drawn ego, noise and intruders."""
    from reach_ca.core.scenarios.scenario import scenario_from_dict
    d = scenario_dict(spec, intruders, base, duration, settings)
    return scenario_from_dict(d, base_dir, source=d["name"])


def scenario_dict(spec: EncounterSpec, intruders: list[dict], base: dict, duration: float,
                  settings: CampaignSettings) -> dict:
    """The scenario file mapping of an encounter (what scenario_for parses): the base without its
    `campaign` and `falsify` sections, with the drawn ego, noise and intruders."""
    dist = distribution_of(base)
    d = {k: v for k, v in base.items() if k not in ("campaign", "falsify")}
    sig_ego = dict(base.get("ego", {}).get("sigma", {}))
    sig_ego.update(position=spec.position_noise, velocity=spec.velocity_noise)
    sig_ego.setdefault("attitude", dist.attitude_sigma)
    sig_ego.setdefault("rate", dist.rate_sigma)
    d["name"] = f"campaign_{spec.seed}_{spec.index}"
    d["description"] = ""
    up = np.array([0.0, 0.0, dist.altitude])
    d["ego"] = {"position": up.tolist(), "velocity": [spec.ego_speed, 0.0, 0.0], "sigma": sig_ego,
                "goal": [dist.goal_time * spec.ego_speed, 0.0, dist.altitude]}
    if dist.cruise:
        d["ego"]["cruise_speed"] = spec.ego_speed
    # Placed against the ego's nominal path, which starts at the altitude already.
    d["intruders"] = [{"id": it["id"], "position": list(it["position"]),
                       "velocity": list(it["velocity"]),
                       "sigma": {"position": spec.position_noise, "velocity": spec.velocity_noise},
                       "model": "constant_velocity", "accel_sigma": dist.accel_sigma} for it in intruders]
    design = dict(base.get("design", {}) or {})
    design["refine_iterations"] = int(settings.refine_iterations)
    d["design"] = design
    d["simulation"] = {"duration": float(duration), "rate": float(settings.rate),
                       "position_noise": spec.position_noise, "velocity_noise": spec.velocity_noise,
                       "seed": spec.flight_seed, "wind": list(spec.wind)}
    if spec.gust_sigma > 0:
        d["simulation"]["gusts"] = {"sigma": spec.gust_sigma, "scale": _gust_scale(dist)}
    return d


def _gust_scale(dist: Distribution) -> float:
    """The gusts' integral scale (m): the distribution's, else MIL-HDBK-1797's L_u at its altitude."""
    if dist.gust_scale is not None:
        return float(dist.gust_scale)
    from reach_ca.core.sim.gusts import low_altitude
    return float(low_altitude(1.0, dist.altitude, 1.0).lengths[0])
