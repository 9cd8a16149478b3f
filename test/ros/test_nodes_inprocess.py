"""The three nodes in one process (reach_ca.harness.flight.InProcessLoop): a fresh rclpy Context on a
private domain per test, all nodes on the loop's clock, stepped deterministically.

What is checked: the tube message round-trips (mpc decodes what the avoider designed, to 1e-9);
the diverging encounter gets a larger ego tube than head-on at the first update; nothing is
published on control_set before the first valid ego odometry; a bad parameter is refused with a
reason and the node keeps working; diagnostics carry the promised values (including rejected
messages and dropped tracks). That config/*.yaml and docs/ros.md match the declared parameters is
test/test_paramdoc.py's job.
"""

import contextlib
import math
from pathlib import Path

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory

from reach_ca.core.tubes.tracks import Track
from reach_ca.interface import params
from reach_ca.interface.convert import joint_trajectory_to_tube, track_to_odometry
from reach_ca.interface.stamps import stamp_to_seconds
from reach_ca.harness.flight import set_remote_parameters

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one


class Probe(Node):
    """Listens on control_set and /diagnostics like an outside node would; can publish odometry."""

    def __init__(self, **kwargs):
        super().__init__("probe", **kwargs)
        self.tubes = []
        self.diagnostics = []
        self.input_statuses = []
        self.alerts = []
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(JointTrajectory, "control_set", self.tubes.append, qos)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.odom_pub = self.create_publisher(Odometry, "odom", 10)
        self.intruder_pub = self.create_publisher(Odometry, "intruders", 10)

    def _on_diag(self, msg):
        self.diagnostics += [s for s in msg.status if s.name == "avoider: control-set tube"]
        self.input_statuses += [s for s in msg.status if s.name == "avoider: input publishers"]
        self.alerts += [s for s in msg.status if s.name.startswith("alert: ")]

    def last_values(self) -> dict:
        return {kv.key: kv.value for kv in self.diagnostics[-1].values}


def test_tube_round_trips_from_avoider_to_mpc(inprocess_loop, scenario_path):
    loop = inprocess_loop(scenario_path("head_on"))
    for _ in range(6):          # 0.3 s: a few updates, so warm starts and shifts are exercised
        loop.step()
    plan = loop.avoider.last_plan
    assert plan.source == "designed" and plan.tube is not None
    sent, got = plan.tube, loop.mpc.tube
    assert got is not None
    assert loop.mpc.tube_start == pytest.approx(plan.start, abs=1e-9)
    assert got.dt == pytest.approx(sent.dt, abs=1e-9)
    np.testing.assert_allclose(got.centers, sent.centers, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.alpha, sent.alpha, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.shape, sent.shape, rtol=1e-12, atol=0)
    # The designed sets are not the trivial bound: the round trip carries real information.
    assert sent.alpha.min() < 0.99


def _first_update_alpha(loop) -> float:
    loop.step()
    plan = loop.avoider.last_plan
    assert plan.source == "designed", plan.message
    assert plan.check.safe, plan.message
    return float(np.sum(plan.tube.alpha))


def test_diverging_encounter_gives_larger_ego_tube(inprocess_loop, scenario_path):
    head_on = inprocess_loop(scenario_path("head_on"))
    a_head_on = _first_update_alpha(head_on)
    head_on.close()
    diverging = inprocess_loop(scenario_path("diverging"))
    a_diverging = _first_update_alpha(diverging)
    assert a_diverging > a_head_on


def test_nothing_on_control_set_before_first_odometry(inprocess_loop, scenario_path):
    loop = inprocess_loop(scenario_path("head_on"))
    probe = loop.add_node(Probe(context=loop.context))
    period = loop.avoider.config.plan_period
    # Time passes (the watchdog plans), but the sim publishes nothing: no odometry at all.
    for k in range(1, 9):
        loop.set_time(loop.now + period)
        loop.spin_until(lambda k=k: len(probe.diagnostics) >= k, "a watchdog plan's diagnostics")
    # Nothing is waited for here: a tube published now would be received before the first tube
    # on odometry below (reliable, in order), which is checked to be the first of all.
    assert probe.tubes == []
    assert loop.avoider.stats["tubes_published"] == 0
    assert loop.avoider.stats["plans"] >= 8
    status = probe.diagnostics[-1]
    assert status.level == DiagnosticStatus.ERROR
    assert "no valid ego odometry" in status.message
    assert probe.last_values()["status"].startswith("no output")
    # The mpc, with neither odometry nor a tube, holds hover and says why.
    cmd = loop.mpc.step()
    assert cmd.status == "no_odometry" and np.allclose(cmd.u, 0.0)
    # The first odometry then produces the first tube.
    loop.step()
    loop.spin_until(lambda: len(probe.tubes) == 1, "the first tube")
    assert stamp_to_seconds(probe.tubes[0].header.stamp) == pytest.approx(loop.sim.last_measurement_stamp, abs=1e-9)


def test_bad_parameter_is_refused_with_reason_and_node_keeps_running(inprocess_loop, scenario_path):
    loop = inprocess_loop(scenario_path("head_on"))
    probe = loop.add_node(Probe(context=loop.context))
    loop.step()
    before = loop.avoider.stats["tubes_published"]

    def set_(values):
        return set_remote_parameters(probe, loop.executor, "/avoider", values)

    (r,) = set_({"odom_timeout": -1.0})                     # out of its FloatingPointRange
    assert not r.successful and "odom_timeout" in r.reason
    (r,) = set_({"track_model": "banana"})                  # not one of the choices
    assert not r.successful and "constant_velocity" in r.reason
    (r,) = set_({"dt": 0.1})                                # read-only: the program is built for dt
    assert not r.successful and "read-only" in r.reason.lower()
    (r,) = set_({"odom_timeout": 1})                        # wrong type (an integer)
    assert not r.successful
    (r,) = set_({"min_previous_steps": 400})                # in range, but more steps than the tube has
    assert not r.successful and "min_previous_steps" in r.reason
    assert loop.avoider.get_parameter("odom_timeout").value == pytest.approx(0.5)
    assert loop.avoider.core.settings.odom_timeout == pytest.approx(0.5)

    (r,) = set_({"odom_timeout": 0.8})                      # a good value is applied to the core
    assert r.successful, r.reason
    assert loop.avoider.core.settings.odom_timeout == pytest.approx(0.8)
    loop.step()
    loop.step()
    assert loop.avoider.stats["tubes_published"] > before   # still planning and publishing
    assert loop.avoider.last_plan.level == "OK"


def test_a_parameter_set_while_a_design_runs_takes_effect_at_the_next_plan(inprocess_loop, scenario_path):
    """`deadline` and `verify_samples` are set (through the node's parameter callbacks, so
    AvoiderNode._apply swaps the core's settings) while the planner thread is inside a design.
    Expected: that plan finishes on the settings it started with, its design and its tube check
    both saw them, and the next plan uses the new values (docs/math.md section 9)."""
    from reach_ca.core.online import receding

    loop = inprocess_loop(scenario_path("head_on"))
    loop.step()
    avoider = loop.avoider
    old = avoider.core.settings
    new_deadline = old.deadline + 4.0                     # the harness's deadline is its own
    assert old.verify_samples == 2
    given: list[dict] = []
    real_design, real_verify = avoider.core.designer.design, receding.verify_many

    def design(*args, deadline, **kwargs):
        given.append({"deadline": deadline})
        if len(given) == 1:
            results = avoider.set_parameters([Parameter("deadline", value=new_deadline),
                                              Parameter("verify_samples", value=4)])
            assert all(r.successful for r in results), [r.reason for r in results]
            assert avoider.core.settings is not old        # swapped while this design runs
        return real_design(*args, deadline=deadline, **kwargs)

    def verify(checks, separation, samples, **kwargs):
        given[-1]["verify_samples"] = samples
        return real_verify(checks, separation, samples, **kwargs)

    avoider.core.designer.design = design
    receding.verify_many = verify
    try:
        for _ in range(10):                               # odometry comes every other command period
            loop.step()
            if len(given) == 1:
                break
        during = avoider.last_plan
        for _ in range(10):
            loop.step()
            if avoider.last_plan is not during:
                break
        after = avoider.last_plan
    finally:
        avoider.core.designer.design = real_design
        receding.verify_many = real_verify
    assert during.source == after.source == "designed", (during.message, after.message)
    assert during.settings is old and given[0] == {"deadline": old.deadline, "verify_samples": 2}, given
    assert (after.settings.deadline, after.settings.verify_samples) == (new_deadline, 4)
    assert given[1] == {"deadline": new_deadline, "verify_samples": 4}, given


def test_conflicting_parameter_and_scenario_refused_at_start(ros_domain, scenario_path):
    import rclpy
    from rclpy.context import Context

    from reach_ca.nodes.avoider import AvoiderNode

    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=ros_domain)
    try:
        with pytest.raises(params.ParameterConflict, match="dt"):
            AvoiderNode(context=ctx, parameter_overrides=[Parameter("scenario", value=scenario_path("head_on")),
                                                          Parameter("dt", value=0.1)])
    finally:
        ctx.try_shutdown()


def _bad_odometry(stamp: float) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = "map", "base_link"
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(stamp), int(round((stamp % 1) * 1e9))
    msg.pose.pose.position.x = math.nan
    return msg


def test_diagnostics_carry_the_promised_values(inprocess_loop, scenario_path):
    loop = inprocess_loop(scenario_path("head_on"))
    probe = loop.add_node(Probe(context=loop.context))
    loop.step()
    # A ghost track, once: it goes stale and must be reported as dropped, with the reason.
    ghost = Track("ghost", loop.now, [3.0, 3.0, 0.0], [0.0, 0.0, 0.0], np.diag([1e-4] * 6))
    probe.intruder_pub.publish(track_to_odometry(ghost, "map"))
    # A broken ego odometry: rejected, counted by reason, never raised.
    probe.odom_pub.publish(_bad_odometry(loop.now))
    loop.spin_until(lambda: loop.avoider.rejected["odom"]["non_finite"] == 1, "the rejection of a NaN odometry")
    timeout = loop.avoider.config.settings.track_timeout
    for _ in range(int(round((timeout + 0.3) / loop.period))):
        loop.step()
    loop.spin_until(lambda: len(probe.diagnostics) >= loop.avoider.stats["plans"], "every plan's diagnostics")
    status = probe.diagnostics[-1]
    values = probe.last_values()
    for key in ("status", "level", "source", "solve time ms", "update time ms", "verified margin m",
                "tracks used", "tracks used ids", "tracks dropped", "rejected odom", "rejected intruders",
                "last odometry age s", "odometry accepted", "odometry superseded", "tubes published",
                "solver requested", "solver", "solver fallback", "solver fallback solves"):
        assert key in values, key
    # the default solver, Clarabel, solved the plan, and no fallback is declared
    assert (values["solver requested"], values["solver"], values["solver fallback"]) == ("clarabel", "clarabel", "")
    assert status.level == DiagnosticStatus.OK and status.message.startswith("safe")
    assert values["status"] == "safe" and values["source"] == "designed"
    assert float(values["solve time ms"]) > 0 and float(values["update time ms"]) >= float(values["solve time ms"])
    assert float(values["verified margin m"]) >= 0
    assert values["tracks used ids"] == "intruder_1" and values["tracks used"] == "1"
    assert values["rejected odom"] == "1" and values["rejected odom non_finite"] == "1"
    assert float(values["last odometry age s"]) == pytest.approx(0.0, abs=0.051)
    # The ghost was dropped as stale in one of the plans; that plan's diagnostics said so.
    dropped = [s for s in probe.diagnostics if any(kv.key == "dropped ghost" for kv in s.values)]
    assert dropped, "no diagnostics reported the stale ghost track"
    reason = {kv.key: kv.value for kv in dropped[0].values}["dropped ghost"]
    assert reason.startswith("stale")
    assert "ghost" in dropped[0].message


def test_markers_outline_both_tubes(inprocess_loop, scenario_path):
    from visualization_msgs.msg import Marker, MarkerArray

    loop = inprocess_loop(scenario_path("head_on"))
    got = []
    probe = loop.add_node(Node("marker_probe", context=loop.context))
    probe.create_subscription(MarkerArray, "/avoider/tubes", got.append, 10)
    loop.spin_until(lambda: loop.avoider.count_subscribers("/avoider/tubes") > 0, "the marker subscription")
    loop.step()
    # A watchdog plan before the first odometry may publish a DELETEALL alone first: wait for the
    # markers of a designed tube.
    loop.spin_until(lambda: any(len(m.markers) > 1 for m in got), "markers of a designed tube")
    markers = [m for m in got if len(m.markers) > 1][-1].markers
    assert markers[0].action == Marker.DELETEALL
    steps = loop.avoider.config.settings.design.steps
    ns = {m.ns for m in markers[1:]}
    assert ns == {"ego", "intruder/intruder_1"}
    assert len(markers) == 1 + 2 * (steps + 1)
    pts = np.array([[p.x, p.y, p.z] for m in markers[1:] for p in m.points])
    assert np.all(np.isfinite(pts))


def test_fenced_encounter_alerts_per_track_and_draws_the_fence(inprocess_loop, scenario_path):
    """The scenario's geofence is in the node's designs and checks; /diagnostics carries one
    alert status per track next to the tube status; ~/tubes outlines the fence."""
    from visualization_msgs.msg import MarkerArray

    loop = inprocess_loop(scenario_path("geofence_head_on"))
    probe = loop.add_node(Probe(context=loop.context))
    got = []
    probe.create_subscription(MarkerArray, "/avoider/tubes", got.append, 10)
    loop.spin_until(lambda: loop.avoider.count_subscribers("/avoider/tubes") > 0, "the marker subscription")
    for _ in range(3):
        loop.step()
    loop.spin_until(lambda: probe.alerts and any(len(m.markers) > 1 for m in got), "an alert status and markers")
    plan = loop.avoider.last_plan
    assert loop.avoider.core.statics.names[:6] == ("fence +x", "fence +y", "fence +z", "fence -x", "fence -y",
                                                   "fence -z")
    assert plan.check.static is not None and plan.check.static.safe and plan.check.safe
    status = probe.alerts[-1]
    values = {kv.key: kv.value for kv in status.values}
    assert status.name == "alert: intruder_1 (avoider)" and values["track id"] == "intruder_1"
    # Held at Ubar the ego's tube meets the intruder's: at least preventive, with a time to loss.
    assert values["alert level"] in ("preventive", "corrective")
    assert status.level == (DiagnosticStatus.WARN if values["alert level"] == "corrective" else DiagnosticStatus.OK)
    assert 0 < float(values["time to loss of separation s"]) <= 5.0
    markers = [m for m in got if len(m.markers) > 1][-1].markers
    fence = [m for m in markers if m.ns == "static/geofence"]
    assert len(fence) == 1
    ys = [p.y for p in fence[0].points]
    assert max(ys) == pytest.approx(2.5)                 # the wall of the scenario file


def test_explicit_defaults_describe_the_head_on_vehicle(scenario_path):
    """The code's explicit defaults are the vehicle, bound and design of config/scenarios/head_on.yaml."""
    from reach_ca.core.scenarios.scenario import load_scenario

    file_values = params.scenario_values(load_scenario(scenario_path("head_on")))
    defaults = {s.name: s.default for s in params.AVOIDER}
    for name, v in file_values.items():
        assert params._same(defaults[name], v), f"{name}: default {defaults[name]!r}, head_on {v!r}"


def test_decoding_a_tube_needs_the_matching_shape(inprocess_loop, scenario_path):
    """Decoding with the mpc's own Mbar equals decoding with the published shape message."""
    loop = inprocess_loop(scenario_path("head_on"))
    loop.step()
    msg = loop.avoider.last_tube_msg
    start, tube = joint_trajectory_to_tube(msg, loop.avoider.shape_msg, loop.avoider.hover_thrust)
    _, tube2 = joint_trajectory_to_tube(msg, loop.mpc.config.ubar.shape, loop.mpc.hover_thrust)
    np.testing.assert_allclose(tube.alpha, tube2.alpha, atol=1e-12)
    assert start == pytest.approx(loop.avoider.last_plan.start, abs=1e-9)


def _plan_again(loop) -> None:
    """Step until the avoider has planned on a new odometry (the sim sends one every other step)."""
    plans = loop.avoider.stats["plans"]
    while loop.avoider.stats["plans"] == plans:
        loop.step()


def _kv(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def test_diagnostics_count_the_publishers_of_each_input_and_warn_on_a_second_one(inprocess_loop, scenario_path):
    """The sim alone publishes odom and intruders: OK, naming it. A second node publishing tracks
    (here the probe, as a spoofer would) turns the status WARN and names that node; the expected
    counts are parameters, changeable at run time."""
    loop = inprocess_loop(scenario_path("head_on"))
    loop.step()
    first = loop.avoider.last_input_status
    assert first.level == DiagnosticStatus.OK, first.message
    assert _kv(first)["odom publishers"] == "1" and _kv(first)["intruders publisher nodes"] == "/sim"

    probe = loop.add_node(Probe(context=loop.context))
    loop.spin_until(lambda: loop.avoider.count_publishers("intruders") == 2, "the probe's publishers in the graph")
    n = len(probe.input_statuses)
    _plan_again(loop)
    loop.spin_until(lambda: len(probe.input_statuses) > n, "the input status on /diagnostics")
    warn = probe.input_statuses[-1]
    assert warn.level == DiagnosticStatus.WARN
    assert "/intruders has 2 publisher(s), expected 1" in warn.message and "/probe" in warn.message
    assert _kv(warn)["intruders publishers"] == "2" and _kv(warn)["intruders publisher nodes"] == "/probe, /sim"
    # The tube itself is not affected: its own status stays what the plan says.
    assert loop.avoider.last_plan.level == "OK"

    results = set_remote_parameters(probe, loop.executor, "/avoider",
                                    {"expected_publishers.odom": 2, "expected_publishers.intruders": -1})
    assert [r.successful for r in results] == [True, True], [r.reason for r in results]
    _plan_again(loop)
    ok = loop.avoider.last_input_status
    assert ok.level == DiagnosticStatus.OK, ok.message
    assert _kv(ok)["intruders expected publishers"] == "not checked"


def test_unmanaged_is_active_at_once_and_managed_waits_unconfigured(ros_domain, scenario_path):
    """`managed` false (the default): configured and active when constructed, as a plain node.
    `managed` true: nothing built until configure; configure then builds the programs and
    measures the model error, without publishing; cleanup releases them."""
    import rclpy
    from rclpy.context import Context

    from reach_ca.nodes.avoider import AvoiderNode

    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=ros_domain)
    nodes = []
    try:
        common = [Parameter("scenario", value=scenario_path("head_on"))]
        plain = AvoiderNode(context=ctx, parameter_overrides=common)
        nodes.append(plain)
        assert plain._state_machine.current_state[1] == "active" and plain.core is not None
        managed = AvoiderNode("managed_avoider", context=ctx,
                              parameter_overrides=common + [Parameter("managed", value=True)])
        nodes.append(managed)
        assert managed._state_machine.current_state[1] == "unconfigured"
        assert managed.core is None and managed.count_publishers("control_set") == 1   # only the plain one's
        managed.trigger_configure()
        assert managed._state_machine.current_state[1] == "inactive"
        assert managed.core is not None and managed.model_error.within_tolerance
        assert managed.stats["plans"] == 0
        managed.trigger_cleanup()
        assert managed._state_machine.current_state[1] == "unconfigured" and managed.core is None
    finally:
        for node in nodes:
            node.destroy_node()
        ctx.try_shutdown()


@contextlib.contextmanager
def _sim_time_mpc(ros_domain, scenario_path):
    """An mpc node on head_on under simulated time (no /clock: the test sets the time), in its
    own context, destroyed after."""
    import rclpy
    from rclpy.context import Context

    from reach_ca.nodes.mpc import MpcNode

    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=ros_domain)
    node = None
    try:
        node = MpcNode(context=ctx, parameter_overrides=[
            Parameter("scenario", value=scenario_path("head_on")), Parameter("use_sim_time", value=True)])
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        ctx.try_shutdown()


def test_the_mpc_never_holds_an_input_into_a_step_it_was_not_chosen_for(ros_domain, scenario_path):
    """The mpc node (on its timer) picks each input for the time until its next command: the
    timer's next tick, or the tube's next step boundary when that comes first, where it then
    commands again (a one-shot timer). A command off the timer's grid (a tube's arrival, a late
    tick) right before a boundary is so chosen inside U_k alone and replaced at the boundary: no
    hold crosses it (where U_k and U_k+1 do not meet, a crossing hold has no input in both)."""
    from rclpy.time import Time

    from reach_ca.core.sets.ellipsoid import Ellipsoid
    from reach_ca.core.tubes.control_tube import ControlTube
    from reach_ca.core.tubes.tracks import EgoEstimate

    with _sim_time_mpc(ros_domain, scenario_path) as node:
        clock = node.get_clock()
        clock.set_ros_time_override(Time(nanoseconds=10 * 10**9))
        ubar = node.config.ubar
        # Sets that do not meet at any boundary: a point at a different corner of Ubar per step.
        steps, dt = 8, 0.25
        corners = ubar.center + 0.8 * np.sqrt(np.diag(ubar.shape)) * np.array([[1, 1, -1], [-1, 1, 1]] * 4)[:steps]
        tube = ControlTube(dt, corners, np.full(steps, 1e-6), ubar.shape)
        node.tube, node.tube_start, node.shape = tube, 10.0, ubar.shape
        holds = []
        real = node.controller.command

        def recording(x0, goal, tube_, start, now, hold):
            holds.append((now, hold))
            return real(x0, goal, tube_, start, now, hold)

        node.controller.command = recording
        for now in (10.0, 10.03, 10.23, 10.24, 10.499, 10.51):
            clock.set_ros_time_override(Time(nanoseconds=int(round(now * 1e9))))
            node._timer.reset()                # a tick of the timer now (late: off its grid), the next one period on
            node.estimate = EgoEstimate(now, np.r_[-1.0, 0.5, 0.0, 0.2, np.zeros(6)], 1e-6 * np.eye(10), 0.0)
            cmd = node.step()
            _, hold = holds[-1]
            k0, k_end = tube.index_at(now - 10.0), tube.index_at(now + hold - 10.0 - 1e-9)
            assert k0 == k_end, f"at {now}: held {hold:.3f} s, from U_{k0} into U_{k_end}"
            assert hold <= node.config.period + 1e-9
            boundary = 10.0 + (k0 + 1) * dt
            assert hold == pytest.approx(min(node.config.period, boundary - now), abs=1e-6), (now, hold)
            if boundary - now < node.config.period - 1e-6:      # the next command: at the boundary
                assert node._boundary_timer is not None
                assert node._boundary_timer.timer_period_ns == pytest.approx((boundary - now) * 1e9, abs=1e3)
            assert Ellipsoid(tube.centers[k0], tube.alpha[k0] * tube.shape).contains(cmd.u, tol=1e-6), (now, cmd)


def _axes(value: str) -> np.ndarray:
    """A '[x, y, z]' KeyValue back to numbers (an empty entry is NaN)."""
    return np.array([float(x) if x.strip() else np.nan for x in value.strip("[]").split(",")])


@pytest.mark.slow      # the avoider's start-up model error of the attitude level: 5 to 20 s
def test_diagnostics_carry_the_wind_estimate_and_the_disturbance_bound(inprocess_loop, scenario_path, tmp_path):
    """The avoider takes the mpc's commands on `cmd`, estimates the 4 m/s headwind the sim flies
    in (the scenario tells the avoider nothing), and says so on /diagnostics; a bad command is
    rejected and counted."""
    import yaml
    from sensor_msgs.msg import JointState

    data = yaml.safe_load(open(scenario_path("realistic_head_on")))
    data["vehicle_file"] = str((Path(scenario_path("realistic_head_on")).parent / data["vehicle_file"]).resolve())
    data["simulation"]["wind"] = [-4.0, 0.0, 0.0]
    path = tmp_path / "windy_head_on.yaml"
    path.write_text(yaml.safe_dump(data))
    loop = inprocess_loop(str(path))
    probe = loop.add_node(Probe(context=loop.context))
    cmd_pub = probe.create_publisher(JointState, "cmd", 10)
    loop.step()
    loop.spin_until(lambda: len(probe.diagnostics) >= 1, "the first plan's diagnostics")
    first = {kv.key: kv.value for kv in probe.diagnostics[0].values}
    # no input flown known yet: the vehicle file's W as it is
    assert first["wind estimator status"] in ("no_odometry", "no_commands")
    assert first["wind estimate used"] == "true"
    own = np.sqrt(np.diag(loop.avoider.config.vehicle.disturbance.shape))
    assert np.allclose(_axes(first["disturbance bound m/s^2"]), own, rtol=1e-3)
    bad = JointState(name=["thrust", "roll"], position=[9.81, 0.0])
    bad.header.stamp = loop.sim.get_clock().now().to_msg()
    cmd_pub.publish(bad)
    loop.spin_until(lambda: loop.avoider.rejected["cmd"]["joint_names"] == 1, "the rejection of a bad cmd")
    for _ in range(30):            # 3 s: the estimate converges within about 1 s of commands
        loop.step()
    loop.spin_until(lambda: len(probe.diagnostics) >= loop.avoider.stats["plans"], "every plan's diagnostics")
    values = probe.last_values()
    plan = loop.avoider.last_plan
    assert values["wind estimator status"] == "converged", values["wind estimator message"]
    assert int(values["commands accepted"]) >= 25 and values["rejected cmd joint_names"] == "1"
    wind = _axes(values["wind estimate m/s"])
    assert np.allclose(wind[:2], [-4.0, 0.0], atol=0.5), wind
    d = _axes(values["disturbance estimate m/s^2"])
    assert np.allclose(d[:2], [-1.6, 0.0], atol=0.2), d           # D w_air, D = 0.4 1/s
    assert np.allclose(_axes(values["disturbance centre m/s^2"]), d, atol=1e-5)
    bound = _axes(values["disturbance bound m/s^2"])
    assert np.allclose(bound, np.sqrt(np.diag(plan.disturbance.shape)), rtol=1e-5) and np.all(bound > 0)
    assert np.all(_axes(values["wind sigma m/s"]) > 0)
    # what the tube added for the disturbance: only where the plan reports it
    assert ("disturbance width m" in values) == (getattr(plan, "disturbance_width_m", None) is not None)
    # the mpc's own estimate (its odometry, the commands it sent) agrees with the avoider's
    mine = loop.mpc.wind.estimate
    assert mine.converged and np.allclose(mine.disturbance, plan.wind.disturbance, atol=0.1)


def test_the_mpc_sends_no_command_before_the_first_clock(ros_domain, scenario_path):
    """Under simulated time, before /clock has ticked, the node's time is zero: a command stamped
    so has no time and every reader refuses it (the avoider counts it under 'rejected cmd
    stamp_zero'). The mpc sends none then and says why; once the clock runs, it commands."""
    from rclpy.time import Time

    with _sim_time_mpc(ros_domain, scenario_path) as node:
        sent = []
        node._cmd_pub.publish = sent.append           # what leaves the node, without a reader
        before = node.step()
        assert not sent and node.stats["commands"] == 0
        assert before.status == "hover" and "/clock" in before.message
        node.get_clock().set_ros_time_override(Time(nanoseconds=2 * 10**9))
        node.step()
        assert len(sent) == 1 and node.stats["commands"] == 1
        assert sent[0].header.stamp.sec == 2
