"""The realistic encounter over real DDS: a 1 kg quadrotor flying attitude setpoints through its
simulated flight controller, head-on at 5 m/s each (config/scenarios/realistic_head_on.yaml), the
installed `sim`, `avoider` and `mpc` as processes on a private domain; and the avoider's start-up
refusal when the linear model does not hold.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml

from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.interface.convert import joint_trajectory_to_tube
from reach_ca.interface.feedback_msg import FEEDBACK_JOINT, unmark_feedback
from reach_ca.interface.contract import LEVEL_JOINTS
from reach_ca.harness.flight import TOLERANT_AVOIDER, TOLERANT_MPC, fly_processes

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one


def _fly(path, ros_domain, tmp_path, avoid):
    record = fly_processes(path, avoid=avoid, domain_id=ros_domain, log_dir=tmp_path / "logs",
                           startup_timeout=90.0, avoider_params=TOLERANT_AVOIDER,
                           mpc_params=TOLERANT_MPC)
    assert record.times[-1] == pytest.approx(load_scenario(path).simulation.duration, abs=1e-6)
    return record


def test_realistic_head_on_keeps_separation_and_reaches_the_goal(scenario_path, ros_domain, tmp_path,
                                                                 record_property):
    path = scenario_path("realistic_head_on")
    scenario = load_scenario(path)
    record = _fly(path, ros_domain, tmp_path, avoid=True)
    goal_miss = float(np.linalg.norm(record.ego[-1] - scenario.goal))
    record_property("closest_approach_m", round(record.min_distance, 3))
    record_property("goal_miss_m", round(goal_miss, 3))
    assert record.min_distance >= scenario.settings.separation, record.logs.get("avoider", "")
    assert goal_miss <= 1.0
    # The sets are attitude setpoints; every tube decodes with those joints, inside the bound.
    assert record.tubes
    # The shipped vehicle has a disturbance bound: every tube assumes the ancillary feedback and
    # is marked so (a reader that does not apply it rejects it), and decodes once unmarked.
    for _, msg in record.tubes:
        assert list(msg.joint_names) == list(LEVEL_JOINTS["attitude"]) + [FEEDBACK_JOINT]
        _, tube = joint_trajectory_to_tube(unmark_feedback(msg)[0], record.shape, scenario.vehicle.hover_thrust,
                                           joints=LEVEL_JOINTS["attitude"])
        assert np.all(tube.alpha <= 1.0)
    # The avoider measured its model error at start-up and flew with the separation inflated by it.
    values = record.diagnostics[-1]["values"]
    assert values["input level"] == "attitude"
    error = float(values["model error m"])
    assert 0.0 <= error <= scenario.validity.tolerance
    assert float(values["separation m"]) == pytest.approx(scenario.settings.separation + error, rel=1e-6)
    assert record.exit_codes == {"sim": 0, "avoider": 0, "mpc": 0}, record.logs


def test_realistic_head_on_without_the_avoider_loses_separation(scenario_path, ros_domain, tmp_path):
    path = scenario_path("realistic_head_on")
    record = _fly(path, ros_domain, tmp_path, avoid=False)
    assert record.min_distance < load_scenario(path).settings.separation


def test_the_avoider_refuses_to_start_where_the_linear_model_does_not_hold(node_processes, scenario_path,
                                                                          tmp_path):
    """The paper's head-on with the torque bound x10: the vehicle leaves the linear tube by tens of
    metres, so the node exits 2 and says how far, instead of publishing tubes that mean nothing."""
    data = yaml.safe_load(Path(scenario_path("head_on")).read_text())
    data["control_bound"]["semi_axes"] = [0.1, 6.0e-4, 6.0e-4]
    data["vehicle_file"] = str(Path(scenario_path("head_on")).parent / data["vehicle_file"])
    path = tmp_path / "head_on_x10.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = node_processes.start("avoider", {"scenario": str(path)})
    assert proc.wait(timeout=120.0) == 2
    log = node_processes.log_tail("avoider")
    assert "refusing to start" in log and "model error" in log
