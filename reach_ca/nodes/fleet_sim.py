"""The `sim` node with `fleet_file` set: every vehicle of a fleet, the link between them and the
non-cooperative intruders, on one simulated clock (the ROS side of core.fleet.fly_fleet).

Each vehicle VID of the fleet file is its own core.world.World (its airframe, its estimate
noise), flown on the `cmd` its mpc sends. Topics, relative to the sim's namespace (so VID/odom is
/uav1/odom for a sim in the root namespace):

  pub  VID/odom               nav_msgs/Odometry            the vehicle's estimate (as the one-vehicle sim)
  pub  VID/intruders          nav_msgs/Odometry            the non-cooperative intruders from the vehicle's
                                                           own sensor (its estimate noise, no delay), and
                                                           the peers' tracks over the link (child_frame_id
                                                           = the peer's id)
  pub  VID/peers/commitments  std_msgs/Float64MultiArray   the peers' committed tubes, relayed by the link
  pub  VID/truth/ego          nav_msgs/Odometry            the vehicle's true state, truth_rate
  pub  truth/intruders        nav_msgs/Odometry            the intruders' true states, truth_rate
  pub  /clock                 rosgraph_msgs/Clock          (publish_clock)
  sub  VID/cmd                the level's command (interface.COMMAND_TYPES)
  sub  VID/commitment         std_msgs/Float64MultiArray   what the vehicle's avoider committed to

The link (nodes.fleet_link.Link, the fleet file's `link`): at `link.rate` every vehicle's true
position and velocity plus the link noise go to every other vehicle as a track; every commitment
an avoider publishes goes to every other vehicle as it arrived (the link relays bytes, it does
not read them). Each copy is delayed by `link.latency` of simulated time and lost with
probability `link.loss`, on its own. The commitments travel through the sim because the sim owns
the clock the latency is measured on and the random generator the losses come from (a seeded run
loses the same messages); DDS adds its own (small) delay on top.

Per measurement tick the order is: link deliveries that fell due, then each vehicle's sensor
tracks, then its odometry, so an avoider planning on the odometry has every track of that
instant. Pacing, pausing and /clock are the one-vehicle sim's (sim.SimNode).
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.quadrotor import rotation_to_quat
from reach_ca.core.tubes.tracks import Track
from reach_ca.core.sim.world import IntruderState, World
from reach_ca.interface.convert import ego_to_odometry, msg_to_command, track_to_odometry
from reach_ca.interface.fleet_link import Link, fleet_of
from reach_ca.interface.contract import (
    CLOCK_QOS,
    CMD_IN_QOS,
    COMMAND_TYPES,
    COMMITMENT_QOS,
    INTRUDERS_PUB_QOS,
    ODOM_PUB_QOS,
    TRUTH_QOS,
)
from reach_ca.interface.params import SIM, declare, install_validation, sim_config
from reach_ca.nodes.sim import SimNode, ego_odometry
from reach_ca.interface.stamps import stamp_to_seconds

__all__ = ["FleetSimNode", "fleet_file_requested"]


def fleet_file_requested(**kwargs) -> str:
    """The `fleet_file` parameter this process was started with ('' when none).

    The sim's class depends on it, and a parameter is only readable from a node: a short-lived
    node of the same name (so --params-file sections and remaps address it as they address the
    sim) reads it, without parameter services or rosout, and is destroyed at once."""
    peek = Node("sim", start_parameter_services=False, enable_rosout=False, **kwargs)
    try:
        return str(peek.declare_parameter("fleet_file", "").value)
    finally:
        peek.destroy_node()


class _Vehicle:
    """One vehicle of the fleet: its world, held command and topics."""

    def __init__(self, vid: str, world: World, level: str, hover_thrust: float):
        self.vid = vid
        self.world = world
        self.level = level
        self.hover_thrust = hover_thrust
        self.u = np.zeros(3)
        self.cmds = 0
        self.odom_pub = self.intruders_pub = self.truth_pub = self.peers_pub = None


class FleetSimNode(SimNode):
    """See the module docstring. kwargs go to rclpy.node.Node."""

    def __init__(self, node_name: str = "sim", **kwargs):
        Node.__init__(self, node_name, **kwargs)
        values = declare(self, SIM)
        if values["scenario"]:
            raise InvalidInput(f"sim: both scenario ({values['scenario']!r}) and fleet_file "
                               f"({values['fleet_file']!r}) are set; expected one of them")
        self.fleet = fleet_of(values["fleet_file"])
        fleet = self.fleet
        self.scenario = fleet.members[0].scenario
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self.config = sim_config(values, self.scenario, self._use_sim_time)
        cfg = self.config
        every = 1.0 / (fleet.link.rate * cfg.physics_dt)
        if abs(every - round(every)) > 1e-9 * every or round(every) < 1:
            raise InvalidInput(f"physics_rate: {1 / cfg.physics_dt:g} Hz must be a multiple of the link rate "
                               f"{fleet.link.rate:g} Hz")
        self.link_every = int(round(every))
        self.rng = np.random.default_rng(cfg.seed)
        self.link = Link(fleet.link, self.rng)
        self.vehicles: list[_Vehicle] = []
        for m in fleet.members:
            w = World(m.scenario)
            w.intruders = []                  # the peers are vehicles here; the intruders are shared
            self.vehicles.append(_Vehicle(m.vehicle_id, w, m.scenario.vehicle.input_level,
                                          m.scenario.vehicle.hover_thrust))
        self.world = self.vehicles[0].world    # the clock: every world steps together
        self.intruders = [IntruderState(t.track_id, t.position.copy(), t.velocity.copy(), t.model, t.accel_sigma,
                                        t.beta) for t in fleet.intruders]
        self.steps = 0
        self.stats = Counter()
        self.rejected = Counter()
        self.last_measurement_stamp: float | None = None
        self._epoch: float | None = cfg.start_time if (cfg.publish_clock or self._use_sim_time) else None
        self._published_initial = False

        for k, v in enumerate(self.vehicles):
            v.odom_pub = self.create_publisher(Odometry, f"{v.vid}/odom", ODOM_PUB_QOS)
            v.intruders_pub = self.create_publisher(Odometry, f"{v.vid}/intruders", INTRUDERS_PUB_QOS)
            v.truth_pub = self.create_publisher(Odometry, f"{v.vid}/truth/ego", TRUTH_QOS)
            v.peers_pub = self.create_publisher(Float64MultiArray, f"{v.vid}/peers/commitments", COMMITMENT_QOS)
            self.create_subscription(COMMAND_TYPES[v.level], f"{v.vid}/cmd", lambda msg, v=v: self._on_cmd_of(v, msg),
                                     CMD_IN_QOS)
            self.create_subscription(Float64MultiArray, f"{v.vid}/commitment",
                                     lambda msg, k=k: self._on_commitment(k, msg), COMMITMENT_QOS)
        self._truth_intruders_pub = self.create_publisher(Odometry, "truth/intruders", TRUTH_QOS)
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS) if cfg.publish_clock else None

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._anchor = None
        self._timer = None
        if cfg.use_timer:
            self._timer = self.create_timer(cfg.physics_dt, self._on_tick, clock=self._steady)
        install_validation(self, SIM, lambda v: sim_config(v, self.scenario, self._use_sim_time), self._apply)
        link = fleet.link
        self.get_logger().info(
            f"fleet sim ready: {fleet.name!r} ({values['fleet_file']}), vehicles {', '.join(fleet.ids)}, "
            f"{len(self.intruders)} non-cooperative intruder(s); link {link.rate:g} Hz, latency {link.latency:g} s, "
            f"loss {link.loss:g}; physics {1 / cfg.physics_dt:g} Hz, publish_clock {cfg.publish_clock}, "
            f"real_time_factor {cfg.real_time_factor:g}, paused {cfg.paused}")

    # ------------------------------------------------------------------ inputs
    def _on_cmd_of(self, v: _Vehicle, msg) -> None:
        try:
            u, yaw = msg_to_command(v.level, msg, v.hover_thrust)
        except Exception as exc:  # noqa: BLE001 - a bad command must not stop the world
            reason = getattr(exc, "reason", type(exc).__name__)
            self.rejected[f"{v.vid} {reason}"] += 1
            self.get_logger().warning(f"{v.vid}/cmd rejected ({reason}): {exc}", throttle_duration_sec=2.0)
            return
        v.u = u
        if yaw is not None:
            v.world.yaw_hold = yaw
        v.cmds += 1
        self.last_cmd_stamp = stamp_to_seconds(msg.header.stamp)
        self.stats["cmds"] += 1

    def _on_commitment(self, k: int, msg: Float64MultiArray) -> None:
        now = self.time
        self.stats["commitments_received"] += 1
        for r in range(len(self.vehicles)):
            if r != k:
                self.link.send(now, r, ("commitment", msg))

    # ------------------------------------------------------------------ stepping
    def advance(self, dt: float) -> list[float]:
        """Advance every vehicle and intruder by dt (s, whole physics steps), publishing what
        falls due after each step (see the module docstring). Returns the odometry stamps."""
        cfg = self.config
        published = []
        if not self._published_initial:
            self._published_initial = True
            self._publish_clock()
            self._publish_fleet_truth()
            published.append(self._tick_link_and_measure(True))
        for _ in range(max(0, int(round(dt / cfg.physics_dt)))):
            t = self.world.t
            for v in self.vehicles:
                v.world.step(cfg.physics_dt, v.u)
            for it in self.intruders:
                it.step(t, cfg.physics_dt)
            self.steps += 1
            self._publish_clock()
            if self.steps % cfg.truth_every == 0:
                self._publish_fleet_truth()
            stamp = self._tick_link_and_measure(self.steps % cfg.measurement_every == 0)
            if stamp is not None:
                published.append(stamp)
        return published

    def _tick_link_and_measure(self, measure: bool) -> float | None:
        stamp = self.time
        if self.steps % self.link_every == 0:
            self._send_tracks(stamp)
        for r, (kind, payload) in self.link.due(stamp):
            v = self.vehicles[r]
            if kind == "track":
                v.intruders_pub.publish(track_to_odometry(payload, self.config.world_frame))
                self.stats["tracks_relayed"] += 1
            else:
                v.peers_pub.publish(payload)
                self.stats["commitments_relayed"] += 1
        if not measure:
            return None
        for v in self.vehicles:
            noise = v.world.noise
            cov = np.diag([noise.position**2] * 3 + [noise.velocity**2] * 3)
            for it in self.intruders:
                track = Track(it.track_id, stamp, it.position + self.rng.normal(size=3) * noise.position,
                              it.velocity + self.rng.normal(size=3) * noise.velocity, cov, it.model, it.accel_sigma,
                              it.beta)
                v.intruders_pub.publish(track_to_odometry(track, self.config.world_frame))
            v.odom_pub.publish(ego_odometry(v.world, self.rng, stamp, self.config.world_frame,
                                            self.config.body_frame))
        self.last_measurement_stamp = stamp
        self.stats["measurements"] += 1
        return stamp

    def _send_tracks(self, stamp: float) -> None:
        link = self.fleet.link
        cov = np.diag([link.position_noise**2] * 3 + [link.velocity_noise**2] * 3)
        for k, v in enumerate(self.vehicles):
            true = v.world.ego
            for r in range(len(self.vehicles)):
                if r == k:
                    continue
                track = Track(v.vid, stamp, true[0:3] + self.rng.normal(size=3) * link.position_noise,
                              true[3:6] + self.rng.normal(size=3) * link.velocity_noise, cov, "constant_velocity",
                              link.accel_sigma, 1.0)
                self.link.send(stamp, r, ("track", track))

    # ------------------------------------------------------------------ outputs
    def _publish_fleet_truth(self) -> None:
        stamp = self.time
        cfg = self.config
        zero = np.zeros((6, 6))
        for v in self.vehicles:
            e = v.world.ego
            v.truth_pub.publish(ego_to_odometry(stamp, e[0:3], e[3:6], rotation_to_quat(e[6:15].reshape(3, 3)),
                                                e[15:18], zero, zero, cfg.world_frame, cfg.body_frame))
        for it in self.intruders:
            self._truth_intruders_pub.publish(ego_to_odometry(stamp, it.position, it.velocity, (1.0, 0.0, 0.0, 0.0),
                                                              (0.0, 0.0, 0.0), zero, zero, cfg.world_frame,
                                                              it.track_id))
        self.stats["truth"] += 1

    def min_distance(self) -> float:
        """The smallest distance between two vehicles now (m)."""
        p = np.array([v.world.ego_position for v in self.vehicles])
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        d[np.diag_indices(len(p))] = math.inf
        return float(d.min())
