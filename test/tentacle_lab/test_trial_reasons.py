"""Every way a trial's ramp can fail carries its reason (the `ramp failed: ` with nothing after it).

The cause found: a second coil driver on the same ROS domain (a second lab, e.g. `tentacle campaign`
starting its own lab beside a running `tentacle up` when a 3 s probe missed it). A goal request
reaches both action servers; the one that accepted answers the goal, but the result request reaches
both too, and the one that never accepted the goal answers at once with status UNKNOWN and an empty
result, which the trial turned into "ramp failed: " (success false, message "").
"""

from __future__ import annotations

import re

import pytest
from rclpy.parameter import Parameter

from coil_driver_node.node import CoilDriverNode
from tentacle_lab.trial import TrialError, TrialPlan, TrialRunner
from tentacle_lab.watch import LabWatch, WatchSettings
from tentacle_ros.client import RosSession, goal_status_name, reason_of


def test_reason_of_an_exception_without_a_message_names_its_type():
    assert reason_of(TimeoutError()) == "TimeoutError (no message)"
    assert reason_of(RuntimeError("  ")) == "RuntimeError (no message)"
    assert reason_of(KeyError("vision")) == "'vision'"
    assert reason_of(ValueError("bad field")) == "bad field"


def test_goal_status_names():
    assert [goal_status_name(s) for s in (0, 4, 5, 6)] == ["unknown", "succeeded", "canceled", "aborted"]
    assert goal_status_name(42) == "status 42"


@pytest.mark.ros
def test_two_coil_drivers_on_one_domain_fail_with_a_reason_not_an_empty_one(private_ros):
    # lab A's driver is active; lab B's is still starting (unconfigured: it rejects every goal)
    active = private_ros.add(
        CoilDriverNode(context=private_ros.context, parameter_overrides=[Parameter("autostart", value=False)])
    )
    assert active.trigger_configure().value and active.trigger_activate().value
    private_ros.add(
        CoilDriverNode(context=private_ros.context, parameter_overrides=[Parameter("autostart", value=False)])
    )
    private_ros.spin_in_background()
    with RosSession("reasons_client") as session:
        watch = LabWatch(session.node, WatchSettings())
        runner = TrialRunner(session, TrialPlan("custom"), "reasons", log=lambda _text: None, watch=watch)
        session.wait_until(
            lambda: len(session.node.get_publishers_info_by_topic("/coil_driver/ramp_field/_action/status")) >= 2,
            60.0,
            "both coil drivers discovered",
        )
        messages = []
        for _ in range(3):
            with pytest.raises(TrialError) as failure:
                runner.ramp((0.005,), 0.1, result_timeout_s=20.0)
            messages.append(str(failure.value))
    for text in messages:
        # "ramp failed: <what>: <reason>" or "coil driver rejected <what>: <reason>": never empty
        assert re.match(r"^(ramp failed: |coil driver rejected )the ramp to \+5\.00 mT: \S", text), text
        assert "action servers of /coil_driver/ramp_field are visible" in text, text
