"""The closed loop over real DDS: the installed `avoider`, `sim` and `mpc` executables as processes
on a private ROS domain (localhost discovery only), on the sim's /clock, recorded by a node in the
test process (reach_ca.harness.flight.fly_processes). The processes are always stopped and reaped,
SIGINT then SIGTERM then SIGKILL, also when a test fails.

The headline: on the paper's head-on encounter the avoider keeps the vehicles at least 1 m apart
for the whole flight; with the avoider off (the mpc flying inside the plain bound Ubar) the same
encounter comes closer than 1 m, so the first test has teeth.
"""

import numpy as np
import pytest

from reach_ca.core.scenarios.scenario import load_scenario
from reach_ca.interface.convert import joint_trajectory_to_tube
from reach_ca.harness.flight import TOLERANT_AVOIDER, fly_processes, spin_until

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one

SEPARATION = 1.0


def _fly(scenario_path, ros_domain, tmp_path, avoid):
    path = scenario_path("head_on")
    record = fly_processes(path, avoid=avoid, domain_id=ros_domain, log_dir=tmp_path / "logs",
                           startup_timeout=60.0, avoider_params=TOLERANT_AVOIDER)
    duration = load_scenario(path).simulation.duration
    # The whole flight was recorded (truth at 20 Hz from t = 0 to the scenario's duration).
    assert record.times[0] == pytest.approx(0.0, abs=1e-9)
    assert record.times[-1] == pytest.approx(duration, abs=1e-6)
    assert np.all(np.diff(record.times) > 0)
    return record


def test_head_on_keeps_separation_with_the_avoider(scenario_path, ros_domain, tmp_path, record_property):
    record = _fly(scenario_path, ros_domain, tmp_path, avoid=True)
    record_property("closest_approach_m", round(record.min_distance, 4))
    record_property("closest_time_s", round(record.closest_time, 3))
    record_property("tubes_received", len(record.tubes))
    record_property("wall_time_s", round(record.wall_time, 2))
    assert record.min_distance >= SEPARATION, (
        f"closest approach {record.min_distance:.3f} m at t = {record.closest_time:.2f} s\n"
        + record.logs.get("avoider", ""))
    # Tubes flowed and every one decodes against the published Mbar, inside the bound.
    assert record.shape is not None and len(record.tubes) > 0
    hover = load_scenario(scenario_path("head_on")).vehicle.hover_thrust
    for _start, msg in record.tubes:
        _, tube = joint_trajectory_to_tube(msg, record.shape, hover)
        assert np.all(tube.alpha <= 1.0)
    # No plan was declared unsafe, and the nodes shut down cleanly on SIGINT.
    assert not [d for d in record.diagnostics if d["message"].startswith("UNSAFE")]
    assert record.exit_codes == {"sim": 0, "avoider": 0, "mpc": 0}, record.logs


def test_head_on_without_the_avoider_loses_separation(scenario_path, ros_domain, tmp_path, record_property):
    record = _fly(scenario_path, ros_domain, tmp_path, avoid=False)
    record_property("closest_approach_m", round(record.min_distance, 4))
    record_property("wall_time_s", round(record.wall_time, 2))
    assert record.min_distance < SEPARATION
    assert record.tubes == []


def test_a_bad_parameter_at_start_is_refused_with_its_reason(node_processes):
    proc = node_processes.start("avoider", {"odom_timeout": -1.0})
    code = proc.wait(timeout=60.0)
    assert code == 2
    log = node_processes.log_tail("avoider")
    assert "cannot start" in log and "odom_timeout" in log


def test_a_bad_parameter_at_run_time_is_refused_and_the_process_keeps_running(node_processes, ros_domain,
                                                                              scenario_path):
    from rclpy.node import Node

    from reach_ca.harness.flight import probe_node, set_remote_parameters

    node_processes.start("avoider", {"scenario": scenario_path("head_on")})
    with probe_node(ros_domain, lambda ctx: Node("param_client", context=ctx)) as (node, ex):
        (r,) = set_remote_parameters(node, ex, "/avoider", {"deadline": 0.0}, timeout=60.0)
        assert not r.successful and "deadline" in r.reason
        (r,) = set_remote_parameters(node, ex, "/avoider", {"deadline": 0.3})
        assert r.successful, r.reason
        node_processes.check_alive()
        spin_until(ex, lambda: "avoider" in node.get_node_names(), 30.0, "the avoider in the graph")
    assert node_processes.stop()["avoider"] == 0
