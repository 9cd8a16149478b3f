"""Scenarios as data: one YAML file describes an encounter for the CLI, the simulator and tests.

Schema (units SI; vectors are lists; every key is documented in README.md "Scenario files"):

  name: str                      description: str (optional)
  input_level: torque | attitude | acceleration (optional: overrides the vehicle's)
  vehicle: {mass, inertia: [Jxx, Jyy, Jzz] or 3x3, g, input_level, drag, inner_loop, flight_controller}
                                 (or vehicle_file: path, relative to the scenario)
  control_bound: {center: [...], semi_axes: [...]}   Ubar = E(center, diag(semi_axes^2)) in the
                                 level's units (torque: dF N, tau_x, tau_y N m; attitude: dT N,
                                 phi_c, theta_c rad, centre an offset from the trim; acceleration:
                                 m/s^2 world)
  ego: {position, velocity, heading_deg, sigma: {position, velocity, attitude, rate}, goal, cruise_speed}
  intruders: [{id, position, velocity, sigma: {position, velocity}, model, accel_sigma, beta}]
  separation: m                  dt: s                horizon: s (a multiple of dt)
  confidence: probability mass of every initial set (kappa^2 = chi2 quantile in the set's dimension)
  weights: {mu: {start, end} (linear over the steps) or a list of N numbers, smoothness}
  design: {containment: soc|lmi, directions: fixed|refine, refine_iterations, nodes, buffer (m),
           constraint_phases, penalty, solver: clarabel|generated}
  simulation: {duration, rate, position_noise, velocity_noise, seed, wind,
               gusts: {sigma, scale, seed, altitude, airspeed}}   (sim node and closed loop)
  validity: {tolerance, speeds, samples, wind, inflate, sigmas}   the model-error guard (core.validity)
  static: {geofence, altitude, obstacles, clearance}   static constraints, world frame (core.static)
  campaign: {...}                the encounter distribution when this file is a campaign's base
                                 (reach_ca.campaign.sampling.distribution_of; ignored here)
  falsify: {bounds, case}        a falsification's search bounds (in a base) or the record of one
                                 evaluation (in a file it wrote); docs/campaign.md; ignored here

Sigmas are one-standard-deviation values of a diagonal covariance; the initial set is the
confidence ellipsoid E(mean, kappa^2 Sigma).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from reach_ca.core.base.checks import as_positive, as_vector, check_keys
from reach_ca.core.design.designer import DesignSettings
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.tubes.intruder import PredictionSettings, confidence_scale
from reach_ca.core.dynamics.levels import (bias_index, control_bound, frame_yaw, heading_rotation, level_model, level_state,
                                           rotate_track, trim_attitude)
from reach_ca.core.dynamics.models import LinearModel, Vehicle
from reach_ca.core.design.static import NO_STATICS, StaticConstraints, statics_from_dict
from reach_ca.core.tubes.tracks import PREDICTION_MODELS, EgoEstimate, Track
from reach_ca.core.design.validity import Validity

__all__ = ["Scenario", "SimulationSettings", "GustSettings", "load_scenario", "scenario_from_dict", "vehicle_of"]


@dataclass(frozen=True)
class GustSettings:
    """`simulation.gusts`: Dryden turbulence on top of the steady wind (core.sim.gusts).

    sigma (m/s, >= 0): the vertical intensity sigma_w of MIL-HDBK-1797's low-altitude form (the
    horizontal ones and the three scales follow from it and the altitude), or, with `scale`, the
    intensity of every axis. scale (m, > 0) or None: the integral scale of isotropic turbulence
    (the stated simplification); None: the handbook's altitude-dependent scales. seed: the gusts'
    own generator (default: the simulation's seed). altitude (m) or None: the handbook form's
    height above ground (None: the ego's start height, z). airspeed (m/s, > 0) or None: the speed
    at which the vehicle crosses the frozen field (None: its airspeed at the start)."""

    sigma: float
    scale: float | None = None
    seed: int = 0
    altitude: float | None = None
    airspeed: float | None = None


@dataclass(frozen=True)
class SimulationSettings:
    """duration (s) of a closed-loop flight; rate (Hz) of odometry and tracks; position_noise (m)
    and velocity_noise (m/s): standard deviations of the published estimates; seed; wind (3,)
    m/s, world frame, a steady wind the simulated vehicle's drag acts against; gusts
    (GustSettings or None: none) added to it. plant: what flies the ego, 'airframe' (the
    package's, core.dynamics.airframe) or 'rotorpy' (rotorpy's multirotor,
    core.sim.rotorpy_plant; rotorpy_vehicle names its parameter set)."""

    duration: float = 12.0
    rate: float = 10.0
    position_noise: float = 0.01
    velocity_noise: float = 0.005
    seed: int = 0
    wind: tuple = (0.0, 0.0, 0.0)
    gusts: GustSettings | None = None
    plant: str = "airframe"
    rotorpy_vehicle: str = "hummingbird"

    def __post_init__(self):
        if self.plant not in ("airframe", "rotorpy"):
            raise InvalidInput(f"simulation.plant: expected 'airframe' or 'rotorpy', got {self.plant!r}")


@dataclass(frozen=True, eq=False)
class Scenario:
    """A parsed scenario: everything `design` and the closed loop need, as core values.

    ego: the ego's estimate at t = 0 in hover coordinates, world frame, with its yaw. The design
    happens in the level's frame (heading frame H for torque and attitude, world for
    acceleration, see core.levels): `ego_initial` (the level's state, in H), `model` and
    `control_bound` are at the trim of the ego's initial velocity, and `design_tracks` are the
    tracks rotated into H. bound_center, bound_semi_axes: the control_bound as written (level
    units). validity: the model-error guard. cruise_speed (m/s): the speed the downstream MPC
    flies toward the goal (0: straight regulation to the goal, the paper's setting). statics: the
    geofence, altitude limits and obstacles (world frame; `design_statics` in the design frame).
    """

    name: str
    description: str
    vehicle: Vehicle
    control_bound: Ellipsoid
    ego_initial: Ellipsoid
    ego_sigma: np.ndarray
    goal: np.ndarray
    tracks: tuple
    settings: DesignSettings
    confidence: float
    simulation: SimulationSettings
    source: str = ""
    ego: EgoEstimate | None = None
    bound_center: tuple = (0.0, 0.0, 0.0)
    bound_semi_axes: tuple = ()
    validity: Validity = Validity()
    cruise_speed: float = 0.0
    statics: StaticConstraints = NO_STATICS

    @property
    def design_statics(self) -> StaticConstraints:
        """The static constraints in the design frame."""
        return self.statics.in_frame(self.yaw)

    @property
    def level(self) -> str:
        return self.vehicle.input_level

    @property
    def yaw(self) -> float:
        """Yaw (rad) of the design frame: the ego's heading, 0 for the acceleration level."""
        return frame_yaw(self.vehicle, 0.0 if self.ego is None else self.ego.yaw)

    @property
    def model(self) -> LinearModel:
        return level_model(self.vehicle, self.trim_velocity)

    @property
    def trim_velocity(self) -> np.ndarray:
        """The ego's initial velocity in the design frame (m/s): the attitude level's trim."""
        v = np.zeros(3) if self.ego is None else self.ego.state[3:6]
        return heading_rotation(self.yaw).T @ v

    @property
    def design_tracks(self) -> tuple:
        """The tracks in the design frame."""
        return tuple(rotate_track(t, self.yaw) for t in self.tracks)

    @property
    def design_goal(self) -> np.ndarray:
        return heading_rotation(self.yaw).T @ self.goal

    def prediction_settings(self) -> PredictionSettings:
        torque = self.level == "torque"
        return PredictionSettings(confidence=self.confidence, hover_model=self.model if torque else None,
                                  control_bound=self.control_bound if torque else None, nodes=self.settings.nodes)


def _get(data: dict, key: str, where: str, default=None, required: bool = True):
    if key in data:
        return data[key]
    if required and default is None:
        raise InvalidInput(f"{where}: missing key {key!r}")
    return default


def _sigma(data: dict, where: str, keys: tuple) -> dict:
    sig = _get(data, "sigma", where)
    if not isinstance(sig, dict):
        raise InvalidInput(f"{where}.sigma: expected a mapping with keys {keys}, got {sig!r}")
    check_keys(sig, keys, f"{where}.sigma")
    return {k: as_positive(_get(sig, k, f"{where}.sigma"), f"{where}.sigma.{k}", allow_zero=True) for k in keys}


def _mu(weights: dict, steps: int) -> tuple:
    mu = weights.get("mu", {"start": 1.0, "end": 1.0})
    if isinstance(mu, dict):
        return tuple(np.linspace(float(mu.get("start", 1.0)), float(mu.get("end", 1.0)), steps))
    vals = as_vector(mu, "weights.mu", steps)
    return tuple(vals)


def scenario_from_dict(data: dict, base: Path | None = None, source: str = "") -> Scenario:
    """Parse a scenario mapping; errors (InvalidInput) name the key and what was expected."""
    try:
        return _parse(data, base, source)
    except InvalidInput:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise InvalidInput(f"scenario {source or '(mapping)'}: malformed value ({type(exc).__name__}: {exc}); "
                           "see the schema in README.md, 'Scenario files'") from exc


def vehicle_of(data: dict, base: Path | None = None) -> Vehicle:
    """The vehicle of a scenario (or fleet) mapping: `vehicle_file` (relative to `base`) or an
    inline `vehicle`, with the mapping's `input_level` if it has one."""
    if "vehicle_file" in data:
        path = Path(data["vehicle_file"])
        path = path if path.is_absolute() or base is None else base / path
        vehicle = Vehicle.from_dict(_read_yaml(path))
    else:
        vehicle = Vehicle.from_dict(_get(data, "vehicle", "scenario"))
    if "input_level" in data:
        from dataclasses import replace

        vehicle = replace(vehicle, input_level=str(data["input_level"]))
    return vehicle


_KEYS = {"name", "description", "vehicle", "vehicle_file", "control_bound", "ego", "intruders", "separation", "dt",
         "horizon", "confidence", "weights", "design", "simulation", "validity", "input_level", "campaign", "static",
         "falsify"}


def _parse(data: dict, base: Path | None, source: str) -> Scenario:
    """The Scenario of a scenario file's mapping `data` (`base`: its directory, for vehicle_file)."""
    if not isinstance(data, dict):
        raise InvalidInput(f"scenario: expected a mapping at the top level, got {type(data).__name__}")
    check_keys(data, _KEYS, "scenario")
    vehicle = vehicle_of(data, base)
    cb = _get(data, "control_bound", "scenario")
    if not isinstance(cb, dict):
        raise InvalidInput(f"control_bound: expected a mapping with center and semi_axes, got {cb!r}")
    center = as_vector(cb.get("center", [0.0, 0.0, 0.0]), "control_bound.center", 3)
    semi = as_vector(_get(cb, "semi_axes", "control_bound"), "control_bound.semi_axes", 3)
    dt, steps, confidence = _grid(data)
    ego = _get(data, "ego", "scenario")
    estimate, ego_sigma, ubar, ego_initial = _ego_of(ego, vehicle, center, semi, confidence)
    goal = as_vector(ego.get("goal", estimate.state[:3]), "ego.goal", 3)
    tracks = _tracks_of(_get(data, "intruders", "scenario"))
    settings = _design_settings(data, dt, steps, len(tracks))
    simulation = _simulation_of(data)
    val = dict(_section(data, "validity", tuple(Validity.__dataclass_fields__)))
    # By default the flights start from what the odometry of the closed loop carries.
    val.setdefault("sigmas", (simulation.position_noise, simulation.velocity_noise, ego_sigma[6], ego_sigma[8]))
    validity = Validity.from_dict(val)
    return Scenario(str(data.get("name", "scenario")), str(data.get("description", "")), vehicle, ubar,
                    ego_initial, ego_sigma, goal, tuple(tracks), settings, confidence, simulation, source,
                    estimate, tuple(center), tuple(semi), validity,
                    as_positive(_number(ego, "cruise_speed", "ego", 0.0), "ego.cruise_speed", allow_zero=True),
                    statics_from_dict(data.get("static"), "static"))


def _grid(data: dict) -> tuple[float, int, float]:
    """(dt s, steps, confidence) of a scenario: the horizon a multiple of dt, the mass in (0, 1)."""
    dt = as_positive(_get(data, "dt", "scenario"), "dt")
    horizon = as_positive(_get(data, "horizon", "scenario"), "horizon")
    steps = int(round(horizon / dt))
    if abs(steps * dt - horizon) > 1e-9 * horizon:
        raise InvalidInput(f"horizon: expected a multiple of dt = {dt}, got {horizon}")
    confidence = _number(data, "confidence", "scenario", 0.997)
    if not 0 < confidence < 1:
        raise InvalidInput(f"confidence: expected a probability in (0, 1), got {confidence}")
    return dt, steps, confidence


def _ego_of(ego: dict, vehicle: Vehicle, center: np.ndarray, semi: np.ndarray, confidence: float):
    """The ego's estimate (10 states, world), its sigmas (10,), the bound Ubar at its trim and its
    initial set in the level's state (the design frame), from the scenario's `ego` section."""
    sig = _sigma(ego, "ego", ("position", "velocity", "attitude", "rate"))
    ego_sigma = np.array([sig["position"]] * 3 + [sig["velocity"]] * 3 + [sig["attitude"]] * 2 + [sig["rate"]] * 2)
    yaw = np.radians(_number(ego, "heading_deg", "ego", 0.0))
    velocity = as_vector(_get(ego, "velocity", "ego"), "ego.velocity", 3)
    x10 = np.concatenate([as_vector(_get(ego, "position", "ego"), "ego.position", 3), velocity,
                          trim_attitude(vehicle, heading_rotation(yaw).T @ velocity), np.zeros(2)])
    estimate = EgoEstimate(0.0, x10, np.diag(ego_sigma**2), float(yaw))
    trim_velocity = heading_rotation(frame_yaw(vehicle, yaw)).T @ velocity
    model = level_model(vehicle, trim_velocity)
    ubar = control_bound(vehicle, center, semi, trim_velocity)
    x0, cov0 = level_state(vehicle, model, x10, np.diag(ego_sigma**2), float(yaw))
    kappa = confidence_scale(confidence, model.n - (bias_index(model) is not None))
    return estimate, ego_sigma, ubar, Ellipsoid(x0, kappa**2 * cov0)


def _tracks_of(intruders) -> list[Track]:
    """The intruders' tracks at t = 0 (at least one), each with its prediction model."""
    tracks = []
    for i, it in enumerate(intruders):
        where = f"intruders[{i}]"
        s = _sigma(it, where, ("position", "velocity"))
        model = it.get("model", "constant_velocity")
        if model not in PREDICTION_MODELS:
            raise InvalidInput(f"{where}.model: expected one of {PREDICTION_MODELS}, got {model!r}")
        cov = np.diag([s["position"] ** 2] * 3 + [s["velocity"] ** 2] * 3)
        tracks.append(Track(str(it.get("id", f"intruder_{i + 1}")), 0.0,
                            _get(it, "position", where), _get(it, "velocity", where), cov, model,
                            float(it.get("accel_sigma", 0.02)), float(it.get("beta", 1.0))))
    if not tracks:
        raise InvalidInput("scenario.intruders: expected at least one intruder")
    return tracks


def _design_settings(data: dict, dt: float, steps: int, intruders: int) -> DesignSettings:
    """The program's settings from `separation` and the `weights` and `design` sections."""
    weights = _section(data, "weights", ("mu", "smoothness"))
    design = _section(data, "design", ("containment", "directions", "refine_iterations", "nodes", "buffer",
                                       "constraint_phases", "penalty", "objective", "progress_weight",
                                       "sense_fraction", "forward_fraction", "lag_fraction", "sense_hysteresis",
                                       "solver"))
    defaults = DesignSettings()
    return DesignSettings(
        dt=dt, steps=steps, separation=as_positive(_get(data, "separation", "scenario"), "separation"),
        mu=_mu(weights, steps), smoothness=_number(weights, "smoothness", "weights", defaults.smoothness),
        containment=str(design.get("containment", defaults.containment)),
        directions=str(design.get("directions", defaults.directions)),
        refine_iterations=int(_number(design, "refine_iterations", "design", defaults.refine_iterations)),
        nodes=int(_number(design, "nodes", "design", defaults.nodes)),
        buffer=_number(design, "buffer", "design", defaults.buffer),
        constraint_phases=int(_number(design, "constraint_phases", "design", defaults.constraint_phases)),
        penalty=_number(design, "penalty", "design", defaults.penalty),
        objective=str(design.get("objective", defaults.objective)),
        solver=str(design.get("solver", defaults.solver)),
        **{k: _number(design, k, "design", getattr(defaults, k))
           for k in ("progress_weight", "sense_fraction", "forward_fraction", "lag_fraction", "sense_hysteresis")},
        max_intruders=max(defaults.max_intruders, intruders),
    )


def _simulation_of(data: dict) -> SimulationSettings:
    """The `simulation` section (every value typed as its default's, wind a 3-vector, gusts a
    GustSettings)."""
    sim = dict(_section(data, "simulation", tuple(SimulationSettings.__dataclass_fields__)))
    wind = tuple(as_vector(sim.pop("wind", [0.0, 0.0, 0.0]), "simulation.wind", 3))
    gusts = sim.pop("gusts", None)
    names = {k: str(sim.pop(k)) for k in ("plant", "rotorpy_vehicle") if k in sim}
    sim_defaults = SimulationSettings()
    values = {k: type(getattr(sim_defaults, k))(_number(sim, k, "simulation", 0)) for k in sim}
    seed = values.get("seed", sim_defaults.seed)
    return SimulationSettings(**values, wind=wind, gusts=None if gusts is None else gust_settings(gusts, seed),
                              **names)


def gust_settings(gusts, default_seed: int = 0) -> GustSettings:
    """`simulation.gusts` ({sigma, scale, seed, altitude, airspeed}, GustSettings) checked: every
    refusal names the key, what it got and what it expects."""
    if not isinstance(gusts, dict):
        raise InvalidInput(f"simulation.gusts: expected a mapping {{sigma: m/s, scale: m, seed: int}}, got {gusts!r}")
    check_keys(gusts, tuple(GustSettings.__dataclass_fields__), "simulation.gusts")
    if "sigma" not in gusts:
        raise InvalidInput("simulation.gusts: missing key 'sigma' (the gust intensity, m/s)")
    sigma = as_positive(gusts["sigma"], "simulation.gusts.sigma (m/s)", allow_zero=True)
    optional = {k: None if gusts.get(k) is None else as_positive(gusts[k], f"simulation.gusts.{k} ({unit})", allow_zero)
                for k, unit, allow_zero in (("scale", "m", False), ("altitude", "m", True), ("airspeed", "m/s", False))}
    seed = gusts.get("seed", default_seed)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InvalidInput(f"simulation.gusts.seed: expected an integer, got {seed!r}")
    return GustSettings(sigma, seed=int(seed), **optional)


def _read_yaml(path: Path) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.safe_load(fh)
    except FileNotFoundError as exc:
        raise InvalidInput(f"scenario file not found: {path}") from exc
    except yaml.YAMLError as exc:
        raise InvalidInput(f"{path}: not valid YAML ({exc})") from exc


def load_scenario(path) -> Scenario:
    """Read and validate a scenario YAML file (see the module docstring for the schema)."""
    path = Path(path)
    return scenario_from_dict(_read_yaml(path), path.parent, str(path))


def _section(data: dict, key: str, known: tuple) -> dict:
    """An optional sub-mapping, with unknown keys refused (a typo must not pass silently)."""
    sec = data.get(key) or {}
    if not isinstance(sec, dict):
        raise InvalidInput(f"{key}: expected a mapping with some of {sorted(known)}, got {sec!r}")
    check_keys(sec, known, key)
    return sec


def _number(sec: dict, key: str, where: str, default: float) -> float:
    value = sec.get(key, default)
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{where}.{key}: expected a number, got {value!r}") from exc
    if not np.isfinite(out):
        raise InvalidInput(f"{where}.{key}: expected a finite number, got {value!r}")
    return out
