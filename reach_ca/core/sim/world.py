"""The simulated world: the nonlinear ego quadrotor and the intruders, with honest estimates.

Used by the `sim` node and by the closed loop without ROS. Pure state plus `step`; randomness
comes from the caller's numpy Generator, so a seeded run repeats exactly. The ego is the
`airframe`: commands at the vehicle's input level go through its flight controller at the physics
rate, against drag and the air: the scenario's steady wind plus its Dryden gusts
(core.sim.gusts, `simulation.gusts`), which come from their own seeded generator and are held
over each physics step; the yaw is held where it started.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.dynamics import airframe
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.dynamics.quadrotor import QuadrotorState, euler_zyx_from_rotation, to_hover_coordinates
from reach_ca.core.scenarios.scenario import Scenario
from reach_ca.core.sim.rotorpy_plant import make_plant
from reach_ca.core.sim.gusts import GustField, dryden_for
from reach_ca.core.tubes.tracks import EgoEstimate, Track

__all__ = ["IntruderState", "World", "EstimateNoise", "intruder_tracks"]


@dataclass
class IntruderState:
    """A simulated intruder: position (3,) m, velocity (3,) m/s (world), and an optional
    manoeuvre: from time `manoeuvre_start` (s) on it accelerates at `manoeuvre_accel` (3,) m/s^2.
    `visible` False: it flies on but produces no track (a tracker that lost it)."""

    track_id: str
    position: np.ndarray
    velocity: np.ndarray
    model: str = "constant_velocity"
    accel_sigma: float = 0.02
    beta: float = 1.0
    manoeuvre_start: float = float("inf")
    manoeuvre_accel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    visible: bool = True

    def step(self, t: float, dt: float) -> None:
        acc = self.manoeuvre_accel if t >= self.manoeuvre_start else np.zeros(3)
        self.position = self.position + dt * self.velocity + 0.5 * dt * dt * acc
        self.velocity = self.velocity + dt * acc


@dataclass(frozen=True)
class EstimateNoise:
    """Standard deviations of the estimates the world publishes: position (m), velocity (m/s),
    attitude (rad), body rate (rad/s). The published covariance is exactly diag(sigma^2)."""

    position: float = 0.01
    velocity: float = 0.005
    attitude: float = 1e-4
    rate: float = 2e-5

    def hover_sigmas(self) -> np.ndarray:
        return np.array([self.position] * 3 + [self.velocity] * 3 + [self.attitude] * 2 + [self.rate] * 2)


class World:
    """Time `t` (s), the ego's airframe state (19,) (rigid body and actual thrust), the yaw its
    flight controller holds (rad), the steady wind (3,) m/s, the gusts (GustField, None without)
    and the intruders. `air()` (3,) m/s: the air's velocity now, wind plus gust."""

    def __init__(self, scenario: Scenario, noise: EstimateNoise | None = None, member: int = 0):
        """member: the vehicle's index in a fleet; its gusts are seeded `gusts.seed + member`, so
        vehicles of one fleet meet different gusts (the core fleet and the sim node alike)."""
        self.vehicle: Vehicle = scenario.vehicle
        x0 = scenario.ego.state
        self.yaw_hold = float(scenario.ego.yaw)
        self.wind = np.asarray(scenario.simulation.wind, dtype=float)
        self.ego = airframe.initial_state(self.vehicle, x0[0:3], x0[3:6], self.yaw_hold, self.wind)
        sim = scenario.simulation
        self.gusts = None if sim.gusts is None else GustField(
            dryden_for(sim.gusts, self.wind, float(x0[2]), x0[3:6]), sim.gusts.seed + int(member))
        self.noise = noise or EstimateNoise(sim.position_noise, sim.velocity_noise,
                                            float(scenario.ego_sigma[6]), float(scenario.ego_sigma[8]))
        self.intruders = [IntruderState(t.track_id, t.position.copy(), t.velocity.copy(), t.model,
                                        t.accel_sigma, t.beta) for t in scenario.tracks]
        self.t = 0.0
        # None: the package's airframe flies the ego; else an independent plant (core.sim.rotorpy_plant).
        self.plant = make_plant(sim.plant, self.vehicle, x0[0:3], x0[3:6], self.yaw_hold, self.wind,
                                sim.rotorpy_vehicle)
        if self.plant is not None:
            self.ego = self.plant.vector()

    def step(self, dt: float, command) -> None:
        """Advance dt (s) with the ego's command (3,) at its input level held (core.airframe)."""
        # One RK4 step per 10 ms is accurate for the inner loop; the torque level keeps its two.
        sub = 2 if self.vehicle.input_level == "torque" else 1
        if self.plant is not None:
            self.ego = self.plant.step(command, dt, self.yaw_hold, self.air())
        else:
            self.ego = airframe.step(self.vehicle, self.ego, command, dt, self.yaw_hold, self.air(), substeps=sub)
        if self.gusts is not None:
            self.gusts.step(dt)
        for it in self.intruders:
            it.step(self.t, dt)
        self.t += dt

    def air(self) -> np.ndarray:
        """(3,) m/s, world: the air's velocity at the ego now, the steady wind plus the gust."""
        return self.wind if self.gusts is None else self.wind + self.gusts.gust()

    @property
    def ego_position(self) -> np.ndarray:
        return self.ego[0:3].copy()

    def ego_state(self) -> QuadrotorState:
        return QuadrotorState.from_vector(self.ego[:airframe.STATE_DIM])

    def ego_hover(self) -> np.ndarray:
        return to_hover_coordinates(self.ego[:airframe.STATE_DIM])

    def yaw(self) -> float:
        return float(euler_zyx_from_rotation(self.ego[6:15].reshape(3, 3))[2])

    def distances(self) -> np.ndarray:
        """(J,) centre-to-centre distance (m) from the ego to each intruder."""
        return np.array([np.linalg.norm(it.position - self.ego[0:3]) for it in self.intruders])

    def ego_estimate(self, rng: np.random.Generator) -> EgoEstimate:
        """A noisy estimate of the ego's hover coordinates with its true covariance."""
        sig = self.noise.hover_sigmas()
        return EgoEstimate(self.t, self.ego_hover() + rng.normal(size=10) * sig, np.diag(sig**2), self.yaw())

    def tracks(self, rng: np.random.Generator) -> list[Track]:
        """The noisy tracks of the visible intruders, stamped now (intruder_tracks)."""
        return intruder_tracks(self.intruders, self.t, self.noise, rng)


def intruder_tracks(intruders, stamp: float, noise: EstimateNoise, rng: np.random.Generator) -> list[Track]:
    """What a sensor with `noise` reports of `intruders` (IntruderState) at `stamp` (s): one track
    per visible intruder (an invisible one is flying but lost by the tracker), its true position
    (3,) m and velocity (3,) m/s plus noise (per intruder: position draws, then velocity), with
    the covariance diag(sigma^2) of the noise and the intruder's own motion model. The core loop
    (core.sim.loop) and World.tracks build intruder tracks here."""
    cov = np.diag([noise.position**2] * 3 + [noise.velocity**2] * 3)
    return [Track(it.track_id, stamp, it.position + rng.normal(size=3) * noise.position,
                  it.velocity + rng.normal(size=3) * noise.velocity, cov, it.model, it.accel_sigma, it.beta)
            for it in intruders if it.visible]
