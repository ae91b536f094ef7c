"""tentacle_ros.diagnostics: status construction and the /diagnostics publisher."""

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from tentacle_ros.diagnostics import ERROR, OK, WARN, DiagnosticsPublisher, build_status, format_value


def test_values_become_strings():
    assert format_value(True) == "true"
    assert format_value(0.0123456789) == "0.0123457"
    assert format_value(float("nan")) == "nan"
    assert format_value("x") == "x" and format_value(3) == "3"


def test_build_status_checks_the_level():
    status = build_status("coil", WARN, "inactive", {"field_tesla": 0.005, "enabled": False}, "hw")
    assert status.level == WARN and status.hardware_id == "hw"
    assert [(kv.key, kv.value) for kv in status.values] == [("field_tesla", "0.005"), ("enabled", "false")]
    assert build_status("x", 2, "int level works").level == ERROR
    with pytest.raises(ValueError, match="diagnostic level"):
        build_status("x", 7, "bad")


@pytest.mark.ros
def test_publisher_sends_an_array_on_diagnostics(ros):
    node = ros.node("diag_test")
    received = []
    node.create_subscription(DiagnosticArray, "/diagnostics", received.append, 10)
    diag = DiagnosticsPublisher(node, hardware_id="sim")
    node.create_timer(0.05, lambda: diag.publish([build_status("a", OK, "ok")]))
    assert ros.spin_until(lambda: bool(received), timeout_s=10.0)
    assert received[0].status[0].name == "a" and received[0].status[0].hardware_id == "sim"
    diag.destroy()
