"""The `mpc` node: the downstream controller (the paper's step 2), flying to a goal inside U_k.

A thin layer over reach_ca.core.online.mpc.ControlSetMPC: on a timer at `rate` (and at once when a new
tube arrives) it picks the input u, inside the exact ellipsoid U_k of the newest published tube
(not only its box), that best steers the ego toward `goal`, and sends it as `cmd`, held until the
next command: the timer's next tick, or the tube's next step boundary when that comes first (a
command is made there too), so a held input never runs into a step it was not chosen for.

  sub  odom               nav_msgs/Odometry                 ego estimate
  sub  control_set        trajectory_msgs/JointTrajectory   the tube (decoded with Mbar)
  sub  control_set/shape  std_msgs/Float64MultiArray        Mbar (latched)
  sub  control_set/feedback  std_msgs/Float64MultiArray     the ancillary feedback a marked tube assumes
  pub  cmd                at the vehicle's input level (interface.COMMAND_TYPES): torque: geometry_msgs/
                          WrenchStamped (force.z thrust N, torque x, y N m, body); attitude:
                          sensor_msgs/JointState (thrust N, roll, pitch, yaw rad); acceleration:
                          geometry_msgs/AccelStamped (accel.linear m/s^2, world frame)
  pub  /diagnostics       diagnostic_msgs/DiagnosticArray   what it flies and why (1 Hz and on change)

Flying a tube, it predicts with its own estimate of the steady disturbance (core.online.wind, from
`odom` and the commands it sends; `estimate_wind`), a known acceleration in its model, as the core
loop's MPC does with the plan's: it then tracks without the offset a wind leaves.

Without a usable tube (none yet, no Mbar yet, or the newest has run out) it holds hover
(thrust m g, zero torque) and says so (log and diagnostics, WARN). With no valid odometry for
odom_timeout it holds hover too (ERROR). `require_tube: false` flies inside the plain bound Ubar
instead, i.e. without avoidance: the nominal encounter the tests compare against.

A tube marked as assuming the ancillary feedback (interface.feedback_msg) is flown only with it:
the node waits for the matching control_set/feedback, integrates the tube's nominal z from its
start with the set inputs it flies and commands v + K (x_hat - z) (core.online.ancillary), the
correction inside the tightening or scaled back to it and declared (source 'feedback_clipped').
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.dynamics.levels import frame_yaw, heading_rotation, level_model, level_state
from reach_ca.core.dynamics.models import LinearModel
from reach_ca.core.online.ancillary import FeedbackTracker
from reach_ca.core.online.mpc import ControlSetMPC, MPCCommand
from reach_ca.interface.feedback_msg import multiarray_to_feedback, unmark_feedback
from reach_ca.core.online.wind import WindEstimator
from reach_ca.nodes.spin import run_node
from reach_ca.interface.convert import (
    command_to_msg,
    diagnostic_status,
    joint_trajectory_to_tube,
    multiarray_to_shape,
    odometry_to_ego,
)
from reach_ca.interface.contract import (
    BACKWARD_JUMP,
    CMD_OUT_QOS,
    COMMAND_TYPES,
    DIAGNOSTICS_QOS,
    LEVEL_JOINTS,
    ODOM_QOS,
    SHAPE_QOS,
    TUBE_QOS,
)
from reach_ca.interface.validation import OdometryValidator, Rejected
from reach_ca.interface.params import MPC, MpcConfig, declare_with_scenario, install_validation, mpc_config

__all__ = ["MpcNode", "main"]

_LEVEL = {"tracking": DiagnosticStatus.OK, "bound": DiagnosticStatus.OK, "nominal": DiagnosticStatus.WARN,
          "hover": DiagnosticStatus.WARN, "no_odometry": DiagnosticStatus.ERROR}


class MpcNode(Node):
    """See the module docstring. kwargs go to rclpy.node.Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = "mpc", **kwargs):
        super().__init__(node_name, **kwargs)
        values, scenario = declare_with_scenario(self, MPC)
        self.config: MpcConfig = mpc_config(values, scenario)
        cfg = self.config
        self.level = cfg.vehicle.input_level
        self.joints = LEVEL_JOINTS[self.level]
        self.model = level_model(cfg.vehicle)
        self.hover_thrust = cfg.vehicle.hover_thrust
        self.controller = ControlSetMPC(self.model, cfg.ubar, cfg.dt, cfg.settings)
        self._validator = OdometryValidator(**cfg.validator)
        self.wind = WindEstimator(cfg.vehicle)    # from odom and the commands this node sends
        self.estimate = None                  # EgoEstimate of the newest valid odometry
        self.shape: np.ndarray | None = None  # Mbar as received
        self.tube: ControlTube | None = None  # the newest decoded tube
        self.tube_start: float | None = None
        self._undecoded: JointTrajectory | None = None
        self._feedbacks: dict = {}            # tube stamp -> AncillaryFeedback (the newest few)
        self.tracker: FeedbackTracker | None = None
        self._v = np.zeros(3)                 # the set input flown since the last command
        self.last_command: MPCCommand | None = None
        self.last_cmd_stamp: float | None = None
        self.status = "hover"
        self.rejected = Counter()
        self.stats = Counter()
        self._last_diag_time = -math.inf
        self._last_diag_status = None

        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.create_subscription(Float64MultiArray, "control_set/shape", self._on_shape, SHAPE_QOS)
        self.create_subscription(JointTrajectory, "control_set", self._on_tube, TUBE_QOS)
        self.create_subscription(Float64MultiArray, "control_set/feedback", self._on_feedback, TUBE_QOS)
        self.create_subscription(Odometry, "odom", self._on_odom, ODOM_QOS)
        # Created last: a `cmd` publisher in the graph means this node is ready to command.
        self._cmd_pub = self.create_publisher(COMMAND_TYPES[self.level], "cmd", CMD_OUT_QOS)
        self._timer = self.create_timer(cfg.period, self._on_timer) if cfg.use_timer else None
        self._boundary_timer = None            # one-shot: a command at the tube's next step boundary
        self._jump = self.get_clock().create_jump_callback(BACKWARD_JUMP, post_callback=self._on_time_jump)
        install_validation(self, MPC, lambda v: mpc_config(v, scenario), self._apply)
        self.get_logger().info(
            f"mpc ready: goal {cfg.goal.tolist()} m, {1 / cfg.period:g} Hz, horizon {cfg.settings.horizon} x "
            f"{cfg.dt} s, require_tube {cfg.require_tube}")

    def _apply(self, cfg: MpcConfig) -> None:
        self.config = cfg
        for key in ("max_future", "max_sigma_pos", "max_sigma_vel", "quat_tolerance"):
            setattr(self._validator, key, cfg.validator[key])

    def _on_time_jump(self, jump) -> None:
        """The clock went back or changed source: forget the stamp order (see AvoiderNode)."""
        self._validator.reset()

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------ inputs
    def _count(self, what: str, exc: Exception) -> None:
        reason = exc.reason if isinstance(exc, Rejected) else type(exc).__name__
        self.rejected[f"{what} {reason}"] += 1
        self.get_logger().warning(f"{what} rejected ({reason}): {exc}", throttle_duration_sec=2.0)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            if msg.child_frame_id != self.config.body_frame:
                raise Rejected("child_frame_id", f"ego odometry child_frame_id is {msg.child_frame_id!r}; expected "
                                                 f"{self.config.body_frame!r}")
            self.estimate = odometry_to_ego(self._validator.check(msg, self.now()))
            self.stats["odometry"] += 1
            self.wind.update(self.estimate)
        except Exception as exc:  # noqa: BLE001 - nothing may escape a callback
            self._count("odom", exc)

    def _on_shape(self, msg: Float64MultiArray) -> None:
        try:
            shape = multiarray_to_shape(msg)
            mine = self.config.ubar.shape
            if not np.allclose(shape, mine, rtol=1e-9, atol=1e-12 * np.abs(mine).max()):
                raise Rejected("shape_invalid", f"Mbar {shape.tolist()} differs from this node's control bound "
                                                f"{mine.tolist()}: the avoider and the mpc are configured for "
                                                "different vehicles")
        except Exception as exc:  # noqa: BLE001
            self._count("control_set/shape", exc)
            return
        self.shape = shape
        if self._undecoded is not None:
            msg, self._undecoded = self._undecoded, None
            self._on_tube(msg)

    def _on_feedback(self, msg: Float64MultiArray) -> None:
        try:
            stamp, fb = multiarray_to_feedback(msg)
        except Exception as exc:  # noqa: BLE001
            self._count("control_set/feedback", exc)
            return
        self._feedbacks = {k: v for k, v in self._feedbacks.items() if k > stamp - 5.0}
        self._feedbacks[round(stamp, 6)] = fb
        if self._undecoded is not None and self.shape is not None:
            msg, self._undecoded = self._undecoded, None
            self._on_tube(msg)

    def _on_tube(self, msg: JointTrajectory) -> None:
        if self.shape is None:
            self._undecoded = msg       # decoded as soon as Mbar arrives
            return
        try:
            plain, marked = unmark_feedback(msg)
            start, tube = joint_trajectory_to_tube(plain, self.shape, self.hover_thrust, joints=self.joints)
        except Exception as exc:  # noqa: BLE001
            self._count("control_set", exc)
            return
        fb = self._feedbacks.get(round(start, 6)) if marked else None
        if marked and fb is None:
            self._undecoded = msg       # flown only with its feedback: decoded when that arrives
            return
        if fb is None:
            self.tracker = None
        elif self.tracker is None or self.tracker.feedback.start != fb.start:
            self.tracker = FeedbackTracker(fb)
        if abs(tube.dt - self.controller.dt) > 1e-9:
            self.get_logger().info(f"tube dt {tube.dt} s differs from {self.controller.dt} s: rebuilding the MPC")
            self.controller = ControlSetMPC(self.model, self.config.ubar, tube.dt, self.config.settings)
        self.tube, self.tube_start = tube, start
        self.stats["tubes"] += 1
        if self.config.command_on_tube and self.config.use_timer:
            self._on_timer()

    # ------------------------------------------------------------------ commanding
    def _on_timer(self) -> None:
        try:
            self.step()
        except Exception as exc:  # noqa: BLE001 - nothing may escape a callback; the sim holds the last cmd
            self.stats["faults"] += 1
            self.get_logger().error(f"command fault: {type(exc).__name__}: {exc}", throttle_duration_sec=2.0)

    def step(self) -> MPCCommand:
        """Compute and publish one command for now (s); returns it. Under simulated time before the
        first /clock (now 0) it publishes nothing and returns a hover command saying so."""
        cfg = self.config
        now = self.now()
        est = self.estimate
        if now <= 0.0:
            # Simulated time before the first /clock: a command stamped zero is a message with no
            # time, refused by every reader (the avoider's wind estimate among them); send none.
            self.stats["before clock"] += 1
            self.get_logger().warning("no /clock yet (use_sim_time): no command sent", throttle_duration_sec=5.0)
            return MPCCommand(np.zeros(3), None, "hover", "no /clock yet (use_sim_time): no command sent")
        if est is None or now - est.stamp > cfg.odom_timeout:
            age = "none yet" if est is None else f"{now - est.stamp:.2f} s old"
            cmd = MPCCommand(np.zeros(3), None, "no_odometry",
                             f"no valid ego odometry ({age}, odom_timeout {cfg.odom_timeout} s): holding hover")
        elif not cfg.require_tube:
            bound = ControlTube.constant(cfg.ubar, self.controller.dt, cfg.steps)
            cmd = self._solve(est, bound, now, now)
            cmd = MPCCommand(cmd.u, cmd.set_index, "bound" if cmd.status == "tracking" else cmd.status,
                             "require_tube is false: flying inside the plain bound Ubar (no avoidance)",
                             cmd.solve_time, cmd.source, cmd.reason)
        elif self.tube is None:
            why = "no control-set tube received yet" if self.shape is not None or self._undecoded is None \
                else "a tube arrived but no control_set/shape (Mbar) yet"
            cmd = MPCCommand(np.zeros(3), None, "hover", f"{why}: holding hover thrust, level")
        elif now > self.tube_start + self.tube.horizon:
            cmd = MPCCommand(np.zeros(3), None, "hover",
                             f"the newest tube ended {now - self.tube_start - self.tube.horizon:.2f} s ago: holding hover")
        else:
            cmd = self._with_feedback(self._solve(est, self.tube, self.tube_start, now), est, now)
        if not np.all(np.isfinite(cmd.u)):
            cmd = MPCCommand(np.zeros(3), None, "hover", "the MPC returned non-finite numbers: holding hover")
        frame = cfg.world_frame if self.level == "acceleration" else cfg.body_frame
        yaw = 0.0 if est is None else est.yaw
        self._cmd_pub.publish(command_to_msg(self.level, cmd.u, self.hover_thrust, now, frame, yaw))
        self._record_flown(now, cmd.u)
        self.last_command, self.last_cmd_stamp = cmd, now
        self.stats["commands"] += 1
        if cmd.status != self.status and cmd.status in ("tracking", "bound"):
            self.get_logger().info(cmd.message)
        elif cmd.status != self.status:
            self.get_logger().warning(cmd.message)
        elif cmd.status in ("hover", "no_odometry"):
            self.get_logger().warning(cmd.message, throttle_duration_sec=5.0)
        self.status = cmd.status
        self._diagnostics(cmd, now)
        return cmd

    def _with_feedback(self, cmd: MPCCommand, est, now: float) -> MPCCommand:
        """cmd (the set input v) plus the tube's ancillary feedback K (x_hat - z), when it has one."""
        if self.tracker is None or cmd.set_index is None:
            self._v = cmd.u
            return cmd
        f = self.tracker.feedback
        self.tracker.advance(now, self._v)
        self._v = cmd.u
        model = LinearModel(f.A, f.B, f.state_names)
        yaw = est.yaw if self.level == "acceleration" else f.yaw
        x, _ = level_state(self.config.vehicle, model, est.state, est.covariance, yaw)
        return self.tracker.apply(cmd, x, now)

    def _record_flown(self, now: float, u) -> None:
        """The command sent, for the wind estimate; a clock that went back restarts the estimator."""
        try:
            self.wind.record_command(now, u)
        except InvalidInput:
            self.wind = WindEstimator(self.config.vehicle)
            self.wind.record_command(now, u)

    def _solve(self, est, tube: ControlTube, start: float, now: float) -> MPCCommand:
        """The command from the estimate `est`, in the level's frame (heading frame at its yaw),
        with the wind estimate's disturbance once converged when it flies a tube (estimate_wind)."""
        try:
            vehicle = self.config.vehicle
            x0, _ = level_state(vehicle, self.model, est.state, est.covariance, est.yaw)
            rot = heading_rotation(frame_yaw(vehicle, est.yaw)).T
            goal = rot @ self.config.goal
            hold = self._hold(tube, start, now)
            w = self.wind.estimate
            use = w.converged and self.config.estimate_wind and self.config.require_tube
            extra = {"disturbance": rot @ w.disturbance} if use else {}
            return self.controller.command(x0, goal, tube, start, now, hold, **extra)
        except Exception as exc:  # noqa: BLE001 - the controller's fallback is inside the sets
            self.stats["mpc_faults"] += 1
            ks = (tube.index_at(now - start), tube.index_at(now + self.config.period - start - 1e-9))
            return self.controller.fallback(tube, ks, f"MPC fault ({type(exc).__name__}: {exc})")

    def _hold(self, tube: ControlTube, start: float, now: float) -> float:
        """How long (s) the command of `now` is flown: until the next command, which is the timer's
        next tick or, when the tube's next step boundary comes first, a command at that boundary
        (scheduled here). So a held input never runs into a step whose set it was not chosen for,
        as the core loop's pilot (core.sim.closed_loop.Pilot): a command made off the timer's
        grid (on a tube's arrival, or on a tick that came late) would otherwise be held across a
        boundary, and where U_k and U_k+1 do not meet no input lies in both."""
        period = self.config.period
        if self._timer is None:
            return period
        to_tick = self._timer.time_until_next_call()
        to_tick = period if to_tick is None else min(max(to_tick * 1e-9, 0.0), period)
        k = tube.index_at(now - start)
        to_boundary = start + (k + 1) * tube.dt - now
        if now < start or k >= tube.steps - 1 or to_boundary <= 1e-6 or to_boundary >= to_tick - 1e-6:
            return max(to_tick, 1e-6)
        if self._boundary_timer is not None:
            self.destroy_timer(self._boundary_timer)
        self._boundary_timer = self.create_timer(to_boundary, self._on_boundary)
        return to_boundary

    def _on_boundary(self) -> None:
        """The one-shot command at a step boundary (see _hold)."""
        if self._boundary_timer is not None:
            self.destroy_timer(self._boundary_timer)
            self._boundary_timer = None
        self._on_timer()

    def _diagnostics(self, cmd: MPCCommand, now: float) -> None:
        if (cmd.status, cmd.source) == self._last_diag_status and now - self._last_diag_time < 1.0:
            return
        self._last_diag_status, self._last_diag_time = (cmd.status, cmd.source), now
        values = {
            "status": cmd.status,
            "source": cmd.source,                 # core.online.mpc.COMMAND_SOURCES
            "ancillary feedback": self.tracker is not None,
            "source reason": cmd.reason,
            "set index": "" if cmd.set_index is None else cmd.set_index,
            "solve time ms": 1e3 * cmd.solve_time,
            "tube start s": "" if self.tube_start is None else self.tube_start,
            "tube age s": "" if self.tube_start is None else now - self.tube_start,
            "odometry age s": "" if self.estimate is None else now - self.estimate.stamp,
            "goal distance m": "" if self.estimate is None else
            float(np.linalg.norm(self.estimate.state[:3] - self.config.goal)),
            "tubes received": self.stats["tubes"],
            "commands": self.stats["commands"],
            "wind estimator status": self.wind.estimate.status,
            "disturbance estimate m/s^2": [float(x) for x in self.wind.estimate.disturbance],
        }
        for k, n in sorted(self.rejected.items()):
            values[f"rejected {k}"] = n
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [diagnostic_status(f"{self.get_name()}: command", self.config.body_frame,
                                        _LEVEL.get(cmd.status, DiagnosticStatus.WARN), cmd.message, values)]
        self._diag_pub.publish(msg)


def main(args=None):
    run_node(MpcNode, "mpc", args)


if __name__ == "__main__":
    main()
