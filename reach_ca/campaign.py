"""Monte Carlo encounter campaign: random encounters, each flown nominal and mitigated (no ROS).

    reach-ca campaign [--encounters N] [--seed S] [--first I] [--workers W] [--out DIR] [--time-limit SEC]
                      [--rate HZ] [--refine-iterations R] [--verify-samples S] [--deadline SEC]
                      [--cpa-min SEC] [--cpa-max SEC] [--base SCENARIO] [--quiet]
    reach-ca campaign --seed S --replay I           (fly encounter I again, print every plan)
    reach-ca campaign --from-csv FILE [FILE ...] --out DIR   (summary and plot from CSVs, merged)

Every encounter is flown twice on the core's own closed loop (reach_ca.core.closed_loop.fly: the
nonlinear quadrotor, the intruders, the avoider and the MPC on one clock, no DDS) with the same
seed: once without the avoider (nominal: the same MPC inside the plain bound Ubar) and once with
it (mitigated). Results go to DIR (default out/campaign): encounters.csv (one row per encounter),
summary.json and summary.png. README.md, "The encounter campaign", says how to read them.

The encounter distribution (every draw independent unless said; encounter i uses the generator
numpy.random.default_rng([seed, i]), so a run is reproducible whatever the number of workers):

  ego            starts at the origin flying +x at v_e ~ U(0.1, 0.3) m/s, level; its goal is
                 (10 s * v_e, 0, 0). Its nominal path is what the MPC flies toward that goal
                 (it speeds up a little), measured by the nominal flight itself.
  intruders      J = 1, 2, 3 with probabilities 0.5, 0.3, 0.2; each one independently:
  class          head-on 0.25, crossing 0.40, overtaking 0.15, vertical 0.20:
                   head-on     relative course chi (intruder course minus the ego's)
                               |chi| ~ U(165, 180) deg, random side; level
                   crossing    |chi| ~ U(15, 165) deg, random side; level
                   overtaking  |chi| ~ U(0, 15) deg, random side; level; the along-track speed
                               difference |v_i - v_e| >= 0.15 m/s (speed redrawn until it is)
                   vertical    chi ~ U(-180, 180) deg, climbing or descending at
                               |gamma| ~ U(15, 45) deg
  speed          v_i ~ U(0.1, 0.6) m/s (the intruder's speed along its 3-D course)
  closest time   t_c ~ U(3.5, 5.0) s: the time at which the nominal paths are closest, inside
                 the 5 s horizon of the first plan (--cpa-min, --cpa-max)
  miss vector    at t_c the intruder is at the ego's nominal position plus a miss vector
                 perpendicular to the relative velocity, of length r ~ U(0, 1.5 separation) and
                 angle psi ~ U(0, 360) deg about the relative velocity (psi = 0: horizontal, to
                 the relative velocity's right; 90: above), so most encounters have a vertical
                 offset; r < separation (probability 2/3 per intruder) is a nominal conflict
  start range    an intruder that would start less than 1.5 separations from the ego (judged
                 against a straight ego path at v_e) is redrawn within its class (at most 200
                 times, then its class is drawn again): the class mix is as stated, but within a
                 class slow closers are thinned (a 15 deg crossing at equal speeds closes at
                 0.05 m/s), and overtaking in practice means an intruder overtaking the ego from
                 behind at least 0.3 m/s faster. summary.json ("realised") gives the realised mix,
                 relative speeds and crossing angles.
  track noise    position sigma ~ U(0.005, 0.03) m, velocity sigma ~ U(0.002, 0.01) m/s: the
                 standard deviations of the published ego estimate and intruder tracks (world.py;
                 the covariance published is exactly that), and of the initial tracks
  intruder model constant velocity, accel_sigma 0.01 m/s^2 (the prediction's bound; the simulated
                 intruders fly straight)

Everything not drawn (vehicle, Ubar, separation, dt, horizon, weights, confidence) comes from the
base scenario (--base, default config/scenarios/head_on.yaml).

Campaign settings (chosen for speed, and stated in summary.json): estimates at --rate 4 Hz and a
plan on every estimate (one plan per tube step of 0.25 s), refine_iterations 1, verify_samples 2
(the avoider's own tube check: 2 samples per step), physics step 0.05 s (RK4 with 2 substeps on
the nonlinear model; against 0.025 s the minimum distances agree to 0.1 mm and it is 14 percent
faster), the avoider's default warm_refine_iterations (0), and a design deadline of 1 s of wall time instead of the node's 0.2 s so
that results do not depend on the machine's load (the plan times are recorded, and the share of
plans over 0.2 s is reported). The nominal ego path does not depend on where the intruders are (without
the avoider nothing reads them), so the nominal flight is flown once with as many far-away stand-ins
(the track noise comes from the same generator) and the intruders are placed against its path
afterwards, their nominal positions stepped as world.IntruderState.step steps them (test_campaign
checks that this equals fly(avoid=False) on the final scenario). A mitigated flight ends early
once every intruder is past its closest time, more than separation + 1 m away and opening, for 1 s.

Distances are centre to centre, minimised over the piecewise-linear path between physics steps. An
encounter is a violation when that minimum is below the separation. Plans are classified:
"declared unsafe in advance" = some plan at level ERROR with a negative verified margin before the
mitigated closest approach; "reported safe" = every plan at level OK (designed or bound, verified
margin >= 0). Statistics: Clopper-Pearson (exact) intervals; the risk ratio (mitigated over
nominal violation rate) with the Katz log interval (0.5 added to each cell when a count is zero,
Haldane-Anscombe) and a paired bootstrap over encounters (percentile, 2000 resamples); for the
reported-safe encounters the one-sided exact 95 percent upper bound of the violation rate
(1 - 0.05^(1/n), about 3/n, when there are none).

Exit code: 0 when no reported-safe encounter lost separation and none raised; 1 when a
reported-safe encounter lost separation; 3 when an encounter raised (the row says what).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing as mp
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

HELP = "Monte Carlo encounters, nominal vs mitigated, on the closed loop without ROS (make campaign)"

__all__ = [
    "HELP", "add_arguments", "run", "CampaignSettings", "IntruderSpec", "EncounterSpec", "KINDS",
    "sample_encounter", "place_intruders", "scenario_for", "run_encounter", "segment_min_distance",
    "clopper_pearson", "clopper_pearson_upper", "risk_ratio_katz", "paired_bootstrap_ratio",
    "summarise", "write_csv", "plot_summary", "CSV_COLUMNS", "RANGES",
]

# ------------------------------------------------------------------------ the distribution

KINDS = ("head_on", "crossing", "overtaking", "vertical")
KIND_PROBS = (0.25, 0.40, 0.15, 0.20)
COUNT_PROBS = (0.5, 0.3, 0.2)          # J = 1, 2, 3
MAX_INTRUDERS = len(COUNT_PROBS)

#: The documented ranges (the module docstring); the tests check the sampler against them.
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


@dataclass(frozen=True)
class CampaignSettings:
    """How each encounter is flown (see the module docstring for why these defaults)."""

    rate: float = 4.0
    plan_every: int = 1
    refine_iterations: int = 1
    verify_samples: int = 2
    deadline: float = 1.0
    physics_dt: float = 0.05
    cpa_min: float = 3.5
    cpa_max: float = 5.0
    tail: float = 4.0               # nominal flight: s after the latest possible closest time
    extra: float = 4.0              # mitigated flight: at most this much longer than the nominal
    clear_margin: float = 1.0       # m beyond the separation for the early end of a flight
    clear_time: float = 1.0         # s the clear condition must hold
    base: str = ""                  # base scenario path ('' = the default)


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
    """One encounter's draw. flight_seed seeds both flights' estimate noise."""

    index: int
    seed: int
    flight_seed: int
    ego_speed: float
    position_noise: float
    velocity_noise: float
    intruders: tuple


def _wrap(deg: float) -> float:
    """An angle in (-180, 180]."""
    d = (deg + 180.0) % 360.0 - 180.0
    return 180.0 if d == -180.0 else d


def _draw_intruder(rng: np.random.Generator, ego_speed: float, separation: float,
                   settings: CampaignSettings, path: "_EgoPath") -> IntruderSpec:
    """One intruder: its class, then its parameters, redrawn within the class until it starts
    at least start_range_separations from the ego on `path` (at most MAX_REDRAWS times; then the
    class is drawn again)."""
    while True:
        kind = KINDS[int(rng.choice(len(KINDS), p=KIND_PROBS))]
        for _ in range(MAX_REDRAWS):
            spec = _draw_in_class(rng, kind, ego_speed, separation, settings)
            if path.start_distance(spec) >= RANGES["start_range_separations"] * separation:
                return spec


def _draw_in_class(rng: np.random.Generator, kind: str, ego_speed: float, separation: float,
                   settings: CampaignSettings) -> IntruderSpec:
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    climb = 0.0
    speed = float(rng.uniform(*RANGES["speed"]))
    if kind == "head_on":
        course = side * rng.uniform(*RANGES["head_on_course"])
    elif kind == "crossing":
        course = side * rng.uniform(*RANGES["crossing_course"])
    elif kind == "overtaking":
        course = side * rng.uniform(*RANGES["overtaking_course"])
        while abs(speed - ego_speed) < RANGES["overtaking_speed_difference"]:
            speed = float(rng.uniform(*RANGES["speed"]))
    else:
        course = rng.uniform(*RANGES["vertical_course"])
        climb = side * rng.uniform(*RANGES["vertical_climb"])
    return IntruderSpec(kind, _wrap(float(course)), float(climb), speed,
                        float(rng.uniform(settings.cpa_min, settings.cpa_max)),
                        float(rng.uniform(*RANGES["miss_fraction"]) * separation),
                        float(rng.uniform(*RANGES["miss_angle"])))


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
    """Draw encounter `index` of the campaign with `seed` (module docstring). The ego's speed,
    the number of intruders and the noise are drawn first and do not depend on `ego_path`
    ((times, positions) of the ego's nominal flight; None: a straight path at the drawn speed),
    against which the start-range rule is applied to the intruders drawn next."""
    rng = np.random.default_rng([int(seed), int(index)])
    ego_speed = float(rng.uniform(*RANGES["ego_speed"]))
    j = 1 + int(rng.choice(MAX_INTRUDERS, p=COUNT_PROBS))
    pos = float(rng.uniform(*RANGES["position_noise"]))
    vel = float(rng.uniform(*RANGES["velocity_noise"]))
    path = _EgoPath.straight(ego_speed, settings.cpa_max + 1.0) if ego_path is None else _EgoPath(*ego_path)
    intruders = [_draw_intruder(rng, ego_speed, separation, settings, path) for _ in range(j)]
    flight_seed = int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
    return EncounterSpec(int(index), int(seed), flight_seed, ego_speed, pos, vel, tuple(intruders))


# ------------------------------------------------------------------------ geometry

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


def _default_base() -> Path:
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config" / "scenarios" / "head_on.yaml",
                  Path(sys.prefix) / "share" / "reach_ca" / "config" / "scenarios" / "head_on.yaml"]
    for c in candidates:
        if c.exists():
            return c
    return candidates[0]


def _base_dict(path: str) -> tuple[dict, Path]:
    import yaml
    from .core.errors import InvalidInput
    p = Path(path) if path else _default_base()
    try:
        with open(p, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise InvalidInput(f"base scenario {p}: cannot read it ({exc.strerror or exc})") from exc
    if not isinstance(data, dict):
        raise InvalidInput(f"base scenario {p}: expected a mapping")
    return data, p.parent


def scenario_for(spec: EncounterSpec, intruders: list[dict], base: dict, base_dir: Path,
                 duration: float, settings: CampaignSettings):
    """The Scenario of an encounter: the base scenario with the drawn ego, noise and intruders."""
    from .core.scenario import scenario_from_dict
    d = dict(base)
    sig_ego = dict(base.get("ego", {}).get("sigma", {}))
    sig_ego.update(position=spec.position_noise, velocity=spec.velocity_noise)
    sig_ego.setdefault("attitude", 1.0e-4)
    sig_ego.setdefault("rate", 2.0e-5)
    d["name"] = f"campaign_{spec.seed}_{spec.index}"
    d["description"] = ""
    d["ego"] = {"position": [0.0, 0.0, 0.0], "velocity": [spec.ego_speed, 0.0, 0.0], "sigma": sig_ego,
                "goal": [10.0 * spec.ego_speed, 0.0, 0.0]}
    d["intruders"] = [{"id": it["id"], "position": list(it["position"]), "velocity": list(it["velocity"]),
                       "sigma": {"position": spec.position_noise, "velocity": spec.velocity_noise},
                       "model": "constant_velocity", "accel_sigma": 0.01} for it in intruders]
    design = dict(base.get("design", {}) or {})
    design["refine_iterations"] = int(settings.refine_iterations)
    d["design"] = design
    d["simulation"] = {"duration": float(duration), "rate": float(settings.rate),
                       "position_noise": spec.position_noise, "velocity_noise": spec.velocity_noise,
                       "seed": spec.flight_seed}
    return scenario_from_dict(d, base_dir, source=d["name"])


def segment_min_distance(rel: np.ndarray) -> tuple[float, int]:
    """Minimum of |r(t)| over the piecewise-linear path through rel (T, 3) and the index of the
    sample that starts the segment where it is reached."""
    a, b = rel[:-1], rel[1:]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(-np.einsum("ij,ij->i", a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    s = np.where(dd > 0, s, 0.0)
    dist = np.linalg.norm(a + s[:, None] * d, axis=1)
    if dist.size == 0:
        return float(np.linalg.norm(rel[0])), 0
    k = int(np.argmin(dist))
    return float(dist[k]), k


def _min_over(times: np.ndarray, ego: np.ndarray, intr: np.ndarray) -> tuple[float, float, int]:
    """(min distance, its time, intruder index) over J intruders; intr (J, T, 3)."""
    best = (math.inf, 0.0, 0)
    for j in range(intr.shape[0]):
        d, k = segment_min_distance(intr[j] - ego)
        if d < best[0]:
            best = (d, float(times[k]), j)
    return best


# ------------------------------------------------------------------------ one encounter

class _Clear(Exception):
    """Raised by the flight's step hook to end a mitigated flight once the encounter is over."""


class _Recorder:
    """Step hook of the mitigated flight: records the true positions (as fly() does, before each
    step) and ends the flight once every intruder is clear and opening for `clear_time`."""

    def __init__(self, separation: float, not_before: float, settings: CampaignSettings):
        self.sep, self.not_before, self.s = separation, not_before, settings
        self.times, self.ego, self.intr = [], [], []
        self.clear_since = None
        self.last = None

    def __call__(self, world, t):
        e = world.ego_position
        p = np.array([it.position for it in world.intruders])
        self.times.append(t)
        self.ego.append(e)
        self.intr.append(p)
        d = np.linalg.norm(p - e, axis=1)
        opening = self.last is not None and bool(np.all(d > self.last))
        self.last = d
        clear = t >= self.not_before and opening and bool(np.all(d > self.sep + self.s.clear_margin))
        if not clear:
            self.clear_since = None
        elif self.clear_since is None:
            self.clear_since = t
        elif t - self.clear_since >= self.s.clear_time:
            raise _Clear()

    def arrays(self):
        return np.array(self.times), np.array(self.ego), np.array(self.intr).transpose(1, 0, 2)


def _nominal_intruders(intruders: list[dict], times: np.ndarray, dt: float) -> np.ndarray:
    """The intruders' positions at `times`, stepped exactly as World.step steps them."""
    from .core.world import IntruderState
    out = []
    for it in intruders:
        st = IntruderState(it["id"], np.asarray(it["position"], float), np.asarray(it["velocity"], float))
        pos = []
        for i in range(len(times)):
            pos.append(st.position.copy())
            st.step(i * dt, dt)
        out.append(pos)
    return np.array(out)


def run_encounter(spec: EncounterSpec, settings: CampaignSettings = CampaignSettings(),
                  base: tuple | None = None, keep_logs: bool = False) -> dict:
    """Fly one encounter nominal and mitigated; the CSV row (a dict, CSV_COLUMNS), plus 'logs'
    when keep_logs."""
    t_wall = time.perf_counter()
    row = _spec_row(spec)
    try:
        row.update(_fly_encounter(spec, settings, base, keep_logs))
        row["error"] = ""
    except Exception as exc:  # noqa: BLE001 - a crash is a finding, reported in the row
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
        row["traceback"] = traceback.format_exc()
    row["wall_time_s"] = time.perf_counter() - t_wall
    return row


def _fly_encounter(spec: EncounterSpec, settings: CampaignSettings, base, keep_logs: bool) -> dict:
    from .core.closed_loop import FlightSettings, avoider_for, fly

    base_data, base_dir = base if base is not None else _base_dict(settings.base)
    sep = float(base_data["separation"])
    duration = settings.cpa_max + settings.tail
    dt = settings.physics_dt

    # Nominal: the ego's path does not depend on the intruders (nothing reads them without the
    # avoider), so fly it once and place the intruders against it.
    t0 = time.perf_counter()
    probe = scenario_for(spec, _placeholders(len(spec.intruders)), base_data, base_dir, duration, settings)
    fs = FlightSettings(duration=duration, physics_dt=dt, rate=settings.rate, plan_every=settings.plan_every,
                        seed=spec.flight_seed, avoid=False)
    nominal = fly(probe, fs)
    # The intruders, drawn with the start-range rule against the path the ego really flies (the
    # ego, the count and the noise are the same draws as in `spec`).
    spec = sample_encounter(spec.seed, spec.index, sep, settings, (nominal.times, nominal.ego))
    intruders = place_intruders(spec, nominal.times, nominal.ego)
    nom_intr = _nominal_intruders(intruders, nominal.times, dt)
    nom_min, nom_t, nom_j = _min_over(nominal.times, nominal.ego, nom_intr)
    t_nominal = time.perf_counter() - t0

    # Mitigated.
    t0 = time.perf_counter()
    scenario = scenario_for(spec, intruders, base_data, base_dir, duration + settings.extra, settings)
    avoider = avoider_for(scenario, verify_samples=settings.verify_samples, deadline=settings.deadline)
    plans = []
    inner = avoider.plan

    def plan(now):
        p = inner(now)
        plans.append({"t": now, "level": p.level, "source": p.source, "margin": p.verified_margin,
                      "solve": p.design.solve_time if p.design else 0.0, "update": p.update_time,
                      "message": p.message})
        return p

    avoider.plan = plan
    last_cpa = max(it.cpa_time for it in spec.intruders)
    rec = _Recorder(sep, last_cpa, settings)
    fs = replace(fs, avoid=True, duration=duration + settings.extra)
    ended_early = False
    try:
        mitigated = fly(scenario, fs, avoider=avoider, on_step=rec)
        times, ego, intr = mitigated.times, mitigated.ego, mitigated.intruders
    except _Clear:
        ended_early = True
        times, ego, intr = rec.arrays()
    mit_min, mit_t, mit_j = _min_over(times, ego, intr)
    t_mitigated = time.perf_counter() - t0

    ids = [it["id"] for it in intruders]
    unsafe = [p for p in plans if p["level"] == "ERROR" and p["margin"] is not None and p["margin"] < -1e-6]
    in_advance = [p for p in unsafe if p["t"] < mit_t]
    margins = [p["margin"] for p in plans if p["margin"] is not None]
    solves = np.array([p["solve"] for p in plans if p["source"] == "designed"] or [0.0])
    updates = np.array([p["update"] for p in plans] or [0.0])
    levels = [p["level"] for p in plans]
    out = _spec_row(spec)
    out.update({
        "relative_speeds": ";".join(f"{it['relative_speed']:.4f}" for it in intruders),
        "start_distances": ";".join(f"{it['start_distance']:.4f}" for it in intruders),
        "nominal_min_distance": nom_min, "nominal_closest_time": nom_t, "nominal_closest_intruder": ids[nom_j],
        "nominal_violation": int(nom_min < sep),
        "mitigated_min_distance": mit_min, "mitigated_closest_time": mit_t, "mitigated_closest_intruder": ids[mit_j],
        "mitigated_violation": int(mit_min < sep), "mitigated_margin": mit_min - sep,
        "separation": sep, "flight_time": float(times[-1]), "ended_early": int(ended_early),
        "plans": len(plans), "plans_ok": levels.count("OK"), "plans_warn": levels.count("WARN"),
        "plans_error": levels.count("ERROR"), "unsafe_plans": len(unsafe),
        "declared_unsafe_in_advance": int(bool(in_advance)),
        "first_unsafe_time": in_advance[0]["t"] if in_advance else "",
        "first_unsafe_margin": in_advance[0]["margin"] if in_advance else "",
        "worst_verified_margin": min(margins) if margins else "",
        "fallbacks": sum(p["source"] == "fallback" for p in plans),
        "previous_tubes": sum(p["source"] == "previous" for p in plans),
        "all_plans_safe": int(bool(plans) and all(lv == "OK" for lv in levels)),
        "solve_time_mean": float(solves.mean()), "solve_time_max": float(solves.max()),
        "plan_time_mean": float(updates.mean()), "plan_time_max": float(updates.max()),
        "plans_over_0_2s": int(np.count_nonzero(updates > 0.2)),
        "nominal_time_s": t_nominal, "mitigated_time_s": t_mitigated,
        "first_unsafe_message": in_advance[0]["message"] if in_advance else "",
        "worst_message": _worst_message(plans),
    })
    if keep_logs:
        out["logs"] = {"nominal": (nominal.times, nominal.ego, nom_intr), "mitigated": (times, ego, intr),
                       "plans": plans, "intruders": intruders, "scenario": scenario}
    return out


def _worst_message(plans: list) -> str:
    bad = [p for p in plans if p["level"] != "OK"]
    if not bad:
        return ""
    worst = min(bad, key=lambda p: p["margin"] if p["margin"] is not None else -math.inf)
    return f"t={worst['t']:.2f} {worst['level']} {worst['source']}: {worst['message']}"


def _spec_row(spec: EncounterSpec) -> dict:
    row = {"index": spec.index, "seed": spec.seed, "flight_seed": spec.flight_seed,
           "n_intruders": len(spec.intruders), "ego_speed": spec.ego_speed,
           "position_noise": spec.position_noise, "velocity_noise": spec.velocity_noise}
    for j in range(MAX_INTRUDERS):
        it = spec.intruders[j] if j < len(spec.intruders) else None
        for name in ("kind", "course", "climb", "speed", "cpa_time", "miss", "miss_angle"):
            row[f"{name}_{j + 1}"] = "" if it is None else getattr(it, name)
    return row


CSV_COLUMNS = (
    ["index", "seed", "flight_seed", "n_intruders", "ego_speed", "position_noise", "velocity_noise"]
    + [f"{n}_{j}" for j in range(1, MAX_INTRUDERS + 1)
       for n in ("kind", "course", "climb", "speed", "cpa_time", "miss", "miss_angle")]
    + ["relative_speeds", "start_distances", "nominal_min_distance", "nominal_closest_time", "nominal_closest_intruder",
       "nominal_violation", "mitigated_min_distance", "mitigated_closest_time", "mitigated_closest_intruder",
       "mitigated_violation", "mitigated_margin", "separation", "flight_time", "ended_early", "plans",
       "plans_ok", "plans_warn", "plans_error", "unsafe_plans", "declared_unsafe_in_advance",
       "first_unsafe_time", "first_unsafe_margin", "worst_verified_margin", "fallbacks", "previous_tubes",
       "all_plans_safe", "solve_time_mean", "solve_time_max", "plan_time_mean", "plan_time_max",
       "plans_over_0_2s", "nominal_time_s", "mitigated_time_s", "wall_time_s", "first_unsafe_message",
       "worst_message", "error"]
)


# ------------------------------------------------------------------------ statistics

def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided exact (Clopper-Pearson) interval of a binomial proportion k / n."""
    from scipy.stats import beta
    if n <= 0:
        return (0.0, 1.0)
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided exact upper bound of a binomial proportion: P(X <= k | p_u) = 1 - confidence.
    For k = 0 it is 1 - (1 - confidence)^(1/n) (about 3/n at 95 percent)."""
    from scipy.stats import beta
    if n <= 0:
        return 1.0
    if k >= n:
        return 1.0
    return float(beta.ppf(confidence, k + 1, n - k))


def risk_ratio_katz(a: int, n1: int, b: int, n0: int, confidence: float = 0.95) -> dict:
    """Risk ratio (a / n1) / (b / n0) with the Katz log interval exp(ln RR +- z SE),
    SE = sqrt(1/a - 1/n1 + 1/b - 1/n0). With a zero count, 0.5 is added to every cell of the
    2x2 table (a -> a + 0.5, n1 -> n1 + 1, likewise b, n0: Haldane-Anscombe) for the interval;
    the point estimate is reported raw too. None fields when there is nothing to compare."""
    from scipy.stats import norm
    out = {"ratio": None, "low": None, "high": None, "corrected": False,
           "method": "Katz log interval"}
    if n1 <= 0 or n0 <= 0 or b == 0 and a == 0:
        return out
    out["ratio"] = (a / n1) / (b / n0) if b > 0 else None
    corrected = a == 0 or b == 0
    aa, nn1, bb, nn0 = (a + 0.5, n1 + 1.0, b + 0.5, n0 + 1.0) if corrected else (a, n1, b, n0)
    rr = (aa / nn1) / (bb / nn0)
    se = math.sqrt(1 / aa - 1 / nn1 + 1 / bb - 1 / nn0)
    z = float(norm.ppf(0.5 + confidence / 2))
    out.update(low=rr * math.exp(-z * se), high=rr * math.exp(z * se), corrected=corrected,
               corrected_ratio=rr if corrected else None)
    if corrected:
        out["method"] = "Katz log interval, 0.5 added to each cell (Haldane-Anscombe)"
    return out


def paired_bootstrap_ratio(mitigated: np.ndarray, nominal: np.ndarray, resamples: int = 2000,
                           seed: int = 0, confidence: float = 0.95) -> dict:
    """Percentile bootstrap of the risk ratio, resampling encounters (each with both of its
    flights, so the pairing is kept). Resamples without a nominal violation are dropped."""
    m, nm = np.asarray(mitigated, float), np.asarray(nominal, float)
    n = m.size
    out = {"low": None, "high": None, "resamples": int(resamples), "method": "paired percentile bootstrap"}
    if n == 0 or nm.sum() == 0:
        return out
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(resamples, n))
    num, den = m[idx].sum(axis=1), nm[idx].sum(axis=1)
    ok = den > 0
    r = num[ok] / den[ok]
    a = (1 - confidence) / 2
    out.update(low=float(np.quantile(r, a)), high=float(np.quantile(r, 1 - a)), used=int(ok.sum()))
    if m.sum() == 0:
        out["note"] = "no mitigated violation: every resample gives 0, the interval is degenerate"
    return out


def _count(rows, key, where=None) -> tuple[int, int]:
    sel = [r for r in rows if where is None or where(r)]
    return sum(int(r[key]) for r in sel), len(sel)


def _rate(k: int, n: int) -> dict:
    lo, hi = clopper_pearson(k, n)
    return {"count": k, "of": n, "rate": (k / n) if n else None, "ci95": [lo, hi],
            "upper95_one_sided": clopper_pearson_upper(k, n)}


def _realised(rows: list[dict]) -> dict:
    """What the draws actually were (after the start-range rule): class shares, quantiles of the
    relative speed and of the crossing angle."""
    kinds, rel, cross = [], [], []
    for r in rows:
        speeds = [float(x) for x in str(r.get("relative_speeds", "")).split(";") if x]
        for j in range(1, int(r["n_intruders"]) + 1):
            kinds.append(r[f"kind_{j}"])
            if j <= len(speeds):
                rel.append(speeds[j - 1])
            if r[f"kind_{j}"] == "crossing":
                cross.append(abs(float(r[f"course_{j}"])))
    q = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)
    share = {k: (kinds.count(k) / len(kinds)) if kinds else None for k in KINDS}
    return {"intruders": len(kinds), "class_share": share,
            "quantiles": list(q),
            "relative_speed_quantiles": np.quantile(rel, q).tolist() if rel else None,
            "crossing_angle_quantiles": np.quantile(cross, q).tolist() if cross else None}


def summarise(rows: list[dict], settings: CampaignSettings, workers: int, wall: float,
              args: dict | None = None) -> dict:
    """The summary.json content (see README.md, "The encounter campaign")."""
    ok = [r for r in rows if not r.get("error")]
    errors = [r for r in rows if r.get("error")]
    n = len(ok)
    nom, _ = _count(ok, "nominal_violation")
    mit, _ = _count(ok, "mitigated_violation")
    adv = [r for r in ok if int(r["declared_unsafe_in_advance"])]
    safe = [r for r in ok if int(r["all_plans_safe"])]
    other = [r for r in ok if not int(r["all_plans_safe"]) and not int(r["declared_unsafe_in_advance"])]
    nom_flags = np.array([int(r["nominal_violation"]) for r in ok])
    mit_flags = np.array([int(r["mitigated_violation"]) for r in ok])
    per_enc = np.array([float(r["wall_time_s"]) for r in rows]) if rows else np.zeros(1)
    throughput = wall / max(len(rows), 1)
    plan_times = [float(r["plan_time_mean"]) for r in ok]
    by_kind = {}
    for kind in KINDS:
        sel = [r for r in ok if kind in {r.get(f"kind_{j}") for j in range(1, MAX_INTRUDERS + 1)}]
        by_kind[kind] = {"encounters": len(sel), "nominal_violations": _count(sel, "nominal_violation")[0],
                         "mitigated_violations": _count(sel, "mitigated_violation")[0],
                         "declared_unsafe_in_advance": _count(sel, "declared_unsafe_in_advance")[0]}
    by_j = {}
    for j in range(1, MAX_INTRUDERS + 1):
        sel = [r for r in ok if int(r["n_intruders"]) == j]
        by_j[str(j)] = {"encounters": len(sel), "nominal_violations": _count(sel, "nominal_violation")[0],
                        "mitigated_violations": _count(sel, "mitigated_violation")[0],
                        "declared_unsafe_in_advance": _count(sel, "declared_unsafe_in_advance")[0],
                        "all_plans_safe": _count(sel, "all_plans_safe")[0]}
    safe_viol = [r for r in safe if int(r["mitigated_violation"])]
    summary = {
        "encounters": len(rows), "flown": n, "errors": len(errors),
        "error_examples": [{"index": r["index"], "error": r["error"]} for r in errors[:5]],
        "nominal_violations": _rate(nom, n),
        "mitigated_violations": _rate(mit, n),
        "risk_ratio": {"katz": risk_ratio_katz(mit, n, nom, n),
                       "bootstrap": paired_bootstrap_ratio(mit_flags, nom_flags)},
        "declared_unsafe_in_advance": {"encounters": len(adv),
                                       "lost_separation": sum(int(r["mitigated_violation"]) for r in adv),
                                       "nominal_violations": sum(int(r["nominal_violation"]) for r in adv)},
        "reported_safe": {"encounters": len(safe), "violations": len(safe_viol),
                          "rate": _rate(len(safe_viol), len(safe)),
                          "nominal_violations": sum(int(r["nominal_violation"]) for r in safe)},
        "other_not_all_ok": {"encounters": len(other),
                             "unsafe_after_closest_approach": sum(int(r["unsafe_plans"]) > 0 for r in other),
                             "lost_separation": sum(int(r["mitigated_violation"]) for r in other),
                             "with_fallback": sum(int(r["fallbacks"]) > 0 for r in other),
                             "with_previous_tube": sum(int(r["previous_tubes"]) > 0 for r in other)},
        "mitigated_violation_details": [
            {k: r[k] for k in ("index", "seed", "flight_seed", "n_intruders", "mitigated_min_distance",
                               "mitigated_closest_time", "mitigated_closest_intruder", "nominal_min_distance",
                               "all_plans_safe", "declared_unsafe_in_advance", "first_unsafe_time",
                               "first_unsafe_message", "worst_message")}
            for r in ok if int(r["mitigated_violation"])][:50],
        "by_kind": by_kind, "by_intruder_count": by_j,
        "realised": _realised(ok),
        "targets": {
            "reported_safe_encounters_ge_3000": len(safe) >= 3000,
            "zero_violations_when_reported_safe": len(safe_viol) == 0,
            "upper95_le_1e-3": clopper_pearson_upper(len(safe_viol), len(safe)) <= 1e-3,
            "nominal_violations_ge_half": n > 0 and nom >= 0.5 * n,
        },
        "timing": {
            "wall_s": wall, "workers": workers,
            "seconds_per_encounter_wall": throughput,
            "seconds_per_encounter_worker_mean": float(per_enc.mean()),
            "seconds_per_encounter_worker_p95": float(np.quantile(per_enc, 0.95)),
            "projection_3000_wall_s": 3000 * throughput,
            "projection_3000_wall_h": 3000 * throughput / 3600,
            "plan_time_mean_s": float(np.mean(plan_times)) if plan_times else None,
            "plans_over_0_2s": sum(int(r["plans_over_0_2s"]) for r in ok),
            "plans": sum(int(r["plans"]) for r in ok),
        },
        "settings": asdict(settings),
        "distribution": {"ranges": RANGES, "kinds": dict(zip(KINDS, KIND_PROBS)),
                         "intruder_count": dict(zip(("1", "2", "3"), COUNT_PROBS)),
                         "cpa_time": [settings.cpa_min, settings.cpa_max],
                         "doc": "reach_ca/campaign.py module docstring; README.md, The encounter campaign"},
    }
    if args:
        summary["command"] = args
    return summary


# ------------------------------------------------------------------------ outputs

def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in sorted(rows, key=lambda r: (int(r["seed"]), int(r["index"]))):
            w.writerow({k: _fmt(r.get(k, "")) for k in CSV_COLUMNS})


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else ""
    return v


def plot_summary(rows: list[dict], summary: dict, path: Path) -> Path:
    """Four panels: nominal vs mitigated min distance; mitigated margins; violation rates with
    exact 95 percent intervals; plan wall times."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if not r.get("error")]
    sep = float(ok[0]["separation"]) if ok else 1.0
    fig, ax = plt.subplots(2, 2, figsize=(12, 9))
    groups = (("reported safe (all plans OK)", lambda r: int(r["all_plans_safe"]), "tab:green", "o"),
              ("declared unsafe in advance", lambda r: int(r["declared_unsafe_in_advance"]), "tab:red", "x"),
              ("other (WARN/ERROR, none unsafe in advance)", lambda r: not int(r["all_plans_safe"]) and
               not int(r["declared_unsafe_in_advance"]), "tab:orange", "^"))
    a = ax[0, 0]
    for name, sel, color, marker in groups:
        pts = [(float(r["nominal_min_distance"]), float(r["mitigated_min_distance"])) for r in ok if sel(r)]
        if pts:
            x, y = zip(*pts)
            a.scatter(x, y, s=10, c=color, marker=marker, alpha=0.7, label=f"{name} ({len(pts)})")
    a.axvline(sep, color="k", ls="--", lw=1)
    a.axhline(sep, color="k", ls="--", lw=1)
    a.set_xlabel("nominal min distance [m]")
    a.set_ylabel("mitigated min distance [m]")
    a.set_title(f"min distance per encounter (separation {sep:g} m dashed)")
    a.legend(fontsize=8)

    a = ax[0, 1]
    margins = np.array([float(r["mitigated_margin"]) for r in ok])
    if margins.size:
        a.hist(margins, bins=40, color="tab:blue", alpha=0.8)
    a.axvline(0.0, color="k", ls="--", lw=1)
    a.set_xlabel("mitigated margin = min distance - separation [m]")
    a.set_ylabel("encounters")
    a.set_title("mitigated margins (< 0: lost separation)")

    a = ax[1, 0]
    bars = [("nominal", summary["nominal_violations"]), ("mitigated\n(all)", summary["mitigated_violations"]),
            ("mitigated\nreported safe", summary["reported_safe"]["rate"])]
    adv = summary["declared_unsafe_in_advance"]
    bars.append(("mitigated\ndeclared unsafe", _rate(adv["lost_separation"], adv["encounters"])))
    xs = np.arange(len(bars))
    vals = [b["rate"] or 0.0 for _, b in bars]
    lo = [v - b["ci95"][0] for v, (_, b) in zip(vals, bars)]
    hi = [b["ci95"][1] - v for v, (_, b) in zip(vals, bars)]
    a.bar(xs, vals, yerr=[lo, hi], capsize=6, color=["tab:gray", "tab:blue", "tab:green", "tab:red"])
    for x, (_, b) in zip(xs, bars):
        a.text(x, (b["rate"] or 0.0) + 0.02, f"{b['count']}/{b['of']}", ha="center", fontsize=9)
    a.set_xticks(xs, [name for name, _ in bars])
    a.set_ylim(0, 1.05)
    a.set_ylabel("violation rate (exact 95% CI)")
    rr = summary["risk_ratio"]["katz"]
    rr_txt = "n/a" if rr["low"] is None else (
        f"{rr['ratio'] if rr['ratio'] is not None else float('nan'):.3g} [{rr['low']:.2g}, {rr['high']:.2g}]")
    a.set_title(f"separation violations; risk ratio (Katz) {rr_txt}")

    a = ax[1, 1]
    pt = np.array([float(r["plan_time_mean"]) for r in ok])
    if pt.size:
        a.hist(pt * 1e3, bins=40, color="tab:purple", alpha=0.8)
    a.set_xlabel("mean plan wall time per encounter [ms] (design + tube check)")
    a.set_ylabel("encounters")
    t = summary["timing"]
    a.set_title(f"{t['seconds_per_encounter_wall']:.2f} s per encounter on {t['workers']} workers")
    fig.suptitle(f"reach-ca campaign: {summary['flown']} encounters, nominal vs mitigated", fontsize=13)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------ running

_WORKER = {}


def _worker_init(settings: CampaignSettings):
    _WORKER["settings"] = settings
    _WORKER["base"] = _base_dict(settings.base)


def _worker_run(spec: EncounterSpec) -> dict:
    return run_encounter(spec, _WORKER["settings"], _WORKER["base"])


class _Progress:
    """One stderr line, rewritten in place: done/total, rate, ETA and the running counts."""

    def __init__(self, total: int, stream=None):
        self.total, self.stream, self.t0 = total, stream or sys.stderr, time.perf_counter()
        self.done = self.nom = self.mit = self.err = self.adv = 0

    def update(self, row: dict) -> None:
        self.done += 1
        if row.get("error"):
            self.err += 1
        else:
            self.nom += int(row["nominal_violation"])
            self.mit += int(row["mitigated_violation"])
            self.adv += int(row["declared_unsafe_in_advance"])
        el = time.perf_counter() - self.t0
        per = el / self.done
        eta = per * (self.total - self.done)
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        line = (f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} "
                f"{per:5.2f} s/enc ETA {_hms(eta)} | nominal viol {self.nom} mitigated viol {self.mit} "
                f"declared unsafe {self.adv} errors {self.err} ")
        self.stream.write(line)
        self.stream.flush()

    def close(self):
        self.stream.write("\n")
        self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


def campaign(n: int, seed: int, workers: int, out: Path, settings: CampaignSettings,
             progress: bool = True, args: dict | None = None, time_limit: float = 0.0,
             first: int = 0) -> tuple[list[dict], dict]:
    """Run `n` encounters and write encounters.csv, summary.json, summary.png into `out`.
    time_limit (s of wall time, 0: none): stop starting encounters once it is spent and keep the
    encounters first..k-1 that finished (a prefix, so the early stop does not favour quick ones).
    first: the index of the first encounter (to extend an earlier run of the same seed)."""
    out.mkdir(parents=True, exist_ok=True)
    base = _base_dict(settings.base)
    sep = float(base[0]["separation"])
    specs = [sample_encounter(seed, i, sep, settings) for i in range(first, first + n)]
    bar = _Progress(n) if progress else None
    rows = []
    t0 = time.perf_counter()
    stopped = False
    partial = out / "encounters.partial.csv"
    with open(partial, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()

        def take(row):
            rows.append(row)
            w.writerow({k: _fmt(row.get(k, "")) for k in CSV_COLUMNS})
            fh.flush()
            if bar:
                bar.update(row)

        def over() -> bool:
            return time_limit > 0 and time.perf_counter() - t0 > time_limit

        if workers <= 1:
            for spec in specs:
                if over():
                    stopped = True
                    break
                take(run_encounter(spec, settings, base))
        else:
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, "1")
            ctx = mp.get_context("spawn")
            pool = ctx.Pool(workers, initializer=_worker_init, initargs=(settings,))
            try:
                for row in pool.imap_unordered(_worker_run, specs, chunksize=1):
                    take(row)
                    if over():
                        stopped = True
                        break
            finally:
                pool.terminate()
                pool.join()
    if bar:
        bar.close()
    wall = time.perf_counter() - t0
    if stopped:
        done = {int(r["index"]) for r in rows}
        k = next(i for i in range(first, first + n + 1) if i not in done)
        rows = [r for r in rows if int(r["index"]) < k]
    summary = summarise(rows, settings, workers, wall, args)
    summary["requested"] = n
    summary["first"] = first
    summary["stopped_by_time_limit"] = stopped
    write_csv(rows, out / "encounters.csv")
    partial.unlink(missing_ok=True)
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(_jsonable(summary), fh, indent=2, allow_nan=False)
    plot_summary(rows, summary, out / "summary.png")
    tb = [r for r in rows if r.get("traceback")]
    if tb:
        with open(out / "errors.txt", "w", encoding="utf-8") as fh:
            for r in tb:
                fh.write(f"encounter {r['index']}:\n{r['traceback']}\n")
    return rows, summary


def resummarise(csv_path, out: Path, settings: CampaignSettings, workers: int) -> dict:
    """summary.json and summary.png (and the merged encounters.csv) from one or more encounters
    CSVs (a path or a list of paths; the same (seed, index) twice is an error). The wall time is
    estimated as the encounters' summed cost over `workers` (timing.wall_estimated is then true)."""
    from .core.errors import InvalidInput
    paths = [Path(csv_path)] if isinstance(csv_path, (str, Path)) else [Path(p) for p in csv_path]
    rows = []
    for path in paths:
        try:
            with open(path, newline="", encoding="utf-8") as fh:
                part = list(csv.DictReader(fh))
        except OSError as exc:
            raise InvalidInput(f"--from-csv {path}: cannot read it ({exc.strerror or exc})") from exc
        missing = set(CSV_COLUMNS) - set(part[0]) if part else set()
        if not part or missing:
            raise InvalidInput(f"--from-csv {path}: expected a campaign CSV (missing columns {sorted(missing)[:5]})")
        rows += part
    keys = [(r["seed"], r["index"]) for r in rows]
    if len(set(keys)) != len(keys):
        raise InvalidInput("--from-csv: the same encounter (seed, index) appears more than once")
    csv_path = ";".join(str(p) for p in paths)
    for r in rows:
        r["n_intruders"] = int(r["n_intruders"])
    wall = sum(float(r["wall_time_s"]) for r in rows) / max(workers, 1)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(rows, settings, workers, wall, {"from_csv": str(csv_path)})
    summary["timing"]["wall_estimated"] = True
    if len(paths) > 1:
        write_csv(rows, out / "encounters.csv")
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(_jsonable(summary), fh, indent=2, allow_nan=False)
    plot_summary(rows, summary, out / "summary.png")
    return summary


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(v) else None
    return v


def format_summary(s: dict) -> str:
    """The lines `reach-ca campaign` prints at the end."""
    def pct(r):
        return "n/a" if r["rate"] is None else (f"{r['count']}/{r['of']} = {100 * r['rate']:.1f}% "
                                                f"[{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]%")
    rr = s["risk_ratio"]["katz"]
    bs = s["risk_ratio"]["bootstrap"]
    rs = s["reported_safe"]
    adv = s["declared_unsafe_in_advance"]
    t = s["timing"]
    rr_txt = "n/a" if rr["low"] is None else (
        f"{'n/a' if rr['ratio'] is None else format(rr['ratio'], '.4f')}, 95% CI [{rr['low']:.4f}, "
        f"{rr['high']:.4f}] ({rr['method']})")
    bs_txt = "n/a" if bs["low"] is None else f"[{bs['low']:.4f}, {bs['high']:.4f}] ({bs['method']})"
    lines = [
        f"encounters          {s['flown']} flown ({s['errors']} raised)",
        f"nominal violations  {pct(s['nominal_violations'])}  (exact 95% CI)",
        f"mitigated violations {pct(s['mitigated_violations'])}",
        f"risk ratio          {rr_txt}",
        f"  bootstrap CI      {bs_txt}",
        f"declared unsafe     {adv['encounters']} encounters in advance; {adv['lost_separation']} of them "
        f"lost separation",
        f"reported safe       {rs['encounters']} encounters (every plan OK); {rs['violations']} lost separation; "
        f"exact one-sided 95% upper bound {rs['rate']['upper95_one_sided']:.2e}",
        f"other               {s['other_not_all_ok']['encounters']} (a WARN/ERROR plan, but no unsafe one before the "
        f"closest approach); "
        f"{s['other_not_all_ok']['lost_separation']} lost separation",
        f"timing              {t['seconds_per_encounter_wall']:.2f} s per encounter on {t['workers']} workers "
        f"(per worker {t['seconds_per_encounter_worker_mean']:.2f} s); 3000 encounters ~ "
        f"{t['projection_3000_wall_h']:.2f} h",
    ]
    return "\n".join(lines)


def replay(seed: int, index: int, settings: CampaignSettings = CampaignSettings(), stream=None) -> int:
    """Fly encounter `index` of campaign `seed` again and print its draw, the placed intruders,
    the outcome and every plan of the mitigated flight (to dig into one encounter)."""
    stream = stream or sys.stdout
    base = _base_dict(settings.base)
    spec = sample_encounter(seed, index, float(base[0]["separation"]), settings)
    row = run_encounter(spec, settings, base, keep_logs=True)
    p = lambda *a: print(*a, file=stream)  # noqa: E731
    p(f"encounter {index} of seed {seed} (flight seed {spec.flight_seed}): ego {spec.ego_speed:.3f} m/s, "
      f"noise {spec.position_noise:.4f} m / {spec.velocity_noise:.4f} m/s")
    if row.get("error"):
        p(row["traceback"])
        return 3
    logs = row["logs"]
    for it, placed in zip(spec.intruders, logs["intruders"]):
        p(f"  {placed['id']}: {asdict(it)}")
        p(f"      start {np.round(placed['position'], 3).tolist()} m, velocity "
          f"{np.round(placed['velocity'], 3).tolist()} m/s, relative speed at t_c {placed['relative_speed']:.3f} m/s")
    p(f"nominal   min distance {row['nominal_min_distance']:.3f} m at t = {row['nominal_closest_time']:.2f} s "
      f"({row['nominal_closest_intruder']})")
    p(f"mitigated min distance {row['mitigated_min_distance']:.3f} m at t = {row['mitigated_closest_time']:.2f} s "
      f"({row['mitigated_closest_intruder']}); flight {row['flight_time']:.2f} s")
    for pl in logs["plans"]:
        m = "   n/a" if pl["margin"] is None else f"{pl['margin']:+.3f}"
        p(f"  t={pl['t']:5.2f} {pl['level']:<5} {pl['source']:<9} margin {m} m  {pl['update'] * 1e3:6.0f} ms  "
          f"{pl['message']}")
    return 1 if row["mitigated_violation"] else 0


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {v}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `reach-ca campaign` options."""
    d = CampaignSettings()
    parser.add_argument("--encounters", type=_positive_int, default=100, metavar="N",
                        help="number of encounters (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    parser.add_argument("--first", type=int, default=0, metavar="I",
                        help="index of the first encounter (default 0; e.g. to extend an earlier run of the "
                             "same seed, whose CSVs --from-csv then merges)")
    parser.add_argument("--workers", type=_positive_int, default=2, metavar="W",
                        help="worker processes (default 2; 1 runs in this process)")
    parser.add_argument("--out", default="out/campaign", metavar="DIR", help="output directory (default out/campaign)")
    parser.add_argument("--rate", type=_positive_float, default=d.rate, metavar="HZ",
                        help=f"estimate and plan rate (default {d.rate:g} Hz: one plan per tube step)")
    parser.add_argument("--refine-iterations", type=int, default=d.refine_iterations, metavar="R",
                        help=f"direction refinements per design (default {d.refine_iterations})")
    parser.add_argument("--verify-samples", type=_positive_int, default=d.verify_samples, metavar="S",
                        help=f"tube-check samples per step (default {d.verify_samples})")
    parser.add_argument("--deadline", type=_positive_float, default=d.deadline, metavar="SEC",
                        help=f"design wall-time budget (default {d.deadline:g} s)")
    parser.add_argument("--cpa-min", type=_positive_float, default=d.cpa_min, metavar="SEC",
                        help=f"earliest nominal closest time (default {d.cpa_min:g} s)")
    parser.add_argument("--cpa-max", type=_positive_float, default=d.cpa_max, metavar="SEC",
                        help=f"latest nominal closest time (default {d.cpa_max:g} s)")
    parser.add_argument("--base", default="", metavar="SCENARIO",
                        help="base scenario for everything not drawn (default config/scenarios/head_on.yaml)")
    parser.add_argument("--time-limit", type=float, default=0.0, metavar="SEC",
                        help="stop starting encounters after SEC s of wall time and report the finished "
                             "prefix 0..k-1 (default 0: no limit)")
    parser.add_argument("--from-csv", default=None, nargs="+", metavar="FILE",
                        help="fly nothing: rebuild summary.json and summary.png in --out from an encounters "
                             "CSV (e.g. the encounters.partial.csv of an interrupted run)")
    parser.add_argument("--replay", type=int, default=None, metavar="I",
                        help="fly only encounter I of --seed again and print its draw and every plan")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args) -> int:
    """Run the campaign; exit code as in the module docstring."""
    from .core.errors import InvalidInput
    if args.cpa_max < args.cpa_min:
        raise InvalidInput(f"--cpa-max ({args.cpa_max}) must be >= --cpa-min ({args.cpa_min})")
    if args.refine_iterations < 0:
        raise InvalidInput(f"--refine-iterations: expected an integer >= 0, got {args.refine_iterations}")
    settings = CampaignSettings(rate=args.rate, refine_iterations=args.refine_iterations,
                                verify_samples=args.verify_samples, deadline=args.deadline,
                                cpa_min=args.cpa_min, cpa_max=args.cpa_max, base=args.base)
    if args.replay is not None:
        return replay(args.seed, args.replay, settings)
    out = Path(args.out)
    if args.from_csv:
        summary = resummarise(args.from_csv, out, settings, args.workers)
        print(format_summary(summary))
        print(f"wrote {out / 'summary.json'}, {out / 'summary.png'}")
        return 1 if summary["reported_safe"]["violations"] else 0
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInput(f"--out {out}: cannot create it ({exc.strerror or exc})") from exc
    cmd = {k: v for k, v in vars(args).items() if k != "run"}
    rows, summary = campaign(args.encounters, args.seed, args.workers, out, settings,
                             progress=not args.quiet, args=cmd, time_limit=max(0.0, args.time_limit),
                             first=args.first)
    print(format_summary(summary))
    print(f"wrote {out / 'encounters.csv'}, {out / 'summary.json'}, {out / 'summary.png'}")
    if summary["errors"]:
        return 3
    return 1 if summary["reported_safe"]["violations"] else 0
