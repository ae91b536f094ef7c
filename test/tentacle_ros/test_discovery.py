"""Discovery helpers: exclusive private domains, and waits whose timeout says what the graph holds."""

import subprocess
import sys

import pytest

from tentacle_msgs.action import RampField
from tentacle_ros.client import RosSession, RosTimeout, action_graph_report
from tentacle_ros.dds import claim_domain, claim_unused_domain, domain_claimed


def test_private_domains_are_exclusive_and_come_back_when_released(tmp_path):
    first = claim_unused_domain(1, 100)
    second = claim_unused_domain(1, 100, start=first.domain - 1)  # starts its search on the first's domain
    try:
        assert second.domain != first.domain
        assert domain_claimed(first.domain)  # benchmarks that probe for a free domain skip it too
        first.release()
        assert not domain_claimed(first.domain)
        again = claim_unused_domain(1, 100, start=first.domain - 1)
        assert again.domain == first.domain
        again.release()
    finally:
        first.release()
        second.release()


def test_a_private_domain_is_held_against_another_process_and_skips_a_labs(tmp_path):
    probe = (
        "from tentacle_ros.dds import claim_unused_domain; import sys; "
        "print(claim_unused_domain(1, 100, start=int(sys.argv[1]) - 1).domain)"
    )
    mine = claim_unused_domain(1, 100)
    try:
        other = subprocess.run(
            [sys.executable, "-c", probe, str(mine.domain)], capture_output=True, text=True, timeout=60, check=True
        )
        assert int(other.stdout) != mine.domain
        lab_domain = next(d for d in range(mine.domain + 1, 101))
        with claim_domain(lab_domain, tmp_path / "lab.yaml", record_file=tmp_path / "lab.json"):
            picked = claim_unused_domain(1, 100, start=lab_domain - 1)
            assert picked.domain != lab_domain
            picked.release()
    finally:
        mine.release()


@pytest.mark.ros
def test_a_missing_action_server_times_out_saying_what_the_graph_holds(private_domain):
    with RosSession("discovery_probe") as session, pytest.raises(RosTimeout) as failure:
        session.action_client(RampField, "/nobody/ramp_field", timeout_s=1.0)
    text = str(failure.value)
    assert "/nobody/ramp_field/_action/send_goal: request readers [none], reply writers [none]" in text, text
    assert "/nobody/ramp_field/_action/status: 0 publishers" in text, text


@pytest.mark.ros
def test_the_graph_report_names_the_server_of_each_part(private_ros):
    from rclpy.parameter import Parameter

    from coil_driver_node.node import CoilDriverNode

    driver = private_ros.add(
        CoilDriverNode(context=private_ros.context, parameter_overrides=[Parameter("autostart", value=False)])
    )
    assert driver.trigger_configure().value and driver.trigger_activate().value
    private_ros.spin_in_background()
    with RosSession("discovery_probe") as session:
        session.action_client(RampField, "/coil_driver/ramp_field", timeout_s=60.0)
        # the driver's node name reaches the graph a moment after its endpoints (until then: not named yet)
        session.wait_until(
            lambda: "not named yet" not in action_graph_report(session.node, "/coil_driver/ramp_field"), 30.0, "names"
        )
        report = action_graph_report(session.node, "/coil_driver/ramp_field")
    for part in ("send_goal", "cancel_goal", "get_result"):
        assert f"{part}: request readers [/coil_driver], reply writers [/coil_driver]" in report, report
    assert "status: 1 publishers" in report, report


def test_a_tool_without_a_domain_gets_a_held_one_and_a_set_domain_wins():
    from tentacle_ros.dds import use_unused_domain

    env: dict[str, str] = {}
    domain = use_unused_domain(env)
    assert env["ROS_DOMAIN_ID"] == str(domain) and domain_claimed(domain)
    assert use_unused_domain({"ROS_DOMAIN_ID": "42"}) == 42


@pytest.mark.ros
def test_a_request_unanswered_for_a_while_is_sent_again_and_the_first_answer_wins(private_ros):
    import time as _time

    from rclpy.callback_groups import ReentrantCallbackGroup
    from std_srvs.srv import Trigger

    calls: list[float] = []

    def slow_first(_request, response):
        calls.append(_time.monotonic())
        if len(calls) == 1:
            _time.sleep(1.5)  # the first one is late (as a lost one would be)
        response.success, response.message = True, f"call {len(calls)}"
        return response

    server = private_ros.node("slow_server")
    server.create_service(Trigger, "/slow", slow_first, callback_group=ReentrantCallbackGroup())
    private_ros.spin_in_background()
    with RosSession("resend_probe") as session:
        client = session.node.create_client(Trigger, "/slow")
        session.wait_until(client.service_is_ready, 60.0, "the slow server")
        session.spin_for(0.3)
        response, sends = session.request(client, Trigger.Request(), 30.0, "slow", resend_after_s=0.4)
        assert response.success and sends >= 2
        assert calls[1] - calls[0] >= 0.3  # sent again only after the wait
        once, sends_once = session.request(client, Trigger.Request(), 30.0, "slow", resend_after_s=5.0)
        assert once.success and sends_once == 1
        session.spin_for(max(0.0, calls[0] + 2.0 - _time.monotonic()))  # the late first answer goes out
