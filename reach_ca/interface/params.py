"""Node parameters: declaration (typed, described, ranged), conversion to the core's frozen
dataclasses, and validation of changes.

Every parameter is a `ParamSpec`: name, typed default (floats written as 1.0, so rclpy types it
DOUBLE), a description with its unit, an optional numeric range (FloatingPointRange /
IntegerRange, enforced by rclpy itself), optional string choices, and `read_only` where a change
would need a rebuild of what the node built at start (the convex programs, the model, the
timers). These declarations are the one source of the parameters: the tables of docs/ros.md are
generated from them (`reach-ca params --write docs/ros.md`, reach_ca/commands/paramdoc.py) and
config/{avoider,sim,mpc}.yaml repeat their defaults; test/test_paramdoc.py fails when either
disagrees with the code.

`scenario`: when set to a scenario file, the vehicle, the control bound and the design settings
come from that file (`SCENARIO_OWNED`), so the CLI, the sim and the avoider agree on them; so do
the prediction models of the intruders the file names (other track ids get the track_*
parameters). Their
parameters are then declared with the file's values as defaults; an explicit override that
disagrees with the file is refused at start (ParameterConflict), rather than silently flying a
vehicle the file does not describe.

Validation: `install_validation` adds a pre-set callback and a post-set callback to the node.
The pre-set callback checks string choices, array elements and finiteness, then rebuilds the
node's config from the current values with the proposed ones applied; a value the config builder
or the core's dataclasses refuse (they raise InvalidInput with what was wrong) is refused with
that reason and nothing changes. After a successful set, the post-set callback hands the new
config to the node (the avoider swaps its settings snapshot, which takes effect at the next plan).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult

from reach_ca.core.online.alerts import AlertSettings
from reach_ca.core.design.designer import DIRECTION_MODES, DesignSettings
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput, read_as_invalid_input
from reach_ca.core.dynamics.models import Vehicle
from reach_ca.core.online.mpc import MPCSettings
from reach_ca.core.design.program import CONTAINMENT_FORMS
from reach_ca.core.online.receding import AvoiderSettings
from reach_ca.core.scenarios.scenario import Scenario, load_scenario
from reach_ca.core.design.static import NO_STATICS, StaticConstraints, load_statics
from reach_ca.core.tubes.tracks import PREDICTION_MODELS

__all__ = [
    "ParamSpec", "ParameterConflict", "declare", "current_values", "install_validation",
    "COMMON", "PLANT", "DESIGN", "VALIDATION", "AVOIDER", "SIM", "MPC", "SCENARIO_OWNED",
    "AvoiderConfig", "SimConfig", "MpcConfig", "avoider_config", "sim_config", "mpc_config",
    "plant_from", "validator_kwargs", "default_scenario_path", "resolve_scenario",
]

_INF = float("inf")


class ParameterConflict(InvalidInput):
    """An explicit parameter disagrees with the scenario file the node was told to use."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter. default fixes the type (bool, int, float, str, or a list of floats).
    low/high: inclusive range (rclpy refuses values outside it). choices: allowed strings.
    read_only: fixed after start (a change would need a rebuild)."""

    name: str
    default: object
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    choices: tuple = ()

    @property
    def ros_type(self) -> int:
        d = self.default
        if isinstance(d, bool):
            return ParameterType.PARAMETER_BOOL
        if isinstance(d, int):
            return ParameterType.PARAMETER_INTEGER
        if isinstance(d, float):
            return ParameterType.PARAMETER_DOUBLE
        if isinstance(d, str):
            return ParameterType.PARAMETER_STRING
        if isinstance(d, (list, tuple)) and all(isinstance(v, float) for v in d):
            return ParameterType.PARAMETER_DOUBLE_ARRAY
        raise TypeError(f"ParamSpec {self.name}: unsupported default {d!r}")

    def descriptor(self) -> ParameterDescriptor:
        desc = ParameterDescriptor(name=self.name, type=self.ros_type, description=self.description,
                                   read_only=self.read_only)
        notes = []
        if self.choices:
            notes.append("one of: " + ", ".join(self.choices))
        if self.low is not None or self.high is not None:
            lo = -_INF if self.low is None else self.low
            hi = _INF if self.high is None else self.high
            if self.ros_type == ParameterType.PARAMETER_DOUBLE:
                desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
            elif self.ros_type == ParameterType.PARAMETER_INTEGER:
                desc.integer_range = [IntegerRange(from_value=int(max(lo, -2**63)), to_value=int(min(hi, 2**63 - 1)),
                                                   step=1)]
            else:
                notes.append(f"every element in [{lo:g}, {hi:g}]")
        if self.read_only:
            notes.append("read-only: fixed at start (a change would need a rebuild)")
        desc.additional_constraints = "; ".join(notes)
        return desc


def _s(name, default, description, **kw) -> ParamSpec:
    return ParamSpec(name, default, description, **kw)


# ------------------------------------------------------------------------------- the parameters

COMMON = (
    _s("scenario", "", "scenario YAML file, or FLEET_FILE#VEHICLE_ID (one vehicle of a fleet); '' = use the "
       "explicit vehicle/control_bound/design parameters. When set, those come from the file (an override that "
       "disagrees is refused)", read_only=True),
    _s("world_frame", "map", "world frame (ENU): odometry header.frame_id must name it", read_only=True),
    _s("body_frame", "base_link", "the ego's body frame: ego odometry child_frame_id; frame of the control sets "
       "and of cmd", read_only=True),
)

# The controlled vehicle and its physical control bound Ubar = E(center, diag(semi_axes^2)).
PLANT = (
    _s("vehicle_file", "", "vehicle YAML file (input level, drag, inner loop, flight controller; "
       "docs/scenarios.md); '' = the vehicle.* parameters at the torque level. When set, its mass, "
       "inertia and g replace vehicle.*", read_only=True),
    _s("vehicle.mass", 0.5, "ego mass (kg)", low=1e-6, read_only=True),
    _s("vehicle.inertia", [2.3e-3, 2.3e-3, 4.0e-3], "ego inertia (kg m^2, body frame): 3 numbers (the "
       "diagonal) or 9 (row-major)", low=0.0, read_only=True),
    _s("vehicle.g", 9.81, "gravity (m/s^2)", low=1e-6, read_only=True),
    _s("control_bound.center", [0.0, 0.0, 0.0], "centre of Ubar in the input level's units: torque (dF [N, from "
       "hover thrust m g], tau_x, tau_y [N m]); attitude (dT [N], roll, pitch [rad]) as an offset from the trim "
       "of the current velocity; acceleration (ax, ay, az [m/s^2], world)", read_only=True),
    _s("control_bound.semi_axes", [0.1, 6.0e-5, 6.0e-5], "semi-axes of Ubar in the same units; Ubar = "
       "E(center, diag(semi_axes^2))", low=0.0, read_only=True),
    _s("dt", 0.25, "step of the control-set tube (s)", low=1e-3, high=10.0, read_only=True),
)

DESIGN = (
    _s("steps", 20, "steps N of the tube (horizon N dt)", low=1, high=400, read_only=True),
    _s("separation", 1.0, "required distance between the ego's and each intruder's position sets (m)",
       low=0.0, high=1e3, read_only=True),
    _s("buffer", 0.005, "added to the separation inside the program only (m); the verifier checks the plain "
       "separation", low=0.0, high=10.0, read_only=True),
    _s("confidence", 0.997, "probability mass of every initial set (ego and tracks)", low=1e-6, high=0.999999,
       read_only=True),
    _s("containment", "soc", "containment of U_k in Ubar in the program", choices=CONTAINMENT_FORMS, read_only=True),
    _s("directions", "refine", "separating directions: fixed (paper) or refine (alternating)",
       choices=DIRECTION_MODES, read_only=True),
    _s("refine_iterations", 5, "most direction refinements per update", low=0, high=50, read_only=True),
    _s("smoothness", 0.1, "weight of the smoothness term (w_smooth)", low=0.0, high=1e3, read_only=True),
    _s("mu_start", 1.0, "size weight mu_k of the first step (linear to mu_end)", low=0.0, high=1e3, read_only=True),
    _s("mu_end", 1.0, "size weight mu_k of the last step", low=0.0, high=1e3, read_only=True),
    _s("max_intruders", 8, "most tracks one design takes (the nearest)", low=1, high=64, read_only=True),
)

# Input checks at the boundary (reach_ca.interface.validation.OdometryValidator), changeable at run time.
VALIDATION = (
    _s("max_future", 0.1, "how far a stamp may lie ahead of this node's clock (s): clock skew tolerance",
       low=0.0, high=10.0),
    _s("max_sigma_pos", 5.0, "largest position standard deviation accepted in an odometry (m)", low=1e-9, high=1e6),
    _s("max_sigma_vel", 5.0, "largest velocity standard deviation accepted in an odometry (m/s)", low=1e-9, high=1e6),
    _s("max_sigma_angle", 1.0, "largest roll/pitch standard deviation accepted in an odometry (rad; ego only: "
       "a track's attitude is not used)", low=1e-9, high=1e3),
    _s("max_sigma_rate", 10.0, "largest body-rate standard deviation accepted in an odometry (rad/s; roll and "
       "pitch rates, ego only)", low=1e-9, high=1e3),
    _s("quat_tolerance", 0.01, "|q| may differ from 1 by this much (then q is normalised); beyond, the message "
       "is rejected", low=0.0, high=0.5),
)

AVOIDER = COMMON + PLANT + DESIGN + VALIDATION + (
    _s("track_timeout", 1.0, "a track not refreshed for this long is dropped (s)", low=1e-3, high=3600.0),
    _s("odom_timeout", 0.5, "with no valid ego odometry for this long: the fallback and ERROR (s)",
       low=1e-3, high=3600.0),
    _s("deadline", 0.2, "wall-time budget of one design (s); past it the previous tube, shifted, is flown",
       low=1e-3, high=60.0),
    _s("max_track_range", 150.0, "tracks farther than this from the ego are not designed against (m)",
       low=1e-3, high=1e6),
    _s("verify_samples", 2, "verifier samples per step in the independent tube check; a multiple of the "
       "program's rows per step (2 at dt = 0.25 s) lets the next update start from the check's directions, "
       "otherwise it searches against the previous tube first (slower)", low=1, high=64),
    _s("min_previous_steps", 4, "the previous tube is reused only while this many of its steps are left",
       low=1, high=400),
    _s("warm_refine_iterations", 0, "direction refinements of an update that starts from the previous design "
       "(it starts from the directions the previous tube's check found, so the alternation goes on across "
       "updates; a solve short of its rows gets one round anyway)",
       low=0, high=50),
    _s("track_model", "constant_velocity", "prediction model given to tracks", choices=PREDICTION_MODELS),
    _s("track_accel_sigma", 0.05, "constant_velocity tracks: acceleration bound (m/s^2)", low=0.0, high=100.0),
    _s("track_beta", 1.0, "quadrotor tracks: control set beta^2 Mbar", low=0.0, high=10.0),
    _s("plan_period", 0.25, "watchdog (s): when no odometry triggered a plan for this long, plan anyway, so "
       "timeouts are noticed and the fallback is published", low=1e-3, high=60.0, read_only=True),
    _s("markers", True, "publish ~/tubes (RViz outlines) when someone subscribes"),
    _s("marker_samples", 48, "points per outline in ~/tubes", low=8, high=1024),
    _s("model_error_tolerance", 0.5, "largest model error (m) measured at start-up that may be added to the "
       "separation; beyond it the avoider refuses to start (exit 2)", low=0.0, high=1e3, read_only=True),
    _s("model_error_speeds", [0.0], "speeds (m/s) along the heading at which the start-up measurement flies "
       "the nonlinear vehicle under the full bound", low=0.0, high=100.0, read_only=True),
    _s("trim_resolution", 1.0, "the attitude level re-linearises about the speed along the heading rounded to "
       "this step (m/s)", low=0.01, high=100.0, read_only=True),
    _s("managed", False, "false: configure and activate at start (a plain node); true: a lifecycle node that "
       "waits, unconfigured, for ChangeState (configure, activate, deactivate, cleanup, shutdown)",
       read_only=True),
    _s("expected_publishers.odom", 1, "publishers `odom` should have (your estimator); another count is a WARN "
       "on /diagnostics (status 'input publishers'); -1 = not checked", low=-1, high=1000),
    _s("expected_publishers.intruders", 1, "publishers `intruders` should have (your tracker or the sim); "
       "another count is a WARN on /diagnostics; -1 = not checked", low=-1, high=1000),
    _s("cooperate", True, "with a fleet member as `scenario` (FLEET_FILE#VEHICLE_ID): exchange committed tubes "
       "with the peers (commitment, peers/commitments; docs/fleet.md) if the fleet file enables cooperation; "
       "false: predict the peers from their tracks", read_only=True),
    _s("static_file", "", "YAML file of static constraints (geofence, altitude, obstacles, clearance; world "
       "frame, docs/scenarios.md): rows of every design and part of every tube check. '' = the scenario's, if any",
       read_only=True),
    _s("alerts.corrective_fraction", 0.5, "a plan whose mean alpha_k is below this makes the alert of a "
       "track its full-bound tube meets corrective (instead of preventive)", low=1e-6, high=1.0),
    _s("alerts.hysteresis", 1.0, "a track's shown alert level is lowered only after the computed one stayed "
       "below it this long (s)", low=0.0, high=60.0),
    _s("alerts.persistence", 0.0, "a higher computed alert level is shown once it lasted this long (s; 0: at "
       "once)", low=0.0, high=60.0),
)

# Design parameters a scenario file owns (see the module docstring).
SCENARIO_OWNED = ("vehicle_file", "vehicle.mass", "vehicle.inertia", "vehicle.g", "control_bound.center",
                  "control_bound.semi_axes",
                  "dt", "steps", "separation", "buffer", "confidence", "containment", "directions",
                  "refine_iterations", "smoothness", "mu_start", "mu_end", "model_error_tolerance",
                  "model_error_speeds")

SIM = (
    _s("scenario", "", "scenario YAML file ('' = the installed head_on.yaml)", read_only=True),
    _s("world_frame", "map", "frame_id of the published odometry (world, ENU)", read_only=True),
    _s("body_frame", "base_link", "child_frame_id of the ego odometry", read_only=True),
    _s("physics_rate", 100.0, "integration rate of the nonlinear model (Hz)", low=1.0, high=10000.0, read_only=True),
    _s("truth_rate", 20.0, "rate of truth/ego and truth/intruders (Hz; the true states, for tests and the demo)",
       low=0.1, high=10000.0, read_only=True),
    _s("publish_clock", False, "publish /clock from the simulated time (all nodes may then use_sim_time)",
       read_only=True),
    _s("real_time_factor", 1.0, "simulated seconds per wall second (needs publish_clock unless 1.0)",
       low=0.01, high=100.0),
    _s("use_timer", True, "advance the world on a wall timer; false: only when advance() is called (in-process "
       "tests)", read_only=True),
    _s("paused", False, "while true the world does not advance (no odometry is published)"),
    _s("start_time", 1.0, "simulated time of the first state (s, > 0: a zero stamp means 'never set'); used "
       "with publish_clock or use_sim_time", low=1e-3, high=1e9, read_only=True),
    _s("seed", -1, "noise seed (-1 = the scenario's)", low=-1, high=2**31 - 1, read_only=True),
    _s("start_subscribers", 0, "with publish_clock: the world starts (unpaused) only once /clock has this many "
       "matched subscriptions, so no node on sim time misses its start (the harness sets it); 0 = at once",
       low=0, high=10000, read_only=True),
    _s("fleet_file", "", "fleet file (config/fleets/*.yaml): fly every vehicle of the fleet, each in its "
       "namespace, and the link between them (docs/fleet.md); '' = the one-vehicle `scenario`", read_only=True),
)

MPC = COMMON + PLANT + VALIDATION + (
    _s("goal", [0.0, 0.0, 0.0], "position to fly to (m, world); with `scenario`, its ego.goal unless set"),
    _s("rate", 20.0, "command rate (Hz); each command is held 1/rate s", low=0.1, high=1000.0, read_only=True),
    _s("horizon", 8, "MPC horizon (steps of the tube's dt)", low=1, high=200, read_only=True),
    _s("position_weight", 1.0, "stage weight on squared position error (1/m^2)", low=0.0, read_only=True),
    _s("velocity_weight", 4.0, "stage weight on squared velocity (s^2/m^2)", low=0.0, read_only=True),
    _s("tilt_weight", 10.0, "stage weight on squared tilt (1/rad^2)", low=0.0, read_only=True),
    _s("rate_weight", 1.0, "stage weight on squared body rate (s^2/rad^2)", low=0.0, read_only=True),
    _s("effort_weight", 1.0, "weight on the squared normalised input", low=1e-9, read_only=True),
    _s("require_tube", True, "true: fly only inside a received control_set (hover without one); false: fly "
       "inside the plain bound Ubar (no avoidance, the nominal encounter)"),
    _s("odom_timeout", 0.5, "with no valid ego odometry for this long, hold hover (s)", low=1e-3, high=3600.0),
    _s("use_timer", True, "command on a timer at `rate`; false: only when step() is called (in-process tests)",
       read_only=True),
    _s("command_on_tube", True, "also command at once when a new tube arrives (less latency)"),
    _s("cruise_speed", 0.0, "speed (m/s) the MPC flies toward the goal; 0 = regulate straight to it; with "
       "`scenario`, its ego.cruise_speed unless set", low=0.0, high=100.0, read_only=True),
)


# ------------------------------------------------------------------------------- scenario files

def default_scenario_path() -> str:
    """The installed config/scenarios/head_on.yaml, or the source tree's when not installed."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            path = Path(get_package_share_directory("reach_ca")) / "config" / "scenarios" / "head_on.yaml"
            if path.is_file():
                return str(path)
        except (PackageNotFoundError, OSError):    # OSError: no AMENT_PREFIX_PATH (a plain venv)
            pass
    except ImportError:
        pass
    return str(Path(__file__).resolve().parents[2] / "config" / "scenarios" / "head_on.yaml")


def resolve_scenario(path: str) -> Scenario:
    """load_scenario with every failure (missing file, bad YAML, bad keys) as InvalidInput.
    FLEET_FILE#VEHICLE_ID names one member of a fleet file: its one-vehicle scenario."""
    if "#" in path:
        from reach_ca.interface.fleet_link import member_scenario
        return member_scenario(path)
    with read_as_invalid_input(f"scenario {path!r}"):
        return load_scenario(path)


def scenario_values(sc: Scenario) -> dict:
    """The SCENARIO_OWNED parameter values a scenario file implies."""
    s = sc.settings
    j = sc.vehicle.inertia
    inertia = np.diag(j).tolist() if np.allclose(j, np.diag(np.diag(j))) else j.reshape(9).tolist()
    return {
        "vehicle.mass": float(sc.vehicle.mass), "vehicle.inertia": [float(v) for v in inertia],
        "vehicle.g": float(sc.vehicle.g),
        "vehicle_file": "",
        "control_bound.center": [float(v) for v in sc.bound_center],
        "control_bound.semi_axes": [float(v) for v in sc.bound_semi_axes],
        "dt": float(s.dt), "steps": int(s.steps), "separation": float(s.separation), "buffer": float(s.buffer),
        "confidence": float(sc.confidence), "containment": s.containment, "directions": s.directions,
        "refine_iterations": int(s.refine_iterations), "smoothness": float(s.smoothness),
        "mu_start": float(s.mu[0]), "mu_end": float(s.mu[-1]),
        "model_error_tolerance": float(sc.validity.tolerance),
        "model_error_speeds": [float(v) for v in sc.validity.speeds],
    }


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str) or isinstance(a, bool) or isinstance(b, bool):
        return a == b
    a, b = np.atleast_1d(np.asarray(a, dtype=float)), np.atleast_1d(np.asarray(b, dtype=float))
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-12, atol=0.0))


# ------------------------------------------------------------------------------- declaration

def declare(node, specs, defaults: dict | None = None) -> dict:
    """Declare `specs` on `node` (with `defaults` replacing spec defaults) and return the values."""
    defaults = defaults or {}
    values = {}
    for spec in specs:
        default = defaults.get(spec.name, spec.default)
        if isinstance(default, tuple):
            default = list(default)
        param = node.declare_parameter(spec.name, default, spec.descriptor())
        values[spec.name] = _plain(param.value)
    return values


def declare_with_scenario(node, specs, scenario_default: str = "") -> tuple[dict, Scenario | None]:
    """Declare `scenario` first, load it, then the rest with the file's values as defaults; refuse
    (ParameterConflict) explicit values that disagree with the file. Returns (values, scenario)."""
    first = [s for s in specs if s.name == "scenario"]
    rest = [s for s in specs if s.name != "scenario"]
    values = declare(node, first, {"scenario": scenario_default} if scenario_default else None)
    sc = resolve_scenario(values["scenario"]) if values["scenario"] else None
    file_values = scenario_values(sc) if sc is not None else {}
    extra = {}
    if sc is not None and "goal" in {s.name for s in rest}:
        extra["goal"] = [float(v) for v in sc.goal]
    values.update(declare(node, rest, {**file_values, **extra}))
    conflicts = [f"{k} = {values[k]!r} (file: {v!r})" for k, v in file_values.items()
                 if k in values and not _same(values[k], v)]
    if conflicts:
        raise ParameterConflict(f"parameters disagree with scenario {values['scenario']!r}: " + "; ".join(conflicts)
                                + ". Leave them unset (the file owns them) or clear `scenario`.")
    return values, sc


def current_values(node, specs) -> dict:
    return {s.name: _plain(node.get_parameter(s.name).value) for s in specs}


def _plain(v):
    """Parameter values as plain Python (arrays as lists of float)."""
    if isinstance(v, (list, tuple)) or hasattr(v, "tolist"):
        return [float(x) for x in list(v)]
    return v


def install_validation(node, specs, build: Callable[[dict], object], apply: Callable[[object], None]) -> None:
    """Pre-set: refuse a change the config builder refuses (with its reason). Post-set: apply it.

    `build(values) -> config` raises InvalidInput (or ValueError) for a bad combination; choices
    of string parameters are checked here too."""
    by_name = {s.name: s for s in specs}
    pending: dict = {}

    def on_set(parameters) -> SetParametersResult:
        values = current_values(node, specs)
        for p in parameters:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            v = _plain(p.value)
            if spec.choices and v not in spec.choices:
                return SetParametersResult(successful=False,
                                           reason=f"{p.name}: {v!r} is not one of {', '.join(spec.choices)}")
            if spec.ros_type == ParameterType.PARAMETER_DOUBLE_ARRAY:
                bad = _array_problem(spec, v)
                if bad:
                    return SetParametersResult(successful=False, reason=f"{p.name}: {bad}")
            if spec.ros_type == ParameterType.PARAMETER_DOUBLE and not math.isfinite(float(v)):
                return SetParametersResult(successful=False, reason=f"{p.name}: expected a finite number, got {v!r}")
            values[p.name] = v
        try:
            pending["config"] = build(values)
        except (InvalidInput, ValueError, TypeError) as exc:
            pending.pop("config", None)
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def post_set(parameters) -> None:
        config = pending.pop("config", None)
        if config is not None and any(p.name in by_name for p in parameters):
            apply(config)

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)


def _array_problem(spec: ParamSpec, v) -> str:
    arr = np.asarray(v, dtype=float)
    if not np.all(np.isfinite(arr)):
        return "expected finite numbers"
    if spec.low is not None and np.any(arr < spec.low):
        return f"expected every element >= {spec.low:g}, got {arr.tolist()}"
    if spec.high is not None and np.any(arr > spec.high):
        return f"expected every element <= {spec.high:g}, got {arr.tolist()}"
    return ""


# ------------------------------------------------------------------------------- configs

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
                                                    float(values["alerts.persistence"])))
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
                     validator_kwargs(values), int(steps))
