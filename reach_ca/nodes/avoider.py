"""The `avoider` node: ego odometry and intruder tracks in, a checked control-set tube out.

A thin layer over reach_ca.core.online.receding.RecedingHorizonAvoider (docs/math.md section 9). All the
numerics, the timeouts, the fallback, the reuse of the previous tube and the independent tube check
live there; this node converts messages (reach_ca.interface.convert), validates them at the boundary,
and publishes what the core planned.

Topics (relative names, so a namespace per vehicle works):
  sub  odom               nav_msgs/Odometry   ego estimate (pose in world_frame, twist in body_frame)
  sub  intruders          nav_msgs/Odometry   one message per track, child_frame_id = track id
  pub  control_set        trajectory_msgs/JointTrajectory   the tube, header.stamp = start of step 0
  pub  control_set/shape  std_msgs/Float64MultiArray        Mbar (3x3 row-major), once, latched
  pub  ~/tubes            visualization_msgs/MarkerArray    x-y outlines of the ego and intruder tubes,
                                                            the geofence and the static obstacles
  pub  /diagnostics       diagnostic_msgs/DiagnosticArray   level, message and the numbers behind them,
                                                            one status per track (its graded alert), and
                                                            the publishers of each input (WARN when not
                                                            the expected number)
A fleet member (scenario FLEET_FILE#VEHICLE_ID, `cooperate`; reach_ca.nodes.fleet_member) also:
  pub  commitment         std_msgs/Float64MultiArray        its committed tube, with every plan that commits one
  sub  peers/commitments  std_msgs/Float64MultiArray        the other vehicles' (nodes.commitment_msg)

Static constraints (`static_file`, or the scenario's): rows of every design and part of every
tube check (core.static); graded alerts (core.alerts): none / preventive / corrective / warning
per track with the time to loss of separation, hysteresis and persistence as parameters.

Lifecycle (docs/ros.md, "Lifecycle"): a rclpy lifecycle node. Configure measures the model error
and builds the programs, activate starts planning and publishing, deactivate publishes the
declared fallback once and stops, cleanup and shutdown release everything. With the parameter
`managed` false (the default) the node drives itself to active at construction, so it runs as a
plain node.

Input levels: the vehicle (its file, or the scenario's) says at which level the sets are designed
(core.levels); control_set's joint_names name that level's inputs (interface.LEVEL_JOINTS). At
start-up the node measures the model error of its vehicle, level, bound and horizon
(core.validity): within `model_error_tolerance` it is added to the separation (shown on
/diagnostics); beyond it the node refuses to start (exit 2) with the number.

Threading: a design takes tens of milliseconds of CPU (more on a loaded machine). It runs in one
planner thread owned by this node, so the executor keeps taking messages while a design is
running: every intruder message is ingested
(none waits in a queue behind a design), and an ego estimate that arrives during a design replaces
the one waiting (the stale work is dropped and counted, never queued). The planner always starts
from the newest ego estimate and the newest message of every track. Because the planner is not an
executor callback, this node also does not block other nodes that share its executor.

Behaviour on bad, late or missing input (docs/faults.md):
- every message is validated (OdometryValidator); a rejection is counted by reason, logged
  (throttled), never raised out of a callback; the last good state is kept until it is stale;
- before the first valid ego odometry no control_set is published (diagnostics say why);
- with no valid ego odometry for odom_timeout the core plans its declared fallback (hover-hold,
  ERROR), which this node publishes on the plan_period watchdog;
- a tube is published only if every number in it is finite (checked here, at the boundary, on
  top of the core's own check).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from reach_ca.core.sets.ellipsoid import Ellipsoid, EllipsoidSum
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.tubes.intruder import confidence_scale, predict
from reach_ca.core.dynamics.levels import heading_rotation, level_state
from reach_ca.core.online.receding import Plan, RecedingHorizonAvoider
from reach_ca.core.tubes.tracks import Track
from reach_ca.core.design.validity import inflated, measure_model_error
from reach_ca.nodes.spin import run_node
from reach_ca.interface.contract import (
    BACKWARD_JUMP,
    DIAGNOSTICS_QOS,
    INTRUDERS_QOS,
    LEVEL_JOINTS,
    MARKERS_QOS,
    ODOM_QOS,
    SHAPE_QOS,
    TUBE_QOS,
)
from reach_ca.interface.convert import (
    diagnostic_status,
    odometry_to_ego,
    odometry_to_track,
    outline_markers,
    shape_to_multiarray,
    tube_to_joint_trajectory,
)
from reach_ca.nodes.fleet_member import FleetMember
from reach_ca.interface.validation import OdometryValidator, Rejected
from reach_ca.interface.params import AVOIDER, AvoiderConfig, avoider_config, declare_with_scenario, install_validation

__all__ = ["AvoiderNode", "main", "TUBE_STATUS", "INPUTS_STATUS"]

# The names of the statuses on /diagnostics, after "<node name>: ".
TUBE_STATUS = "control-set tube"
INPUTS_STATUS = "input publishers"

_LEVEL = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR}
_ALERT_LEVEL = {"none": DiagnosticStatus.OK, "preventive": DiagnosticStatus.OK, "corrective": DiagnosticStatus.WARN,
                "warning": DiagnosticStatus.ERROR}
_STATIC_COLOR = (0.9, 0.1, 0.1)
_EGO_COLOR = (0.12, 0.47, 0.71)
_INTRUDER_COLOR = (0.84, 0.15, 0.16)


class NonFinite(InvalidInput):
    """A number about to be published is not finite (never published)."""


def _finite_or_raise(name: str, values) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise NonFinite(f"{name}: non-finite values; refusing to publish")


class AvoiderNode(LifecycleNode):
    """See the module docstring. kwargs go to rclpy.node.Node (context=, parameter_overrides=, ...).

    A lifecycle node (docs/ros.md, "Lifecycle"). With `managed` false (the default) it configures
    and activates itself here, so it runs as a plain node; with `managed` true it waits,
    unconfigured, for a lifecycle manager's ChangeState. The parameters are declared and checked
    here in both modes: a bad one refuses the node before any transition."""

    def __init__(self, node_name: str = "avoider", **kwargs):
        super().__init__(node_name, **kwargs)
        values, scenario = declare_with_scenario(self, AVOIDER)
        # The configuration as the parameters give it; configure adds the model error it measures.
        self._given: AvoiderConfig = avoider_config(values, scenario)
        self.config: AvoiderConfig = self._given
        self.managed = bool(values["managed"])
        self.hover_thrust = self._given.vehicle.hover_thrust
        self.level = self._given.vehicle.input_level
        self.joints = LEVEL_JOINTS[self.level]
        self._lock = threading.Lock()          # guards the pending inputs and the counters
        self._plan_lock = threading.Lock()     # held by a plan from its inputs to its last publish
        self._active = False
        self._configured = False
        self._transition_error: Exception | None = None
        self.core: RecedingHorizonAvoider | None = None
        self.last_plan: Plan | None = None
        self.last_tube_msg: JointTrajectory | None = None
        self.last_diagnostics: DiagnosticStatus | None = None
        self.last_input_status: DiagnosticStatus | None = None
        self.last_input_stamp: float | None = None   # the ego stamp the last plan started from
        install_validation(self, AVOIDER, lambda v: avoider_config(v, scenario), self._apply)
        if not self.managed:
            for trigger in (self.trigger_configure, self.trigger_activate):
                if trigger() != TransitionCallbackReturn.SUCCESS:
                    raise self._transition_error or RuntimeError(f"{trigger.__name__} failed")

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Measure the model error, build the programs, create the topics; nothing is published."""
        try:
            self._configure()
        except Exception as exc:  # noqa: BLE001 - a refused configuration is a FAILURE, with its reason
            self._transition_error = exc
            self.get_logger().fatal(f"cannot configure: {type(exc).__name__}: {exc}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish Mbar (latched) and start planning on the inputs that arrive from now on."""
        result = super().on_activate(state)       # enables the lifecycle publishers
        if result != TransitionCallbackReturn.SUCCESS:
            return result
        self._shape_pub.publish(self.shape_msg)
        with self._plan_lock:
            self._active = True
        self.get_logger().info("active: planning on every ego odometry")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_publishing("deactivated")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("cleaned up: programs, topics and the planner released")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._active:
            self._stop_publishing("shutting down")
        self._release()
        return super().on_shutdown(state)

    def _stop_publishing(self, why: str) -> None:
        """Wait for a running plan to finish, stop planning, then publish the declared fallback
        once: the latched control_set a controller keeps is then hover-hold, never a tube
        designed for inputs this node no longer watches."""
        with self._plan_lock:
            self._active = False
            with self._lock:
                self._pending_ego, self._pending_tracks = None, {}
            now = self.now()
            plan = self.core.fallback(now, f"avoider {why}")
            self._publish(plan, now)
        self.get_logger().info(f"{why}: published the hover-hold fallback once; no more tubes until activated")

    def _configure(self) -> None:
        cfg = self._given
        self.config = cfg
        self.model_error = self._measure_model_error()
        settings = replace(cfg.settings, design=inflated(cfg.settings.design, self.model_error, cfg.validity))
        self.config = cfg = replace(cfg, settings=settings)
        # Builds the grid geometry and the one-intruder program before any message is taken. A
        # cooperating fleet member (scenario FLEET_FILE#ID) plans with its CooperativeAvoider.
        self.fleet_member = FleetMember.attach(self)
        self.core = (self.fleet_member.core if self.fleet_member is not None else
                     RecedingHorizonAvoider.for_vehicle(cfg.vehicle, *cfg.bound, cfg.settings, cfg.trim_velocity))
        self.core.statics = cfg.statics
        self.model = self.core.model
        self._warm_up()
        self._ego_validator = OdometryValidator(**cfg.validator)
        # A track's attitude is not used (its prediction starts from position and velocity), so a
        # tracker that does not know it may say so with any variance there.
        self._track_validator = OdometryValidator(**_without_attitude_bounds(cfg.validator))

        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending_ego = None
        self._pending_tracks: dict = {}
        self.rejected = {"odom": Counter(), "intruders": Counter()}
        self.stats = Counter()                 # odometry_accepted, odometry_superseded, plans, ...
        self.last_plan: Plan | None = None
        self.last_tube_msg: JointTrajectory | None = None
        self.last_diagnostics: DiagnosticStatus | None = None
        self.last_alert_statuses: list = []        # one DiagnosticStatus per track (graded alerts)
        self.last_input_stamp: float | None = None   # the ego stamp the last plan started from
        self._last_ego_stamp: float | None = None
        self._last_request = -math.inf

        self._shape_pub = self.create_lifecycle_publisher(Float64MultiArray, "control_set/shape", SHAPE_QOS)
        self._tube_pub = self.create_lifecycle_publisher(JointTrajectory, "control_set", TUBE_QOS)
        self._marker_pub = self.create_lifecycle_publisher(MarkerArray, "~/tubes", MARKERS_QOS)
        self._diag_pub = self.create_lifecycle_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.shape_msg = shape_to_multiarray(cfg.ubar.shape)
        _finite_or_raise("control_set/shape", self.shape_msg.data)

        self._planner = threading.Thread(target=self._planner_loop, args=(self._wake, self._stop),
                                         name=f"{self.get_name()}_planner", daemon=True)
        self._planner.start()
        # The intruders subscription is created first: when both topics are ready in one wait, the
        # executor takes the tracks before the ego estimate that triggers the plan.
        self._intruder_sub = self.create_subscription(Odometry, "intruders", self._on_intruder, INTRUDERS_QOS)
        self._odom_sub = self.create_subscription(Odometry, "odom", self._on_odom, ODOM_QOS)
        self._watchdog = self.create_timer(cfg.plan_period, self._on_watchdog)
        self._jump = self.get_clock().create_jump_callback(BACKWARD_JUMP, post_callback=self._on_time_jump)
        self._configured = True
        s = cfg.settings.design
        self.get_logger().info(
            f"avoider configured ({cfg.source}): N = {s.steps} x dt = {s.dt} s, separation {s.separation} m, "
            f"odom_timeout {cfg.settings.odom_timeout} s, track_timeout {cfg.settings.track_timeout} s, "
            f"world frame {cfg.world_frame!r}, body frame {cfg.body_frame!r}"
            + ("" if self.managed else "; unmanaged: activating"))

    def _release(self) -> None:
        """Undo _configure: stop the planner, destroy the topics and the timer, drop the programs."""
        self._active = False
        planner = getattr(self, "_planner", None)
        if planner is not None:
            self._stop.set()
            self._wake.set()
            if planner.is_alive() and threading.current_thread() is not planner:
                planner.join(timeout=10.0)
            self._planner = None
        for name in ("_intruder_sub", "_odom_sub"):
            sub = getattr(self, name, None)
            if sub is not None:
                self.destroy_subscription(sub)
                setattr(self, name, None)
        for name in ("_shape_pub", "_tube_pub", "_marker_pub", "_diag_pub"):
            pub = getattr(self, name, None)
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
                setattr(self, name, None)
        if getattr(self, "_watchdog", None) is not None:
            self.destroy_timer(self._watchdog)
            self._watchdog = None
        if getattr(self, "_jump", None) is not None:
            self._jump.unregister()
            self._jump = None
        self.core = None
        self._configured = False
        self.config = self._given

    def _measure_model_error(self):
        """The model error of this configuration (core.validity); ModelInvalid beyond tolerance."""
        cfg = self.config
        s = cfg.settings.design
        t0 = time.perf_counter()
        error = measure_model_error(cfg.vehicle, *cfg.bound, s.dt, s.steps, cfg.validity, nodes=s.nodes)
        log = self.get_logger()
        if not error.within_tolerance:
            log.fatal(f"refusing to start: {error.describe()}")
            error.require()
        log.info(f"{error.describe()}, measured in {time.perf_counter() - t0:.2f} s"
                 + (f"; separation {s.separation:g} m -> {s.separation + error.value:g} m" if error.value > 0
                    and cfg.validity.inflate else ""))
        return error

    def _warm_up(self) -> None:
        """One throw-away design and tube check on made-up inputs, before any message is taken.

        The core builds the one-intruder program up front, but the intruder model's and the
        verifier's grid geometries are built (and cached) on first use, which takes longer than a
        deadline of 0.2 s: without this the first real update would overrun and fall back."""
        t0 = time.perf_counter()
        s = self.config.settings
        kappa2 = confidence_scale(s.confidence, 6) ** 2
        x, c = level_state(self.config.vehicle, self.model, np.zeros(10), np.diag([1e-4] * 3 + [1e-5] * 3 + [1e-8] * 4))
        ego = Ellipsoid(x, kappa2 * c)
        cov = np.diag([1e-4] * 3 + [1e-5] * 3)
        track = Track("warm_up", 0.0, [5.0, 0.0, 0.0], [-0.2, 0.0, 0.0], cov, self.config.track_model,
                      self.config.track_accel_sigma, self.config.track_beta)
        try:
            intruder = predict(track, 0.0, s.design.dt, s.design.steps, self.core.prediction)
            design = self.core.designer.design(ego, [intruder])
            self.core.check(design.controls, ego, [intruder])
        except Exception as exc:  # noqa: BLE001 - a warm-up failure is reported, not fatal
            self.get_logger().warning(f"warm-up design failed ({type(exc).__name__}: {exc}); the first update "
                                      "may overrun its deadline")
        self.get_logger().debug(f"warm-up took {time.perf_counter() - t0:.2f} s")

    # ------------------------------------------------------------------ parameters
    def _apply(self, cfg: AvoiderConfig) -> None:
        """A validated change of the run-time parameters (the read-only ones cannot change)."""
        # The start-up model error stays in the separation (the design parameters are read-only).
        self._given = cfg
        core = self.core
        if core is None:
            self.config = cfg          # unconfigured: the next configure starts from it
            self.get_logger().info("parameters updated")
            return
        cfg = replace(cfg, settings=replace(cfg.settings, design=core.settings.design),
                      statics=self.config.statics)
        self.config = cfg
        # One reference assignment of a frozen AvoiderSettings: the planner thread may be inside
        # core.plan, which reads `settings` once at its start, so that plan finishes on the old
        # snapshot and the change takes effect at the next plan (docs/math.md section 9).
        core.settings = cfg.settings
        for v, given in ((self._ego_validator, cfg.validator),
                         (self._track_validator, _without_attitude_bounds(cfg.validator))):
            for key, value in given.items():
                if key != "world_frame":
                    setattr(v, key, value)
        self.get_logger().info("parameters updated")

    # ------------------------------------------------------------------ time
    def now(self) -> float:
        """This node's clock (s): ROS time, i.e. /clock when use_sim_time is set."""
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------ inputs
    def _reject(self, topic: str, exc: Exception) -> None:
        reason = exc.reason if isinstance(exc, Rejected) else ("invalid" if isinstance(exc, InvalidInput)
                                                               else "internal_error")
        with self._lock:
            self.rejected[topic][reason] += 1
        detail = exc.detail if isinstance(exc, Rejected) else f"{type(exc).__name__}: {exc}"
        self.get_logger().warning(f"{topic}: rejected ({reason}): {detail}", throttle_duration_sec=2.0)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            if msg.child_frame_id != self.config.body_frame:
                raise Rejected("child_frame_id", f"ego odometry child_frame_id is {msg.child_frame_id!r}; expected "
                                                 f"the body frame {self.config.body_frame!r}")
            ego = odometry_to_ego(self._ego_validator.check(msg, self.now()))
        except Exception as exc:  # noqa: BLE001 - nothing may escape a callback
            self._reject("odom", exc)
            return
        if self.fleet_member is not None and not self.fleet_member.on_grid(ego.stamp):
            return
        with self._lock:
            if self._pending_ego is not None:
                self.stats["odometry_superseded"] += 1   # a newer estimate replaced one not yet planned on
            self._pending_ego = ego
            self._last_ego_stamp = ego.stamp
            self.stats["odometry_accepted"] += 1
        self.request_plan()

    def _on_intruder(self, msg: Odometry) -> None:
        cfg = self.config
        try:
            if msg.child_frame_id == cfg.body_frame:
                raise Rejected("child_frame_id", f"intruder child_frame_id is the ego's body frame {cfg.body_frame!r}")
            valid = self._track_validator.check(msg, self.now())
            model, accel_sigma, beta = cfg.track_class(valid.child_frame_id)
            track = odometry_to_track(valid, model=model, accel_sigma=accel_sigma, beta=beta)
        except Exception as exc:  # noqa: BLE001
            self._reject("intruders", exc)
            return
        with self._lock:
            if track.track_id in self._pending_tracks:
                self.stats["track_superseded"] += 1
            self._pending_tracks[track.track_id] = track
            self.stats["tracks_accepted"] += 1

    def _on_time_jump(self, jump) -> None:
        """The clock went back (a restarted simulation, a bag looping) or changed source: forget
        the per-source stamp order, or every new message would be refused as going backwards."""
        for v in (self._ego_validator, self._track_validator):
            v.reset()
        self.get_logger().warning("the clock jumped back or changed source: stamp order reset")

    def _on_watchdog(self) -> None:
        """Plan when odometry has stopped: before the first one (to say so in diagnostics) and once
        the newest is older than odom_timeout (the core then plans the fallback, ERROR). Between
        the two a re-plan would only repeat the last design (same start, same inputs), so none is
        made; a plan an odometry asked for within plan_period also makes this tick unnecessary."""
        if not self._active:
            return
        now = self.now()
        if now - self._last_request < 0.999 * self.config.plan_period:
            return
        ego = self._last_ego_stamp
        if ego is None or now - ego > self.config.settings.odom_timeout:
            self.request_plan(watchdog=True)

    def request_plan(self, watchdog: bool = False) -> None:
        self._last_request = self.now()
        if watchdog:
            with self._lock:
                self.stats["watchdog_plans"] += 1
        self._wake.set()

    # ------------------------------------------------------------------ planner thread
    def _planner_loop(self, wake: threading.Event, stop: threading.Event) -> None:
        # Its own events, not the node's attributes: a later configure makes new ones, and a
        # planner of an earlier configuration that is still finishing a design must not see them.
        while True:
            wake.wait()
            if stop.is_set():
                return
            wake.clear()
            try:
                with self._plan_lock:
                    if self._active:
                        self.plan_once()
            except Exception as exc:  # noqa: BLE001 - the planner must survive anything
                if stop.is_set():
                    return
                with self._lock:
                    self.stats["planner_faults"] += 1
                try:
                    self.get_logger().error(f"planner fault: {type(exc).__name__}: {exc}", throttle_duration_sec=2.0)
                    self._publish_fault(exc)
                except Exception:  # noqa: BLE001 - e.g. the context is shutting down
                    pass

    def plan_once(self) -> Plan:
        """Move the pending inputs into the core, plan at the current time, publish."""
        with self._lock:
            ego, self._pending_ego = self._pending_ego, None
            tracks, self._pending_tracks = self._pending_tracks, {}
        if ego is not None:
            self.core.update_ego(ego)
        for track in tracks.values():
            self.core.update_track(track)
        if self.fleet_member is not None:
            self.fleet_member.before_plan()
        now = self.now()
        plan = self.core.plan(now)
        if self.fleet_member is not None:
            self.fleet_member.after_plan(plan)
        self._publish(plan, now)
        # Set last: a harness waiting on it sees the plan's outputs already published.
        self.last_input_stamp = None if self.core.ego is None else self.core.ego.stamp
        return plan

    # ------------------------------------------------------------------ outputs
    def _publish(self, plan: Plan, now: float) -> None:
        published = False
        if plan.tube is not None:
            tube = plan.tube
            try:
                _finite_or_raise("tube centers", tube.centers)
                _finite_or_raise("tube alpha", tube.alpha)
                _finite_or_raise("tube start", [plan.start])
                frame = self.config.world_frame if self.level == "acceleration" else self.config.body_frame
                msg = tube_to_joint_trajectory(tube, plan.start, self.hover_thrust, frame, self.joints)
                for p in msg.points:
                    _finite_or_raise("control_set point", list(p.positions) + list(p.effort))
            except InvalidInput as exc:
                with self._lock:
                    self.stats["refused_non_finite"] += 1
                self.get_logger().error(f"not publishing the tube: {exc}")
            else:
                self._tube_pub.publish(msg)
                self.last_tube_msg = msg
                published = True
        with self._lock:
            self.stats["plans"] += 1
            self.stats["tubes_published"] += int(published)
        self.last_plan = plan
        self._publish_diagnostics(plan, now, published)
        if self.config.markers and self._marker_pub.get_subscription_count() > 0:
            try:
                self._marker_pub.publish(self._markers(plan))
            except InvalidInput as exc:
                self.get_logger().warning(f"not publishing markers: {exc}", throttle_duration_sec=5.0)

    def _status_text(self, plan: Plan, published: bool) -> str:
        if plan.tube is None:
            return "no output: waiting for valid ego odometry"
        if not published:
            return "no output: the tube had non-finite numbers"
        if plan.source == "fallback":
            return "fallback: hover-hold"
        if plan.source == "previous":
            return "previous tube, shifted"
        return "safe" if plan.check is not None and plan.check.safe else "unsafe"

    def diagnostic_values(self, plan: Plan, now: float, published: bool) -> dict:
        """The KeyValues of the /diagnostics status (an ordered dict, stable keys first)."""
        cfg = self.config
        design = plan.design
        with self._lock:
            rejected = {t: dict(c) for t, c in self.rejected.items()}
            stats = dict(self.stats)
            ego_stamp = self._last_ego_stamp
        margin = plan.verified_margin
        check = plan.check
        values = {
            "status": self._status_text(plan, published),
            "level": plan.level,
            "source": plan.source,
            "tube start s": plan.start if published else "",
            "solve time ms": 1e3 * design.solve_time if design is not None else "",
            "refine time ms": 1e3 * design.refine_time if design is not None else "",
            "refinement cut": "" if design is None else (design.cut or "no"),   # why, when the budget cut it
            "update time ms": 1e3 * plan.update_time,
            "verified margin m": margin if margin is not None and math.isfinite(margin) else "",
            "separation m": cfg.settings.design.separation,
            "input level": self.level,
            "model error m": self.model_error.value,
            "model error tolerance m": self.model_error.tolerance,
            "tube inside bound": (check.inside_bound if check is not None else ""),
            "tube containment": (check.containment if check is not None and math.isfinite(check.containment) else ""),
            "tracks used": len(plan.tracks_used),
            "tracks used ids": ", ".join(plan.tracks_used),
            "tracks dropped": len(plan.tracks_dropped),
        }
        for tid, reason in sorted(plan.tracks_dropped.items()):
            values[f"dropped {tid}"] = reason
        for it in plan.intruder_tubes:
            # the track's age now: the tube start's age plus how much older the track was than it
            values[f"track {it.track_id} age s"] = (now - plan.start) + it.offset
        # Exact stamps (a float key shows 6 digits, too few for ROS time since the epoch): which
        # odometry and which track messages this plan was made from, so a replay can feed the same.
        if published:
            values["tube start stamp"] = f"{plan.start:.9f}"
        ego = self.core.ego
        if ego is not None:
            values["odometry stamp"] = f"{ego.stamp:.9f}"      # the estimate planned on (superseded ones are not)
        tracks = self.core.tracks          # the planner thread's own: what this plan was made from
        for it in plan.intruder_tubes:
            # the track's own stamp: one newer than the ego estimate is predicted from the ego's
            # time (offset 0), so start - offset would not name it
            track = tracks.get(it.track_id)
            values[f"track {it.track_id} stamp"] = f"{(track.stamp if track else plan.start - it.offset):.9f}"
        for topic in ("odom", "intruders"):
            values[f"rejected {topic}"] = sum(rejected[topic].values())
            for reason, n in sorted(rejected[topic].items()):
                values[f"rejected {topic} {reason}"] = n
        # read the clock here: ego_stamp may be newer than the `now` the plan started with
        values["last odometry age s"] = (self.now() - ego_stamp) if ego_stamp is not None else ""
        values["odometry accepted"] = stats.get("odometry_accepted", 0)
        values["odometry superseded"] = stats.get("odometry_superseded", 0)
        values["tracks accepted"] = stats.get("tracks_accepted", 0)
        values["plans"] = stats.get("plans", 0)
        values["tubes published"] = stats.get("tubes_published", 0)
        values["planner faults"] = stats.get("planner_faults", 0)
        if self.fleet_member is not None:
            values.update(self.fleet_member.diagnostic_values(plan))
        return values

    def _publish_diagnostics(self, plan: Plan, now: float, published: bool) -> None:
        level = _LEVEL[plan.level] if published or plan.tube is None else DiagnosticStatus.ERROR
        status = diagnostic_status(f"{self.get_name()}: {TUBE_STATUS}", self.config.body_frame, level,
                                   plan.message, self.diagnostic_values(plan, now, published))
        self.last_alert_statuses = [self.alert_status(a) for a in plan.alerts]
        self._send_status(status, now, [*self.last_alert_statuses, self.input_publishers_status()])

    def input_publishers_status(self) -> DiagnosticStatus:
        """How many publishers each input topic has, and which nodes they are: WARN when a count
        differs from `expected_publishers.<topic>`. A second publisher on `intruders` may be a
        node faking tracks (or a second tracker nobody fused), on `odom` two estimators fighting;
        without DDS security the graph is the only place this shows."""
        values, problems = {}, []
        for topic, sub in (("odom", self._odom_sub), ("intruders", self._intruder_sub)):
            infos = self.get_publishers_info_by_topic(sub.topic_name)
            nodes = sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos)
            expected = self.config.expected_publishers.get(topic, -1)
            values[f"{topic} publishers"] = len(infos)
            values[f"{topic} expected publishers"] = expected if expected >= 0 else "not checked"
            values[f"{topic} publisher nodes"] = ", ".join(nodes)
            if expected >= 0 and len(infos) != expected:
                problems.append(f"{sub.topic_name} has {len(infos)} publisher(s), expected {expected}"
                                + (f" ({', '.join(nodes)})" if nodes else ""))
        if problems:
            level, message = DiagnosticStatus.WARN, "; ".join(problems)
        else:
            level, message = DiagnosticStatus.OK, "every input topic has the expected publishers"
        status = diagnostic_status(f"{self.get_name()}: {INPUTS_STATUS}", self.config.body_frame, level, message,
                                   values)
        self.last_input_status = status
        return status

    def alert_status(self, alert) -> DiagnosticStatus:
        """The /diagnostics status of one track's graded alert (core.alerts): OK for none and
        preventive, WARN for corrective, ERROR for warning; published in the same message as
        the tube status, after it."""
        values = {"alert level": alert.level, "computed level": alert.computed,
                  "time to loss of separation s": "" if alert.time_to_loss is None else alert.time_to_loss,
                  "level since s": alert.since, "track id": alert.track_id}
        # Named "alert: <track> (<node>)", not "<node>: ...", so whoever reads the node's one
        # tube status by its name's prefix keeps reading that one.
        return diagnostic_status(f"alert: {alert.track_id} ({self.get_name()})", self.config.body_frame,
                                 _ALERT_LEVEL[alert.level], alert.describe(), values)

    def _publish_fault(self, exc: Exception) -> None:
        status = diagnostic_status(f"{self.get_name()}: {TUBE_STATUS}", self.config.body_frame,
                                   DiagnosticStatus.ERROR, f"planner fault: {type(exc).__name__}: {exc}",
                                   {"status": "planner fault", "planner faults": self.stats["planner_faults"]})
        self._send_status(status, self.now())

    def _send_status(self, status: DiagnosticStatus, now: float, more=()) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status, *more]
        self.last_diagnostics = status
        self._diag_pub.publish(msg)

    def _markers(self, plan: Plan) -> MarkerArray:
        """x-y outlines of the ego's and every intruder's position set at t_k = k dt, k = 0..N,
        each at the height of its set's centre, from the exact EllipsoidSum outlines."""
        outlines = []
        samples = self.config.marker_samples
        if plan.ego_tube is not None:
            steps = plan.ego_tube.controls.steps
            ks = np.arange(steps + 1)
            sets = [("ego", plan.ego_tube.stacked_sets(0.0, ks, plan.ego_tube.model.C), _EGO_COLOR)]
            for it in plan.intruder_tubes:
                sets.append((f"intruder/{it.track_id}", it.stacked_sets(0.0, ks), _INTRUDER_COLOR))
            # The tubes are in the design frame; the markers in the world.
            rot = heading_rotation(plan.yaw)
            for ns, (c, q, w), rgb in sets:
                for k in ks:
                    world = EllipsoidSum(rot @ c[k], rot @ q[k] @ rot.T, w[k])
                    xy = world.project(np.eye(3)[:2]).outline_2d(samples)
                    pts = np.column_stack([xy, np.full(len(xy), world.center[2])])
                    fade = 1.0 - 0.7 * k / max(steps, 1)
                    outlines.append((ns, int(k), pts, (*rgb, fade)))
        statics = self.core.statics
        if statics:
            # The geofence's cross-section at the ego's height and the obstacles, world frame.
            around = self.core.ego.state[:3] if self.core.ego is not None else np.zeros(3)
            for i, (name, pts) in enumerate(statics.outlines_xy(around, samples=samples)):
                outlines.append((f"static/{name}", i, pts, (*_STATIC_COLOR, 1.0)))
        return outline_markers(outlines, self.config.world_frame, plan.start)

    # ------------------------------------------------------------------ teardown
    def destroy_node(self):
        self._release()
        return super().destroy_node()


def _without_attitude_bounds(validator: dict) -> dict:
    return {**validator, "max_sigma_angle": None, "max_sigma_rate": None}


def main(args=None):
    run_node(AvoiderNode, "avoider", args)


if __name__ == "__main__":
    main()
