"""The lab's real nodes, each in its own process, exchange a topic, a service call and an action goal.

The graph is started by `tentacle up` itself (our launcher), with a lab file naming three of the real
nodes; the test process talks to them over DDS on its own ROS domain, localhost only.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """`tentacle up` with the coil driver, the design node and the simulated camera."""
    folder = tmp_path_factory.mktemp("lab")
    (folder / "config").mkdir()
    lab_file = folder / "config" / "lab.yaml"
    # the design node builds its solver in the background: a small one, in a folder of the test's own
    from tentacle_core.design.inverse import load_design_config

    design = load_design_config()
    design["surrogate"]["epochs"] = 5
    (folder / "design.yaml").write_text(yaml.safe_dump(design))
    # a small, slow camera: the test checks the transport, and leaves the CPU to the other nodes
    (folder / "config" / "sim_camera.yaml").write_text(
        yaml.safe_dump(
            {
                "sim_camera": {
                    "ros__parameters": {"rate_hz": 5.0, "width_px": 640, "height_px": 480, "px_per_m": 10000.0}
                }
            }
        )
    )
    (folder / "config" / "tentacle_design.yaml").write_text(
        yaml.safe_dump(
            {
                "tentacle_design": {
                    "ros__parameters": {
                        "cache_dir": str(folder / "cache"),
                        "design_config_file": str(folder / "design.yaml"),
                    }
                }
            }
        )
    )
    lab_file.write_text(
        textwrap.dedent(f"""
        lab:
          nodes:
            coil_driver: {{executable: coil_driver_node, params_file: {REPO / "config/coil_driver.yaml"}}}
            tentacle_design: {{executable: tentacle_design_node, params_file: {folder / "config/tentacle_design.yaml"}}}
            sim_camera: {{executable: sim_camera_node, params_file: {folder / "config/sim_camera.yaml"}}}
    """)
    )
    log = open(folder / "up.log", "w")
    proc = subprocess.Popen(
        [str(Path(sys.executable).parent / "tentacle"), "up", "--config", str(lab_file)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 90
    while "all 3 nodes up" not in (folder / "up.log").read_text():
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            pytest.fail("lab did not come up:\n" + (folder / "up.log").read_text()[-4000:])
        time.sleep(0.2)
    yield proc
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    log.close()


@pytest.fixture
def session(lab):
    from tentacle_ros.client import RosSession

    with RosSession("test_graph_client") as s:
        yield s


def test_topic_across_processes(session):
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    frames = []
    session.node.create_subscription(Image, "/camera/image_raw", frames.append, qos_profile_sensor_data)
    session.wait_until(lambda: len(frames) >= 3, 30.0, "three camera frames")
    frame = frames[-1]
    assert frame.width > 0 and frame.height > 0
    assert len(frame.data) == frame.step * frame.height


def test_service_across_processes(session):
    from tentacle_msgs.srv import PredictShape

    request = PredictShape.Request(phi=[math.pi / 2] * 3, field_tesla=0.005, model="elastica")
    response = session.call(PredictShape, "/tentacle_design/predict", request, timeout_s=60.0)
    assert response.success, response.message
    assert response.model == "elastica"
    assert all(dx < 0 for dx in response.dx)  # the contract's sanity example: phi = 90 deg bends towards -x

    bad = session.call(
        PredictShape,
        "/tentacle_design/predict",
        PredictShape.Request(phi=[0.0, 1.0], field_tesla=0.005, model="elastica"),
    )
    assert not bad.success and "3" in bad.message


def test_action_across_processes(session):
    from tentacle_msgs.action import RampField

    client = session.action_client(RampField, "/coil_driver/ramp_field", timeout_s=30.0)
    feedback = []
    goal = RampField.Goal(setpoints_tesla=[0.002, 0.0], dwell_s=0.2)
    handle = session.wait_for(
        client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f.feedback)), 30.0, "goal"
    )
    assert handle.accepted
    result = session.wait_for(handle.get_result_async(), 60.0, "result").result
    assert result.success, result.message
    assert abs(result.final_field_tesla) < 1e-4
    assert max(f.field_tesla for f in feedback) == pytest.approx(0.002, rel=0.02)
