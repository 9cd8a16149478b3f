"""A fleet flown in closed loop without ROS: every vehicle its own airframe, avoider and MPC, the
link between them, and non-cooperative intruders, on one clock (docs/fleet.md): the core's one
loop (core.sim.loop.fly_loop) with K vehicles and the fleet's intruders shared between them.

Per physics tick: each vehicle's estimate at the scenario's rate; tracks of the peers and their
commitments over the link (its rate, latency and loss); tracks of the non-cooperative intruders
from the vehicle's own sensor (the estimate's noise, no link). Every vehicle plans at the start
of each design step (so its plans sit on its commitments' grid, core.commitment), publishes its
commitment with the plan, and its MPC flies inside the tube it published, as in
core.closed_loop.fly. With `cooperate` off, every vehicle predicts its peers from their tracks at
constant velocity (the comparison without commitments).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.sim.closed_loop import Pilot, avoider_for, inflated_design
from reach_ca.core.sim.cost import avoidance_cost
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.online.cooperation import RULES, CooperationSettings, CooperativeAvoider
from reach_ca.core.design.directions import unit_rows
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.scenarios.fleet_scenario import FleetScenario
from reach_ca.core.online.mpc import MPCSettings
from reach_ca.core.online.receding import AvoiderSettings, RecedingHorizonAvoider
from reach_ca.core.sim.loop import Craft, Timing, fly_loop
from reach_ca.core.sim.world import IntruderState, World

__all__ = ["FleetSettings", "FleetLog", "fly_fleet", "fly_fleet_nominal", "fleet_cost", "fleet_timing", "fleet_craft",
           "fleet_avoider", "cooperation_settings", "GoalTrim"]


@dataclass(frozen=True)
class FleetSettings:
    """physics_dt (s), seed, duration (s, default the fleet file's), cooperate (None: the fleet
    file's choice), mpc settings, deadline (s of wall time per design; None: none, the designs
    are budgeted in solves, AvoiderSettings.max_solves, so no flight depends on the machine's load)."""

    physics_dt: float = 0.02
    seed: int = 0
    duration: float | None = None
    cooperate: bool | None = None
    mpc: MPCSettings = MPCSettings()
    deadline: float | None = None


@dataclass(frozen=True, eq=False)
class FleetLog:
    """times (T,) s; positions (K, T, 3) of the vehicles and intruders (J, T, 3), true, m;
    goals (K, 3); plans[k]: (time, level, source, verified margin or None, update time s, rules)
    per plan of vehicle k; separation (m, the fleet file's, not inflated); ids; cooperate."""

    times: np.ndarray
    positions: np.ndarray
    intruders: np.ndarray
    goals: np.ndarray
    plans: list
    separation: float
    ids: tuple
    intruder_ids: tuple
    cooperate: bool
    goal_tolerance: float

    def pair_distances(self) -> np.ndarray:
        """(K, K, T) distances between vehicles (m); the diagonal is inf."""
        d = np.linalg.norm(self.positions[:, None] - self.positions[None], axis=-1)
        d[np.arange(len(self.ids)), np.arange(len(self.ids))] = np.inf
        return d

    def smallest_pair_distance(self) -> np.ndarray:
        """(T,) the smallest distance between any two vehicles at each time (m)."""
        return self.pair_distances().min(axis=(0, 1))

    def intruder_distances(self) -> np.ndarray:
        """(K, J, T) distances from each vehicle to each non-cooperative intruder (m)."""
        if self.intruders.size == 0:
            return np.zeros((len(self.ids), 0, len(self.times)))
        return np.linalg.norm(self.positions[:, None] - self.intruders[None], axis=-1)

    def arrival_times(self) -> np.ndarray:
        """(K,) the first time each vehicle is within goal_tolerance of its goal (s), nan if never."""
        near = np.linalg.norm(self.positions - self.goals[:, None], axis=-1) <= self.goal_tolerance
        return np.array([self.times[np.argmax(n)] if n.any() else np.nan for n in near])

    def path_lengths(self) -> np.ndarray:
        """(K,) the length flown by each vehicle (m)."""
        return np.linalg.norm(np.diff(self.positions, axis=1), axis=-1).sum(axis=1)

    def losses(self) -> list:
        """Every loss of separation: (kind 'pair' | 'intruder', a, b, closest distance m, time s)
        per pair that came closer than the separation (one entry per pair, its closest time)."""
        out = []
        d = self.pair_distances()
        for a in range(len(self.ids)):
            for b in range(a + 1, len(self.ids)):
                t = int(np.argmin(d[a, b]))
                if d[a, b, t] < self.separation:
                    out.append(("pair", self.ids[a], self.ids[b], float(d[a, b, t]), float(self.times[t])))
        di = self.intruder_distances()
        for a in range(di.shape[0]):
            for j in range(di.shape[1]):
                t = int(np.argmin(di[a, j]))
                if di[a, j, t] < self.separation:
                    out.append(("intruder", self.ids[a], self.intruder_ids[j], float(di[a, j, t]),
                                float(self.times[t])))
        return out

    def declared_before(self, vehicle: str, time: float, lead: float = 1.0) -> bool:
        """Whether `vehicle` published an unsafe (ERROR) plan at least `lead` s before `time`."""
        k = self.ids.index(vehicle)
        return any(p[1] == "ERROR" and p[0] <= time - lead for p in self.plans[k])

    def undeclared_pair_losses(self, window: float = 4.0) -> list:
        """The pair losses neither vehicle declared: no ERROR plan of either in the `window` s
        (a horizon) before the closest time. These are the ones a safe claim would have missed."""
        out = []
        for kind, a, b, dist, t in self.losses():
            if kind != "pair":
                continue
            plans = self.plans[self.ids.index(a)] + self.plans[self.ids.index(b)]
            if not any(p[1] == "ERROR" and t - window <= p[0] <= t for p in plans):
                out.append((a, b, dist, t))
        return out

    def rule_counts(self) -> dict:
        """How often each cooperation rule (core.cooperation.RULES) fired, over all vehicles."""
        counts: dict = {}
        for plans in self.plans:
            for p in plans:
                for r in p[5]:
                    key = next((k for k in RULES if r.startswith(k)), r)
                    counts[key] = counts.get(key, 0) + 1
        return counts

    def update_times(self) -> np.ndarray:
        return np.array([p[4] for plans in self.plans for p in plans if p[2] in ("designed", "committed")])

    def summary(self) -> dict:
        arrive = self.arrival_times()
        smallest = self.smallest_pair_distance()
        di = self.intruder_distances()
        ut = self.update_times()
        losses = self.losses()
        return {
            "vehicles": len(self.ids), "intruders": len(self.intruder_ids), "cooperate": self.cooperate,
            "separation_m": self.separation,
            "smallest_pair_distance_m": float(smallest.min()),
            "smallest_intruder_distance_m": float(di.min()) if di.size else None,
            "losses_of_separation": len([x for x in losses if x[0] == "pair"]),
            "losses_undeclared": len(self.undeclared_pair_losses()),
            "losses_to_intruders": len([x for x in losses if x[0] == "intruder"]),
            "losses_to_intruders_declared": sum(1 for x in losses if x[0] == "intruder"
                                                and self.declared_before(x[1], x[4])),
            "all_arrived": bool(np.all(np.isfinite(arrive))),
            "time_all_arrived_s": float(np.max(arrive)) if np.all(np.isfinite(arrive)) else None,
            "arrival_times_s": [None if not np.isfinite(a) else round(float(a), 2) for a in arrive],
            # A vehicle not home in time: a few metres off is a slow arrival, tens a deadlock.
            "goal_distance_end_m": [round(float(x), 2) for x in
                                       np.linalg.norm(self.positions[:, -1] - self.goals, axis=1)],
            "path_length_m": [round(float(x), 2) for x in self.path_lengths()],
            "straight_line_m": [round(float(np.linalg.norm(g - p)), 2) for g, p in
                                zip(self.goals, self.positions[:, 0])],
            "unsafe_plans": sum(1 for plans in self.plans for p in plans if p[1] == "ERROR"),
            "plans": sum(len(p) for p in self.plans),
            "rules": self.rule_counts(),
            "update_ms_median": float(np.median(ut) * 1e3) if ut.size else None,
            "update_ms_p95": float(np.percentile(ut, 95) * 1e3) if ut.size else None,
        }


def cooperation_settings(fleet: FleetScenario, k: int, plan_period: float, model_error: float) -> CooperationSettings:
    """Member k's cooperation: the fleet's allowance and link timeout, and the commitment
    generations in flight, 1 + ceil(latency / plan period) (docs/math.md section 12)."""
    generations = 1 + int(np.ceil(fleet.link.latency / plan_period - 1e-9))
    return CooperationSettings(fleet.members[k].vehicle_id, fleet.allowance, generations, fleet.link_timeout,
                               float(model_error))


def fleet_avoider(fleet: FleetScenario, k: int, cooperate: bool, plan_period: float,
                  deadline: float | None = None) -> RecedingHorizonAvoider:
    """The avoider of member k: cooperating (core.cooperation) or not (constant-velocity peers),
    its separation inflated by its measured model error."""
    sc = fleet.members[k].scenario
    track_timeout = max(1.0, 3.0 / fleet.link.rate + fleet.link.latency)
    if not cooperate:
        return avoider_for(sc, deadline=deadline, track_timeout=track_timeout)
    design, error = inflated_design(sc)
    settings = AvoiderSettings(design=design, confidence=sc.confidence, deadline=deadline,
                               track_timeout=track_timeout)
    coop = cooperation_settings(fleet, k, plan_period, 0.0 if error is None else error.value)
    avoider = CooperativeAvoider.for_vehicle(sc.vehicle, sc.bound_center, sc.bound_semi_axes, settings, coop,
                                             statics=sc.statics)
    return avoider


class GoalTrim:
    """Where a fleet vehicle's bound is centred (docs/math.md section 12): on its cruise input
    toward its goal (core.fleet_scenario), re-aimed when the goal's bearing has turned by more
    than `reaim_deg` from the one the centre holds (a detour around a peer leaves the vehicle
    off its line, and a centre still pointing along the old line flies it past its goal); on
    hover once within the braking distance of the goal, or once the goal is behind it, for good
    (the vehicle does not cruise again). Every move of the centre renews the commitment, so
    re-aims are at least `cooldown` s apart."""

    def __init__(self, fleet: FleetScenario, k: int, reaim_deg: float = 20.0, cooldown: float = 2.0):
        sc = fleet.members[k].scenario
        self.fleet, self.k = fleet, k
        self.goal = np.asarray(sc.goal, dtype=float)
        self.distance = fleet.braking_distance(k)
        self.hover = np.asarray(sc.bound_center) - fleet.trim_of(k)
        self.aims = bool(np.any(fleet.trim_of(k)))       # only a cruise trim has a bearing to re-aim
        self.bearing = unit_rows(self.goal - np.asarray(sc.ego.state[:3], dtype=float))
        self.cos_limit = float(np.cos(np.radians(reaim_deg)))
        self.cooldown = float(cooldown)
        self.braking = False
        self.reaims = 0
        self._last = -np.inf

    def update(self, avoider: RecedingHorizonAvoider, position, now: float) -> str | None:
        """Retrim `avoider` if the vehicle at `position` (3,) m at `now` (s) needs it; returns
        what was done ("brake", "re-aim") or None."""
        if self.braking:
            return None
        to_goal = self.goal - np.asarray(position, dtype=float)
        if np.linalg.norm(to_goal) < self.distance or float(to_goal @ self.bearing) <= 0.0:
            self.braking = True
            avoider.retrim(self.hover, "braking at the goal")
            return "brake"
        bearing = unit_rows(to_goal)
        if not self.aims or bearing @ self.bearing >= self.cos_limit or now - self._last < self.cooldown:
            return None
        self.bearing, self._last = bearing, float(now)
        self.reaims += 1
        avoider.retrim(self.hover + self.fleet.trim_of(self.k, bearing), "cruise re-aimed at the goal")
        return "re-aim"


def fleet_timing(fleet: FleetScenario, settings: FleetSettings) -> Timing:
    """The loop's clock for a fleet: estimates at the first member's rate, a plan at the start of
    every design step, the link's track rounds at its rate; InvalidInput when a design step is
    not a whole number of estimate periods and of physics steps."""
    dt = settings.physics_dt
    first = fleet.members[0].scenario
    step_len = int(round(first.settings.dt / dt))
    period = int(round(1.0 / (first.simulation.rate * dt)))
    if abs(step_len * dt - first.settings.dt) > 1e-9 or step_len % period:
        raise InvalidInput(f"fleet: dt = {first.settings.dt} s must be a whole number of estimate periods "
                           f"({1.0 / first.simulation.rate} s) and of physics steps ({dt} s)")
    duration = fleet.duration if settings.duration is None else settings.duration
    return Timing(dt, int(round(duration / dt)), period, step_len, step_len,
                  max(1, int(round(1.0 / (fleet.link.rate * dt)))))


def fleet_craft(fleet: FleetScenario, k: int, cooperate: bool, settings: FleetSettings) -> Craft:
    """Member k on the loop: its World without intruders (the fleet's are shared), its avoider
    (fleet_avoider), its pilot and its GoalTrim."""
    sc = fleet.members[k].scenario
    world = World(sc, member=k)
    world.intruders = []
    # Every member plans on the first member's design step (fleet_timing), its commitments' grid.
    avoider = fleet_avoider(fleet, k, cooperate, fleet.members[0].scenario.settings.dt, settings.deadline)
    return Craft(fleet.ids[k], world, Pilot(sc, settings.mpc), avoider, trim=GoalTrim(fleet, k))


def fly_fleet(fleet: FleetScenario, settings: FleetSettings = FleetSettings(), on_plan=None) -> FleetLog:
    """Fly the fleet on the core loop (core.sim.loop.fly_loop; see the module docstring).
    `on_plan(t, k, plan)` sees every plan of vehicle k."""
    cooperate = fleet.cooperate if settings.cooperate is None else settings.cooperate
    timing = fleet_timing(fleet, settings)
    crafts = [fleet_craft(fleet, k, cooperate, settings) for k in range(len(fleet.members))]
    intruders = [IntruderState(t.track_id, t.position.copy(), t.velocity.copy(), t.model, t.accel_sigma, t.beta)
                 for t in fleet.intruders]
    plans: list = [[] for _ in crafts]

    def record(t: float, k: int, plan) -> None:
        plans[k].append((t, plan.level, plan.source, plan.verified_margin, plan.update_time, plan.rules))
        if on_plan is not None:
            on_plan(t, k, plan)

    log = fly_loop(crafts, timing, np.random.default_rng(settings.seed), intruders=intruders, link=fleet.link,
                   cooperate=cooperate, on_plan=record)
    goals = np.array([m.scenario.goal for m in fleet.members])
    return FleetLog(log.times, log.positions, log.intruders, goals, plans, fleet.separation, fleet.ids,
                    log.intruder_ids, cooperate, fleet.goal_tolerance)


def fly_fleet_nominal(fleet: FleetScenario, settings: FleetSettings = FleetSettings()) -> FleetLog:
    """The fleet's nominal flight: the same loop, seed and noise, every vehicle's MPC flying inside
    its plain bound with no avoider (nobody avoids anybody): what each would fly if alone."""
    timing = fleet_timing(fleet, settings)
    crafts = []
    for k, m in enumerate(fleet.members):
        sc = m.scenario
        world = World(sc)
        world.intruders = []
        pilot = Pilot(sc, settings.mpc)
        pilot.tube = ControlTube.constant(sc.control_bound, sc.settings.dt, sc.settings.steps)
        crafts.append(Craft(fleet.ids[k], world, pilot, None, flies_plans=False))
    intruders = [IntruderState(t.track_id, t.position.copy(), t.velocity.copy(), t.model, t.accel_sigma, t.beta)
                 for t in fleet.intruders]
    # The link runs as in the flight (its draws keep the random sequence the same), to nobody.
    log = fly_loop(crafts, timing, np.random.default_rng(settings.seed), intruders=intruders, link=fleet.link)
    goals = np.array([m.scenario.goal for m in fleet.members])
    return FleetLog(log.times, log.positions, log.intruders, goals, [[] for _ in crafts], fleet.separation, fleet.ids,
                    log.intruder_ids, False, fleet.goal_tolerance)


def fleet_cost(log: FleetLog, nominal: FleetLog) -> list[dict]:
    """Per vehicle, the cost of avoiding (core.sim.cost) of `log` against `nominal`
    (fly_fleet_nominal): the closest approach to any other vehicle or intruder."""
    out = []
    for k in range(len(log.ids)):
        others = np.concatenate([np.delete(log.positions, k, axis=0), log.intruders], axis=0)
        c = avoidance_cost(log.times, log.positions[k], others, nominal.times, nominal.positions[k], log.goals[k],
                           log.separation)
        out.append({"vehicle": log.ids[k], **c.as_dict()})
    return out
