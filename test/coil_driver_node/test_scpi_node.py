"""coil_driver_node on the ``scpi`` backend, against the supply simulator over real TCP sockets.

In-process (the shared ``ros`` fixture): a 5 mT ramp, a hung supply ending the goal with its reason
and showing on /diagnostics, ``reset_fault`` reconnecting once the supply is back. As processes
(``tentacle-sim-supply`` and ``coil_driver_node``): SIGINT leaves the supply at 0 A, output off.
"""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.action import ActionClient
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from coil_driver_node.node import CoilDriverNode
from tentacle_core.sim.supply import SimulatorProcess
from tentacle_msgs.action import RampField

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def coil_file(tmp_path: Path, resources: list[str]) -> Path:
    """config/coil.yaml with the scpi backend pointed at ``resources``."""
    data = yaml.safe_load((ROOT / "config" / "coil.yaml").read_text())
    data["backends"]["scpi"]["resources"] = resources
    path = tmp_path / "coil_scpi.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture
def sim():
    # a process of its own: sharing this process's GIL with the node's threads, a loaded machine
    # once delayed a reply past the 0.5 s timeout
    simulator = SimulatorProcess()
    yield simulator
    simulator.stop()


class Rig:
    def __init__(self, ros, coil_config: Path) -> None:
        self.ros = ros
        overrides = [
            Parameter("autostart", value=False),
            Parameter("backend", value="scpi"),
            Parameter("coil_config_file", value=str(coil_config)),
        ]
        self.node = ros.add(CoilDriverNode(context=ros.context, parameter_overrides=overrides))
        self.client = ros.node("scpi_test_client")
        self.action = ActionClient(self.client, RampField, "/coil_driver/ramp_field")
        self.reset = self.client.create_client(Trigger, "/coil_driver/reset_fault")
        self.diagnostics: list[DiagnosticArray] = []
        self.client.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)
        assert self.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert self.node.trigger_activate() == TransitionCallbackReturn.SUCCESS

    def send(self, setpoints, dwell=0.2):
        assert self.ros.spin_until(self.action.server_is_ready, 60.0), "action server not discovered"
        goal = RampField.Goal(setpoints_tesla=list(setpoints), dwell_s=dwell)
        handle = self.ros.wait(self.action.send_goal_async(goal), 20.0)
        assert handle.accepted, self.node.last_rejection
        return handle

    def ramp(self, setpoints, dwell=0.2):
        return self.ros.wait(self.send(setpoints, dwell).get_result_async(), 20.0).result

    def call_reset(self):
        assert self.reset.wait_for_service(timeout_sec=30.0)
        return self.ros.wait(self.reset.call_async(Trigger.Request()), 10.0)

    def coil_values(self) -> dict[str, str]:
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name == "coil_driver: coil":
                    return {kv.key: kv.value for kv in status.values} | {"_message": status.message}
        return {}


def test_ramp_hang_reset_and_ramp_again(ros, sim, tmp_path):
    rig = Rig(ros, coil_file(tmp_path, sim.resources))
    # a spinner of its own: on a loaded machine the 1 Hz diagnostics timer starved behind the 100 Hz
    # control and 50 Hz field timers when the test thread dispatched callbacks one spin_once at a time
    ros.spin_in_background()
    k = rig.node.controller.k_tesla_per_a
    result = rig.ramp([0.005])
    assert result.success, result.message
    reading = rig.node.controller.backend.last_reading
    assert reading.currents_a[0] * k == pytest.approx(0.005, rel=0.01)  # by the read-back current

    before = rig.node.controller.run
    handle = rig.send([0.004], dwell=30.0)

    def dwelling():
        run = rig.node.controller.run
        return run is not None and run is not before and run.settled

    assert ros.spin_until(dwelling, 20.0)
    sim.inject("hang")
    t0 = time.monotonic()
    result = ros.wait(handle.get_result_async(), 10.0).result
    elapsed = time.monotonic() - t0
    assert not result.success
    assert "no reply to" in result.message and "axis y" in result.message, result.message
    assert elapsed < 2.0, f"the hung supply became a fault after {elapsed:.2f} s"
    assert ros.spin_until(lambda: "no reply" in rig.coil_values().get("axis_y_fault", ""), 30.0), rig.coil_values()
    assert "no reply" in rig.coil_values()["_message"]
    refused = rig.call_reset()
    assert not refused.success and "still failing" in refused.message
    refused_goal = ros.wait(rig.action.send_goal_async(RampField.Goal(setpoints_tesla=[0.001], dwell_s=0.1)), 20.0)
    assert not refused_goal.accepted and "fault" in rig.node.last_rejection

    sim.clear()
    deadline = time.monotonic() + 10.0
    response = rig.call_reset()
    while not response.success and "ramping down" in response.message and time.monotonic() < deadline:
        response = rig.call_reset()  # re-initialised at 0 A: the coil's current is still decaying
    assert response.success, response.message
    result = rig.ramp([0.003])
    assert result.success, result.message

    def compact():
        out = []
        for a in rig.diagnostics:
            for st in a.status:
                v = {kv.key: kv.value for kv in st.values}
                out.append((st.name[:18], v.get("field_tesla"), v.get("axis_y_fault", "-")[:12]))
        return out

    assert ros.spin_until(lambda: rig.coil_values().get("axis_y_fault", "x") == "", 30.0), compact()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _query(resource: str, command: str) -> str:
    import pyvisa

    manager = pyvisa.ResourceManager("@py")
    instrument = manager.open_resource(resource, read_termination="\n", write_termination="\n", timeout=2000)
    try:
        return str(instrument.query(command))
    finally:
        instrument.close()


def _send_across_processes(ros, action, goal, attempts=4):
    """Send a goal, again if no answer came: a request sent before the other process's reply writer
    matched is lost (DDS discovery on a loaded machine), and the lost one never started."""
    for _ in range(attempts):
        future = action.send_goal_async(goal)
        if ros.spin_until(future.done, 10.0):
            return future.result()
    raise AssertionError("the driver never answered the goal")


def test_sigint_leaves_the_supply_at_zero_with_the_output_off(ros, tmp_path):
    port = _free_port()
    resource = f"TCPIP0::127.0.0.1::{port}::SOCKET"
    supply = subprocess.Popen(
        [str(BIN / "tentacle-sim-supply"), "--port", str(port)], stdout=subprocess.PIPE, text=True
    )
    driver = None
    try:
        assert "on TCPIP0" in supply.stdout.readline()
        driver = subprocess.Popen(
            [
                str(BIN / "coil_driver_node"),
                "--ros-args",
                "--params-file",
                str(ROOT / "config" / "coil_driver.yaml"),
                "-p",
                "backend:=scpi",
                "-p",
                f"coil_config_file:={coil_file(tmp_path, [resource])}",
            ],
            env=dict(os.environ),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        client = ros.node("scpi_sigint_client")
        action = ActionClient(client, RampField, "/coil_driver/ramp_field")
        assert ros.spin_until(action.server_is_ready, 60.0), "driver did not come up"
        handle = _send_across_processes(ros, action, RampField.Goal(setpoints_tesla=[0.004], dwell_s=0.2))
        assert handle.accepted
        assert ros.wait(handle.get_result_async(), 20.0).result.success
        assert float(_query(resource, "MEAS:CURR?")) > 1.0  # 4 mT is flowing
        driver.send_signal(signal.SIGINT)
        output, _ = driver.communicate(timeout=20)
        assert driver.returncode == 0, output
        assert "shutting down: field ramped to zero" in output, output
        assert abs(float(_query(resource, "MEAS:CURR?"))) < 0.005
        assert _query(resource, "OUTP?") == "0"
        action.destroy()
    finally:
        for proc in (driver, supply):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
