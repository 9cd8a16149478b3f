"""The independent plant (core.sim.rotorpy_plant): rotorpy's multirotor flies the ego when a
scenario's simulation says `plant: rotorpy`. Skipped without rotorpy (an optional extra).

References: rotorpy's own state (not the package's airframe) and the package's airframe flown
beside it on the same commands: the two simulators must agree on what a command does to first
order (hover holds, a pitch step accelerates forward by about g tan(theta) less drag) and must
not be the same computation."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics import airframe
from reach_ca.core.scenarios.scenario import scenario_from_dict
from reach_ca.core.sim.rotorpy_plant import RotorpyPlant, rotorpy_available
from reach_ca.core.sim.world import World

pytestmark = pytest.mark.skipif(not rotorpy_available(), reason="rotorpy is not installed (the rotorpy extra)")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "config" / "scenarios"


def hummingbird_head_on(plant="rotorpy"):
    d = yaml.safe_load((SCENARIOS / "realistic_head_on.yaml").read_text())
    d["vehicle_file"] = "../vehicles/rotorpy_hummingbird.yaml"
    d["control_bound"]["semi_axes"][0] = 1.5
    d["simulation"]["plant"] = plant
    return scenario_from_dict(d, SCENARIOS)


def test_hover_holds_and_a_pitch_step_flies_forward_like_the_airframe_but_not_identically():
    sc = hummingbird_head_on()
    v = sc.vehicle
    plant = RotorpyPlant(v, [0.0, 0.0, 20.0], [0.0, 0.0, 0.0], 0.0, [0.0, 0.0, 0.0])
    ours = airframe.initial_state(v, [0.0, 0.0, 20.0], [0.0, 0.0, 0.0])
    for _ in range(100):                                        # 1 s of hover commands at 100 Hz
        x = plant.step([0.0, 0.0, 0.0], 0.01, 0.0, np.zeros(3))
    assert np.linalg.norm(x[0:3] - [0.0, 0.0, 20.0]) < 0.05
    theta = 0.1
    for _ in range(100):                                        # 1 s of 0.1 rad pitch, thrust for level flight
        cmd = [v.hover_thrust * (1 / np.cos(theta) - 1), 0.0, theta]
        x = plant.step(cmd, 0.01, 0.0, np.zeros(3))
        ours = airframe.step(v, ours, cmd, 0.01, 0.0, np.zeros(3), substeps=1)
    # About g tan(theta) = 0.98 m/s^2 for most of the second, less drag: 0.6 to 1.0 m/s ahead.
    assert 0.6 < x[3] < 1.0 and 0.6 < ours[3] < 1.0
    assert abs(x[3] - ours[3]) < 0.15
    assert abs(x[3] - ours[3]) > 1e-4                           # another simulator, not the same numbers
    rot = x[6:15].reshape(3, 3)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    assert x[airframe.STATE_DIM] == pytest.approx(plant.params["k_eta"] * np.sum(plant.state["rotor_speeds"] ** 2))


def test_a_world_on_rotorpy_flies_rotorpys_state():
    world = World(hummingbird_head_on())
    assert isinstance(world.plant, RotorpyPlant)
    start = world.ego_position
    for _ in range(50):
        world.step(0.01, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(world.ego[0:3], world.plant.state["x"])
    # Level at 5 m/s, drag brakes it: about (v0 / D) (1 - exp(-D t)) with the file's D = 0.5 1/s.
    assert world.ego_position[0] - start[0] == pytest.approx(10.0 * (1 - np.exp(-0.25)), abs=0.2)
    assert World(hummingbird_head_on("airframe")).plant is None


def test_an_unknown_plant_or_parameter_set_is_refused():
    with pytest.raises(InvalidInput, match="simulation.plant"):
        hummingbird_head_on("gazebo")
    d = yaml.safe_load((SCENARIOS / "realistic_head_on.yaml").read_text())
    d["simulation"].update(plant="rotorpy", rotorpy_vehicle="x500")
    with pytest.raises(InvalidInput, match="rotorpy_vehicle"):
        World(scenario_from_dict(d, SCENARIOS))
