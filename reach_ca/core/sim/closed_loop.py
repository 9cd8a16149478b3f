"""A single-vehicle encounter in closed loop without ROS: world, avoider and MPC on one clock.

The same three pieces the nodes run (`World`, `RecedingHorizonAvoider`, `ControlSetMPC`), wired
directly, so thousands of encounters fit in minutes (the campaign) and the loop's logic is tested
deterministically. `fly` flies the scenario as a fleet of one with its intruders on the core's
one loop (core.sim.loop, which flies fleets too). Events on a fixed physics step: estimates at
`rate`, a plan on each estimate
(or every `plan_every` estimates), an MPC command on each estimate and at each tube step boundary,
held until the next event. `avoid=False` flies the same MPC inside the plain bound Ubar: the
nominal encounter.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.scenarios.encounter import model_error_of
from reach_ca.core.dynamics.levels import heading_rotation, level_model, level_state
from reach_ca.core.dynamics.models import LinearModel
from reach_ca.core.online.ancillary import FeedbackTracker
from reach_ca.core.online.mpc import ControlSetMPC, MPCSettings
from reach_ca.core.design.designer import DesignSettings
from reach_ca.core.online.receding import AvoiderSettings, Plan, RecedingHorizonAvoider
from reach_ca.core.scenarios.scenario import Scenario
from reach_ca.core.design.validity import ModelError, inflated
from reach_ca.core.sim.loop import Craft, Faults, Timing, fly_loop
from reach_ca.core.sim.world import World

__all__ = ["FlightSettings", "FlightLog", "fly", "flight_timing", "avoider_for", "inflated_design", "Pilot",
           "level_controller", "mpc_state"]


@dataclass(frozen=True)
class FlightSettings:
    """duration (s, default: the scenario's), physics_dt (s), rate (Hz of estimates, default: the
    scenario's), plan_every (plan on every n-th estimate tick), avoid (run the avoider), seed,
    mpc settings. Faults: drop (probability that each message, the ego estimate and every track
    independently, is lost before the avoider and MPC see it), track_delay (s: tracks arrive this
    late, stamped when they were measured). shadow: with avoid False, an avoider runs on the
    flight as it would (the same estimates, tracks and plan schedule) but its tubes are not flown:
    its plans and alerts are recorded, the alerts an unmitigated encounter raises."""

    duration: float | None = None
    physics_dt: float = 0.01
    rate: float | None = None
    plan_every: int = 1
    avoid: bool = True
    seed: int = 0
    mpc: MPCSettings = field(default_factory=MPCSettings)
    drop: float = 0.0
    track_delay: float = 0.0
    shadow: bool = False


@dataclass(frozen=True, eq=False)
class FlightLog:
    """times (T,) s; ego (T, 3) and intruders (J, T, 3) true positions (m); distance (J, T) m.
    plans: (time, level, source, verified margin or None, solve time s) per plan; commands (T, 3)
    the inputs flown at the vehicle's input level; tubes: (start, ControlTube, Plan) per published
    plan. model_error: what the avoider measured and added to its separation (None: not measured).
    alerts: (time, tuple of core.alerts.Alert) per plan, the graded alerts shown per track.
    stopped: on_step ended the flight before its duration."""

    times: np.ndarray
    ego: np.ndarray
    intruders: np.ndarray
    distance: np.ndarray
    plans: list
    commands: np.ndarray
    tubes: list
    intruder_ids: tuple
    model_error: ModelError | None = None
    alerts: list = field(default_factory=list)
    stopped: bool = False

    @property
    def min_distance(self) -> float:
        return float(self.distance.min())

    @property
    def closest_time(self) -> float:
        return float(self.times[np.unravel_index(np.argmin(self.distance), self.distance.shape)[1]])

    @property
    def unsafe_plans(self) -> int:
        return sum(1 for p in self.plans if p[3] is not None and p[3] < -1e-6)


def inflated_design(scenario: Scenario, measure_model: bool | None = None) -> tuple[DesignSettings, ModelError | None]:
    """The scenario's design settings and its model error. With `measure_model` (default: every
    level but the paper's torque reproduction) the model error is measured and the separation
    inflated by it; ModelInvalid when it is beyond the scenario's tolerance. Without, (the
    scenario's settings, None)."""
    if not (measure_model if measure_model is not None else scenario.level != "torque"):
        return scenario.settings, None
    error = model_error_of(scenario)
    return inflated(scenario.settings, error, scenario.validity), error


def avoider_for(scenario: Scenario, measure_model: bool | None = None, **overrides) -> RecedingHorizonAvoider:
    """The scenario's avoider, its separation inflated by the model error (inflated_design);
    `overrides`: AvoiderSettings fields. The scenario's static constraints (geofence, altitude
    limits, obstacles) become the avoider's."""
    design, _ = inflated_design(scenario, measure_model)
    settings = replace(AvoiderSettings(design=design, confidence=scenario.confidence), **overrides)
    if scenario.level == "torque" and scenario.yaw == 0.0:
        avoider = RecedingHorizonAvoider(scenario.model, scenario.control_bound, settings, statics=scenario.statics)
    else:
        avoider = RecedingHorizonAvoider.for_vehicle(scenario.vehicle, scenario.bound_center,
                                                     scenario.bound_semi_axes, settings, scenario.trim_velocity,
                                                     statics=scenario.statics)
    # The progress objective keeps the sets near the path the MPC flies to this goal (its speed).
    avoider.sense.set_goal(scenario.goal, scenario.cruise_speed)
    return avoider


def level_controller(scenario: Scenario, settings: MPCSettings = MPCSettings()) -> ControlSetMPC:
    """The downstream MPC on the level's model at hover (see core.mpc)."""
    return ControlSetMPC(level_model(scenario.vehicle), scenario.control_bound, scenario.settings.dt, settings)


def mpc_state(scenario: Scenario, estimate) -> tuple[np.ndarray, np.ndarray]:
    """The MPC's state (n,) and the goal (3,), both in the heading frame at the estimate's yaw
    (the world for the acceleration level)."""
    model = level_model(scenario.vehicle)
    x, _ = level_state(scenario.vehicle, model, estimate.state, estimate.covariance, estimate.yaw)
    yaw = 0.0 if scenario.level == "acceleration" else estimate.yaw
    return x, heading_rotation(yaw).T @ scenario.goal


class Pilot:
    """One vehicle's MPC and the tube it flies: `command` recomputes the input on every estimate
    tick and on every step boundary of the tube, and holds it until the next of those events, so
    a held input never crosses into a step whose set it was not chosen for. `disturbance` (3,)
    m/s^2, world: the centre of the W the tube it flies was planned with (the loop sets both), a
    known acceleration in the MPC's prediction (None: zero)."""

    def __init__(self, scenario: Scenario, settings: MPCSettings = MPCSettings()):
        if settings.cruise_speed == 0.0 and scenario.cruise_speed > 0:
            settings = replace(settings, cruise_speed=scenario.cruise_speed)
        self.scenario = scenario
        self.mpc = level_controller(scenario, settings)
        self.tube: ControlTube | None = None
        self.start_tick = 0
        self.u = np.zeros(scenario.model.m)
        self.v = self.u                 # the set input flown (u without the ancillary feedback)
        self.next_tick = 0
        self.estimate = None
        self.tracker: FeedbackTracker | None = None
        self._tube_model = None
        self.last_command = None
        self.disturbance: np.ndarray | None = None   # (3,) m/s^2 world: the plan's W centre

    def take(self, plan: Plan, start_tick: int) -> None:
        """Fly `plan`'s tube from `start_tick`, with the ancillary feedback it assumes (a previous
        tube flown on keeps its tracker; the fallback and a calm tube have none)."""
        self.tube, self.start_tick = plan.tube, start_tick
        fb = plan.feedback
        if fb is None:
            self.tracker = None
        elif self.tracker is None or self.tracker.feedback is not fb:
            self.tracker = FeedbackTracker(fb)

    def command(self, i: int, dt: float, period: int, step_len: int, measured: bool) -> np.ndarray:
        """The input at physics tick i (dt s per tick; estimates every `period` ticks, tube steps
        of `step_len` ticks; `measured`: an estimate arrived at this tick)."""
        boundary = self.tube is not None and i >= self.start_tick and (i - self.start_tick) % step_len == 0
        if (measured or boundary or i >= self.next_tick) and self.estimate is not None:
            to_boundary = step_len - (i - self.start_tick) % step_len if self.tube is not None else period
            hold = min(period - i % period, to_boundary)
            self.next_tick = i + hold
            x, goal = mpc_state(self.scenario, self.estimate)
            d = None
            if self.disturbance is not None:
                yaw = 0.0 if self.scenario.level == "acceleration" else self.estimate.yaw
                d = heading_rotation(yaw).T @ self.disturbance
            cmd = self.mpc.command(x, goal, self.tube, self.start_tick * dt, i * dt, hold * dt, d)
            if self.tracker is not None and self.tube is not None:
                # z moves on with the set input held since the last command; u = v + K (x - z).
                self.tracker.advance(i * dt, self.v)
                self.v = cmd.u
                cmd = self.tracker.apply(cmd, self._tube_state(), i * dt)
            else:
                self.v = cmd.u
            self.last_command = cmd
            self.u = cmd.u
        return self.u

    def _tube_state(self) -> np.ndarray:
        """The estimate as the state of the tracked tube's model, in its design frame."""
        f, v, est = self.tracker.feedback, self.scenario.vehicle, self.estimate
        if self._tube_model is None or self._tube_model[0] is not f:
            self._tube_model = (f, LinearModel(f.A, f.B, f.state_names))
        yaw = est.yaw if v.input_level == "acceleration" else f.yaw
        x, _ = level_state(v, self._tube_model[1], est.state, est.covariance, yaw)
        return x


def flight_timing(scenario: Scenario, settings: FlightSettings) -> Timing:
    """The loop's clock for a single-vehicle flight: ticks of physics_dt, estimates at the rate,
    a plan on every plan_every-th estimate tick."""
    dt = settings.physics_dt
    duration = scenario.simulation.duration if settings.duration is None else settings.duration
    rate = scenario.simulation.rate if settings.rate is None else settings.rate
    period = max(1, int(round(1.0 / (rate * dt))))
    step_len = max(1, int(round(scenario.settings.dt / dt)))
    return Timing(dt, int(round(duration / dt)), period, step_len, period * settings.plan_every)


class _FlightPlans:
    """The loop's on_plan for a single-vehicle flight: each plan as FlightLog keeps it, then the
    caller's own on_plan."""

    def __init__(self, flown: bool, then=None):
        self.flown, self.then = flown, then
        self.plans, self.tubes, self.alerts = [], [], []

    def __call__(self, t: float, k: int, plan: Plan) -> None:
        self.plans.append((t, plan.level, plan.source, plan.verified_margin,
                           plan.design.solve_time if plan.design else 0.0))
        self.alerts.append((t, plan.alerts))
        if plan.tube is not None and self.flown:
            self.tubes.append((plan.start, plan.tube, plan))
        if self.then is not None:
            self.then(t, k, plan)


def fly(scenario: Scenario, settings: FlightSettings = FlightSettings(), avoider: RecedingHorizonAvoider | None = None,
        on_step=None, on_plan=None) -> FlightLog:
    """Fly `scenario` in closed loop, a fleet of one with its intruders on the core loop
    (core.sim.loop.fly_loop). `on_step(world, t)` may alter the world (fault injection); a true
    return ends the flight there (FlightLog.stopped). `on_plan(t, 0, plan)` sees every plan.

    Clock in integer ticks of physics_dt. On an estimate tick the world measures the ego and the
    tracks; each message survives with probability 1 - drop, tracks after track_delay. The
    avoider plans on every plan_every-th estimate tick (its timer: also when the ego estimate was
    lost, so timeouts show). The MPC recomputes on every estimate tick and on every step boundary
    of the tube it flies, and its input is held until the next of those events, so a held input
    never crosses into a step whose set it was not chosen for.
    """
    world = World(scenario)
    timing = flight_timing(scenario, settings)
    pilot = Pilot(scenario, settings.mpc)
    planning = settings.avoid or settings.shadow
    avoider = (avoider or avoider_for(scenario)) if planning else None
    if not settings.avoid:
        pilot.tube = ControlTube.constant(scenario.control_bound, scenario.settings.dt, scenario.settings.steps)
    record = _FlightPlans(settings.avoid, on_plan)
    faults = Faults(settings.drop, int(round(settings.track_delay / settings.physics_dt)))
    log = fly_loop([Craft(scenario.name, world, pilot, avoider, flies_plans=settings.avoid)], timing,
                   np.random.default_rng(settings.seed), faults=faults, on_plan=record,
                   on_step=None if on_step is None else (lambda t: on_step(world, t)))
    ego = log.positions[0]
    model_error = None
    if settings.avoid and scenario.level != "torque":
        model_error = model_error_of(scenario)
    return FlightLog(log.times, ego, log.intruders, np.linalg.norm(log.intruders - ego[None], axis=2),
                     record.plans, log.commands[0], record.tubes, log.intruder_ids, model_error, record.alerts,
                     log.stopped)
