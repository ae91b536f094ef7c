"""The vision run again on a bag's frames gives the live numbers: real vision node, real recorder.

A probe plays the trial and the camera: rendered frames with fresh sensor noise each (as the simulated
camera exposes them), the reference captured through the vision's service, then a setpoint, its
settled window and the end. The recorder keeps the measured frames (and thins the rest); a new
DeflectionMeter on the stored frames, with the reference found among the stored candidates, must
give every deflection the vision published live for a window frame, to the last bit. Run with the
lab camera's warm colour frames (stored as bgr8) and with a grey camera's bgr8 frames (three equal
channels, which the recorder stores as mono8).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from tentacle_core import bags as bagio
from tentacle_core.scene import load_scene
from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, expose, render_clean
from tentacle_core.vision.segmentation import DeflectionMeter
from tentacle_lab.recorder import Recorder
from tentacle_msgs.msg import SegmentDeflections, TrialEvent
from tentacle_ros.conversions import image_to_msg, msg_to_image
from tentacle_ros.qos import qos_of_kind
from vision_node.node import VisionNode

SCENE = load_scene()
CAMERA = "/camera/image_raw"


class _Lab:
    """Vision, recorder and a probe (trial + camera) on one executor."""

    def __init__(self, ctx: Any, bag: Path, look: Appearance) -> None:
        overrides = [
            Parameter("bag_path", value=str(bag)),
            Parameter("camera_decimation", value=4),
            # the camera published reliably here, so that no frame is lost between probe and recorder
            Parameter(
                "topic_qos", value=["reliable", "latched", "reliable", "reliable", "reliable"] + ["reliable"] * 5
            ),
        ]
        self.vision = VisionNode(context=ctx)
        self.recorder = Recorder(context=ctx, parameter_overrides=overrides)
        self.probe = rclpy.create_node("remeasure_probe", context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        for node in (self.vision, self.recorder, self.probe):
            self.executor.add_node(node)
        self.live: dict[int, Any] = {}
        self.probe.create_subscription(
            SegmentDeflections,
            "/vision/deflections",
            lambda m: self.live.__setitem__(_stamp(m), m),
            QoSProfile(depth=50),
        )
        self.camera = self.probe.create_publisher(Image, CAMERA, qos_of_kind("reliable"))
        self.events = self.probe.create_publisher(TrialEvent, "/trial/events", qos_of_kind("reliable"))
        self.capture = self.probe.create_client(Trigger, "/vision/capture_reference")
        self.rng = np.random.default_rng(3)
        self.look = look
        self.sent: list[int] = []

    def spin_until(self, predicate: Any, what: str, timeout_s: float = 30.0) -> None:
        end = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def connect(self) -> None:
        self.spin_until(
            lambda: self.camera.get_subscription_count() >= 2 and self.events.get_subscription_count() >= 1,
            "the vision and the recorder to subscribe",
            60.0,
        )
        assert self.capture.wait_for_service(timeout_sec=60.0)

    def frames(self, clean: np.ndarray, n: int) -> None:
        """n frames of one pose, each with fresh noise; wait for its deflection and its recording."""
        for _ in range(n):
            msg = image_to_msg(
                expose(clean, self.look, self.rng), "bgr8", "camera", self.probe.get_clock().now().to_msg()
            )
            stamp = _stamp(msg)
            received = self.recorder.received[CAMERA]
            self.camera.publish(msg)
            self.sent.append(stamp)
            self.spin_until(
                lambda t=stamp, n=received: t in self.live and self.recorder.received[CAMERA] > n,
                "a frame's deflection",
            )

    def event(self, name: str, index: int = 0) -> int:
        msg = TrialEvent(trial_id="remeasure", event=name, scenario="A", setpoint_index=index)
        msg.header.stamp = self.probe.get_clock().now().to_msg()
        n = self.recorder.received["/trial/events"]
        self.events.publish(msg)
        self.spin_until(lambda: self.recorder.received["/trial/events"] > n, f"the '{name}' event's recording")
        return _stamp(msg)

    def take_reference(self) -> None:
        future = self.capture.call_async(Trigger.Request())
        self.spin_until(future.done, "the reference capture")
        assert future.result().success, future.result().message

    def close(self) -> None:
        self.recorder.close()
        self.executor.shutdown()
        for node in (self.vision, self.recorder, self.probe):
            node.destroy_node()


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _pose(curvature_per_m: float) -> np.ndarray:
    s, xy = arc_centreline(SCENE.length_m, curvature_per_m)
    clean, _truth = render_clean(SCENE, s, xy, CameraConfig(), Appearance(), np.random.default_rng(0))
    return clean


@pytest.mark.slow
@pytest.mark.parametrize(
    ("look", "stored_encoding"),
    [(Appearance(), "bgr8"), (Appearance(tint_bgr=(1.0, 1.0, 1.0)), "mono8")],
    ids=["colour", "grey-as-mono8"],
)
def test_vision_on_the_stored_frames_gives_the_live_numbers(
    ros, tmp_path: Path, look: Appearance, stored_encoding: str
):
    straight, bent = _pose(0.0), _pose(12.0)
    lab = _Lab(ros.context, tmp_path / "bag", look)
    try:
        lab.connect()
        lab.frames(straight, 6)
        lab.take_reference()
        reference_ns = lab.event("reference")
        lab.event("setpoint")
        lab.frames(bent, 5)  # the ramp and the settling: not measured
        settled_ns = lab.event("settled")
        lab.frames(bent, 6)  # the measurement window
        end_ns = lab.event("end")
        lab.frames(straight, 5)
    finally:
        lab.close()
    frames = {_stamp(m.decode()): m for m in bagio.read_messages(tmp_path / "bag", [CAMERA], tolerant=False)}
    window = [t for t in lab.sent if settled_ns <= t < end_ns]
    assert len(window) == 6 and all(lab.live[t].valid for t in window)
    assert set(window) <= set(frames), "a measured frame is missing from the bag"
    assert len(frames) < len(lab.sent), "the frames outside the windows were not thinned"
    assert {m.decode().encoding for m in frames.values()} == {stored_encoding}

    def remeasure(reference_stamp: int) -> list[Any]:
        meter = DeflectionMeter(lab.vision._config, lab.vision._px_per_m, lab.vision._square_m, lens=None, roi_px=None)
        assert meter.capture_reference(msg_to_image(frames[reference_stamp].decode())).valid
        return [meter.measure(msg_to_image(frames[t].decode())) for t in window]

    candidates = [t for t in frames if t <= reference_ns and t not in window]
    matches = []
    for candidate in candidates:
        again = remeasure(candidate)
        if all(
            np.array_equal(a.dx_m, lab.live[t].dx) and np.array_equal(a.dy_m, lab.live[t].dy)
            for a, t in zip(again, window)
        ):
            matches.append(candidate)
    assert len(matches) == 1, f"{len(matches)} of {len(candidates)} stored reference candidates give the live numbers"
    again = remeasure(matches[0])
    for result, t in zip(again, window):
        np.testing.assert_array_equal(result.dx_m, lab.live[t].dx)
        np.testing.assert_array_equal(result.dy_m, lab.live[t].dy)
        assert result.tip_dx_m == lab.live[t].tip_dx or (np.isnan(result.tip_dx_m) and np.isnan(lab.live[t].tip_dx))
