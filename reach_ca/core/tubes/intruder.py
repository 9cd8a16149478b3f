"""Intruder prediction (docs/math.md section 5): a track becomes a reachable tube.

The initial set is E(mean, kappa^2 Sigma) with kappa^2 the chi-square quantile of the configured
confidence in the track's dimension (6: position and velocity). Two prediction models:
`constant_velocity` (double integrator, acceleration in E(0, accel_sigma^2 I)) and `quadrotor`
(the hover model with controls in E(cbar, beta^2 Mbar) and a small attitude uncertainty, since a
track carries no attitude).

A track older than the design's start is not moved by hand: its tube starts at the track's stamp
and is read `offset` = age seconds later, so the prediction grows exactly as the model says and
the time step is never negative.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from reach_ca.core.base.checks import as_positive
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import LinearModel, constant_velocity_model
from reach_ca.core.tubes.reach import DEFAULT_NODES, GridGeometry, ReachTube, grid_centers
from reach_ca.core.tubes.tracks import Track

__all__ = ["IntruderTube", "PredictionSettings", "predict", "confidence_scale"]


def confidence_scale(confidence: float, dim: int) -> float:
    """kappa with P(chi2_dim <= kappa^2) = confidence: E(mean, kappa^2 Sigma) holds that mass."""
    if not 0.0 < confidence < 1.0:
        raise InvalidInput(f"confidence: expected a probability in (0, 1), got {confidence}")
    return float(np.sqrt(chi2.ppf(confidence, dim)))


@dataclass(frozen=True)
class PredictionSettings:
    """confidence: probability mass of the initial set; attitude_sigma (rad) and rate_sigma (rad/s):
    the attitude uncertainty given to a `quadrotor` prediction; hover_model and control_bound:
    the model and Ubar a `quadrotor` prediction uses (None: that model is unavailable)."""

    confidence: float = 0.997
    attitude_sigma: float = 0.002
    rate_sigma: float = 0.001
    hover_model: LinearModel | None = None
    control_bound: Ellipsoid | None = None
    nodes: int = DEFAULT_NODES


@dataclass(frozen=True, eq=False)
class IntruderTube:
    """An intruder's tube, read from tube time `offset` (s, >= 0) on: design time t is tube time
    t + offset. `track_id` names it in diagnostics."""

    track_id: str
    tube: ReachTube
    offset: float = 0.0

    def __post_init__(self):
        as_positive(self.offset, f"intruder {self.track_id} offset", allow_zero=True)

    @property
    def model(self) -> LinearModel:
        return self.tube.model

    def _shift(self, phase: float, ks: np.ndarray) -> tuple[float, np.ndarray]:
        dt = self.tube.controls.dt
        total = phase + self.offset
        whole = int(np.floor(total / dt + 1e-9))
        shifted = total - whole * dt
        if shifted < 1e-9 * dt:
            shifted = 0.0
        ks = np.asarray(ks, dtype=int) + whole
        if ks.max(initial=0) > self.tube.controls.steps:
            raise InvalidInput(f"intruder {self.track_id}: tube too short for offset {self.offset:.3f} s")
        return shifted, ks

    def grid(self, phase: float, ks) -> tuple[GridGeometry, np.ndarray]:
        """The tube's geometry and time indices for design times k dt + phase, k in ks."""
        shifted, kk = self._shift(phase, ks)
        return self.tube.geometry(shifted), kk

    def centers(self, phase: float, ks) -> np.ndarray:
        """Position centres (T, 3) at design times k dt + phase."""
        shifted, kk = self._shift(phase, ks)
        t = self.tube
        return grid_centers(t.geometry(shifted), t.initial, t.controls, t.model.C, kk)

    def stacked_sets(self, phase: float, ks):
        """Position sets at design times k dt + phase (see ReachTube.stacked_sets)."""
        shifted, kk = self._shift(phase, ks)
        return self.tube.stacked_sets(shifted, kk, self.tube.model.C)

    def sum_parts(self, phase: float, ks):
        """The position sets of `stacked_sets` in parts (ReachTube.sum_parts: centers (T, 3), init
        (T, 3, 3), classes (C, 3, 3), weights (T, 1 + C)), kept on this tube per (phase, ks): a
        plan's tube check, its alerts and a recheck ask for the same ones (read-only arrays)."""
        ks = np.asarray(ks, dtype=int)
        key = (float(phase), ks.tobytes())
        memo = self.__dict__.setdefault("_parts", {})
        parts = memo.get(key)
        if parts is None:
            shifted, kk = self._shift(phase, ks)
            parts = self.tube.sum_parts(shifted, kk, self.tube.model.C)
            for arr in parts:
                arr.setflags(write=False)
            memo[key] = parts
        return parts


def predict(track: Track, start: float, dt: float, steps: int, settings: PredictionSettings) -> IntruderTube:
    """The tube of `track` over the design horizon [start, start + steps dt] (s, caller's clock).

    A track stamped after `start` (a clock ahead of ours) is read as of `start`: its age is taken
    as zero, never negative.
    """
    age = max(0.0, float(start) - track.stamp)
    extra = int(np.ceil(age / dt - 1e-9)) + 1 if age > 0 else 0
    kappa2 = confidence_scale(settings.confidence, 6) ** 2
    if track.model == "constant_velocity":
        model = constant_velocity_model(3)
        initial = Ellipsoid(track.mean, kappa2 * track.covariance)
        bound = Ellipsoid(np.zeros(3), track.accel_sigma**2 * np.eye(3))
    else:
        if settings.hover_model is None or settings.control_bound is None:
            raise InvalidInput(f"track {track.track_id}: quadrotor prediction needs a hover model and control bound")
        model = settings.hover_model
        mean = np.concatenate([track.mean, np.zeros(model.n - 6)])
        shape = np.zeros((model.n, model.n))
        shape[:6, :6] = kappa2 * track.covariance
        extra_sig = [settings.attitude_sigma] * 2 + [settings.rate_sigma] * 2
        shape[6:, 6:] = np.diag(np.asarray(extra_sig[: model.n - 6]) ** 2) * kappa2
        initial = Ellipsoid(mean, shape)
        ub = settings.control_bound
        bound = Ellipsoid(ub.center, track.beta**2 * ub.shape)
    controls = ControlTube.constant(bound, dt, steps + extra)
    return IntruderTube(track.track_id, ReachTube(model, initial, controls, settings.nodes), age)
