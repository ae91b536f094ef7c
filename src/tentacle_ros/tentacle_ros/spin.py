"""The one ``main`` every node shares: DDS settings, init, spin until SIGINT/SIGTERM, clean shutdown.

Signals only set a flag; the loop then stops spinning and ``on_shutdown`` runs while the context is
still valid (the coil driver ramps to zero there), so no callback ever finds its context gone.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from tentacle_ros.dds import configure_environment

N = TypeVar("N", bound=Node)


def spin_node(
    make_node: Callable[[], N],
    args: list[str] | None = None,
    *,
    num_threads: int = 1,
    on_start: Callable[[N], object] | None = None,
    on_shutdown: Callable[[N], object] | None = None,
) -> None:
    """Create the node, spin it until Ctrl-C or SIGTERM, then shut it down and destroy it.

    Args:
        make_node: builds the node (after ``rclpy.init``).
        args: command-line arguments (``--ros-args ...``); None means ``sys.argv``.
        num_threads: 1 for a single-threaded executor, more for a multi-threaded one.
        on_start: called once with the node before spinning (e.g. lifecycle autostart).
        on_shutdown: called once with the node after the last spin, context still valid.
    """
    configure_environment()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = make_node()
    executor: Executor = (
        SingleThreadedExecutor() if num_threads <= 1 else MultiThreadedExecutor(num_threads=num_threads)
    )
    executor.add_node(node)
    try:
        if on_start is not None:
            on_start(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if on_shutdown is not None and rclpy.ok():
            on_shutdown(node)
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown()
