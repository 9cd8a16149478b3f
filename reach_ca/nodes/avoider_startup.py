"""What the avoider node (nodes.avoider) builds at configure before it takes any message: the
model error of its configuration (core.validity: within tolerance it joins the separation, beyond
it the node refuses to start), one throw-away design that builds the caches the first real update
would otherwise pay for, and the validators of its two input topics.
"""

from __future__ import annotations

import time

import numpy as np

from reach_ca.core.design.validity import measure_model_error
from reach_ca.core.dynamics.levels import level_state
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.tubes.intruder import confidence_scale, predict
from reach_ca.core.tubes.tracks import Track
from reach_ca.interface.params import AvoiderConfig
from reach_ca.interface.validation import OdometryValidator

__all__ = ["model_error", "warm_up", "input_validators", "update_validators"]


def model_error(cfg: AvoiderConfig, log):
    """The model error (m, core.validity.ModelError) of `cfg`'s vehicle, level, bound and horizon,
    logged on `log`; ModelInvalid (after a fatal log line) beyond its tolerance."""
    s = cfg.settings.design
    t0 = time.perf_counter()
    error = measure_model_error(cfg.vehicle, *cfg.bound, s.dt, s.steps, cfg.validity, nodes=s.nodes, feedback=s.feedback)
    if not error.within_tolerance:
        log.fatal(f"refusing to start: {error.describe()}")
        error.require()
    log.info(f"{error.describe()}, measured in {time.perf_counter() - t0:.2f} s"
             + (f"; separation {s.separation:g} m -> {s.separation + error.value:g} m" if error.value > 0
                and cfg.validity.inflate else ""))
    return error


def warm_up(core, cfg: AvoiderConfig, log, goal: bool = False) -> None:
    """One throw-away design and tube check of `core` (a RecedingHorizonAvoider) on made-up
    inputs, before any message is taken; with `goal` and a scenario, the scenario's goal and
    cruise speed become the progress objective's goal (core.online.sense) after it.

    The core builds the one-intruder program up front, but the intruder model's and the
    verifier's grid geometries are built (and cached) on first use, which takes longer than a
    deadline of 0.2 s: without this the first real update would overrun and fall back."""
    t0 = time.perf_counter()
    s = cfg.settings
    kappa2 = confidence_scale(s.confidence, 6) ** 2
    x, c = level_state(cfg.vehicle, core.model, np.zeros(10), np.diag([1e-4] * 3 + [1e-5] * 3 + [1e-8] * 4))
    ego = Ellipsoid(x, kappa2 * c)
    cov = np.diag([1e-4] * 3 + [1e-5] * 3)
    track = Track("warm_up", 0.0, [5.0, 0.0, 0.0], [-0.2, 0.0, 0.0], cov, cfg.track_model,
                  cfg.track_accel_sigma, cfg.track_beta)
    try:
        intruder = predict(track, 0.0, s.design.dt, s.design.steps, core.prediction)
        design = core.designer.design(ego, [intruder])
        core.check(design.controls, ego, [intruder])
    except Exception as exc:  # noqa: BLE001 - a warm-up failure is reported, not fatal
        log.warning(f"warm-up design failed ({type(exc).__name__}: {exc}); the first update "
                    "may overrun its deadline")
    log.debug(f"warm-up took {time.perf_counter() - t0:.2f} s")
    if goal and cfg.scenario is not None:
        core.sense.set_goal(cfg.scenario.goal, cfg.scenario.cruise_speed)


def _without_attitude_bounds(validator: dict) -> dict:
    # A track's attitude is not used (its prediction starts from position and velocity), so a
    # tracker that does not know it may say so with any variance there.
    return {**validator, "max_sigma_angle": None, "max_sigma_rate": None}


def input_validators(validator: dict) -> tuple[OdometryValidator, OdometryValidator]:
    """The validators of the ego odometry and of the tracks from the configuration's
    OdometryValidator keyword arguments (interface.params.validator_kwargs)."""
    return OdometryValidator(**validator), OdometryValidator(**_without_attitude_bounds(validator))


def update_validators(ego: OdometryValidator, track: OdometryValidator, validator: dict) -> None:
    """Apply changed run-time parameters to the two validators in place (their stamp order is kept;
    the world frame is read-only)."""
    for v, given in ((ego, validator), (track, _without_attitude_bounds(validator))):
        for key, value in given.items():
            if key != "world_frame":
                setattr(v, key, value)
