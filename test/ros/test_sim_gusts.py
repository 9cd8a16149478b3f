"""The sim node and the core loop fly the same air: a scenario with Dryden gusts, the node
stepped by hand in process, against the core's closed loop and a bare core World on the same
seed (reach_ca.nodes.sim, reach_ca.core.sim.gusts)."""

from pathlib import Path

import numpy as np
import pytest
import yaml

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.core.sim.closed_loop import FlightSettings, fly
from reach_ca.core.sim.world import World
from reach_ca.nodes.sim import SimNode

ROOT = Path(__file__).resolve().parents[2]
STEPS = 150


@pytest.fixture
def context(ros_domain):
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=ros_domain)
    yield ctx
    ctx.try_shutdown()


@pytest.fixture
def gusty_file(tmp_path):
    src = ROOT / "config" / "scenarios" / "realistic_head_on.yaml"
    data = yaml.safe_load(src.read_text())
    data["vehicle_file"] = str((src.parent / data["vehicle_file"]).resolve())
    data["simulation"].update(wind=[2.0, -3.0, 0.0], gusts={"sigma": 1.2, "scale": 40.0, "seed": 9})
    path = tmp_path / "gusty.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_node_and_the_core_loop_fly_the_same_gusts(context, gusty_file):
    """At 100 Hz (both sides' physics rate) the node's air, tick by tick, is the air the core's
    closed loop flies in, and the node's ego under its held hover command is a core World's under
    the same command, to the last bit: one code, one seed."""
    sim = SimNode(context=context, parameter_overrides=[
        Parameter("scenario", value=str(gusty_file)), Parameter("use_timer", value=False),
        Parameter("publish_clock", value=False), Parameter("use_sim_time", value=True)])
    try:
        world = sim.vehicles[0].world
        node_air, node_ego = [], []
        for _ in range(STEPS):
            node_air.append(world.air())
            sim.advance(0.01)
            node_ego.append(world.ego.copy())
    finally:
        sim.destroy_node()
    scenario = load_scenario(gusty_file)
    core_air = []
    fly(scenario, FlightSettings(avoid=False, duration=(STEPS - 1) * 0.01),
        on_step=lambda w, t: core_air.append(w.air()) and False)
    np.testing.assert_array_equal(np.array(node_air), np.array(core_air))
    assert np.std(np.array(core_air)[:, :2], axis=0).min() > 1e-3          # the gusts blew
    bare = World(scenario)
    for k in range(STEPS):
        bare.step(0.01, np.zeros(3))
        np.testing.assert_array_equal(node_ego[k], bare.ego)
