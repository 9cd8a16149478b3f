"""The sim with a fleet file (reach_ca.nodes.sim), in process and stepped by hand: every
vehicle in its namespace, the peers' tracks and the committed tubes relayed by the link after its
latency to every other vehicle, and a refusal of an ambiguous configuration."""

from pathlib import Path

import pytest

import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from reach_ca.core.base.errors import InvalidInput
from reach_ca.interface.commitment_msg import commitment_to_msg, msg_to_commitment
from reach_ca.nodes.sim import SimNode
from reach_ca.interface.contract import COMMITMENT_QOS, INTRUDERS_QOS
from reach_ca.harness.flight import spin_until

from test_commitment_msg import _commitment

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one

FLEET = str(Path(__file__).resolve().parents[2] / "config" / "fleets" / "swap_4_intruder.yaml")


@pytest.fixture
def context(ros_domain):
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=ros_domain)
    yield ctx
    ctx.try_shutdown()


def _sim(context, **extra):
    values = {"fleet_file": FLEET, "use_timer": False, "publish_clock": False, "use_sim_time": True, **extra}
    return SimNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


def test_the_link_relays_tracks_and_commitments_after_its_latency(context):
    sim = _sim(context)
    probe = Node("probe", context=context)
    ex = SingleThreadedExecutor(context=context)
    try:
        ex.add_node(sim)
        ex.add_node(probe)
        got: dict = {v: [] for v in sim.fleet.ids}
        tracks: dict = {v: [] for v in sim.fleet.ids}
        for v in sim.fleet.ids:
            probe.create_subscription(Float64MultiArray, f"/{v}/peers/commitments",
                                      lambda m, v=v: got[v].append(m), COMMITMENT_QOS)
            probe.create_subscription(Odometry, f"/{v}/intruders", lambda m, v=v: tracks[v].append(m), INTRUDERS_QOS)
        pub = probe.create_publisher(Float64MultiArray, "/uav1/commitment", COMMITMENT_QOS)
        spin_until(ex, lambda: pub.get_subscription_count() >= 1 and all(
            probe.count_publishers(f"/{v}/peers/commitments") >= 1 and probe.count_publishers(f"/{v}/intruders") >= 1
            for v in got), 20.0, "the sim's endpoints")
        sim.advance(0.0)                                          # t = start: tracks sent, none due yet
        spin_until(ex, lambda: all(len(t) >= 1 for t in tracks.values()), 20.0, "the intruder's tracks")
        assert {m.child_frame_id for t in tracks.values() for m in t} == {"intruder_1"}   # own sensor, no delay
        sent = _commitment()
        pub.publish(commitment_to_msg(sent))
        spin_until(ex, lambda: sim.stats["commitments_received"] == 1, 20.0, "the sim to take the commitment")
        sim.advance(0.05)
        ex.spin_once(timeout_sec=0.2)
        assert not any(got.values())                              # latency 0.1 s: not yet
        sim.advance(0.06)
        spin_until(ex, lambda: all(len(got[v]) == 1 for v in ("uav2", "uav3", "uav4")), 20.0, "the relayed copies")
        assert got["uav1"] == []                                  # never back to the sender
        assert msg_to_commitment(got["uav3"][0]).tube.controls.centers.tolist() == \
            sent.tube.controls.centers.tolist()
        # The peers' tracks came over the link too, one per peer, stamped when they were sent.
        spin_until(ex, lambda: {m.child_frame_id for m in tracks["uav2"]} >= {"uav1", "uav3", "uav4"}, 20.0, "peers")
        peer = next(m for m in tracks["uav2"] if m.child_frame_id == "uav1")
        start = sim.config.start_time
        assert peer.header.stamp.sec + peer.header.stamp.nanosec * 1e-9 == pytest.approx(start, abs=1e-9)
        assert sim.link.lost == 0 and sim.min_distance() > 30.0
    finally:
        ex.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        sim.destroy_node()


def test_a_sim_given_both_a_scenario_and_a_fleet_file_refuses_to_start(context, scenario_path):
    with pytest.raises(InvalidInput, match="expected one of them"):
        _sim(context, scenario=scenario_path("head_on"))
