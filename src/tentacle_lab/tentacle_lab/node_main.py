"""The `main` every single-threaded node shares: DDS settings, init, spin, clean shutdown."""

from __future__ import annotations

from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from .dds import configure_environment


def spin_node(make_node: Callable[[], Node], args: list[str] | None = None) -> None:
    """Create the node, spin it until Ctrl-C or SIGTERM, then destroy it and shut rclpy down."""
    configure_environment()
    rclpy.init(args=args)
    node = make_node()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # a callback interrupted by SIGTERM finds its context gone: that is a shutdown
        if node.context.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
