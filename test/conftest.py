"""Shared fixtures, and which parts of the suite this machine can run.

The core tests (test/*.py) need no ROS. The ROS tests live in test/ros/ (their fixtures in
test/ros/conftest.py); where rclpy is not importable that folder is not collected, and the
session header says so. Tests that need an optional extra are likewise left out, by name, with
the extra to install. Markers (setup.cfg): ros (everything under test/ros), dds (talks over
DDS: processes or in-process nodes), slow (over about 15 s each); `pytest -m "not dds"` is the
fast subset.
"""

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# (path below test/, modules it needs, how to get them): left out of collection when one is missing.
OPTIONAL = (
    ("ros", ("rclpy",), "ROS 2 Jazzy's Python side: make venv, or source a ROS 2 Jazzy install"),
    ("ros/test_replay.py", ("rosbags",), "the record extra: pip install -e '.[record]'"),
    ("test_campaign_dask.py", ("distributed",), "the campaign extra: pip install -e '.[campaign]'"),
    ("test_packaging.py", ("colcon_core", "colcon_ros", "colcon_python_setup_py", "catkin_pkg"),
     "colcon-core, colcon-ros, colcon-python-setup-py and catkin_pkg (make venv installs them)"),
    ("test_lint.py", ("ruff",), "the test extra: pip install -e '.[test]'"),
)


def _missing(modules):
    return [m for m in modules if importlib.util.find_spec(m) is None]


LEFT_OUT = [(path, _missing(modules), how) for path, modules, how in OPTIONAL if _missing(modules)]
collect_ignore = [path for path, _, _ in LEFT_OUT]


def pytest_report_header(config):
    return [f"not collected: test/{path} ({', '.join(missing)} not importable; {how})"
            for path, missing, how in LEFT_OUT]
SCENARIOS = REPO / "config" / "scenarios"


@pytest.fixture
def scenario_path():
    """scenario_path('head_on') -> absolute path of config/scenarios/head_on.yaml."""
    def path(name: str) -> str:
        p = SCENARIOS / f"{name}.yaml"
        assert p.is_file(), f"missing scenario file {p}"
        return str(p)
    return path
