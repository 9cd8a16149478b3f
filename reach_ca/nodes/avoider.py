"""The `avoider` node: ego odometry and intruder tracks in, a checked control-set tube out.

A thin layer over reach_ca.core.online.receding.RecedingHorizonAvoider (docs/math.md section 9):
the numerics, the timeouts, the fallback, the reuse of the previous tube and the independent tube
check live there. This node keeps the lifecycle, the input callbacks (validated at the boundary,
interface.validation; converted, interface.convert), the hand-off to its planner thread and the
publishing of what the core planned. Its pieces: nodes.avoider_startup (model error, warm-up,
input validators), nodes.avoider_outputs (the checked control_set), nodes.avoider_commands (the
commands flown), nodes.avoider_diagnostics, nodes.markers, nodes.fleet_member (commitments).

Topics (relative names, so a namespace per vehicle works):
  sub  odom               nav_msgs/Odometry   ego estimate (pose in world_frame, twist in body_frame)
  sub  intruders          nav_msgs/Odometry   one message per track, child_frame_id = track id
  sub  cmd                the level's command (the mpc's): the inputs flown, for the wind estimate
  pub  control_set        trajectory_msgs/JointTrajectory   the tube, header.stamp = start of step 0
  pub  control_set/shape  std_msgs/Float64MultiArray        Mbar (3x3 row-major), once, latched
  pub  control_set/feedback  std_msgs/Float64MultiArray     the ancillary feedback a tube assumes (docs/ros.md)
  pub  ~/tubes            visualization_msgs/MarkerArray    outlines of the tubes and static constraints
  pub  /diagnostics       diagnostic_msgs/DiagnosticArray   the tube status, one per track (its graded
                                                            alert), the input publishers' status
A fleet member (scenario FLEET_FILE#VEHICLE_ID, `cooperate`) also publishes `commitment` and
subscribes to `peers/commitments` (std_msgs/Float64MultiArray, interface.commitment_msg).

Lifecycle (docs/ros.md, "Lifecycle"): configure measures the model error (within
`model_error_tolerance` added to the separation, beyond it the node refuses to start, exit 2) and
builds the programs; activate starts planning and publishing; deactivate publishes the declared
fallback once and stops; cleanup and shutdown release everything. With `managed` false (the
default) the node drives itself to active at construction, so it runs as a plain node.

Threading: a design takes tens of milliseconds. It runs in a planner thread of this node, so the
executor takes messages meanwhile (an ego estimate arriving during a design replaces the waiting
one, dropped and counted); it starts from the newest estimate and tracks and blocks no callback.

Bad, late or missing input (docs/faults.md): a rejected message is counted by reason, logged
(throttled), never raised out of a callback; the last good state is kept until stale; nothing is
published before the first valid ego odometry; with none for odom_timeout the core plans its
fallback (hover-hold, ERROR) on the plan_period watchdog; only finite tubes are published.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.validity import inflated
from reach_ca.core.online.receding import Plan, RecedingHorizonAvoider
from reach_ca.interface.contract import (BACKWARD_JUMP, DIAGNOSTICS_QOS, INTRUDERS_QOS, LEVEL_JOINTS, MARKERS_QOS,
                                         ODOM_QOS, SHAPE_QOS, TUBE_QOS)
from reach_ca.interface.convert import odometry_to_ego, odometry_to_track, shape_to_multiarray
from reach_ca.interface.params import AVOIDER, AvoiderConfig, avoider_config, declare_with_scenario, install_validation
from reach_ca.interface.validation import Rejected
from reach_ca.nodes.avoider_commands import CommandsFlown
from reach_ca.nodes.avoider_diagnostics import INPUTS_STATUS, TUBE_STATUS, AvoiderDiagnostics
from reach_ca.nodes.avoider_outputs import finite_or_raise, tube_message
from reach_ca.nodes.avoider_startup import input_validators, model_error, update_validators, warm_up
from reach_ca.nodes.fleet_member import FleetMember
from reach_ca.nodes.markers import tube_markers
from reach_ca.nodes.spin import run_node

__all__ = ["AvoiderNode", "main", "TUBE_STATUS", "INPUTS_STATUS"]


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
        self.model_error = model_error(cfg, self.get_logger())
        settings = replace(cfg.settings, design=inflated(cfg.settings.design, self.model_error, cfg.validity))
        self.config = cfg = replace(cfg, settings=settings)
        # Builds the grid geometry and the one-intruder program before any message is taken. A
        # cooperating fleet member (scenario FLEET_FILE#ID) plans with its CooperativeAvoider.
        self.fleet_member = FleetMember.attach(self)
        self.core = (self.fleet_member.core if self.fleet_member is not None else
                     RecedingHorizonAvoider.for_vehicle(cfg.vehicle, *cfg.bound, cfg.settings, cfg.trim_velocity,
                                                        statics=cfg.statics))
        self.diagnostics = AvoiderDiagnostics(self)
        self.model = self.core.model
        warm_up(self.core, cfg, self.get_logger(), goal=self.fleet_member is None)
        self._ego_validator, self._track_validator = input_validators(cfg.validator)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending_ego = None
        self._pending_tracks: dict = {}
        self.rejected = {"odom": Counter(), "intruders": Counter(), "cmd": Counter()}
        self.stats = Counter()                 # odometry_accepted, odometry_superseded, plans, ...
        self.last_plan: Plan | None = None
        self.last_tube_msg: JointTrajectory | None = None
        self.last_diagnostics: DiagnosticStatus | None = None
        self.last_alert_statuses: list = []        # one DiagnosticStatus per track (graded alerts)
        self.last_input_stamp: float | None = None   # the ego stamp the last plan started from
        self._last_ego_stamp: float | None = None
        self._last_request = -math.inf
        self._create_topics(cfg)
        self._configured = True
        s = cfg.settings.design
        self.get_logger().info(
            f"avoider configured ({cfg.source}): N = {s.steps} x dt = {s.dt} s, separation {s.separation} m, "
            f"odom_timeout {cfg.settings.odom_timeout} s, track_timeout {cfg.settings.track_timeout} s, "
            f"world frame {cfg.world_frame!r}, body frame {cfg.body_frame!r}"
            + ("" if self.managed else "; unmanaged: activating"))

    def _create_topics(self, cfg: AvoiderConfig) -> None:
        """The publishers, the planner thread, then the subscriptions, the watchdog and the
        clock-jump callback: from here on messages are taken."""
        self._shape_pub = self.create_lifecycle_publisher(Float64MultiArray, "control_set/shape", SHAPE_QOS)
        self._tube_pub = self.create_lifecycle_publisher(JointTrajectory, "control_set", TUBE_QOS)
        self._feedback_pub = self.create_lifecycle_publisher(Float64MultiArray, "control_set/feedback", TUBE_QOS)
        self._marker_pub = self.create_lifecycle_publisher(MarkerArray, "~/tubes", MARKERS_QOS)
        self._diag_pub = self.create_lifecycle_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.shape_msg = shape_to_multiarray(cfg.ubar.shape)
        finite_or_raise("control_set/shape", self.shape_msg.data)

        self._planner = threading.Thread(target=self._planner_loop, args=(self._wake, self._stop),
                                         name=f"{self.get_name()}_planner", daemon=True)
        self._planner.start()
        # The commands and intruders subscriptions are created first: when the topics are ready in
        # one wait, the executor takes them before the ego estimate that triggers the plan.
        self.commands_flown = CommandsFlown(self)      # also sets self._cmd_sub
        self._intruder_sub = self.create_subscription(Odometry, "intruders", self._on_intruder, INTRUDERS_QOS)
        self._odom_sub = self.create_subscription(Odometry, "odom", self._on_odom, ODOM_QOS)
        self._watchdog = self.create_timer(cfg.plan_period, self._on_watchdog)
        self._jump = self.get_clock().create_jump_callback(BACKWARD_JUMP, post_callback=self._on_time_jump)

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
        for name in ("_cmd_sub", "_intruder_sub", "_odom_sub"):
            sub = getattr(self, name, None)
            if sub is not None:
                self.destroy_subscription(sub)
                setattr(self, name, None)
        for name in ("_shape_pub", "_tube_pub", "_feedback_pub", "_marker_pub", "_diag_pub"):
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
        update_validators(self._ego_validator, self._track_validator, cfg.validator)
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
        self.commands_flown.feed(self.core)     # the inputs flown up to now, before the estimate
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
            frame = self.config.world_frame if self.level == "acceleration" else self.config.body_frame
            try:
                msg = tube_message(plan, frame, self.hover_thrust, self.joints, self._feedback_pub)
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

    def _publish_diagnostics(self, plan: Plan, now: float, published: bool) -> None:
        status = self.diagnostics.tube_status(plan, now, published)
        self.last_alert_statuses = [self.diagnostics.alert_status(a) for a in plan.alerts]
        self.last_input_status = self.diagnostics.input_publishers_status()
        self._send_status(status, [*self.last_alert_statuses, self.last_input_status])

    def _publish_fault(self, exc: Exception) -> None:
        self._send_status(self.diagnostics.fault_status(exc, self.stats["planner_faults"]))

    def _send_status(self, status: DiagnosticStatus, more=()) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status, *more]
        self.last_diagnostics = status
        self._diag_pub.publish(msg)

    def _markers(self, plan: Plan) -> MarkerArray:
        ego = self.core.ego
        return tube_markers(plan, self.core.statics, None if ego is None else ego.state, self.config.world_frame,
                            self.config.marker_samples)

    # ------------------------------------------------------------------ teardown
    def destroy_node(self):
        self._release()
        return super().destroy_node()


def main(args=None):
    run_node(AvoiderNode, "avoider", args)


if __name__ == "__main__":
    main()
