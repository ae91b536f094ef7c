"""The recorder stores a grey bgr8 frame as mono8 (the same pixels) and a colour frame as it came."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from tentacle_core import bags as bagio
from tentacle_lab.recorder import Recorder
from tentacle_ros.conversions import image_to_msg, msg_to_image
from tentacle_ros.qos import qos_of_kind

CAMERA = "/camera/image_raw"


def _spin_until(executor: SingleThreadedExecutor, predicate: object, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():  # type: ignore[operator]
            return True
        executor.spin_once(timeout_sec=0.02)
    return bool(predicate())  # type: ignore[operator]


def _record(ctx: object, bag: Path, frames: list[np.ndarray], **params: object) -> Recorder:
    overrides = [Parameter("bag_path", value=str(bag))] + [Parameter(k, value=v) for k, v in params.items()]
    recorder = Recorder(context=ctx, parameter_overrides=overrides)
    node = rclpy.create_node("mono8_probe", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    executor.add_node(node)
    try:
        pub = node.create_publisher(Image, CAMERA, qos_of_kind("sensor"))
        assert _spin_until(executor, lambda: pub.get_subscription_count() > 0)
        for i, pixels in enumerate(frames):
            msg = image_to_msg(pixels, "bgr8", "camera")
            msg.header.stamp.sec = i + 1
            pub.publish(msg)  # best effort: each frame received before the next is sent
            assert _spin_until(executor, lambda i=i: recorder.received[CAMERA] == i + 1), recorder.received
    finally:
        recorder.close()
        executor.shutdown()
        recorder.destroy_node()
        node.destroy_node()
    return recorder


def test_grey_frames_are_stored_as_mono8_and_colour_frames_as_bgr8(ros, tmp_path: Path):
    rng = np.random.default_rng(5)
    grey = rng.integers(0, 256, (96, 128), dtype=np.uint8)
    grey_bgr = np.repeat(grey[:, :, None], 3, axis=2)
    colour = grey_bgr.copy()
    colour[50, 60] = (1, 2, 3)
    recorder = _record(ros.context, tmp_path / "bag", [grey_bgr, colour, grey_bgr])
    assert recorder.frames_as_mono8 == 2
    stored = [m.decode() for m in bagio.read_messages(tmp_path / "bag", [CAMERA], tolerant=False).on(CAMERA)]
    assert [m.encoding for m in stored] == ["mono8", "bgr8", "mono8"]
    assert [m.header.stamp.sec for m in stored] == [1, 2, 3]
    np.testing.assert_array_equal(msg_to_image(stored[0]), grey)
    np.testing.assert_array_equal(msg_to_image(stored[0], "bgr8"), grey_bgr)  # the frame as sent, exactly
    np.testing.assert_array_equal(msg_to_image(stored[1]), colour)


def test_the_option_off_stores_every_frame_as_it_came(ros, tmp_path: Path):
    grey_bgr = np.full((32, 48, 3), 77, dtype=np.uint8)
    recorder = _record(ros.context, tmp_path / "bag", [grey_bgr], camera_grey_as_mono8=False)
    assert recorder.frames_as_mono8 == 0
    (stored,) = bagio.read_messages(tmp_path / "bag", [CAMERA], tolerant=False).on(CAMERA)
    assert stored.decode().encoding == "bgr8"
