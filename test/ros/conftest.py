"""Fixtures of the ROS tests: a private ROS domain, in-process loops, node processes. Every test
below this folder is marked `ros` (test/conftest.py leaves the folder out where rclpy is missing)."""

import pytest

from reach_ca.harness import flight as harness


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "/ros/" in str(item.path):
            item.add_marker(pytest.mark.ros)


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS domain id no other test (in this or a concurrent session) holds, with localhost-only
    discovery for everything this test starts (in process or as a process)."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    with harness.reserved_domain() as dom:
        monkeypatch.setenv("ROS_DOMAIN_ID", str(dom))
        yield dom


@pytest.fixture
def inprocess_loop(ros_domain):
    """Factory: inprocess_loop(scenario, avoid=True, ...) -> harness.InProcessLoop on this test's
    domain, in a fresh rclpy Context. Every loop made is closed (nodes destroyed, context shut
    down) at teardown, also when the test fails. Loops made by one test share its domain, so make
    them one after another (close the first), not side by side."""
    loops = []

    def make(scenario: str, **kwargs):
        loop = harness.InProcessLoop(scenario, ros_domain, **kwargs)
        loops.append(loop)
        return loop

    yield make
    for loop in loops:
        loop.close()


@pytest.fixture
def node_processes(ros_domain, tmp_path):
    """harness.NodeProcesses on this test's domain, logging to tmp_path; always stopped and reaped
    (SIGINT, SIGTERM, SIGKILL) at teardown."""
    procs = harness.NodeProcesses(ros_domain, tmp_path / "logs")
    try:
        yield procs
    finally:
        procs.stop()
