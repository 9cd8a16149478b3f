"""Node parameters: declaration (typed, described, ranged), conversion to the core's frozen
dataclasses, and validation of changes. The parameters themselves are in interface.param_specs,
the configurations built from their values in interface.configs; this module declares them on a
node, reads the scenario file, and validates changes.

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
from pathlib import Path
from typing import Callable

import numpy as np
from rcl_interfaces.msg import ParameterType, SetParametersResult

from reach_ca.core.base.errors import InvalidInput, read_as_invalid_input
from reach_ca.core.scenarios.scenario import Scenario, load_scenario
# The parameters and the configurations built from them live in their own modules; they are
# named here too, the one place the nodes import their parameters from.
from reach_ca.interface.configs import (AvoiderConfig, MpcConfig, SimConfig, avoider_config, mpc_config, plant_from,
                                        sim_config, validator_kwargs)
from reach_ca.interface.param_specs import (AVOIDER, COMMON, DESIGN, MPC, PLANT, SCENARIO_OWNED, SIM, VALIDATION,
                                            ParamSpec)

__all__ = [
    "ParamSpec", "ParameterConflict", "declare", "current_values", "install_validation",
    "COMMON", "PLANT", "DESIGN", "VALIDATION", "AVOIDER", "SIM", "MPC", "SCENARIO_OWNED",
    "AvoiderConfig", "SimConfig", "MpcConfig", "avoider_config", "sim_config", "mpc_config",
    "plant_from", "validator_kwargs", "default_scenario_path", "resolve_scenario",
]


class ParameterConflict(InvalidInput):
    """An explicit parameter disagrees with the scenario file the node was told to use."""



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
