"""The one ``main`` every node shares: DDS settings, init, spin until SIGINT/SIGTERM, clean shutdown.

Signals only set a flag; the loop then stops spinning and ``on_shutdown`` runs while the context is
still valid (the coil driver ramps to zero there), so no callback ever finds its context gone.

A node whose callbacks wait on slow work (the design node: designs solved in worker processes) spins
on rclpy's events executor (``events=True``): one thread, written in C++, that costs a fraction of
the Python executors' CPU per callback. Such a node's callbacks are coroutines that ``await``
:func:`in_thread`, so the one thread only takes requests and sends answers.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Generator
from typing import Any, TypeVar

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from tentacle_ros.dds import configure_environment

N = TypeVar("N", bound=Node)
T = TypeVar("T")


def spin_node(
    make_node: Callable[[], N],
    args: list[str] | None = None,
    *,
    num_threads: int = 1,
    events: bool = False,
    on_start: Callable[[N], object] | None = None,
    on_shutdown: Callable[[N], object] | None = None,
) -> None:
    """Create the node, spin it until Ctrl-C or SIGTERM, then shut it down and destroy it.

    Args:
        make_node: builds the node (after ``rclpy.init``).
        args: command-line arguments (``--ros-args ...``); None means ``sys.argv``.
        num_threads: 1 for a single-threaded executor, more for a multi-threaded one.
        events: rclpy's events executor instead (one thread; callbacks that wait use :func:`in_thread`).
        on_start: called once with the node before spinning (e.g. lifecycle autostart).
        on_shutdown: called once with the node after the last spin, context still valid.
    """
    configure_environment()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = make_node()
    executor: Executor | EventsSpinner
    if events:
        executor = EventsSpinner()
    elif num_threads <= 1:
        executor = SingleThreadedExecutor()
    else:
        executor = MultiThreadedExecutor(num_threads=num_threads)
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


def events_executor(context: Context | None = None) -> Executor:
    """rclpy's events executor. It enables faulthandler on ``sys.stderr``, which must then have a
    file descriptor: a stream that has none (pytest's capture) is swapped for the process's own
    stderr while it starts."""
    with contextlib.redirect_stderr(sys.__stderr__):
        return EventsExecutor(context=context)


class _Waiting:
    """``await`` on a concurrent future from a coroutine callback: yields to the executor until it is done."""

    def __init__(self, future: cf.Future[Any]) -> None:
        self.future = future

    def __await__(self) -> Generator[None, None, Any]:
        while not self.future.done():
            yield
        return self.future.result()


class EventsSpinner:
    """rclpy's events executor, spun in steps that finished work can end early; used as an executor
    (``add_node``, ``spin_once``, ``spin``, ``shutdown``).

    The events executor looks at a callback that waits again only when a spin starts or an rcl
    callback has run, and its own ``spin_once`` counts that look as the one callback it runs (a
    waiting callback would make it spin flat out). So each ``spin_once`` here spins until a step
    future is done or the timeout passes; :func:`in_thread` completes the step when its work is done,
    and the next step's start finishes the callback that waited on it.
    """

    def __init__(self, context: Context | None = None) -> None:
        self.executor = events_executor(context)
        self._lock = threading.Lock()
        self._step: Future[None] | None = None
        self._stopped = threading.Event()
        _SPINNERS[id(self.executor)] = self

    def add_node(self, node: Node) -> None:
        self.executor.add_node(node)

    def remove_node(self, node: Node) -> None:
        self.executor.remove_node(node)

    def get_nodes(self) -> list[Node]:
        return list(self.executor.get_nodes())

    def spin_once(self, timeout_sec: float) -> None:
        """One step: spin until :meth:`wake` or ``timeout_sec``."""
        with self._lock:
            step = self._step = self.executor.create_future()
        self.executor.spin_until_future_complete(step, timeout_sec=timeout_sec)

    def spin(self) -> None:
        """Steps until :meth:`shutdown` (or the context's)."""
        try:
            while not self._stopped.is_set():
                self.spin_once(0.1)
        except ExternalShutdownException:
            pass

    def wake(self) -> None:
        """End the current step (from any thread); a wake between two steps is not lost: each step
        starts by looking at every waiting callback."""
        with self._lock:
            step = self._step
        if step is not None and not step.done():
            step.set_result(None)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        self._stopped.set()
        _SPINNERS.pop(id(self.executor), None)
        return bool(self.executor.shutdown(timeout_sec=timeout_sec))


#: the spinner of each events executor (by id: the executor is a C++ object), for :func:`in_thread`
_SPINNERS: dict[int, EventsSpinner] = {}


def _nothing() -> None:
    """The task whose creation wakes a Python executor (see :func:`in_thread`)."""


async def in_thread(node: Node, threads: cf.ThreadPoolExecutor, function: Callable[..., T], *args: Any) -> T:
    """``function(*args)`` on one of ``threads``, awaited by a coroutine callback of ``node``: its
    result, or its exception raised here. When it is done, the node's executor is woken to finish the
    callback: an :class:`EventsSpinner`'s step is ended, a Python executor is given a task.
    """
    done = threads.submit(function, *args)
    executor = node.executor
    spinner = _SPINNERS.get(id(executor)) if executor is not None else None
    if spinner is not None:
        done.add_done_callback(lambda _future: spinner.wake())
    elif executor is not None:
        done.add_done_callback(lambda _future: executor.create_task(_nothing))
    result: T = await _Waiting(done)
    return result
