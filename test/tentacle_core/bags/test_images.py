"""bags.images: a grey colour frame is stored as mono8 without loss; any other frame is left as it came."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from tentacle_core import bags as bagio

IMAGE = "sensor_msgs/msg/Image"


def _frame(pixels: np.ndarray, encoding: str = "bgr8", pad: int = 0, sec: int = 7) -> bytes:
    """A serialized Image of (H, W, 3) or (H, W) pixels, each row padded with ``pad`` bytes."""
    ts = bagio.typestore()
    h, w = pixels.shape[:2]
    rows = pixels.reshape(h, -1)
    data = np.concatenate([rows, np.full((h, pad), 99, np.uint8)], axis=1) if pad else rows
    msg = ts.types[IMAGE](
        header=ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=123), frame_id="camera"
        ),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=rows.shape[1] + pad,
        data=np.ascontiguousarray(data).reshape(-1),
    )
    return bytes(ts.serialize_cdr(msg, IMAGE))


def _noisy_grey(h: int = 64, w: int = 80) -> np.ndarray:
    return np.random.default_rng(1).integers(0, 256, (h, w), dtype=np.uint8)


def test_a_grey_bgr8_frame_becomes_the_same_pixels_as_mono8_with_its_header():
    grey = _noisy_grey()
    bgr = np.repeat(grey[:, :, None], 3, axis=2)
    mono_cdr = bagio.mono8_if_grey(_frame(bgr))
    assert mono_cdr is not None
    msg = bagio.typestore().deserialize_cdr(mono_cdr, IMAGE)
    assert (msg.encoding, msg.height, msg.width, msg.step) == ("mono8", 64, 80, 80)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (7, 123, "camera")
    stored = np.asarray(msg.data).reshape(64, 80)
    np.testing.assert_array_equal(stored, grey)
    # what the vision measures: OpenCV's grey of the bgr8 frame is exactly the stored mono8 frame
    np.testing.assert_array_equal(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), stored)
    assert len(mono_cdr) < 0.4 * len(_frame(bgr))


def test_padded_rows_and_rgb8_are_handled():
    grey = _noisy_grey(10, 40)
    mono_cdr = bagio.mono8_if_grey(_frame(np.repeat(grey[:, :, None], 3, axis=2), "rgb8", pad=8))
    assert mono_cdr is not None
    np.testing.assert_array_equal(np.asarray(bagio.typestore().deserialize_cdr(mono_cdr, IMAGE).data), grey.ravel())


def test_colour_frames_other_encodings_and_garbage_are_left_as_they_came():
    bgr = np.repeat(_noisy_grey()[:, :, None], 3, axis=2)
    one_pixel = bgr.copy()
    one_pixel[40, 17, 2] ^= 1  # a single channel of one pixel differs: not grey
    warm = bgr.copy()
    warm[0, 0, 0] ^= 1  # differs in the first row: rejected early
    assert bagio.mono8_if_grey(_frame(one_pixel)) is None
    assert bagio.mono8_if_grey(_frame(warm)) is None
    assert bagio.mono8_if_grey(_frame(_noisy_grey(), "mono8")) is None
    assert bagio.mono8_if_grey(b"\x00\x01\x00\x00garbage") is None
    assert bagio.mono8_if_grey(b"") is None


def test_outside_readers_decode_the_stored_mono8_frame(tmp_path: Path):
    grey = _noisy_grey()
    mono_cdr = bagio.mono8_if_grey(_frame(np.repeat(grey[:, :, None], 3, axis=2)))
    assert mono_cdr is not None
    with bagio.BagWriter(tmp_path / "bag") as writer:
        writer.add_topic("/camera/image_raw", IMAGE, "sensor")
        writer.write("/camera/image_raw", 1, mono_cdr)
    with Reader(tmp_path / "bag") as reader:  # rosbags
        (_, _, data), *_ = list(reader.messages())
        msg = bagio.typestore().deserialize_cdr(data, IMAGE)
        assert msg.encoding == "mono8"
        np.testing.assert_array_equal(np.asarray(msg.data).reshape(64, 80), grey)
    with bagio.storage_file(tmp_path / "bag").open("rb") as stream:  # the mcap library, its own decoder
        decoded = [
            m for _, _, _, m in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        ]
    assert decoded[0].encoding == "mono8"
    np.testing.assert_array_equal(np.frombuffer(bytes(decoded[0].data), np.uint8).reshape(64, 80), grey)
