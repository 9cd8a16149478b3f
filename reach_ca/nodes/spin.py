"""The one `main` every node shares, in the Jazzy form of the ros2/demos examples."""

from __future__ import annotations

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.validity import ModelInvalid

__all__ = ["run_node"]


def run_node(node_class, name: str, args=None) -> None:
    """rclpy.init, spin `node_class()` until Ctrl-C or shutdown, always destroy and shut down.

    A parameter or scenario refused at start, or a model error beyond its tolerance, ends the
    process with exit code 2 and one line saying why, not a traceback.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (InvalidInput, ParameterException, ModelInvalid) as exc:
        rclpy.logging.get_logger(name).fatal(f"cannot start: {exc}")
        raise SystemExit(2) from None
    except (RCLError, RuntimeError):
        # SIGINT shuts the context down at once: a timer publishing at that moment gets "context
        # is invalid" (RCLError), and on a loaded machine the executor taking a message then can
        # get a RuntimeError from the binding ("Unable to convert call argument"). Once the
        # context is down either is the requested shutdown, not a failure; before, it is one.
        if rclpy.ok():
            raise
    finally:
        _quietly(lambda: node is not None and node.destroy_node())
        _quietly(rclpy.try_shutdown)


def _quietly(step) -> None:
    """A step of the shutdown that a late Ctrl-C must not turn into a traceback: the Python half
    of the SIGINT that stopped spin can arrive in the middle of it (the process would then die of
    SIGINT, exit status -2, instead of exiting 0)."""
    try:
        step()
    except KeyboardInterrupt:
        pass
