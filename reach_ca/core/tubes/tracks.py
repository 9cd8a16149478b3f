"""What the core knows of a vehicle at one instant: a state estimate with its covariance.

Tracks are the boundary between estimation (a tracker, odometry) and prediction: the ROS layer
builds them from messages, the simulator and the campaign build them directly. All in the world
frame (ENU), SI units, time in seconds on the caller's clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach_ca.core.base.checks import as_positive, as_psd, as_vector
from reach_ca.core.base.errors import InvalidInput

__all__ = ["Track", "EgoEstimate", "PREDICTION_MODELS"]

PREDICTION_MODELS = ("constant_velocity", "quadrotor")


@dataclass(frozen=True, eq=False)
class Track:
    """An intruder estimate.

    track_id: a stable name. stamp: time of validity (s). position (3,) m, velocity (3,) m/s, world
    frame. covariance: (6, 6) over (position, velocity), SI units; must be positive semidefinite
    and not zero (a track without uncertainty is a configuration error, docs/math.md section 5).
    model: one of PREDICTION_MODELS. accel_sigma: for constant_velocity, the acceleration bound
    E(0, accel_sigma^2 I) (m/s^2). beta: for quadrotor, the control set is beta^2 Mbar.
    """

    track_id: str
    stamp: float
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    model: str = "constant_velocity"
    accel_sigma: float = 0.05
    beta: float = 1.0

    def __post_init__(self):
        if not str(self.track_id):
            raise InvalidInput("Track track_id: expected a non-empty name")
        stamp = float(self.stamp)
        if not np.isfinite(stamp):
            raise InvalidInput(f"Track {self.track_id} stamp: expected a finite time, got {self.stamp!r}")
        p = as_vector(self.position, f"Track {self.track_id} position", 3)
        v = as_vector(self.velocity, f"Track {self.track_id} velocity", 3)
        cov = as_psd(self.covariance, f"Track {self.track_id} covariance", 6)
        if not np.any(cov):
            raise InvalidInput(f"Track {self.track_id} covariance: all zero; a track needs its uncertainty")
        if self.model not in PREDICTION_MODELS:
            raise InvalidInput(f"Track {self.track_id} model: expected one of {PREDICTION_MODELS}, got {self.model!r}")
        for arr in (p, v, cov):
            arr.setflags(write=False)
        object.__setattr__(self, "track_id", str(self.track_id))
        object.__setattr__(self, "stamp", stamp)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "velocity", v)
        object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "accel_sigma", as_positive(self.accel_sigma, "Track accel_sigma", allow_zero=True))
        object.__setattr__(self, "beta", as_positive(self.beta, "Track beta", allow_zero=True))

    @property
    def mean(self) -> np.ndarray:
        """(6,) position then velocity."""
        return np.concatenate([self.position, self.velocity])


@dataclass(frozen=True, eq=False)
class EgoEstimate:
    """The ego's estimate in hover coordinates: x (10,) = (p, v, phi, theta, p_rate, q_rate),
    position and velocity in the world frame, phi and theta the ZYX roll and pitch (rad), body
    rates (rad/s); yaw psi (rad, ZYX). Each input level maps it to its own state
    (core.levels.level_state).

    stamp: time of validity (s). covariance: (10, 10) PSD over the same states (SI units).
    """

    stamp: float
    state: np.ndarray
    covariance: np.ndarray
    yaw: float = 0.0

    def __post_init__(self):
        stamp = float(self.stamp)
        if not np.isfinite(stamp):
            raise InvalidInput(f"EgoEstimate stamp: expected a finite time, got {self.stamp!r}")
        x = as_vector(self.state, "EgoEstimate state", 10)
        cov = as_psd(self.covariance, "EgoEstimate covariance", 10)
        for arr in (x, cov):
            arr.setflags(write=False)
        object.__setattr__(self, "stamp", stamp)
        object.__setattr__(self, "state", x)
        object.__setattr__(self, "covariance", cov)
        yaw = float(self.yaw)
        if not np.isfinite(yaw):
            raise InvalidInput(f"EgoEstimate yaw: expected a finite angle in rad, got {self.yaw!r}")
        object.__setattr__(self, "yaw", yaw)
