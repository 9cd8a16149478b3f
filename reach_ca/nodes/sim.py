"""The `sim` node: the world of a scenario file, flown on the nonlinear model.

A thin layer over reach_ca.core.sim.world.World: it integrates the ego's nonlinear quadrotor (Eq. 8)
and moves the intruders at `physics_rate`, applies the last `cmd` (hover until one arrives),
and publishes what an estimator and a tracker would: the ego's odometry and one odometry per
intruder at the scenario's rate, with the scenario's noise and the covariance that matches it
exactly (the "honest" covariance: diag(sigma^2) of the noise actually added).

Topics:
  pub  odom              nav_msgs/Odometry           ego estimate (frame world_frame, child body_frame)
  pub  intruders         nav_msgs/Odometry           one per intruder, child_frame_id = its id
  pub  truth/ego         nav_msgs/Odometry           the true ego state (zero covariance), truth_rate
  pub  truth/intruders   nav_msgs/Odometry           the true intruder states, truth_rate
  pub  /clock            rosgraph_msgs/Clock         the simulated time (publish_clock)
  sub  cmd               the vehicle's input level (interface.COMMAND_TYPES): WrenchStamped (torque),
                         JointState thrust/roll/pitch/yaw (attitude), AccelStamped (acceleration),
                         flown through the simulated flight controller (core.airframe)

Time. Stamps are the simulated time of the state: start_time + t with publish_clock or
use_sim_time (the receivers run on /clock), else the wall time of the first step + t, with the
world paced at real time so the stamps stay on the receivers' clocks. `real_time_factor` paces
the world against the wall clock (it needs publish_clock unless 1). With `use_timer: false` the
world advances only when `advance(dt)` is called (the in-process test harness does that).
`paused: true` holds the world (nothing but /clock is published); the harness unpauses it
when every node is up.

With `fleet_file` set, the `sim` executable runs reach_ca.nodes.fleet_sim.FleetSimNode instead:
every vehicle of the fleet in its namespace, and the link between them.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.quadrotor import rotation_from_euler_zyx, rotation_to_quat
from reach_ca.core.sim.world import World
from reach_ca.nodes.spin import run_node
from reach_ca.interface.contract import (
    CLOCK_QOS,
    CMD_IN_QOS,
    COMMAND_TYPES,
    INTRUDERS_PUB_QOS,
    ODOM_PUB_QOS,
    TRUTH_QOS,
)
from reach_ca.interface.convert import ego_to_odometry, msg_to_command, track_to_odometry
from reach_ca.interface.stamps import seconds_to_stamp, stamp_to_seconds
from reach_ca.interface.validation import rotate_linear_block
from reach_ca.interface.params import SIM, SimConfig, declare, default_scenario_path, install_validation, resolve_scenario, sim_config

__all__ = ["SimNode", "main"]

_MAX_CATCHUP_S = 0.1     # at most this much simulated time per timer tick; beyond, the sim falls behind



def ego_odometry(world, rng, stamp: float, world_frame: str, body_frame: str) -> Odometry:
    """A vehicle's estimate as odometry: the world's noisy hover coordinates plus yaw and yaw
    rate, with the covariance of exactly the noise added (pose over x, y, z, roll, pitch, yaw;
    twist in the body frame)."""
    noise = world.noise
    x = world.ego_estimate(rng).state
    yaw = world.yaw() + rng.normal() * noise.attitude
    r = float(world.ego[17]) + rng.normal() * noise.rate
    rot = rotation_from_euler_zyx(x[6], x[7], yaw)
    pose_cov = np.diag([noise.position**2] * 3 + [noise.attitude**2] * 3)
    twist_world = np.diag([noise.velocity**2] * 3 + [noise.rate**2] * 3)
    return ego_to_odometry(stamp, x[0:3], x[3:6], rotation_to_quat(rot), (x[8], x[9], r), pose_cov,
                           rotate_linear_block(twist_world, rot.T), world_frame, body_frame)

class SimNode(Node):
    """See the module docstring. kwargs go to rclpy.node.Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = "sim", **kwargs):
        super().__init__(node_name, **kwargs)
        values = declare(self, SIM)
        path = values["scenario"] or default_scenario_path()
        self.scenario = resolve_scenario(path)
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self.config: SimConfig = sim_config(values, self.scenario, self._use_sim_time)
        cfg = self.config
        self.world = World(self.scenario)
        self.rng = np.random.default_rng(cfg.seed)
        self.vehicle = self.scenario.vehicle
        self.hover_thrust = self.vehicle.hover_thrust
        self.u = np.zeros(3)                  # the level's inputs held: hover (torque, attitude), zero accel
        self.steps = 0                        # physics steps taken
        self.last_cmd_stamp: float | None = None
        self.stats = Counter()
        self.rejected = Counter()
        self.last_measurement_stamp: float | None = None
        self._epoch: float | None = cfg.start_time if (cfg.publish_clock or self._use_sim_time) else None
        self._published_initial = False

        self._odom_pub = self.create_publisher(Odometry, "odom", ODOM_PUB_QOS)
        self._intruders_pub = self.create_publisher(Odometry, "intruders", INTRUDERS_PUB_QOS)
        self._truth_ego_pub = self.create_publisher(Odometry, "truth/ego", TRUTH_QOS)
        self._truth_intruders_pub = self.create_publisher(Odometry, "truth/intruders", TRUTH_QOS)
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS) if cfg.publish_clock else None
        self.level = self.vehicle.input_level
        self.create_subscription(COMMAND_TYPES[self.level], "cmd", self._on_cmd, CMD_IN_QOS)

        # The pacing timer runs on the steady clock: the sim is the time source, it must not wait
        # on its own /clock.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._anchor: tuple[float, float] | None = None     # (wall s, world t) the pacing counts from
        self._timer = None
        if cfg.use_timer:
            self._timer = self.create_timer(cfg.physics_dt, self._on_tick, clock=self._steady)
        install_validation(self, SIM, lambda v: sim_config(v, self.scenario, self._use_sim_time), self._apply)
        self.get_logger().info(
            f"sim ready: scenario {self.scenario.name!r} ({path}), physics {1 / cfg.physics_dt:g} Hz, odometry "
            f"{self.scenario.simulation.rate:g} Hz, publish_clock {cfg.publish_clock}, real_time_factor "
            f"{cfg.real_time_factor:g}, paused {cfg.paused}")

    # ------------------------------------------------------------------ parameters
    def _apply(self, cfg: SimConfig) -> None:
        self.config = cfg
        self._anchor = None     # re-anchor the pacing (after a pause or a new real_time_factor)

    # ------------------------------------------------------------------ time
    @property
    def time(self) -> float:
        """The simulated time (s) of the current state, on the stamps' clock."""
        return self._stamp_base() + self.world.t

    def _stamp_base(self) -> float:
        if self._epoch is None:
            self._epoch = self.get_clock().now().nanoseconds * 1e-9 - self.world.t
        return self._epoch

    # ------------------------------------------------------------------ commands
    def _on_cmd(self, msg) -> None:
        try:
            u, yaw = msg_to_command(self.level, msg, self.hover_thrust)
        except Exception as exc:  # noqa: BLE001 - a bad command must not stop the world
            reason = getattr(exc, "reason", type(exc).__name__)
            self.rejected[reason] += 1
            self.get_logger().warning(f"cmd rejected ({reason}): {exc}", throttle_duration_sec=2.0)
            return
        self.u = u
        if yaw is not None:
            self.world.yaw_hold = yaw
        self.last_cmd_stamp = stamp_to_seconds(msg.header.stamp)
        self.stats["cmds"] += 1

    # ------------------------------------------------------------------ stepping
    def _on_tick(self) -> None:
        cfg = self.config
        wall = self._steady.now().nanoseconds * 1e-9
        if cfg.paused:
            self._anchor = None
            if self._clock_pub is not None and self.stats["ticks"] % 10 == 0:
                self._publish_clock()
            self.stats["ticks"] += 1
            return
        self.stats["ticks"] += 1
        if self._anchor is None:
            self._anchor = (wall, self.world.t)
        target = self._anchor[1] + (wall - self._anchor[0]) * cfg.real_time_factor
        n = int(math.floor((target - self.world.t) / cfg.physics_dt + 1e-6))
        cap = max(1, int(round(_MAX_CATCHUP_S / cfg.physics_dt)))
        if n > cap:
            # Behind: take what a tick may take and move the anchor, so the sim runs slower than
            # asked (reported) rather than racing to catch up.
            self.stats["behind"] += 1
            self.get_logger().warning("the simulation is running slower than real_time_factor asks",
                                      throttle_duration_sec=5.0)
            n = cap
            self._anchor = (wall, self.world.t + n * cfg.physics_dt)
        if n > 0:
            try:
                self.advance(n * cfg.physics_dt)
            except InvalidInput as exc:
                # A state that no longer converts (non-finite after an absurd command): stop the
                # world rather than publish it, and say so. Nothing escapes the timer callback.
                self.stats["faults"] += 1
                self.get_logger().error(f"simulation stopped: {exc}", throttle_duration_sec=5.0)
                self.set_parameters([Parameter("paused", value=True)])

    def advance(self, dt: float) -> list[float]:
        """Advance the world by dt (s, rounded to whole physics steps), publishing what falls due
        (clock, truth, odometry and tracks) after each step. Returns the stamps of the odometry
        published. The harness calls this instead of the timer (use_timer: false)."""
        cfg = self.config
        published = []
        if not self._published_initial:
            self._published_initial = True
            self._publish_clock()
            self._publish_truth()
            published.append(self._publish_measurements())
        for _ in range(max(0, int(round(dt / cfg.physics_dt)))):
            self.world.step(cfg.physics_dt, self.u)
            self.steps += 1
            self._publish_clock()
            if self.steps % cfg.truth_every == 0:
                self._publish_truth()
            if self.steps % cfg.measurement_every == 0:
                published.append(self._publish_measurements())
        return published

    # ------------------------------------------------------------------ outputs
    def _publish_clock(self) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=seconds_to_stamp(self.time)))

    def _publish_measurements(self) -> float:
        """Tracks first, then the ego estimate (a receiver that plans on odometry has the tracks
        of the same instant by then); all stamped with the state's time."""
        stamp = self.time
        cfg = self.config
        for track in self.world.tracks(self.rng):
            self._intruders_pub.publish(track_to_odometry(replace(track, stamp=stamp), cfg.world_frame))
        self._odom_pub.publish(ego_odometry(self.world, self.rng, stamp, self.config.world_frame,
                                            self.config.body_frame))
        self.last_measurement_stamp = stamp
        self.stats["measurements"] += 1
        return stamp

    def _publish_truth(self) -> None:
        stamp = self.time
        cfg = self.config
        e = self.world.ego
        rot = e[6:15].reshape(3, 3)
        zero = np.zeros((6, 6))
        self._truth_ego_pub.publish(ego_to_odometry(stamp, e[0:3], e[3:6], rotation_to_quat(rot), e[15:18], zero,
                                                    zero, cfg.world_frame, cfg.body_frame))
        for it in self.world.intruders:
            self._truth_intruders_pub.publish(ego_to_odometry(stamp, it.position, it.velocity, (1.0, 0.0, 0.0, 0.0),
                                                              (0.0, 0.0, 0.0), zero, zero, cfg.world_frame,
                                                              it.track_id))
        self.stats["truth"] += 1


def _make_sim(**kwargs):
    """The fleet's sim when `fleet_file` is set (reach_ca.nodes.fleet_sim), else this one."""
    from reach_ca.nodes.fleet_sim import FleetSimNode, fleet_file_requested
    return FleetSimNode(**kwargs) if fleet_file_requested(**kwargs) else SimNode(**kwargs)


def main(args=None):
    run_node(_make_sim, "sim", args)


if __name__ == "__main__":
    main()
