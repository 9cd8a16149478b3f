"""The `sim` node: the world of a scenario file (a fleet of one) or of a fleet file (K vehicles),
flown on the nonlinear model.

A thin layer over reach_ca.core.sim.world.World, one World per vehicle: it integrates each
vehicle's nonlinear quadrotor (Eq. 8) in the scenario's air (steady wind plus the seeded Dryden
gusts of `simulation.gusts`, core.sim.gusts: the core loop's, gust for gust, at the same physics
rate) and moves the intruders at `physics_rate`, applies each
vehicle's last `cmd` (hover until one arrives), and publishes what an estimator and a tracker
would: each vehicle's odometry and one odometry per intruder at the scenario's rate, with the
scenario's noise and the covariance that matches it exactly (the "honest" covariance:
diag(sigma^2) of the noise actually added; the tracks are World.tracks, seen with the
vehicle's own sensor noise).

Which world: `fleet_file` set flies every vehicle of that fleet file (docs/fleet.md); else
`scenario` (a scenario file, '' = the installed head_on.yaml) flies its one vehicle. Both set is
refused. The topics of a vehicle are relative to the sim's namespace; a fleet's vehicle VID has
them under VID/ (VID/odom is /uav1/odom for a sim in the root namespace), a scenario's one
vehicle has them as they are:

  pub  [VID/]odom              nav_msgs/Odometry           the vehicle's estimate (frame world_frame, child body_frame)
  pub  [VID/]intruders         nav_msgs/Odometry           one per intruder from the vehicle's own sensor, child_frame_id
                                                           = its id; in a fleet also the peers' tracks over the link
  pub  [VID/]truth/ego         nav_msgs/Odometry           the true vehicle state (zero covariance), truth_rate
  pub  truth/intruders         nav_msgs/Odometry           the true intruder states, truth_rate
  pub  /clock                  rosgraph_msgs/Clock         the simulated time (publish_clock)
  sub  [VID/]cmd               the vehicle's input level (interface.COMMAND_TYPES): WrenchStamped (torque),
                               JointState thrust/roll/pitch/yaw (attitude), AccelStamped (acceleration),
                               flown through the simulated flight controller (core.airframe)
  fleet only:
  pub  VID/peers/commitments   std_msgs/Float64MultiArray  the peers' committed tubes, relayed by the link
  sub  VID/commitment          std_msgs/Float64MultiArray  what the vehicle's avoider committed to

The link of a fleet (interface.fleet_link.Link, the fleet file's `link`): at `link.rate` every
vehicle's true position and velocity plus the link noise go to every other vehicle as a track;
every commitment an avoider publishes goes to every other vehicle as it arrived (the link relays
bytes, it does not read them). Each copy is delayed by `link.latency` of simulated time and lost
with probability `link.loss`, on its own. The commitments travel through the sim because the sim
owns the clock the latency is measured on and the random generator the losses come from (a
seeded run loses the same messages); DDS adds its own (small) delay on top. Per measurement tick
the order is: link deliveries that fell due, then each vehicle's sensor tracks, then its
odometry, so an avoider planning on the odometry has every track of that instant.

Time. Stamps are the simulated time of the state: start_time + t with publish_clock or
use_sim_time (the receivers run on /clock), else the wall time of the first step + t, with the
world paced at real time so the stamps stay on the receivers' clocks. `real_time_factor` paces
the world against the wall clock (it needs publish_clock unless 1). With `use_timer: false` the
world advances only when `advance(dt)` is called (the in-process test harness does that).
`paused: true` holds the world (nothing but /clock is published); the harness unpauses it
when every node is up. `start_subscribers: N` holds it the same way, after the unpause too,
until the sim's /clock has N matched subscriptions (the harness's count of its nodes on sim
time): matched on the sim's side, so every one of them receives the first step's clock.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.quadrotor import rotation_from_euler_zyx, rotation_to_quat
from reach_ca.core.sim.world import IntruderState, World
from reach_ca.core.tubes.tracks import Track
from reach_ca.nodes.spin import run_node
from reach_ca.interface.contract import (
    CLOCK_QOS,
    CMD_IN_QOS,
    COMMAND_TYPES,
    COMMITMENT_QOS,
    INTRUDERS_PUB_QOS,
    ODOM_PUB_QOS,
    TRUTH_QOS,
)
from reach_ca.interface.convert import ego_to_odometry, msg_to_command, track_to_odometry
from reach_ca.interface.fleet_link import Link, fleet_of
from reach_ca.interface.stamps import seconds_to_stamp, stamp_to_seconds
from reach_ca.interface.validation import rotate_linear_block
from reach_ca.interface.params import (SIM, SimConfig, declare, default_scenario_path, install_validation, resolve_scenario,
                                      sim_config)

__all__ = ["SimNode", "SimVehicle", "main"]

_MAX_CATCHUP_S = 0.1     # at most this much simulated time per timer tick; beyond, the sim falls behind
_ZERO6 = np.zeros((6, 6))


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


def sensed_tracks(world: World, intruders: list, rng: np.random.Generator) -> list[Track]:
    """World.tracks of the shared `intruders` as `world`'s vehicle senses them (its noise, the
    visible ones). The intruders are the sim's, stepped once per tick for every vehicle, so a
    vehicle's world holds none of its own between ticks (as core.sim.fleet's worlds)."""
    own = world.intruders
    world.intruders = intruders
    try:
        return world.tracks(rng)
    finally:
        world.intruders = own


@dataclass(eq=False)
class SimVehicle:
    """One vehicle of the sim: its id ('' for a scenario's one vehicle: its topics have no
    prefix), its world, input level and hover thrust (N), the command held (3,) and its
    publishers (set by the node)."""

    vid: str
    world: World
    level: str
    hover_thrust: float
    u: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cmds: int = 0
    pubs: dict = field(default_factory=dict)

    def topic(self, name: str) -> str:
        return f"{self.vid}/{name}" if self.vid else name


class SimNode(Node):
    """See the module docstring. kwargs go to rclpy.node.Node (context=, parameter_overrides=, ...)."""

    def __init__(self, node_name: str = "sim", **kwargs):
        super().__init__(node_name, **kwargs)
        values = declare(self, SIM)
        self.fleet, self.scenario, members, self.intruders = _world_of(values)
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self.config: SimConfig = sim_config(values, self.scenario, self._use_sim_time)
        cfg = self.config
        self.rng = np.random.default_rng(cfg.seed)
        self.link, self.link_every = self._make_link()
        # World(member=k): the core fleet's gust seeds (core.sim.fleet.fleet_craft), so the same
        # seed flies the same gusts here and in the core loop.
        self.vehicles = [SimVehicle(vid, World(sc, member=k), sc.vehicle.input_level, sc.vehicle.hover_thrust)
                         for k, (vid, sc) in enumerate(members)]
        for v in self.vehicles:
            v.world.intruders = []            # the intruders are the sim's (sensed_tracks)
        self.world = self.vehicles[0].world    # the clock: every world steps together
        self.vehicle = self.scenario.vehicle
        self.level = self.vehicle.input_level
        self.steps = 0                        # physics steps taken
        self.last_cmd_stamp: float | None = None
        self.stats = Counter()
        self.rejected = Counter()
        self.last_measurement_stamp: float | None = None
        self._epoch: float | None = cfg.start_time if (cfg.publish_clock or self._use_sim_time) else None
        self._published_initial = False
        # Held (as if paused) until /clock has this many matched subscriptions; 0 once started.
        self._start_subscribers = int(values["start_subscribers"]) if cfg.publish_clock else 0
        self._make_endpoints()
        # The pacing timer runs on the steady clock: the sim is the time source, it must not wait
        # on its own /clock.
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._anchor: tuple[float, float] | None = None     # (wall s, world t) the pacing counts from
        self._timer = None
        if cfg.use_timer:
            self._timer = self.create_timer(cfg.physics_dt, self._on_tick, clock=self._steady)
        install_validation(self, SIM, lambda v: sim_config(v, self.scenario, self._use_sim_time), self._apply)
        self.get_logger().info(self._describe(values))

    def _make_link(self) -> tuple[Link | None, int]:
        """The fleet's link and the physics steps between its track rounds (None, 0 without a fleet)."""
        if self.fleet is None:
            return None, 0
        rate, dt = self.fleet.link.rate, self.config.physics_dt
        every = 1.0 / (rate * dt)
        if abs(every - round(every)) > 1e-9 * every or round(every) < 1:
            raise InvalidInput(f"physics_rate: {1 / dt:g} Hz must be a multiple of the link rate {rate:g} Hz")
        return Link(self.fleet.link, self.rng), int(round(every))

    def _make_endpoints(self) -> None:
        for k, v in enumerate(self.vehicles):
            v.pubs["odom"] = self.create_publisher(Odometry, v.topic("odom"), ODOM_PUB_QOS)
            v.pubs["intruders"] = self.create_publisher(Odometry, v.topic("intruders"), INTRUDERS_PUB_QOS)
            v.pubs["truth"] = self.create_publisher(Odometry, v.topic("truth/ego"), TRUTH_QOS)
            self.create_subscription(COMMAND_TYPES[v.level], v.topic("cmd"), lambda msg, v=v: self._on_cmd(v, msg),
                                     CMD_IN_QOS)
            if self.link is not None:
                v.pubs["peers"] = self.create_publisher(Float64MultiArray, v.topic("peers/commitments"),
                                                        COMMITMENT_QOS)
                self.create_subscription(Float64MultiArray, v.topic("commitment"),
                                         lambda msg, k=k: self._on_commitment(k, msg), COMMITMENT_QOS)
        self._truth_intruders_pub = self.create_publisher(Odometry, "truth/intruders", TRUTH_QOS)
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS) if self.config.publish_clock else None

    def _describe(self, values: dict) -> str:
        cfg = self.config
        timing = (f"physics {1 / cfg.physics_dt:g} Hz, publish_clock {cfg.publish_clock}, real_time_factor "
                  f"{cfg.real_time_factor:g}, paused {cfg.paused}")
        if self.fleet is None:
            return (f"sim ready: scenario {self.scenario.name!r} ({values['scenario'] or default_scenario_path()}), "
                    f"odometry {self.scenario.simulation.rate:g} Hz, {timing}")
        link = self.fleet.link
        return (f"fleet sim ready: {self.fleet.name!r} ({values['fleet_file']}), vehicles {', '.join(self.fleet.ids)}, "
                f"{len(self.intruders)} non-cooperative intruder(s); link {link.rate:g} Hz, latency {link.latency:g} s, "
                f"loss {link.loss:g}; {timing}")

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

    # ------------------------------------------------------------------ inputs
    def _on_cmd(self, v: SimVehicle, msg) -> None:
        try:
            u, yaw = msg_to_command(v.level, msg, v.hover_thrust)
        except Exception as exc:  # noqa: BLE001 - a bad command must not stop the world
            reason = getattr(exc, "reason", type(exc).__name__)
            self.rejected[f"{v.vid} {reason}" if v.vid else reason] += 1
            self.get_logger().warning(f"{v.topic('cmd')} rejected ({reason}): {exc}", throttle_duration_sec=2.0)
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
    def _waiting_for_subscribers(self) -> bool:
        """Whether the world still waits for its /clock subscriptions (see `start_subscribers`);
        once it has them it never waits again (a node leaving later must not stop the world)."""
        if self._start_subscribers and self._clock_pub.get_subscription_count() >= self._start_subscribers:
            self.get_logger().info(f"/clock has {self._start_subscribers} matched subscriptions: starting")
            self._start_subscribers = 0
        return self._start_subscribers > 0

    def _on_tick(self) -> None:
        cfg = self.config
        wall = self._steady.now().nanoseconds * 1e-9
        if cfg.paused or self._waiting_for_subscribers():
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
        """Advance every vehicle and intruder by dt (s, rounded to whole physics steps), publishing
        what falls due (clock, truth, link deliveries, tracks and odometry) after each step.
        Returns the stamps of the odometry published. The harness calls this instead of the
        timer (use_timer: false)."""
        cfg = self.config
        published = []
        if not self._published_initial:
            self._published_initial = True
            self._publish_clock()
            self._publish_truth()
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
                self._publish_truth()
            stamp = self._tick_link_and_measure(self.steps % cfg.measurement_every == 0)
            if stamp is not None:
                published.append(stamp)
        return published

    # ------------------------------------------------------------------ outputs
    def _publish_clock(self) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=seconds_to_stamp(self.time)))

    def _tick_link_and_measure(self, measure: bool) -> float | None:
        """The link's round (a fleet's), then, when `measure`, each vehicle's tracks and then its
        odometry, all stamped with the state's time. Returns that stamp, None when not measured."""
        stamp = self.time
        if self.link is not None:
            self._run_link(stamp)
        if not measure:
            return None
        cfg = self.config
        for v in self.vehicles:
            for track in sensed_tracks(v.world, self.intruders, self.rng):
                v.pubs["intruders"].publish(track_to_odometry(replace(track, stamp=stamp), cfg.world_frame))
            v.pubs["odom"].publish(ego_odometry(v.world, self.rng, stamp, cfg.world_frame, cfg.body_frame))
        self.last_measurement_stamp = stamp
        self.stats["measurements"] += 1
        return stamp

    def _run_link(self, stamp: float) -> None:
        if self.steps % self.link_every == 0:
            self._send_tracks(stamp)
        for r, (kind, payload) in self.link.due(stamp):
            v = self.vehicles[r]
            if kind == "track":
                v.pubs["intruders"].publish(track_to_odometry(payload, self.config.world_frame))
                self.stats["tracks_relayed"] += 1
            else:
                v.pubs["peers"].publish(payload)
                self.stats["commitments_relayed"] += 1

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

    def _publish_truth(self) -> None:
        stamp = self.time
        cfg = self.config
        for v in self.vehicles:
            e = v.world.ego
            v.pubs["truth"].publish(ego_to_odometry(stamp, e[0:3], e[3:6], rotation_to_quat(e[6:15].reshape(3, 3)),
                                                    e[15:18], _ZERO6, _ZERO6, cfg.world_frame, cfg.body_frame))
        for it in self.intruders:
            self._truth_intruders_pub.publish(ego_to_odometry(stamp, it.position, it.velocity, (1.0, 0.0, 0.0, 0.0),
                                                              (0.0, 0.0, 0.0), _ZERO6, _ZERO6, cfg.world_frame,
                                                              it.track_id))
        self.stats["truth"] += 1

    def min_distance(self) -> float:
        """The smallest distance between two vehicles now (m); inf for one vehicle."""
        p = np.array([v.world.ego_position for v in self.vehicles])
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        d[np.diag_indices(len(p))] = math.inf
        return float(d.min())


def _world_of(values: dict) -> tuple:
    """(fleet or None, the first vehicle's scenario, [(vehicle id, scenario)], [IntruderState])
    from the sim's `fleet_file` and `scenario` parameters: a fleet file's vehicles and
    non-cooperative intruders, or a scenario's one vehicle (id '') and its intruders."""
    if values["fleet_file"]:
        if values["scenario"]:
            raise InvalidInput(f"sim: both scenario ({values['scenario']!r}) and fleet_file "
                               f"({values['fleet_file']!r}) are set; expected one of them")
        fleet = fleet_of(values["fleet_file"])
        members = [(m.vehicle_id, m.scenario) for m in fleet.members]
        tracks = fleet.intruders
    else:
        fleet = None
        scenario = resolve_scenario(values["scenario"] or default_scenario_path())
        members = [("", scenario)]
        tracks = scenario.tracks
    intruders = [IntruderState(t.track_id, t.position.copy(), t.velocity.copy(), t.model, t.accel_sigma, t.beta)
                 for t in tracks]
    return fleet, members[0][1], members, intruders


def main(args=None):
    run_node(SimNode, "sim", args)


if __name__ == "__main__":
    main()
