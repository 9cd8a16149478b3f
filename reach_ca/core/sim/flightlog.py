"""A flight of the simulated airframe as a flight log: data for identification that the
identification did not make.

The vehicle (core.dynamics.airframe: rigid body, cascaded attitude controller, motor lag, drag
against the air) flies attitude setpoints from a velocity-tracking outer loop that knows nothing of
the wind, towards random velocity targets (new every `hold` seconds), with a small random
excitation on the setpoints and the thrust as a system-identification flight has, and its held yaw turning slowly
through +-180 deg. It starts and ends on the ground (landed, at rest). What the log holds is what a
flight controller logs: the estimate (true state plus noise) at `log_rate`, the attitude at twice
that, the setpoints and the commanded thrust as sent, and the land detector.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from reach_ca.core.dynamics import airframe
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation
from reach_ca.core.identify.series import LogStreams, Stream

__all__ = ["LogFlight", "fly_log"]


@dataclass(frozen=True)
class LogFlight:
    """duration (s, airborne part), wind (3,) m/s steady, gust: optional t -> (3,) m/s added to it;
    speed (m/s, the largest horizontal target), hold (s), excitation (rad, setpoint steps),
    thrust_excitation (thrust steps, a fraction of the hover thrust, with the setpoint steps:
    without them the thrust moves only with the feedback, and in gusts the vertical thrust scale
    cannot be told from the gust the feedback answers),
    yaw_rate (rad/s), physics (Hz), control (Hz), log_rate (Hz), noise: position (m), velocity
    (m/s), attitude (rad) standard deviations, ground (s) on the ground before and after."""

    duration: float = 120.0
    wind: tuple = (0.0, 0.0, 0.0)
    gust: Callable | None = None
    speed: float = 6.0
    hold: float = 4.0
    excitation: float = 0.05
    thrust_excitation: float = 0.05
    accel: float = 1.5
    yaw_rate: float = 0.15
    physics: float = 200.0
    control: float = 50.0
    log_rate: float = 50.0
    noise: tuple = (0.02, 0.02, 0.003)
    ground: float = 3.0


def _setpoint(vehicle: Vehicle, v, v_ref, yaw: float, kv: float = 1.0) -> np.ndarray:
    """(dT N, phi_c, theta_c rad): thrust vector m (kv (v_ref - v) + D v + g e3), its roll and pitch
    relative to the heading `yaw`, as a multirotor velocity controller does (no wind known)."""
    f = kv * (v_ref - v) + np.asarray(vehicle.drag) * v + np.array([0.0, 0.0, vehicle.g])
    f[2] = max(f[2], 0.3 * vehicle.g)
    c, s = np.cos(yaw), np.sin(yaw)
    fh = np.array([c * f[0] + s * f[1], -s * f[0] + c * f[1], f[2]])      # heading frame
    theta = np.arctan2(fh[0], fh[2])
    phi = np.arctan2(-fh[1], np.hypot(fh[0], fh[2]))
    lim = 0.8 * vehicle.controller.max_tilt
    return np.array([vehicle.mass * np.linalg.norm(f) - vehicle.hover_thrust, np.clip(phi, -lim, lim),
                     np.clip(theta, -lim, lim)])


def _targets(rng, flight: LogFlight, count: int) -> np.ndarray:
    """Velocity targets (count, 3): random horizontal directions and speeds, a little climb."""
    ang = rng.uniform(-np.pi, np.pi, count)
    sp = rng.uniform(0.0, flight.speed, count)
    out = np.column_stack([sp * np.cos(ang), sp * np.sin(ang), rng.uniform(-1.0, 1.0, count)])
    out[0] = (0.0, 0.0, 2.0)                                  # take off first
    return out


def fly_log(vehicle: Vehicle, flight: LogFlight = LogFlight(), seed: int = 0, source: str = "sim") -> LogStreams:
    """The flight as LogStreams (thrust in N), with the ground parts before and after."""
    rng = np.random.default_rng(seed)
    h = 1.0 / flight.physics
    per_control = int(round(flight.physics / flight.control))
    per_log = int(round(flight.physics / flight.log_rate))
    n = int(round(flight.duration * flight.physics))
    targets = _targets(rng, flight, int(flight.duration / flight.hold) + 2)
    x = airframe.initial_state(vehicle, np.zeros(3), np.zeros(3))
    yaw, u, kick, v_ref = 0.0, np.zeros(3), np.zeros(3), np.zeros(3)
    rec = {"t": [], "x": [], "u": [], "yaw": []}
    for i in range(n):
        t = i * h
        if i % per_control == 0:
            if i % (per_control * 10) == 0:
                kick = np.concatenate([[rng.normal(0.0, flight.thrust_excitation * vehicle.hover_thrust)],
                                       rng.normal(0.0, flight.excitation, 2)])
            target = targets[int(t / flight.hold)]
            if t > flight.duration - 6.0:
                target = np.array([0.0, 0.0, -1.0]) if x[2] > 0.2 else np.zeros(3)
            # The reference moves towards the target at most `accel` m/s^2, as a smooth pilot's.
            step = target - v_ref
            v_ref = v_ref + step * min(1.0, flight.accel / flight.control / max(np.linalg.norm(step), 1e-9))
            u = _setpoint(vehicle, x[3:6], v_ref, yaw) + kick
        yaw = float(np.angle(np.exp(1j * (yaw + flight.yaw_rate * h))))
        wind = np.asarray(flight.wind, float) + (0.0 if flight.gust is None else np.asarray(flight.gust(t), float))
        if i % per_log == 0:
            rec["t"].append(t)
            rec["x"].append(x.copy())
            rec["u"].append(u.copy())
            rec["yaw"].append(yaw)
        x = airframe.step(vehicle, x, u, h, yaw_hold=yaw, wind=wind, substeps=1)
    return _streams(vehicle, flight, rng, {k: np.asarray(v) for k, v in rec.items()}, source)


def _streams(vehicle: Vehicle, flight: LogFlight, rng, rec: dict, source: str) -> LogStreams:
    """What the logger writes: noisy estimates, the setpoints sent, ground parts before and after."""
    t, x, u = rec["t"] + flight.ground, rec["x"], rec["u"]
    pn, vn, an = flight.noise
    att = euler_zyx_from_rotation(x[:, 6:15].reshape(-1, 3, 3))
    att = att + rng.normal(0.0, an, att.shape)
    sp = np.column_stack([u[:, 1], u[:, 2], rec["yaw"]])
    thrust = u[:, 0] + vehicle.hover_thrust
    pos = x[:, 0:3] + rng.normal(0.0, pn, (len(t), 3))
    vel = x[:, 3:6] + rng.normal(0.0, vn, (len(t), 3))
    # On the ground before and after: at rest where the flight starts and ends, level, idle thrust.
    dt = 1.0 / flight.log_rate
    pre = np.arange(int(flight.ground / dt)) * dt
    post = t[-1] + dt + np.arange(int(flight.ground / dt)) * dt
    z = np.zeros((len(pre), 3))
    ones = np.ones((len(pre), 1))
    local = np.vstack([np.hstack([np.tile(pos[0], (len(pre), 1)), z, ones, ones]),
                       np.column_stack([pos, vel, np.ones(len(t)), np.ones(len(t))]),
                       np.hstack([np.tile(pos[-1], (len(post), 1)), z, ones, ones])])
    times = np.concatenate([pre, t, post])
    ground_att = np.column_stack([np.zeros((len(pre), 2)), np.full(len(pre), att[0, 2])])
    attitude = np.vstack([ground_att, att, np.column_stack([np.zeros((len(post), 2)), np.full(len(post), att[-1, 2])])])
    idle = np.full(len(pre), vehicle.controller.min_thrust)
    landed = np.concatenate([np.ones(len(pre)), np.zeros(len(t)), np.ones(len(post))])
    return LogStreams(
        attitude=Stream(times, attitude, "attitude"), setpoint=Stream(t, sp, "attitude setpoint"),
        thrust=Stream(np.concatenate([pre, t, post]), np.concatenate([idle, thrust, idle]), "thrust command"),
        local=Stream(times, local, "local position"), landed=Stream(times, landed, "land detector"),
        thrust_unit="N", source=source, notes=("the package's airframe in simulation",))
