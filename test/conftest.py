"""Shared fixtures. Nothing here imports rclpy at module level: the core tests run without ROS.
The ROS test files call pytest.importorskip('rclpy') themselves; the fixtures below import the
harness (which needs rclpy) only when a test asks for them."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "config" / "scenarios"


@pytest.fixture
def scenario_path():
    """scenario_path('head_on') -> absolute path of config/scenarios/head_on.yaml."""
    def path(name: str) -> str:
        p = SCENARIOS / f"{name}.yaml"
        assert p.is_file(), f"missing scenario file {p}"
        return str(p)
    return path


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS domain id no other test (in this or a concurrent session) holds, with localhost-only
    discovery for everything this test starts (in process or as a process)."""
    harness = pytest.importorskip("reach_ca.harness.flight", reason="rclpy is not importable")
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
    from reach_ca.harness.flight import InProcessLoop

    loops = []

    def make(scenario: str, **kwargs):
        loop = InProcessLoop(scenario, ros_domain, **kwargs)
        loops.append(loop)
        return loop

    yield make
    for loop in loops:
        loop.close()


@pytest.fixture
def node_processes(ros_domain, tmp_path):
    """harness.NodeProcesses on this test's domain, logging to tmp_path; always stopped and reaped
    (SIGINT, SIGTERM, SIGKILL) at teardown."""
    from reach_ca.harness.flight import NodeProcesses

    procs = NodeProcesses(ros_domain, tmp_path / "logs")
    try:
        yield procs
    finally:
        procs.stop()
