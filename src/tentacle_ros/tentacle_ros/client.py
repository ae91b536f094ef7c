"""A small client-side ROS session for the operator's commands (CLI, trial runner, tests).

One private rclpy Context and node per session, an executor bound to it, and blocking helpers that
wait on futures with a timeout: the pattern of rclpy's own tests, without a spinning thread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.action.client import ActionClient
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node

from tentacle_ros.spin import events_executor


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


#: the services and topics behind one ROS action (a client is ready once all five have matched)
ACTION_SERVICES = ("send_goal", "cancel_goal", "get_result")
ACTION_TOPICS = ("feedback", "status")


def service_graph_report(node: Node, service: str) -> str:
    """What the graph holds of ``service``: the nodes of its request readers and of its reply writers.

    A client counts a server as ready only when both counts are equal and non-zero domain-wide, and it
    has matched as many request readers as reply writers itself; so a second server, or one that is
    half gone (a killed process whose lease has not run out), shows up here as unequal lists.
    """
    readers = node.get_subscriptions_info_by_topic(f"rq{service}Request", no_mangle=True)
    writers = node.get_publishers_info_by_topic(f"rr{service}Reply", no_mangle=True)

    def name(e: Any) -> str:  # a node's name reaches the graph a moment after its endpoints
        return "a node not named yet" if "UNKNOWN" in e.node_name else f"{e.node_namespace.rstrip('/')}/{e.node_name}"

    def names(endpoints: Any) -> str:
        return ", ".join(sorted(name(e) for e in endpoints)) or "none"

    return f"{service}: request readers [{names(readers)}], reply writers [{names(writers)}]"


def action_graph_report(node: Node, action: str) -> str:
    """What the graph holds of ``action``'s three services and two topics (for a timeout's message)."""
    parts = [service_graph_report(node, f"{action}/_action/{srv}") for srv in ACTION_SERVICES]
    parts += [
        f"{action}/_action/{t}: {node.count_publishers(f'{action}/_action/{t}')} publishers" for t in ACTION_TOPICS
    ]
    return "; ".join(parts)


def reason_of(exc: BaseException) -> str:
    """What went wrong, in words: ``str(exc)``, or the exception's type when that is empty."""
    text = str(exc).strip()
    return text or f"{type(exc).__name__} (no message)"


class RosSession:
    """A node in its own context, for calling services and actions from plain Python."""

    def __init__(self, name: str, args: list[str] | None = None, events: bool = False) -> None:
        """A session named ``name``; ``events``: on rclpy's events executor, for a session that only
        calls services (``tentacle design``): each wait then costs a fraction of the Python
        executor's CPU (a design call cost its client 2.0 against 4.5 ms under four clients). A
        trial's session stays on the Python executor: the events executor raised a SystemError from
        inside ``spin_once`` there."""
        from tentacle_ros.dds import configure_environment

        configure_environment()
        self.context = Context()
        rclpy.init(args=args, context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        # no parameter services: nobody sets a client's parameters, and their six services were most of
        # what each wait of the session looked at (a design call cost its client 0.5 ms more CPU with them)
        self.node: Node = rclpy.create_node(name, context=self.context, start_parameter_services=False)
        self.executor: Executor = (
            events_executor(self.context) if events else SingleThreadedExecutor(context=self.context)
        )
        self.executor.add_node(self.node)
        #: called in every wait of this session; raises to end the wait (a trial's liveness watch)
        self.guard: Callable[[], None] | None = None
        #: destroyed with the session (rclpy's destroy_node leaves action clients to the garbage collector)
        self._action_clients: list[ActionClient[Any, Any, Any]] = []

    def __enter__(self) -> RosSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.executor.shutdown()
        for client in self._action_clients:
            client.destroy()
        self._action_clients.clear()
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

    def _wait_ready(
        self, is_ready: Callable[[], bool], timeout_s: float, what: str, graph: Callable[[], str] | None = None
    ) -> None:
        """Wait for a server, spinning (the guard runs), then a moment more on first contact.

        `is_ready` turns true once the server's request reader has matched; its reply writer can
        match a little later, and a request sent in between gets no answer (more likely on a loaded
        machine). A short spin after the first discovery closes that window. On a timeout the error
        says what the graph holds (``graph``): no server, or two, or one half matched.
        """
        if is_ready():
            return
        try:
            self.wait_until(is_ready, timeout_s, what)
        except RosTimeout as exc:
            if graph is None:
                raise
            raise RosTimeout(f"{exc} (the graph: {graph()})") from None
        self.spin_for(0.3)

    def call(self, srv_type: Any, name: str, request: Any, timeout_s: float = 30.0) -> Any:
        """Call service ``name`` and return its response."""
        client: Any = self.node.create_client(srv_type, name)
        try:
            self._wait_ready(
                client.service_is_ready,
                timeout_s,
                f"service {name} (is its node running? `tentacle up`)",
                lambda: service_graph_report(self.node, client.service_name),
            )
            return self.request(client, request, timeout_s, f"service {name}")[0]
        finally:
            self.node.destroy_client(client)

    def request(
        self, client: Any, request: Any, timeout_s: float, what: str, resend_after_s: float | None = None
    ) -> tuple[Any, int]:
        """Send ``request`` on ``client`` and wait for the answer: ``(response, times sent)``.

        With ``resend_after_s`` (for a request that may be answered twice: a design, a prediction),
        the request is sent again each time that long passes without an answer, and the first
        answer wins. Under many clients at once a service call is lost now and then, below our code
        (the request or its reply never arrives: 7 in about 18,000 calls at 8 clients in
        ``bench.design_service``, with and without design workers; ros2/rmw issue 372 reports Fast
        DDS clients left waiting the same way), and nothing but a new request recovers it.

        Raises:
            RosTimeout: no answer within ``timeout_s``.
        """
        end = time.monotonic() + timeout_s
        futures = [client.call_async(request)]
        next_send = time.monotonic() + resend_after_s if resend_after_s else math.inf
        answered = None
        while answered is None and time.monotonic() < end:
            answered = next((f for f in futures if f.done()), None)
            if answered is None:
                if time.monotonic() >= next_send:
                    futures.append(client.call_async(request))
                    next_send = time.monotonic() + float(resend_after_s or math.inf)
                self._spin_once(0.05)
        for future in futures:  # a late answer to a request no longer waited on is dropped
            if not future.done():
                client.remove_pending_request(future)
        if answered is None:
            raise RosTimeout(f"{what}: no answer within {timeout_s:.0f} s")
        return answered.result(), len(futures)

    def action_client(self, action_type: Any, name: str, timeout_s: float = 30.0) -> ActionClient[Any, Any, Any]:
        client: ActionClient[Any, Any, Any] = ActionClient(self.node, action_type, name)
        self._action_clients.append(client)
        self.wait_action_ready(client, name, timeout_s, f"action {name} (is its node running? `tentacle up`)")
        return client

    def wait_action_ready(self, client: ActionClient[Any, Any, Any], name: str, timeout_s: float, what: str) -> None:
        """Wait (spinning) until ``client`` has matched all five parts of action ``name``'s server.

        Raises:
            RosTimeout: not within ``timeout_s``; the message says what the graph holds of the action.
        """
        self._wait_ready(
            client.server_is_ready,
            timeout_s,
            what,
            lambda: action_graph_report(self.node, self.node.resolve_topic_name(name)),
        )
