"""The one `main` every node shares, in the Jazzy form of the ros2/demos examples."""

from __future__ import annotations

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

from reach_ca.core.errors import InvalidInput
from reach_ca.core.validity import ModelInvalid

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
    except RCLError:
        # SIGINT shuts the context down at once; a timer callback publishing at that moment gets
        # "context is invalid". That is the requested shutdown, not a failure; anything else is.
        if rclpy.ok():
            raise
    except (InvalidInput, ParameterException, ModelInvalid) as exc:
        rclpy.logging.get_logger(name).fatal(f"cannot start: {exc}")
        raise SystemExit(2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
