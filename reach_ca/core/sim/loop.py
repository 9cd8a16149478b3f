"""The one closed loop without ROS: K vehicles, each its airframe, avoider and pilot (its MPC),
the link between them and non-cooperative intruders, on one clock of physics ticks.

A single-vehicle encounter (core.sim.closed_loop.fly) is a fleet of one whose World carries the
intruders; a fleet (core.sim.fleet.fly_fleet) shares one list of intruders between vehicles whose
Worlds carry none. Per tick, in this order:

1. `on_step(t)`: fault injection may alter the worlds; a true return ends the flight here (this
   tick's positions are recorded, nothing else happens).
2. On an estimate tick (every `period`), per vehicle: its noisy estimate, then its own sensor's
   tracks of the visible intruders (core.sim.world.intruder_tracks). With `Faults`, each message
   survives with probability 1 - drop (one uniform draw each, the estimate's before the tracks
   are measured, the tracks' after) and tracks come `delay` ticks late (a DelayLine per vehicle).
3. On a link tick (every `link_every`), per vehicle k and peer r != k: the link's loss draw, then
   (if it got through) k's peer track (core.sim.link.peer_track), due `latency` later.
4. Deliveries that fell due: delayed tracks, the link's peer tracks and commitments.
5. On a plan tick (every `plan_every`), per vehicle with an avoider: its GoalTrim (if any), its
   plan, `on_plan(t, k, plan)`, its pilot takes the plan's tube and its disturbance centre
   (unless it flies the bound, the nominal and shadow flights), and with `cooperate` its
   commitment goes over the link to every peer (a loss draw each).
6. Every pilot's input (core.sim.closed_loop.Pilot.command), handed to its avoider
   (`record_command`: the inputs flown, what its wind estimator predicts from), the true
   positions recorded, every world stepped, then the shared intruders.

Randomness comes from one seeded Generator in exactly this order, so a seeded run repeats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.online.disturbance_inputs import predicted_acceleration
from reach_ca.core.scenarios.fleet_scenario import LinkSettings
from reach_ca.core.sim.link import DelayLine, peer_track
from reach_ca.core.sim.world import IntruderState, World, intruder_tracks

__all__ = ["Craft", "Timing", "Faults", "LoopLog", "fly_loop"]


@dataclass(eq=False)
class Craft:
    """One vehicle of the loop: its World (airframe and estimate noise), its Pilot (its MPC and
    the tube it flies), its avoider (None: nothing plans), whether the pilot flies the plans
    (False: it flies the tube it was given, re-anchored on every estimate tick, the nominal and
    shadow flights) and its GoalTrim (None: the bound stays where it is)."""

    vehicle_id: str
    world: World
    pilot: object
    avoider: object | None = None
    flies_plans: bool = True
    trim: object | None = None


@dataclass(frozen=True)
class Timing:
    """The clock in ticks: dt (s per physics tick), ticks (the last tick: ticks + 1 samples),
    period (ticks per estimate), step_len (ticks per tube step), plan_every (ticks between plans,
    a multiple of period), link_every (ticks between the link's track rounds)."""

    dt: float
    ticks: int
    period: int
    step_len: int
    plan_every: int
    link_every: int = 1


@dataclass(frozen=True)
class Faults:
    """Sensor faults: drop, the probability that each message (the estimate and every track) is
    lost before the avoider and pilot see it; delay, the ticks by which tracks arrive late
    (stamped when they were measured)."""

    drop: float = 0.0
    delay: int = 0


@dataclass(frozen=True, eq=False)
class LoopLog:
    """times (T,) s; positions (K, T, 3) of the vehicles and intruders (J, T, 3), true, m;
    commands (K, T, m) the inputs flown at each vehicle's input level; intruder_ids (J,);
    stopped: on_step ended the flight early (the last sample's command is the one held)."""

    times: np.ndarray
    positions: np.ndarray
    intruders: np.ndarray
    commands: np.ndarray
    intruder_ids: tuple
    stopped: bool = False


class _Loop:
    """The state of one flight of fly_loop; one method per phase of a tick."""

    def __init__(self, crafts, timing: Timing, rng, intruders, faults, link, cooperate):
        self.crafts, self.timing, self.rng = list(crafts), timing, rng
        self.shared, self.faults, self.cooperate = intruders, faults, cooperate
        self.link = link
        self.sensors = None if faults is None else [DelayLine(faults.delay, faults.drop, rng) for _ in self.crafts]
        self.radio = None if link is None else DelayLine(int(round(link.latency / timing.dt)), link.loss, rng)
        self.times, self.pos, self.ipos, self.cmds = [], [], [], []

    def sky(self) -> list[IntruderState]:
        """The intruders: the shared ones, or those the first vehicle's World carries."""
        return self.crafts[0].world.intruders if self.shared is None else self.shared

    def measure(self, i: int, t: float) -> None:
        """Every vehicle's estimate and its sensor's intruder tracks (phase 2)."""
        # Intruders a World carries are stamped on its clock, shared ones on the loop's.
        clock = self.crafts[0].world.t if self.shared is None else t
        for k, c in enumerate(self.crafts):
            est = c.world.ego_estimate(self.rng)
            if self.faults is None or self.rng.uniform() >= self.faults.drop:
                c.pilot.estimate = est
                if c.avoider is not None:
                    c.avoider.update_ego(est)
            if not c.flies_plans:
                c.pilot.start_tick = i      # the given tube, re-anchored so it never runs out
            tracks = intruder_tracks(self.sky(), clock, c.world.noise, self.rng)
            for tr in tracks:
                if self.sensors is not None:
                    self.sensors[k].send(i, k, tr)
                elif c.avoider is not None:
                    c.avoider.update_track(tr)

    def relay(self, i: int, t: float) -> None:
        """Every vehicle's peer track to every other over the link (phase 3)."""
        if self.radio is None or i % self.timing.link_every:
            return
        for k, c in enumerate(self.crafts):
            true = c.world.ego
            for r in range(len(self.crafts)):
                if r != k and self.radio.passes():
                    tr = peer_track(c.vehicle_id, t, true[0:3], true[3:6], self.link, self.rng)
                    self.radio.put(i, r, ("track", tr))

    def deliver(self, i: int) -> None:
        """The delayed tracks and the link's messages due now (phase 4)."""
        for k, line in enumerate(self.sensors or ()):
            for _, tr in line.due(i):
                if self.crafts[k].avoider is not None:
                    self.crafts[k].avoider.update_track(tr)
        for r, (kind, payload) in (self.radio.due(i) if self.radio is not None else ()):
            avoider = self.crafts[r].avoider
            if avoider is None:
                continue
            if kind == "track":
                avoider.update_track(payload)
            elif self.cooperate:
                avoider.update_commitment(payload)

    def plan(self, i: int, t: float, on_plan) -> None:
        """Every avoider's plan, handed to on_plan and flown, its commitment sent (phase 5)."""
        if i % self.timing.plan_every:
            return
        for k, c in enumerate(self.crafts):
            if c.avoider is None:
                continue
            if c.trim is not None and c.pilot.estimate is not None:
                c.trim.update(c.avoider, c.pilot.estimate.state[:3], t)
            plan = c.avoider.plan(t)
            if on_plan is not None:
                on_plan(t, k, plan)
            if plan.tube is not None and c.flies_plans:
                c.pilot.take(plan, int(round(plan.start / self.timing.dt)))
                if plan.disturbance is not None:
                    c.pilot.disturbance = predicted_acceleration(plan)
            if self.cooperate and self.radio is not None and plan.commitment is not None:
                for r in range(len(self.crafts)):
                    if r != k:
                        self.radio.send(i, r, ("commitment", plan.commitment))

    def record(self, t: float, commands) -> None:
        self.times.append(t)
        self.pos.append([c.world.ego_position for c in self.crafts])
        self.ipos.append([it.position.copy() for it in self.sky()])
        self.cmds.append([np.array(u, dtype=float) for u in commands])

    def advance(self, i: int, t: float) -> None:
        """Every pilot's input, the record, every world and the shared intruders stepped (phase 6)."""
        tm = self.timing
        measured = i % tm.period == 0
        commands = [c.pilot.command(i, tm.dt, tm.period, tm.step_len, measured) for c in self.crafts]
        for c, u in zip(self.crafts, commands):
            if c.avoider is not None:
                c.avoider.record_command(t, u)      # the inputs flown: the avoider's wind estimator
        self.record(t, commands)
        for c, u in zip(self.crafts, commands):
            c.world.step(tm.dt, u)
        for it in self.shared or ():
            it.step(t, tm.dt)

    def log(self, stopped: bool) -> LoopLog:
        sky = self.sky()
        T = len(self.times)
        return LoopLog(np.array(self.times), np.array(self.pos).reshape(T, len(self.crafts), 3).transpose(1, 0, 2),
                       np.array(self.ipos).reshape(T, len(sky), 3).transpose(1, 0, 2),
                       np.array(self.cmds).reshape(T, len(self.crafts), -1).transpose(1, 0, 2),
                       tuple(it.track_id for it in sky), stopped)


def fly_loop(crafts: list[Craft], timing: Timing, rng: np.random.Generator, *,
             intruders: list[IntruderState] | None = None, faults: Faults | None = None,
             link: LinkSettings | None = None, cooperate: bool = False, on_step=None, on_plan=None) -> LoopLog:
    """Fly `crafts` on one clock (the module docstring gives the order of a tick).

    intruders: shared non-cooperative intruders, stepped by the loop (None: those the first
    craft's World carries and steps). faults: sensor loss and track delay (None: every message
    arrives at once, and no loss is drawn). link: the radio between the crafts (None: none);
    cooperate: commitments travel over it. on_step(t) -> bool: called first on every tick, a
    true return ends the flight. on_plan(t, k, plan): every plan of craft k, when it is made."""
    loop = _Loop(crafts, timing, rng, intruders, faults, link, cooperate)
    for i in range(timing.ticks + 1):
        t = i * timing.dt
        if on_step is not None and on_step(t):
            loop.record(t, [c.pilot.u for c in loop.crafts])
            return loop.log(stopped=True)
        if i % timing.period == 0:
            loop.measure(i, t)
        loop.relay(i, t)
        loop.deliver(i)
        loop.plan(i, t, on_plan)
        loop.advance(i, t)
    return loop.log(stopped=False)
