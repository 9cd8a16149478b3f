"""The one `main` every node shares (nodes.spin.run_node): a Ctrl-C ends a node with exit 0
whenever it lands, and the binding's errors that race with the shutdown are the shutdown's."""

from __future__ import annotations

import pytest

import rclpy

from reach_ca.nodes import spin

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one


class _Node:
    """Stands in for a node: `spin` is what rclpy.spin does with it, `destroy` what destroy_node does."""

    destroyed = 0

    def __init__(self, on_spin, on_destroy=None):
        self.on_spin, self.on_destroy = on_spin, on_destroy

    def destroy_node(self):
        _Node.destroyed += 1
        if self.on_destroy is not None:
            self.on_destroy()


def _run(monkeypatch, node):
    monkeypatch.setattr(spin.rclpy, "spin", lambda n: n.on_spin())
    spin.run_node(lambda: node, "test_node", args=[])


def _shutdown_then(exc):
    def step():
        rclpy.try_shutdown()
        raise exc
    return step


def test_a_ctrl_c_during_the_shutdown_still_ends_cleanly(monkeypatch, ros_domain):
    def interrupted():
        raise KeyboardInterrupt
    before = _Node.destroyed
    try:
        _run(monkeypatch, _Node(_shutdown_then(KeyboardInterrupt()), on_destroy=interrupted))
    except KeyboardInterrupt:          # caught here: escaping, it would stop the whole pytest run
        pytest.fail("a Ctrl-C during the shutdown escaped run_node (the process would die of SIGINT)")
    assert _Node.destroyed == before + 1 and not rclpy.ok()


def test_a_binding_error_after_the_shutdown_is_the_shutdown(monkeypatch, ros_domain):
    _run(monkeypatch, _Node(_shutdown_then(RuntimeError("Unable to convert call argument '0' to Python object"))))
    assert not rclpy.ok()


def test_a_binding_error_while_running_is_a_failure(monkeypatch, ros_domain):
    def fails():
        raise RuntimeError("a real bug")
    with pytest.raises(RuntimeError, match="a real bug"):
        _run(monkeypatch, _Node(fails))
    assert not rclpy.ok()                                   # and the context is shut down anyway
