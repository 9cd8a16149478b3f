"""The nodes' configurations from their parameter values (interface.params): `AvoiderConfig`,
`SimConfig` and `MpcConfig`, frozen dataclasses of core values, built by `avoider_config`,
`sim_config` and `mpc_config`, which raise InvalidInput saying what was wrong and what was
expected; `plant_from` (the vehicle and its bound) and `validator_kwargs` (the OdometryValidator's).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.designer import DesignSettings
from reach_ca.core.design.static import NO_STATICS, StaticConstraints, load_statics
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.online.alerts import AlertSettings
from reach_ca.core.online.mpc import MPCSettings
from reach_ca.core.online.receding import AvoiderSettings
from reach_ca.core.online.wind import WindSettings
from reach_ca.core.scenarios.scenario import Scenario
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.tubes.tracks import PREDICTION_MODELS

__all__ = ["AvoiderConfig", "SimConfig", "MpcConfig", "avoider_config", "sim_config", "mpc_config", "plant_from",
           "validator_kwargs"]


def _vector(values: dict, name: str, n: int) -> np.ndarray:
    v = np.asarray(values[name], dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise InvalidInput(f"{name}: expected {n} finite numbers, got {values[name]!r}")
    return v


def plant_from(values: dict) -> tuple[Vehicle, Ellipsoid]:
    """(Vehicle, Ubar at hover) from the PLANT parameters (vehicle_file when set)."""
    if values.get("vehicle_file"):
        from reach_ca.core.dynamics.levels import control_bound
        from reach_ca.core.scenarios.scenario import _read_yaml

        vehicle = Vehicle.from_dict(_read_yaml(Path(values["vehicle_file"])))
        return vehicle, control_bound(vehicle, _vector(values, "control_bound.center", 3),
                                      _vector(values, "control_bound.semi_axes", 3))
    j = np.asarray(values["vehicle.inertia"], dtype=float)
    if j.shape == (3,):
        j = np.diag(j)
    elif j.shape == (9,):
        j = j.reshape(3, 3)
    else:
        raise InvalidInput(f"vehicle.inertia: expected 3 numbers (diagonal) or 9 (row-major), got {j.size}")
    vehicle = Vehicle(mass=float(values["vehicle.mass"]), inertia=j, g=float(values["vehicle.g"]))
    center = _vector(values, "control_bound.center", 3)
    semi = _vector(values, "control_bound.semi_axes", 3)
    if np.any(semi <= 0):
        raise InvalidInput(f"control_bound.semi_axes: expected three numbers > 0, got {semi.tolist()}")
    return vehicle, Ellipsoid(center, np.diag(semi**2))


def validator_kwargs(values: dict) -> dict:
    """OdometryValidator keyword arguments from the VALIDATION parameters (and world_frame)."""
    return dict(world_frame=values["world_frame"], max_future=float(values["max_future"]),
                max_sigma_pos=float(values["max_sigma_pos"]), max_sigma_vel=float(values["max_sigma_vel"]),
                quat_tolerance=float(values["quat_tolerance"]),
                max_sigma_angle=float(values["max_sigma_angle"]), max_sigma_rate=float(values["max_sigma_rate"]))


def _check_frames(values: dict) -> None:
    for name in ("world_frame", "body_frame"):
        if name in values and not str(values[name]).strip():
            raise InvalidInput(f"{name}: expected a non-empty frame name")
    if values.get("world_frame") == values.get("body_frame"):
        raise InvalidInput(f"body_frame: must differ from world_frame ({values['world_frame']!r})")


@dataclass(frozen=True, eq=False)
class AvoiderConfig:
    """Everything the avoider node needs, as core values. source: the scenario path or 'parameters'."""

    world_frame: str
    body_frame: str
    vehicle: Vehicle
    ubar: Ellipsoid
    settings: AvoiderSettings
    validator: dict
    track_model: str
    track_accel_sigma: float
    track_beta: float
    plan_period: float
    markers: bool
    marker_samples: int
    source: str = "parameters"
    scenario: Scenario | None = field(default=None, repr=False)
    known_tracks: dict = field(default_factory=dict)
    bound: tuple = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    validity: object = None
    trim_velocity: tuple = (0.0, 0.0, 0.0)
    # input topic -> the number of publishers it should have (-1: not checked)
    expected_publishers: dict = field(default_factory=lambda: {"odom": 1, "intruders": 1})
    statics: StaticConstraints = NO_STATICS

    def track_class(self, track_id: str) -> tuple[str, float, float]:
        """(model, accel_sigma, beta) for a track: the scenario's for an intruder it names (so the
        avoider predicts it as the CLI does), else the track_* parameters."""
        return self.known_tracks.get(track_id, (self.track_model, self.track_accel_sigma, self.track_beta))


def avoider_config(values: dict, scenario: Scenario | None = None) -> AvoiderConfig:
    """AvoiderConfig from parameter values; with `scenario` the design comes from the file
    (max_intruders from the parameters). Raises InvalidInput with what was wrong."""
    _check_frames(values)
    from reach_ca.core.design.validity import Validity

    if scenario is not None:
        vehicle, ubar = scenario.vehicle, scenario.control_bound
        design = replace(scenario.settings, max_intruders=int(values["max_intruders"]))
        confidence = scenario.confidence
        bound = (scenario.bound_center, scenario.bound_semi_axes)
        validity = scenario.validity      # its tolerance and speeds: scenario-owned parameters
        trim_velocity = tuple(scenario.trim_velocity)
    else:
        vehicle, ubar = plant_from(values)
        bound = (tuple(_vector(values, "control_bound.center", 3)), tuple(_vector(values, "control_bound.semi_axes", 3)))
        validity = Validity(tolerance=float(values["model_error_tolerance"]),
                            speeds=tuple(float(v) for v in values["model_error_speeds"]))
        trim_velocity = (0.0, 0.0, 0.0)
        steps = int(values["steps"])
        design = DesignSettings(
            dt=float(values["dt"]), steps=steps, separation=float(values["separation"]),
            buffer=float(values["buffer"]),
            mu=tuple(np.linspace(float(values["mu_start"]), float(values["mu_end"]), steps)),
            smoothness=float(values["smoothness"]), containment=str(values["containment"]),
            directions=str(values["directions"]), refine_iterations=int(values["refine_iterations"]),
            max_intruders=int(values["max_intruders"]))
        confidence = float(values["confidence"])
    settings = AvoiderSettings(design=design, confidence=confidence, track_timeout=float(values["track_timeout"]),
                               odom_timeout=float(values["odom_timeout"]), deadline=float(values["deadline"]),
                               min_previous_steps=int(values["min_previous_steps"]),
                               warm_refine_iterations=int(values["warm_refine_iterations"]),
                               verify_samples=int(values["verify_samples"]),
                               max_track_range=float(values["max_track_range"]),
                               trim_resolution=float(values["trim_resolution"]),
                               alerts=AlertSettings(float(values["alerts.corrective_fraction"]),
                                                    float(values["alerts.hysteresis"]),
                                                    float(values["alerts.persistence"])),
                               wind=wind_settings(values), estimate_wind=bool(values["estimate_wind"]))
    if values["track_model"] not in PREDICTION_MODELS:
        raise InvalidInput(f"track_model: expected one of {PREDICTION_MODELS}, got {values['track_model']!r}")
    if int(values["min_previous_steps"]) > design.steps:
        raise InvalidInput(f"min_previous_steps: {values['min_previous_steps']} exceeds the tube's "
                           f"{design.steps} steps")
    plan_period = float(values["plan_period"])
    if not plan_period > 0:
        raise InvalidInput(f"plan_period: expected > 0 s, got {plan_period}")
    _validator_check(values)
    statics = (load_statics(values["static_file"]) if values["static_file"] else
               scenario.statics if scenario is not None else NO_STATICS)
    return AvoiderConfig(values["world_frame"], values["body_frame"], vehicle, ubar, settings,
                         validator_kwargs(values), values["track_model"], float(values["track_accel_sigma"]),
                         float(values["track_beta"]), plan_period, bool(values["markers"]),
                         int(values["marker_samples"]), values["scenario"] or "parameters", scenario,
                         {} if scenario is None else {t.track_id: (t.model, t.accel_sigma, t.beta)
                                                      for t in scenario.tracks},
                         bound, validity, trim_velocity,
                         {t: int(values[f"expected_publishers.{t}"]) for t in ("odom", "intruders")}, statics)


def wind_settings(values: dict) -> WindSettings:
    """The wind estimator's settings (core.online.wind) from the `wind.*` parameters."""
    return WindSettings(disturbance_noise=float(values["wind.disturbance_noise"]),
                        velocity_noise=float(values["wind.velocity_noise"]),
                        prior_sigma=tuple(float(x) for x in values["wind.prior_sigma"]),
                        quantile=float(values["wind.quantile"]), min_updates=int(values["wind.min_updates"]),
                        converged_sigma=float(values["wind.converged_sigma"]))


def _validator_check(values: dict) -> None:
    """The validator's own constructor checks (without building one)."""
    from reach_ca.interface.validation import OdometryValidator
    OdometryValidator(**validator_kwargs(values))


@dataclass(frozen=True, eq=False)
class SimConfig:
    scenario: Scenario
    world_frame: str
    body_frame: str
    physics_dt: float
    measurement_every: int
    truth_every: int
    publish_clock: bool
    real_time_factor: float
    use_timer: bool
    paused: bool
    start_time: float
    seed: int


def sim_config(values: dict, scenario: Scenario, use_sim_time: bool = False) -> SimConfig:
    _check_frames(values)
    phys = float(values["physics_rate"])
    dt = 1.0 / phys
    rate = scenario.simulation.rate
    every = phys / rate
    if abs(every - round(every)) > 1e-9 * every or round(every) < 1:
        raise InvalidInput(f"physics_rate: {phys:g} Hz must be a multiple of the scenario's odometry rate {rate:g} Hz")
    truth = phys / float(values["truth_rate"])
    if abs(truth - round(truth)) > 1e-9 * truth or round(truth) < 1:
        raise InvalidInput(f"truth_rate: {values['truth_rate']:g} Hz must divide physics_rate {phys:g} Hz")
    rtf = float(values["real_time_factor"])
    if abs(rtf - 1.0) > 1e-12 and not (values["publish_clock"] or use_sim_time):
        raise InvalidInput(f"real_time_factor: {rtf:g} needs publish_clock (or use_sim_time): on the wall clock "
                           "the stamps would drift from the receivers' clocks")
    seed = int(values["seed"])
    return SimConfig(scenario, values["world_frame"], values["body_frame"], dt, int(round(every)),
                     int(round(truth)), bool(values["publish_clock"]), rtf, bool(values["use_timer"]),
                     bool(values["paused"]), float(values["start_time"]),
                     scenario.simulation.seed if seed < 0 else seed)


@dataclass(frozen=True, eq=False)
class MpcConfig:
    world_frame: str
    body_frame: str
    vehicle: Vehicle
    ubar: Ellipsoid
    dt: float
    goal: np.ndarray
    period: float
    settings: MPCSettings
    require_tube: bool
    odom_timeout: float
    use_timer: bool
    command_on_tube: bool
    validator: dict
    steps: int = 20
    estimate_wind: bool = True


def mpc_config(values: dict, scenario: Scenario | None = None) -> MpcConfig:
    _check_frames(values)
    if scenario is not None:
        vehicle, ubar, dt, steps = (scenario.vehicle, scenario.control_bound, scenario.settings.dt,
                                    scenario.settings.steps)
    else:
        (vehicle, ubar), dt, steps = plant_from(values), float(values["dt"]), 20
    goal = _vector(values, "goal", 3)
    cruise = float(values["cruise_speed"])
    if cruise == 0.0 and scenario is not None:
        cruise = scenario.cruise_speed
    settings = MPCSettings(horizon=int(values["horizon"]), position_weight=float(values["position_weight"]),
                           velocity_weight=float(values["velocity_weight"]), tilt_weight=float(values["tilt_weight"]),
                           rate_weight=float(values["rate_weight"]), effort_weight=float(values["effort_weight"]),
                           cruise_speed=cruise)
    _validator_check(values)
    return MpcConfig(values["world_frame"], values["body_frame"], vehicle, ubar, float(dt), goal,
                     1.0 / float(values["rate"]), settings, bool(values["require_tube"]),
                     float(values["odom_timeout"]), bool(values["use_timer"]), bool(values["command_on_tube"]),
                     validator_kwargs(values), int(steps), bool(values["estimate_wind"]))
