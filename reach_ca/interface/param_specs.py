"""The node parameters themselves (interface.params): every `ParamSpec` (name, typed default,
description with its unit, range, choices, read-only) and the parameter sets of the nodes
(COMMON, PLANT, DESIGN, VALIDATION, AVOIDER, SIM, MPC) and SCENARIO_OWNED, the ones a scenario
file sets. These declarations are the one source of the parameters (docs/ros.md's tables are
generated from them).
"""

from __future__ import annotations

from dataclasses import dataclass

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from reach_ca.core.design.designer import DIRECTION_MODES
from reach_ca.core.design.program import CONTAINMENT_FORMS
from reach_ca.core.tubes.tracks import PREDICTION_MODELS

__all__ = ["ParamSpec", "COMMON", "PLANT", "DESIGN", "VALIDATION", "AVOIDER", "SIM", "MPC", "SCENARIO_OWNED"]

_INF = float("inf")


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
    _s("estimate_wind", True, "use the in-flight disturbance estimate (from odom and the commands flown on "
       "`cmd`): its set centres and widens the tubes' disturbance, its wind sets the attitude trim (airspeed); "
       "false: the vehicle file's disturbance and the ground speed (the estimate is still reported)"),
    _s("wind.disturbance_noise", 0.05, "the estimated disturbance's random walk ((m/s^2)/sqrt(s))",
       low=1e-6, high=100.0, read_only=True),
    _s("wind.velocity_noise", 0.1, "white acceleration noise the wind filter allows on v' ((m/s^2)/sqrt(s))",
       low=1e-6, high=100.0, read_only=True),
    _s("wind.prior_sigma", [0.5, 0.5, 0.5], "standard deviation of the disturbance before any update (m/s^2, "
       "x, y, z); widens the plans' disturbance until the estimate converged", low=1e-6, high=100.0,
       read_only=True),
    _s("wind.quantile", 0.99, "probability mass of the estimate's chi-square ellipsoid that widens the "
       "disturbance", low=1e-6, high=0.999999, read_only=True),
    _s("wind.min_updates", 10, "the estimate is converged after at least this many odometry updates ...",
       low=1, high=100000, read_only=True),
    _s("wind.converged_sigma", 0.15, "... and every standard deviation of the disturbance at most this (m/s^2)",
       low=1e-6, high=100.0, read_only=True),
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
    _s("rate", 20.0, "command rate (Hz); each command is held to the next: 1/rate s, or to the tube's next step boundary, "
       "where a command follows", low=0.1, high=1000.0, read_only=True),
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
    _s("estimate_wind", True, "flying a tube, predict with this node's own estimate of the steady disturbance "
       "(from odom and the commands it sends), so a wind leaves no tracking offset"),
)
