"""A small client-side ROS session for the operator's commands (CLI, trial runner, tests).

One private rclpy Context and node per session, an executor bound to it, and blocking helpers that
wait on futures with a timeout: the pattern of rclpy's own tests, without a spinning thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.action.client import ActionClient
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node


class RosTimeout(TimeoutError):
    """A service, action or topic did not answer in time; the message names it."""


#: action_msgs/GoalStatus codes in words (a result's ``status``)
GOAL_STATUS_NAMES = {
    0: "unknown",
    1: "accepted",
    2: "executing",
    3: "canceling",
    4: "succeeded",
    5: "canceled",
    6: "aborted",
}


def goal_status_name(status: int) -> str:
    """The word for an action goal's status code (``status 9`` for a code ROS does not define)."""
    return GOAL_STATUS_NAMES.get(int(status), f"status {status}")


def reason_of(exc: BaseException) -> str:
    """What went wrong, in words: ``str(exc)``, or the exception's type when that is empty."""
    text = str(exc).strip()
    return text or f"{type(exc).__name__} (no message)"


class RosSession:
    """A node in its own context, for calling services and actions from plain Python."""

    def __init__(self, name: str, args: list[str] | None = None) -> None:
        from tentacle_ros.dds import configure_environment

        configure_environment()
        self.context = Context()
        rclpy.init(args=args, context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node: Node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        #: called in every wait of this session; raises to end the wait (a trial's liveness watch)
        self.guard: Callable[[], None] | None = None

    def __enter__(self) -> RosSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def _spin_once(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)
        if self.guard is not None:
            self.guard()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._spin_once(min(0.05, max(0.0, end - time.monotonic())))

    def wait_for(self, future: Any, timeout_s: float, what: str) -> Any:
        end = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < end:
            self._spin_once(0.05)
        if not future.done():
            raise RosTimeout(f"{what}: no answer within {timeout_s:.0f} s")
        return future.result()

    def wait_until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > end:
                raise RosTimeout(f"{what}: not within {timeout_s:.0f} s")
            self._spin_once(0.05)

    def _wait_ready(self, is_ready: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait for a server, then a moment more on first contact.

        `is_ready` turns true once the server's request reader has matched; its reply writer can
        match a little later, and a request sent in between gets no answer (more likely on a loaded
        machine). A short spin after the first discovery closes that window.
        """
        if is_ready():
            return
        self.wait_until(is_ready, timeout_s, what)
        self.spin_for(0.3)

    def call(self, srv_type: Any, name: str, request: Any, timeout_s: float = 30.0) -> Any:
        """Call service ``name`` and return its response."""
        client: Any = self.node.create_client(srv_type, name)
        try:
            self._wait_ready(client.service_is_ready, timeout_s, f"service {name} (is its node running? `tentacle up`)")
            return self.wait_for(client.call_async(request), timeout_s, f"service {name}")
        finally:
            self.node.destroy_client(client)

    def action_client(self, action_type: Any, name: str, timeout_s: float = 30.0) -> ActionClient[Any, Any, Any]:
        client: ActionClient[Any, Any, Any] = ActionClient(self.node, action_type, name)
        self._wait_ready(client.server_is_ready, timeout_s, f"action {name} (is its node running? `tentacle up`)")
        return client
