"""The vision node in-process: synthetic frames in, deflections out; bad frames do not stop it."""

import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from tentacle_core.scene import load_scene
from tentacle_core.sim.render import arc_centreline, render_frame
from tentacle_msgs.msg import SegmentDeflections
from tentacle_ros.conversions import image_to_msg
from vision_node.node import VisionNode

SCENE = load_scene()


@pytest.fixture
def graph(ros):
    """The vision node and a probe node in the shared ``ros`` fixture's context (test/conftest.py),
    on a single-threaded executor: each frame's result arrives in the order the frames were sent."""
    node = VisionNode(context=ros.context)
    probe = rclpy.create_node("vision_probe", context=ros.context)
    executor = SingleThreadedExecutor(context=ros.context)
    executor.add_node(node)
    executor.add_node(probe)
    yield executor, node, probe
    executor.shutdown()
    probe.destroy_node()
    node.destroy_node()


def _send_and_receive(executor, probe, pub, msg, inbox, timeout_s=5.0, where=lambda m: True):
    """Publish ``msg`` until one more deflection (matching ``where``) arrives; return it."""
    start = len(inbox)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.publish(msg)
        executor.spin_once(timeout_sec=0.1)
        for _ in range(5):
            executor.spin_once(timeout_sec=0.01)
        hits = [m for m in inbox[start:] if where(m)]
        if hits:
            return hits[-1]
    raise AssertionError("no deflection published")


def _paced_receive(ros, pub, inbox, image, timeout_s=30.0):
    """Publish ``image`` every 0.2 s until one more result arrives (not a flood the node must drain)."""
    start, msg, last = len(inbox), image_to_msg(image, "bgr8"), [0.0]

    def arrived():
        if time.monotonic() - last[0] > 0.2:
            pub.publish(msg)
            last[0] = time.monotonic()
        return len(inbox) > start

    assert ros.spin_until(arrived, timeout_s)
    return inbox[-1]


def _call(executor, client, timeout_s=5.0):
    assert client.wait_for_service(timeout_sec=60.0)  # discovery: slow only on a loaded machine
    future = client.call_async(Trigger.Request())
    executor.spin_until_future_complete(future, timeout_sec=timeout_s)
    assert future.done()
    return future.result()


def test_deflections_from_synthetic_frames(graph):
    executor, node, probe = graph
    inbox = []
    probe.create_subscription(SegmentDeflections, "/vision/deflections", inbox.append, QoSProfile(depth=10))
    pub = probe.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    capture = probe.create_client(Trigger, "/vision/capture_reference")
    reset = probe.create_client(Trigger, "/vision/reset")
    rng = np.random.default_rng(0)
    straight, _ = render_frame(SCENE, *arc_centreline(SCENE.length_m, 0.0), rng=rng)
    first = _send_and_receive(executor, probe, pub, image_to_msg(straight, "bgr8"), inbox)
    assert not first.valid and "reference" in first.status
    answer = _call(executor, capture)
    assert answer.success, answer.message
    bent, truth = render_frame(SCENE, *arc_centreline(SCENE.length_m, 15.0), rng=rng)
    result = _send_and_receive(executor, probe, pub, image_to_msg(bent, "bgr8"), inbox)
    assert result.valid and result.source == "vision" and result.header.frame_id == "tentacle_base"
    expected_dx = truth.poi_m[:, 0]  # the straight pose has x = 0
    np.testing.assert_allclose(result.dx, expected_dx, atol=1e-4)
    assert len(result.confidence) == 3 and min(result.confidence) > 0.5
    assert _call(executor, reset).success
    after = _send_and_receive(executor, probe, pub, image_to_msg(bent, "bgr8"), inbox)
    assert not after.valid


def test_bad_frames_give_invalid_results_and_the_node_keeps_running(graph):
    executor, node, probe = graph
    inbox = []
    probe.create_subscription(SegmentDeflections, "/vision/deflections", inbox.append, QoSProfile(depth=10))
    pub = probe.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    capture = probe.create_client(Trigger, "/vision/capture_reference")
    good, _ = render_frame(SCENE, *arc_centreline(SCENE.length_m, 0.0), rng=np.random.default_rng(1))
    _send_and_receive(executor, probe, pub, image_to_msg(good, "bgr8"), inbox)
    assert _call(executor, capture).success
    wrong_encoding = image_to_msg(good, "bgr8")
    wrong_encoding.encoding = "yuv422"
    short = image_to_msg(good, "bgr8")
    short.data = short.data[:1000]
    bad = {
        "wrong encoding": wrong_encoding,
        "short data": short,
        "empty": Image(encoding="mono8"),
        "black": image_to_msg(np.zeros_like(good), "bgr8"),
        "saturated": image_to_msg(np.full(good.shape[:2], 255, np.uint8), "mono8"),
    }
    for name, msg in bad.items():
        result = _send_and_receive(executor, probe, pub, msg, inbox)
        assert not result.valid and result.status, name
        assert all(np.isnan(result.dx)), name
    result = _send_and_receive(executor, probe, pub, image_to_msg(good, "bgr8"), inbox, where=lambda m: m.valid)
    assert result.valid, result.status  # the node still measures after every bad frame
    np.testing.assert_allclose(result.dx, 0.0, atol=2e-5)


def test_parameters_have_ranges(graph):
    _, node, _ = graph
    from rclpy.parameter import Parameter

    refused = node.set_parameters([Parameter("px_per_m", value=-5.0)])[0]
    assert not refused.successful
    assert node.set_parameters([Parameter("px_per_m", value=20000.0)])[0].successful


def test_uniform_rod_parameters_and_the_scale_source_in_every_status(ros):
    """Issue 13: a uniform dark rod scaled by its length; bad rod kinds or orientations are refused."""
    from rclpy.parameter import Parameter

    from tentacle_core.sim.render import Appearance, clothoid_centreline

    node = ros.add(VisionNode(context=ros.context))
    probe = ros.node("vision_probe_13")
    inbox = []
    probe.create_subscription(SegmentDeflections, "/vision/deflections", inbox.append, QoSProfile(depth=10))
    pub = probe.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    assert not node.set_parameters([Parameter("rod_kind", value="ribbon")])[0].successful
    assert not node.set_parameters([Parameter("hangs_towards", value="sideways")])[0].successful
    assert all(
        r.successful
        for r in node.set_parameters(
            [Parameter("rod_kind", value="uniform"), Parameter("scale_from_rod_length", value=True)]
        )
    )
    look = Appearance(rod_style="uniform", rod_level=95.0, background_level=240.0, calibration_card=False)
    rng = np.random.default_rng(3)
    straight, ref_truth = render_frame(SCENE, *arc_centreline(SCENE.length_m, 0.0), look=look, rng=rng)
    bent, truth = render_frame(SCENE, *clothoid_centreline(SCENE.length_m, 20.0, 0.0), look=look, rng=rng)

    def receive(image):
        return _paced_receive(ros, pub, inbox, image)

    receive(straight)
    capture = probe.create_client(Trigger, "/vision/capture_reference")
    assert capture.wait_for_service(timeout_sec=60.0)
    answer = ros.wait(capture.call_async(Trigger.Request()), 30.0)
    assert answer.success and "rod length 42.0 mm" in answer.message, answer.message
    result = receive(bent)
    assert result.valid and result.status.startswith("ok [scale: rod length 42.0 mm"), result.status
    np.testing.assert_allclose(result.dx, truth.poi_m[:, 0] - ref_truth.poi_m[:, 0], atol=5e-5)


def test_base_mode_needs_no_reference(ros):
    """Issue 21: with base_px set every frame is measured on its own: deflections from the base axis."""
    from rclpy.parameter import Parameter

    from tentacle_core.sim.render import Appearance, clothoid_centreline

    node = ros.add(VisionNode(context=ros.context))
    probe = ros.node("vision_probe_21")
    inbox = []
    probe.create_subscription(SegmentDeflections, "/vision/deflections", inbox.append, QoSProfile(depth=10))
    pub = probe.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    look = Appearance(rod_style="uniform", rod_level=60.0)
    bent, truth = render_frame(
        SCENE, *clothoid_centreline(SCENE.length_m, 20.0, 0.0), look=look, rng=np.random.default_rng(8)
    )
    assert not node.set_parameters([Parameter("base_px", value=[1.0, float("nan")])])[0].successful
    results = node.set_parameters(
        [
            Parameter("rod_kind", value="uniform"),
            Parameter("px_per_m", value=20000.0),
            Parameter("base_px", value=[float(truth.origin_px[0]), float(truth.origin_px[1])]),
            Parameter("base_direction_deg", value=270.0),
        ]
    )
    assert all(r.successful for r in results)
    result = _paced_receive(ros, pub, inbox, bent)
    assert result.valid and "base mode" in result.status, result.status
    # the straight rod along the base axis has x = 0: dx is each point's lateral offset
    np.testing.assert_allclose(result.dx, truth.poi_m[:, 0], atol=1e-4)
    assert abs(result.tip_dx - truth.tip_m[0]) < 1e-4
