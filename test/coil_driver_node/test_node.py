"""The coil_driver lifecycle node in-process, on the shared ``ros`` fixture (a fresh Context per test)."""

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import MagneticField
from std_srvs.srv import Trigger

from coil_driver_node.node import CoilDriverNode
from tentacle_msgs.action import RampField
from tentacle_msgs.msg import CoilState
from tentacle_ros.client import action_graph_report

pytestmark = pytest.mark.ros
SUCCESS = TransitionCallbackReturn.SUCCESS


class Rig:
    """The coil driver and a client node on the shared ``ros`` fixture (test/conftest.py)."""

    def __init__(self, ros, **params):
        self.context, self.executor = ros.context, ros.executor
        overrides = [Parameter("autostart", value=False)] + [Parameter(k, value=v) for k, v in params.items()]
        self.node = ros.add(CoilDriverNode(context=self.context, parameter_overrides=overrides))
        self.client_node = ros.node("coil_test_client")
        self.action = ActionClient(self.client_node, RampField, "/coil_driver/ramp_field")
        self.feedback = []

    def wait(self, future, timeout=10.0):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), "timed out"
        return future.result()

    def spin_until(self, condition, timeout=20.0):
        """Spin until ``condition()`` holds (no fixed waits: a loaded machine only makes it later)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and not condition():
            self.executor.spin_once(timeout_sec=0.01)
        return bool(condition())

    def up(self):
        assert self.node.trigger_configure() == SUCCESS
        assert self.node.trigger_activate() == SUCCESS

    def send(self, setpoints, dwell=0.1, rate=0.0):
        # discovery of the in-process server is the first wait of every goal: on a loaded machine it
        # once took more than 20 s, so wait on the matched server for up to a minute
        assert self.spin_until(self.action.server_is_ready, 60.0), "action server not ready: " + action_graph_report(
            self.client_node, "/coil_driver/ramp_field"
        )
        goal = RampField.Goal(setpoints_tesla=list(setpoints), dwell_s=dwell, max_rate_tesla_per_s=rate)
        callback = lambda fb: self.feedback.append((time.monotonic(), fb.feedback))  # noqa: E731
        return self.wait(self.action.send_goal_async(goal, feedback_callback=callback))

    def run(self, setpoints, dwell=0.1, rate=0.0, timeout=15.0):
        handle = self.send(setpoints, dwell, rate)
        assert handle.accepted, self.node.last_rejection
        return handle, self.wait(handle.get_result_async(), timeout)

    @property
    def backend(self):
        return self.node.controller.backend

    def close(self):
        self.action.destroy()  # the nodes and the context go with the ros fixture


@pytest.fixture
def rig(ros):
    r = Rig(ros)
    yield r
    r.close()


def test_lifecycle_and_field_goes_to_zero_on_deactivate(rig):
    assert rig.node.lifecycle_label == "unconfigured"
    assert not rig.send([0.001]).accepted  # not configured
    rig.up()
    assert rig.node.lifecycle_label == "active"
    _, result = rig.run([0.006], dwell=0.1)
    assert result.result.success
    assert abs(rig.backend.true_field_tesla - 0.006) < 0.006 * 0.01  # it holds the last setpoint
    assert rig.node.trigger_deactivate() == SUCCESS
    assert rig.node.lifecycle_label == "inactive"
    assert abs(rig.backend.true_field_tesla) < 1e-5 and not rig.backend.enabled
    assert not rig.send([0.001]).accepted and "not active" in rig.node.last_rejection
    assert rig.node.trigger_activate() == SUCCESS
    assert rig.run([0.001], dwell=0.05)[1].result.success
    assert rig.node.trigger_deactivate() == SUCCESS
    assert rig.node.trigger_cleanup() == SUCCESS and rig.node.controller is None
    assert rig.node.trigger_shutdown() == SUCCESS
    assert rig.node.lifecycle_label == "finalized"


def test_autostart_configures_and_activates(ros):
    r = Rig(ros, autostart=True)
    try:
        assert r.node.autostart_if_requested()
        assert r.node.lifecycle_label == "active"
    finally:
        r.close()


def test_goal_reaches_setpoints_with_feedback_and_topics(rig):
    rig.up()
    fields, states = [], []
    rig.client_node.create_subscription(MagneticField, "/coil_driver/field", fields.append, 50)
    rig.client_node.create_subscription(CoilState, "/coil_driver/state", states.append, 50)
    setpoints = [0.004, -0.002]
    _, result = rig.run(setpoints, dwell=0.3)
    assert result.result.success, result.result.message
    assert result.result.final_field_tesla == pytest.approx(-0.002, rel=0.01)
    assert result.result.hold_limit_s == 1200.0  # announced: the driver ramps a held field to zero after it
    assert "holding -2.000 mT for at most 1200 s, then ramping to zero" in result.result.message
    # feedback flows throughout the goal (its rate, >= 20 Hz, is measured by bench/coil.py, not here)
    assert len(rig.feedback) >= 5
    assert {fb.setpoint_index for _, fb in rig.feedback} == {0, 1}
    settled = [fb for _, fb in rig.feedback if fb.settled]
    for fb in settled:
        assert abs(fb.field_tesla - setpoints[fb.setpoint_index]) <= 0.01 * abs(setpoints[fb.setpoint_index])
    assert rig.spin_until(lambda: bool(fields) and bool(states) and abs(fields[-1].magnetic_field.y - 0.002) <= 2e-5)
    assert fields[-1].header.frame_id == "tentacle_base"
    assert fields[-1].magnetic_field.y == pytest.approx(0.002, rel=0.01)  # (0, -field_tesla, 0)
    assert fields[-1].magnetic_field.x == 0.0 and fields[-1].magnetic_field_covariance[4] > 0.0
    assert states[-1].lifecycle_state == "active" and states[-1].backend == "sim"
    assert states[-1].current_a == pytest.approx(-0.002 / rig.node.controller.k_tesla_per_a, rel=0.01)


@pytest.mark.parametrize("behaviour", ["ramp_to_zero", "hold"])
def test_cancel(rig, behaviour):
    rig.node.set_parameters([Parameter("cancel_behaviour", value=behaviour)])
    rig.up()
    handle = rig.send([0.008], dwell=10.0, rate=0.01)
    assert handle.accepted
    assert rig.spin_until(lambda: rig.backend.true_field_tesla > 0.0025)  # mid-ramp (0.01 T/s towards 8 mT)
    rig.wait(handle.cancel_goal_async())
    result = rig.wait(handle.get_result_async())
    assert result.status == 5  # GoalStatus.STATUS_CANCELED
    assert not result.result.success and "cancelled" in result.result.message
    if behaviour == "hold":
        assert 0.002 < rig.backend.true_field_tesla < 0.006
    else:
        assert abs(result.result.final_field_tesla) < 2e-5
    assert rig.run([0.001], dwell=0.05)[1].result.success  # free for the next goal


@pytest.mark.parametrize(
    "setpoints, dwell, rate, reason",
    [
        ([], 0.1, 0.0, "empty"),
        ([math.nan], 0.1, 0.0, "not finite"),
        ([0.001, math.inf], 0.1, 0.0, "not finite"),
        ([0.02], 0.1, 0.0, "field limit"),
        ([0.001], 0.1, 5.0, "exceeds the limit"),
        ([0.001], -1.0, 0.0, "dwell_s"),
    ],
)
def test_rejections(rig, setpoints, dwell, rate, reason):
    rig.up()
    assert not rig.send(setpoints, dwell, rate).accepted
    assert reason in rig.node.last_rejection
    assert not rig.backend.commanded_currents_a.any()


def test_second_goal_is_rejected_while_one_runs(rig):
    rig.up()
    first = rig.send([0.003], dwell=1.0)
    assert first.accepted
    assert not rig.send([0.001]).accepted and "one goal at a time" in rig.node.last_rejection
    assert rig.wait(first.get_result_async()).result.success


def test_fault_ramps_to_zero_and_refuses_goals_until_reset(rig):
    rig.up()
    diagnostics = []
    rig.client_node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    reset = rig.client_node.create_client(Trigger, "/coil_driver/reset_fault")
    handle = rig.send([0.008], dwell=10.0)
    assert handle.accepted
    assert rig.spin_until(lambda: rig.backend.true_field_tesla > 0.001)  # ramping
    rig.backend.inject_fault("over_temperature")
    result = rig.wait(handle.get_result_async())
    assert not result.result.success and "over_temperature" in result.result.message
    assert rig.spin_until(lambda: abs(rig.backend.true_field_tesla) < 1e-5)
    assert not rig.send([0.001]).accepted and "reset_fault" in rig.node.last_rejection
    assert rig.spin_until(reset.service_is_ready, 60.0)
    answer = rig.wait(reset.call_async(Trigger.Request()))
    assert not answer.success and "cool" in answer.message
    rig.backend.clear_fault("over_temperature")
    assert rig.wait(reset.call_async(Trigger.Request())).success
    assert rig.run([0.002], dwell=0.05)[1].result.success
    wanted = {"coil_driver: coil", "coil_driver: field uniformity"}
    assert rig.spin_until(lambda: wanted <= {s.name for msg in diagnostics for s in msg.status})
    names = {s.name: s for msg in diagnostics for s in msg.status}
    assert "coil_driver: field uniformity" in names

    def coil_status() -> dict:
        latest = [s for msg in diagnostics for s in msg.status if s.name == "coil_driver: coil"][-1]
        return {kv.key: kv.value for kv in latest.values}

    # the hold starts when the goal succeeds: wait for a status sent after that (not a fixed wait)
    assert rig.spin_until(lambda: float(coil_status()["hold_remaining_s"]) > 1000.0), coil_status()
    assert coil_status()["max_hold_s"] == "1200"
    values = {kv.key: kv.value for kv in names["coil_driver: field uniformity"].values}
    assert 0.0 < float(values["region_max_rel_deviation"]) < 0.01


def test_parameters_are_checked(rig):
    assert not rig.node.set_parameters([Parameter("cancel_behaviour", value="explode")])[0].successful
    assert not rig.node.set_parameters([Parameter("feedback_rate_hz", value=5.0)])[0].successful  # < 20 Hz
    assert rig.node.set_parameters([Parameter("cancel_behaviour", value="hold")])[0].successful


def test_bad_backend_fails_configure_without_killing_the_node(ros):
    r = Rig(ros, backend="no_such_backend")
    try:
        assert r.node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert r.node.lifecycle_label == "unconfigured"
        r.node.set_parameters([Parameter("backend", value="sim")])
        assert r.node.trigger_configure() == SUCCESS
    finally:
        r.close()


def test_a_three_axis_coil_takes_vector_goals_and_publishes_the_vector(ros):
    """config/coil_3axis.yaml: a vector goal, the vector on /coil_driver/field, per-axis state, the hold."""
    from tentacle_core.config import CONFIG_DIR

    node = ros.add(
        CoilDriverNode(
            context=ros.context,
            parameter_overrides=[
                Parameter("autostart", value=False),
                Parameter("coil_config_file", value=str(CONFIG_DIR / "coil_3axis.yaml")),
            ],
        )
    )
    client = ros.node("coil_vector_client")
    fields, states, feedback = [], [], []
    client.create_subscription(MagneticField, "/coil_driver/field", fields.append, 50)
    client.create_subscription(CoilState, "/coil_driver/state", states.append, 50)
    action = ActionClient(client, RampField, "/coil_driver/ramp_field")
    assert node.trigger_configure() == SUCCESS and node.trigger_activate() == SUCCESS
    assert ros.spin_until(action.server_is_ready, 60.0)
    target = [0.006, -0.008, 0.002]  # Bx, By, Bz in tentacle_base
    goal = RampField.Goal(setpoint_vectors_tesla=target, dwell_s=0.2)
    handle = ros.wait(action.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback)))
    assert handle.accepted, node.last_rejection
    result = ros.wait(handle.get_result_async(), 15.0).result
    assert result.success and "at most 300 s, then ramping to zero" in result.message
    assert result.hold_limit_s == 300.0
    np.testing.assert_allclose(result.final_field_vector_tesla, target, atol=1e-4)
    assert result.final_field_tesla == pytest.approx(0.008, rel=0.01)  # the component along -y
    assert feedback and list(feedback[-1].setpoint_vector_tesla) == target and len(feedback[-1].axis_current_a) == 3
    assert ros.spin_until(lambda: fields and abs(fields[-1].magnetic_field.x - 0.006) < 6e-5, 5.0)
    f = fields[-1].magnetic_field
    np.testing.assert_allclose([f.x, f.y, f.z], target, atol=1e-4)
    assert ros.spin_until(lambda: states and states[-1].hold_remaining_s > 0.0, 5.0)
    state = states[-1]
    assert list(state.axis_names) == ["x", "y", "z"] and len(state.axis_temperature_c) == 3
    np.testing.assert_allclose(state.target_vector_tesla, target)
    # a component the coil cannot make is refused, and the same goal as a scalar is refused with a reason
    bad = ros.wait(action.send_goal_async(RampField.Goal(setpoint_vectors_tesla=[0.0, 0.0, 0.03], dwell_s=0.1)))
    assert not bad.accepted and "field limit" in node.last_rejection
    both = ros.wait(action.send_goal_async(RampField.Goal(setpoints_tesla=[0.001], setpoint_vectors_tesla=target)))
    assert not both.accepted and "not both" in node.last_rejection
    action.destroy()
    assert node.trigger_deactivate() == SUCCESS
