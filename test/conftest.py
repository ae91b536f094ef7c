"""Test-wide settings: every pytest run gets its own ROS domain and keeps DDS on this host."""

import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

# shared test helpers (trial_bags) import by name; not the test root itself, whose folders mirror src/
# and would shadow the packages they test
sys.path.insert(0, str(Path(__file__).parent / "helpers"))


def _claim_ros_domain(exclude: frozenset[int] = frozenset()) -> Any:
    """A ROS domain (1..100, none of ``exclude``) this process alone uses on this machine, held by a lock
    (tentacle_ros.dds.claim_unused_domain): parallel runs, other checkouts' runs and benchmarks never share
    it, and no run lands on a domain with Fast DDS shared-memory ports a SIGKILLed process left behind."""
    from tentacle_ros.dds import claim_unused_domain

    return claim_unused_domain(1, 100, exclude)


#: held for the whole run (released by the kernel when pytest ends)
_SESSION_DOMAIN = None if "ROS_DOMAIN_ID" in os.environ else _claim_ros_domain()
if _SESSION_DOMAIN is not None:
    os.environ["ROS_DOMAIN_ID"] = str(_SESSION_DOMAIN.domain)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# the labs tests start write their runs/lab.json here, not over the record of a lab the user runs
os.environ.setdefault("TENTACLE_LAB_RECORD", str(Path(tempfile.gettempdir()) / f"tentacle-test-lab-{os.getpid()}.json"))

from tentacle_ros.dds import configure_environment  # noqa: E402

configure_environment()


# -- the one rclpy fixture every node test uses (the pattern of rclpy's test_action_server.py) -----


class RosRig:
    """A fresh rclpy Context with a multi-threaded executor; nodes made here are destroyed at teardown."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor

        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        #: executors of the nodes that spin alone, single-threaded, as they do in the lab (``add``)
        self._own_executors: list[Any] = []
        self._nodes: list[Any] = []
        self._spinner: Any = None
        self._own_spinners: list[Any] = []

    def add(self, node: Any, single_threaded: bool = False, events: bool = False) -> Any:
        """Spin ``node`` with this rig's executor (build it with ``context=rig.context``).

        On an executor of its own, as ``spin_node`` spins it in the lab: ``single_threaded``, one
        thread (a node that destroys its own entities in a callback, which rclpy's multi-threaded
        executor races: ros2/rclpy#1206); ``events``, rclpy's events executor in the steps of
        ``tentacle_ros.spin.EventsSpinner`` (a node whose callbacks await work in threads).
        """
        if events or single_threaded:
            from rclpy.executors import SingleThreadedExecutor

            from tentacle_ros.spin import EventsSpinner

            own = EventsSpinner(context=self.context) if events else SingleThreadedExecutor(context=self.context)
            own.add_node(node)
            self._own_executors.append(own)
        else:
            self.executor.add_node(node)
        self._nodes.append(node)
        return node

    def node(self, name: str) -> Any:
        """A plain helper node (publishers, subscriptions, clients of the test)."""
        import rclpy

        return self.add(rclpy.create_node(name, context=self.context))

    def spin_in_background(self) -> None:
        """Spin the executor in a thread (for tests that block on futures or events themselves)."""
        import threading

        self._spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self._spinner.start()
        for own in self._own_executors:
            self._own_spinners.append(threading.Thread(target=own.spin, daemon=True))
            self._own_spinners[-1].start()

    def spin_until(self, condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
        """Spin (or, when spinning in the background, poll) until ``condition()`` holds (True) or
        ``timeout_s`` passes (False): no fixed sleeps."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            if self._spinner is None:
                self.executor.spin_once(timeout_sec=0.05 if not self._own_executors else 0.02)
                for own in self._own_executors:
                    own.spin_once(timeout_sec=0.0)
            else:
                time.sleep(0.02)
        return bool(condition())

    def wait(self, future: Any, timeout_s: float = 10.0) -> Any:
        """The future's result, spinning until it is done (fails the test on a timeout)."""
        assert self.spin_until(future.done, timeout_s), f"no result within {timeout_s} s"
        return future.result()

    def close(self) -> None:
        import gc

        executors = (self.executor, *self._own_executors)
        for node in reversed(self._nodes):
            for executor in executors:
                if node in executor.get_nodes():
                    executor.remove_node(node)
            node.destroy_node()  # idempotent in rclpy: a test may have destroyed it already
        for executor in executors:
            executor.shutdown(timeout_sec=2.0)
        self.context.try_shutdown()
        for spinner in (self._spinner, *self._own_spinners):
            if spinner is not None:
                spinner.join(timeout=5.0)
        # what a test left to the garbage collector (an action client or server: rclpy's destroy_node
        # does not destroy them) goes now, with this context's participant, not in the middle of the
        # next test on the same domain
        self._nodes.clear()
        gc.collect()
        self.context.destroy()


@pytest.fixture
def private_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS domain for this test alone (``ROS_DOMAIN_ID`` set for its contexts and child processes).

    Why: the tests of one run share a domain, and an earlier test's participants (destroyed contexts,
    killed nodes) can stay in the graph until their lease ends; a service or action server then shows
    up in the graph but does not count as available for a while (its request readers and response
    writers are counted domain-wide). A test that waits for a server sees none of that here.
    """
    claim = _claim_ros_domain(exclude=frozenset({int(os.environ["ROS_DOMAIN_ID"])}))
    monkeypatch.setenv("ROS_DOMAIN_ID", str(claim.domain))
    try:
        yield claim.domain
    finally:
        claim.release()


@pytest.fixture
def private_ros(private_domain: int) -> Iterator[RosRig]:
    """The ``ros`` rig on a :func:`private_domain`."""
    rig = RosRig()
    try:
        yield rig
    finally:
        rig.close()


@pytest.fixture
def ros() -> Iterator[RosRig]:
    """A fresh ROS context and executor for one test; torn down in reverse order."""
    rig = RosRig()
    try:
        yield rig
    finally:
        rig.close()
