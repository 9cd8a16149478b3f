"""A constant-velocity, DAIDALUS-like baseline: turn right at the first predicted loss of well-clear.

What the avoider is compared with (docs/math.md section 17). Detect and avoid as DAIDALUS-class
systems do it, without tubes: every vehicle is predicted at constant velocity from its track (the
ego at its cruise speed along a candidate heading), and a candidate is in conflict when the
horizontal-and-vertical distance to any intruder falls below the well-clear radius
(`BaselineSettings.well_clear` separations) within the look-ahead. While the direct course to the
goal is free, the ego flies it. At the first conflict it turns to the right by the smallest
multiple of `turn_step_deg` that is free (the rules of the air; left only when no right turn up
to `max_turn_deg` is), keeps that side while the conflict lasts (no flip-flop between senses), and
returns to the direct course once that is free over the whole look-ahead (DAIDALUS's recovery).
With no free heading it takes the one of largest predicted miss (a best effort, declared WARN).

The baseline steers the same downstream MPC inside the plain bound Ubar (the nominal flight's
controller) by moving the point it flies to: `BaselinePilot` is a Pilot whose goal is the
resolution's. Nothing here is verified: the baseline certifies nothing; the campaign and
bench/bench_cost.py measure it on the same encounters as the avoider.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.base.checks import as_positive
from reach_ca.core.online.plan import Plan
from reach_ca.core.scenarios.scenario import Scenario
from reach_ca.core.sim.closed_loop import FlightLog, FlightSettings, Pilot, flight_timing
from reach_ca.core.sim.loop import Craft, Faults, fly_loop
from reach_ca.core.sim.world import World
from reach_ca.core.tubes.control_tube import ControlTube

__all__ = ["BaselineSettings", "Resolution", "resolve", "BaselineResolver", "BaselinePilot", "fly_baseline"]


@dataclass(frozen=True)
class BaselineSettings:
    """lookahead (s): how far ahead constant-velocity conflicts are looked for; well_clear: the
    well-clear radius in separations; turn_step_deg, max_turn_deg: the candidate heading changes
    (deg, both senses); carrot (s): the resolution's point is this many seconds ahead at the
    cruise speed (far enough that the MPC holds its cruise speed on the way)."""

    lookahead: float = 10.0
    well_clear: float = 1.5
    turn_step_deg: float = 5.0
    max_turn_deg: float = 180.0
    carrot: float = 10.0

    def __post_init__(self):
        for name in ("lookahead", "well_clear", "turn_step_deg", "max_turn_deg", "carrot"):
            as_positive(getattr(self, name), f"BaselineSettings {name}")


@dataclass(frozen=True)
class Resolution:
    """turn (rad, + right of the direct course; 0 = direct), velocity (3,) m/s world, the
    predicted miss (m) along it within the look-ahead, conflict: the direct course was not free,
    free: the chosen heading is (False: the best effort)."""

    turn: float
    velocity: np.ndarray
    miss: float
    conflict: bool
    free: bool


def _misses(p: np.ndarray, v: np.ndarray, intruders: np.ndarray, lookahead: float) -> np.ndarray:
    """(H,) the least distance (m) over [0, lookahead] to any intruder (J, 6: position, velocity)
    for the ego at p (3,) flying each candidate velocity v (H, 3), all at constant velocity."""
    if intruders.shape[0] == 0:
        return np.full(len(v), np.inf)
    r = intruders[None, :, 0:3] - p[None, None]                                    # (1, J, 3)
    w = intruders[None, :, 3:6] - v[:, None]                                       # (H, J, 3)
    ww = np.einsum("hjk,hjk->hj", w, w)
    tau = np.clip(-np.einsum("hjk,hjk->hj", np.broadcast_to(r, w.shape), w) / np.where(ww > 0, ww, 1.0),
                  0.0, lookahead)
    return np.linalg.norm(r + tau[..., None] * w, axis=2).min(axis=1)


def resolve(p, goal, speed: float, intruders, separation: float, settings: BaselineSettings = BaselineSettings(),
            side: int = 1) -> Resolution:
    """The heading the baseline flies (the module docstring): p, goal (3,) m; speed (m/s) the
    cruise speed; intruders (J, 6) their tracked positions and velocities; side +1 right (the
    first conflict's), -1 left (a resolution held on the left)."""
    p, goal = np.asarray(p, dtype=float), np.asarray(goal, dtype=float)
    intruders = np.asarray(intruders, dtype=float).reshape(-1, 6)
    to_goal = goal - p
    horizontal = np.array([to_goal[0], to_goal[1], 0.0])
    if np.linalg.norm(horizontal) < 1e-6 or speed <= 0:
        return Resolution(0.0, np.zeros(3), float(_misses(p, np.zeros((1, 3)), intruders, settings.lookahead)[0]),
                          False, True)
    course = np.arctan2(horizontal[1], horizontal[0])
    climb = to_goal[2] / max(np.linalg.norm(to_goal), 1e-9)
    steps = np.deg2rad(np.arange(0.0, settings.max_turn_deg + 1e-9, settings.turn_step_deg))
    # Candidates in order of preference: direct, the held side outward, then the other side.
    turns = np.r_[steps, -steps[1:]] * side
    heading = course - turns                                       # + turn: to the right (clockwise)
    horiz = np.sqrt(max(0.0, 1.0 - climb ** 2))
    v = speed * np.stack([horiz * np.cos(heading), horiz * np.sin(heading), np.full_like(heading, climb)], axis=1)
    miss = _misses(p, v, intruders, settings.lookahead)
    clear = miss >= settings.well_clear * separation
    k = int(np.argmax(clear)) if clear.any() else int(np.argmax(miss))
    return Resolution(float(turns[k]), v[k], float(miss[k]), not bool(clear[0]), bool(clear[k]))


class BaselineResolver:
    """The baseline in the loop's avoider slot: it takes the estimates and tracks, and on each
    plan tick resolves and points its pilot at the resolution (a Plan without a tube, so the
    pilot keeps flying the plain bound)."""

    def __init__(self, scenario: Scenario, pilot: "BaselinePilot", settings: BaselineSettings = BaselineSettings()):
        self.scenario, self.pilot, self.settings = scenario, pilot, settings
        self.separation = float(scenario.settings.separation)
        self.speed = float(scenario.cruise_speed)
        self.estimate = None
        self.tracks: dict = {}
        self.side = 1
        self.history: list[Resolution] = []

    def update_ego(self, estimate) -> None:
        self.estimate = estimate

    def update_track(self, track) -> None:
        self.tracks[track.track_id] = track

    def record_command(self, t: float, u) -> None:
        """The loop hands every avoider the inputs flown; the baseline needs none."""

    def plan(self, t: float) -> Plan:
        if self.estimate is None:
            return Plan(t, None, "bound", "ERROR", "baseline: no ego estimate yet")
        p, v = self.estimate.state[0:3], self.estimate.state[3:6]
        speed = self.speed if self.speed > 0 else float(np.linalg.norm(v))
        tracks = np.array([np.r_[tr.position + tr.velocity * max(0.0, t - tr.stamp), tr.velocity]
                           for tr in self.tracks.values()]).reshape(-1, 6)
        res = resolve(p, self.scenario.goal, speed, tracks, self.separation, self.settings, self.side)
        if not res.conflict:
            self.side = 1                      # the conflict is over: the next one turns right again
        elif res.turn != 0.0:
            self.side = 1 if res.turn > 0 else -1
        self.history.append(res)
        self.pilot.aim = None if not res.conflict else p + res.velocity * self.settings.carrot
        level = "OK" if res.free else "WARN"
        what = "direct to the goal" if not res.conflict else \
            f"turning {abs(np.rad2deg(res.turn)):.0f} deg {'right' if res.turn >= 0 else 'left'}"
        return Plan(t, None, "bound", level, f"baseline: {what}, predicted miss {res.miss:.1f} m")


class _AimedScenario:
    """The scenario as the pilot reads it, with the goal replaced by the resolution's point."""

    def __init__(self, scenario: Scenario, goal: np.ndarray):
        self._scenario, self.goal = scenario, goal

    def __getattr__(self, name):
        return getattr(self._scenario, name)


class BaselinePilot(Pilot):
    """The nominal flight's pilot (the MPC inside Ubar) flying to `aim` (3,) m world while the
    baseline resolves a conflict (None: to the scenario's goal)."""

    def __init__(self, scenario: Scenario, settings=None):
        super().__init__(scenario, *(() if settings is None else (settings,)))
        self._plain = scenario
        self.aim: np.ndarray | None = None

    def command(self, i, dt, period, step_len, measured):
        self.scenario = self._plain if self.aim is None else _AimedScenario(self._plain, self.aim)
        return super().command(i, dt, period, step_len, measured)


@dataclass(frozen=True)
class _Record:
    """The plans as FlightLog keeps them, then the caller's on_plan."""

    then: object = None
    plans: list = field(default_factory=list)

    def __call__(self, t, k, plan):
        self.plans.append((t, plan.level, plan.source, None, 0.0))
        if self.then is not None:
            self.then(t, k, plan)


def fly_baseline(scenario: Scenario, settings: FlightSettings = FlightSettings(),
                 baseline: BaselineSettings = BaselineSettings(), on_step=None, on_plan=None) -> FlightLog:
    """Fly `scenario` with the baseline resolving (the same world, clock, seed, MPC and faults as
    core.sim.closed_loop.fly). The FlightLog's plans are the baseline's resolutions (no margin:
    nothing is verified); `on_step(world, t)` and `on_plan(t, 0, plan)` as in fly."""
    world = World(scenario)
    timing = flight_timing(scenario, settings)
    pilot = BaselinePilot(scenario, settings.mpc)
    pilot.tube = ControlTube.constant(scenario.control_bound, scenario.settings.dt, scenario.settings.steps)
    resolver = BaselineResolver(scenario, pilot, baseline)
    record = _Record(on_plan)
    faults = Faults(settings.drop, int(round(settings.track_delay / settings.physics_dt)))
    log = fly_loop([Craft(scenario.name, world, pilot, resolver, flies_plans=False)], timing,
                   np.random.default_rng(settings.seed), faults=faults, on_plan=record,
                   on_step=None if on_step is None else (lambda t: on_step(world, t)))
    ego = log.positions[0]
    return FlightLog(log.times, ego, log.intruders, np.linalg.norm(log.intruders - ego[None], axis=2),
                     record.plans, log.commands[0], [], log.intruder_ids, None, [], log.stopped)
