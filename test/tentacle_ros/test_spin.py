"""Coroutine callbacks that await work in threads (``in_thread``), on the events executor's steps
(``EventsSpinner``, as ``spin_node(events=True)`` spins the design node) and on a Python executor."""

import concurrent.futures as cf
import threading
import time

import pytest
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from std_srvs.srv import Trigger

from tentacle_ros.spin import EventsSpinner, in_thread


class _Slow(rclpy.node.Node):
    """A service whose answer is worked out on a thread: two calls must be in it at once to finish."""

    def __init__(self, context):
        super().__init__("slow_service", context=context, start_parameter_services=False)
        self.threads = cf.ThreadPoolExecutor(4)
        self.together = threading.Barrier(2, timeout=20.0)
        # reentrant, as the design node's: a Python executor runs one callback of a mutually exclusive
        # group at a time, a waiting coroutine included (the events executor has no groups)
        self.create_service(Trigger, "slow", self.on_call, callback_group=ReentrantCallbackGroup())

    async def on_call(self, request, response):
        return await in_thread(self, self.threads, self.answer, response)

    def answer(self, response):
        index = self.together.wait()  # raises BrokenBarrierError unless the other call is here too
        response.success, response.message = True, f"arrived {index}"
        return response

    def destroy_node(self):
        self.together.abort()
        self.threads.shutdown(wait=False, cancel_futures=True)
        super().destroy_node()


@pytest.mark.parametrize("events", [True, False], ids=["events_spinner", "python_executor"])
def test_two_calls_are_worked_out_at_once_and_both_answered(ros, events):
    server = ros.add(_Slow(ros.context), events=events)
    client_node = ros.node("slow_client")
    client = client_node.create_client(Trigger, "slow")
    ros.spin_in_background()
    assert ros.spin_until(client.service_is_ready, 30.0), "no service"
    futures = [client.call_async(Trigger.Request()) for _ in range(2)]
    answers = [ros.wait(f, 30.0) for f in futures]
    assert all(a.success for a in answers)
    assert sorted(a.message for a in answers) == ["arrived 0", "arrived 1"]
    # and again: the executor still serves once the first calls are done
    again = [client.call_async(Trigger.Request()) for _ in range(2)]
    assert all(ros.wait(f, 30.0).success for f in again)
    assert not server.together.broken


def test_a_wake_between_two_steps_is_not_lost(ros):
    """Work that finishes while no step runs is finished by the next step's start."""
    spinner = EventsSpinner(context=ros.context)
    spinner.wake()  # no step yet: nothing to end, nothing raised
    node = rclpy.create_node("step_node", context=ros.context, start_parameter_services=False)
    spinner.add_node(node)
    threads = cf.ThreadPoolExecutor(1)
    try:
        go = threading.Event()
        task = spinner.executor.create_task(in_thread(node, threads, lambda: go.wait(10.0) and "done"))
        spinner.spin_once(0.05)  # the coroutine starts and waits
        assert not task.done()
        go.set()
        threads.submit(lambda: None).result(timeout=10.0)  # the work and its wake have both happened
        for _ in range(20):  # each step starts by looking at the waiting coroutines again
            if task.done():
                break
            spinner.spin_once(0.05)
        assert task.done() and task.result() == "done"
        # work that finishes during a step ends that step: it does not last its timeout
        go.clear()
        task = spinner.executor.create_task(in_thread(node, threads, lambda: go.wait(10.0) and "again"))
        spinner.spin_once(0.05)
        threading.Timer(0.2, go.set).start()
        started = time.monotonic()
        spinner.spin_once(60.0)
        spinner.spin_once(0.05)  # the next step's start finishes the coroutine
        assert time.monotonic() - started < 30.0, "the step was not ended by the work's end"
        assert task.done() and task.result() == "again"
    finally:
        threads.shutdown(wait=False)
        spinner.remove_node(node)
        node.destroy_node()
        spinner.shutdown(timeout_sec=2.0)
