"""coil_driver_node as its own process: lifecycle over ChangeState, a goal from this process, SIGINT."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.action import ActionClient

from tentacle_msgs.action import RampField

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[2]
EXE = Path(sys.executable).parent / "coil_driver_node"


@pytest.fixture
def driver_process():
    proc = subprocess.Popen(
        [str(EXE), "--ros-args", "--params-file", str(ROOT / "config" / "coil_driver.yaml"), "-p", "autostart:=false"],
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},  # SIGABRT then prints where a silent driver hangs
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=5)


def _driver_output(proc: subprocess.Popen) -> str:
    """The driver's log, for a failure message (the process is stopped to read it).

    A driver still running is sent SIGABRT: Python's fault handler then prints every thread's stack, so
    a driver that hangs silently says where."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGABRT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
    return f"driver exit code {proc.poll()}; its output:\n" + proc.communicate(timeout=5)[0][-4000:]


@pytest.fixture
def client(ros):
    return ros.node("coil_process_test"), ros.executor


def call(executor, future, timeout=10.0):
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), "timed out"
    return future.result()


def call_service(executor, client, request, attempts=5, timeout=3.0):
    """A service call that survives the discovery race (a reply lost before the reader matched)."""
    assert client.wait_for_service(timeout_sec=60.0), f"{client.srv_name} did not come up"
    for _ in range(attempts):
        future = client.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        if future.done():
            return future.result()
        client.remove_pending_request(future)
    raise AssertionError(f"no reply from {client.srv_name}")


def test_drive_lifecycle_and_a_goal_across_processes(driver_process, client):
    node, executor = client
    change = node.create_client(ChangeState, "/coil_driver/change_state")
    get = node.create_client(GetState, "/coil_driver/get_state")
    assert get.wait_for_service(timeout_sec=60.0), _driver_output(driver_process)
    # GetState is idempotent: retried until the request/reply path is matched both ways
    assert call_service(executor, get, GetState.Request()).current_state.label == "unconfigured"
    assert change.wait_for_service(timeout_sec=60.0), _driver_output(driver_process)
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        request = ChangeState.Request(transition=Transition(id=transition))
        assert call(executor, change.call_async(request), timeout=20.0).success  # not idempotent: no retry
    assert call_service(executor, get, GetState.Request()).current_state.label == "active"

    action = ActionClient(node, RampField, "/coil_driver/ramp_field")
    assert action.wait_for_server(timeout_sec=60.0)
    feedback = []
    goal = RampField.Goal(setpoints_tesla=[0.002, -0.002], dwell_s=0.2, max_rate_tesla_per_s=0.0)
    handle = call(executor, action.send_goal_async(goal, feedback_callback=feedback.append))
    assert handle.accepted
    result = call(executor, handle.get_result_async(), timeout=15.0).result
    assert result.success, result.message
    assert result.final_field_tesla == pytest.approx(-0.002, rel=0.01)
    assert len(feedback) >= 10
    bad = call(executor, action.send_goal_async(RampField.Goal(setpoints_tesla=[1.0], dwell_s=0.1)))
    assert not bad.accepted

    driver_process.send_signal(signal.SIGINT)
    output, _ = driver_process.communicate(timeout=15)
    assert driver_process.returncode == 0, output
    assert "rejected" in output
    assert "shutting down: field ramped to zero" in output  # from -2 mT, on SIGINT
    action.destroy()
