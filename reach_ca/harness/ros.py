"""Talking to node processes from this process: a probe node on a fresh context, spinning until
an event, parameter and lifecycle services, and the one DDS start-up of a flight.

Every wait here is on an event (a predicate over what was received or what the graph shows)
with a wall-clock deadline, never a fixed sleep.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import rclpy
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

__all__ = ["HarnessTimeout", "spin_until", "probe_node", "set_remote_parameters", "change_lifecycle_state",
           "get_lifecycle_state", "clock_listeners", "start_up"]


class HarnessTimeout(TimeoutError):
    """A predicate did not come true before its wall-clock deadline."""



def spin_until(executor, predicate, timeout: float, what: str = "condition", poll: float = 0.01,
               check=None) -> None:
    """spin_once until predicate() is true; HarnessTimeout after `timeout` wall seconds.
    `check()` (optional) is called every turn and may raise (e.g. a node process died)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if check is not None:
            check()
        if time.monotonic() > deadline:
            raise HarnessTimeout(f"timed out after {timeout:g} s waiting for {what}")
        executor.spin_once(timeout_sec=poll)


@contextmanager
def probe_node(domain_id: int, make=None):
    """(node, executor): a node on a fresh rclpy context for `domain_id` (not the caller's argv),
    spun by its own SingleThreadedExecutor, and all three torn down on the way out, also on
    failure. `make(context) -> Node` builds the node (default: a plain Node named 'probe')."""
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    node = executor = None
    try:
        node = make(ctx) if make is not None else Node("probe", context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        yield node, executor
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        ctx.try_shutdown()


def set_remote_parameters(node: Node, executor, target: str, values: dict, timeout: float = 20.0) -> list:
    """Set parameters of node `target` through its parameter service (what `ros2 param set` does).
    Returns the SetParametersResult list."""
    client = node.create_client(SetParameters, f"{target.rstrip('/')}/set_parameters")
    try:
        spin_until(executor, lambda: client.service_is_ready(), timeout, f"{target}/set_parameters")
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        future = client.call_async(req)
        spin_until(executor, future.done, timeout, f"the reply of {target}/set_parameters")
        return list(future.result().results)
    finally:
        node.destroy_client(client)


def _call(node: Node, executor, srv_type, name: str, request, timeout: float):
    client = node.create_client(srv_type, name)
    try:
        spin_until(executor, lambda: client.service_is_ready(), timeout, name)
        future = client.call_async(request)
        spin_until(executor, future.done, timeout, f"the reply of {name}")
        return future.result()
    finally:
        node.destroy_client(client)


def change_lifecycle_state(node: Node, executor, target: str, transition: str, timeout: float = 60.0) -> bool:
    """Ask lifecycle node `target` for `transition` ('configure', 'activate', 'deactivate',
    'cleanup', 'shutdown') through its ChangeState service (what `ros2 lifecycle set` does).
    Returns whether the transition succeeded."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    req = ChangeState.Request(transition=Transition(label=transition))
    return bool(_call(node, executor, ChangeState, f"{target.rstrip('/')}/change_state", req, timeout).success)


def get_lifecycle_state(node: Node, executor, target: str, timeout: float = 30.0) -> str:
    """The current state label of lifecycle node `target` ('unconfigured', 'inactive', 'active',
    'finalized'), through its GetState service (what `ros2 lifecycle get` does)."""
    from lifecycle_msgs.srv import GetState

    return _call(node, executor, GetState, f"{target.rstrip('/')}/get_state", GetState.Request(),
                 timeout).current_state.label


def clock_listeners(node: Node) -> set[str]:
    """The fully qualified names of the nodes the graph shows subscribed to /clock."""
    return {f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in node.get_subscriptions_info_by_topic("/clock")}


def start_up(node: Node, executor, ready, on_clock, *, timeout: float, check=None, sim: str = "/sim") -> None:
    """The one DDS start-up of a flight, with the sim paused: wait until `ready()` (the flight's
    endpoints are in the graph and the recorder's own subscriptions are matched to their
    publishers) and every node named in `on_clock` (fully qualified, e.g. '/uav1/avoider_uav1')
    has its /clock subscription in the graph, then unpause `sim` through its parameter service.
    Every wait is on the graph or a reply, with `timeout` wall seconds in all; `check()` is called
    on every turn (e.g. NodeProcesses.check_alive). RuntimeError when the sim refuses to unpause."""
    wanted = set(on_clock)
    deadline = time.monotonic() + timeout

    def up() -> bool:
        return ready() and wanted <= clock_listeners(node)

    spin_until(executor, up, timeout, f"every node to come up (on /clock: {', '.join(sorted(wanted))})", check=check)
    results = set_remote_parameters(node, executor, sim, {"paused": False},
                                    timeout=max(5.0, deadline - time.monotonic()))
    if not results or not results[0].successful:
        raise RuntimeError(f"could not unpause the sim {sim}: {results}")
