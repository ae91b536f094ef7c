"""numpy <-> ROS message conversions: round trips, padding, byte order and clear errors."""

import math

import numpy as np
import pytest
from sensor_msgs.msg import Image

from tentacle_ros.conversions import (
    ConversionError,
    camera_info_msg,
    camera_matrix,
    convert_encoding,
    from_float_list,
    image_to_msg,
    msg_to_image,
    seconds_to_stamp,
    segment_deflections_msg,
    stamp_to_seconds,
    to_float_list,
)

RNG = np.random.default_rng(3)
IMAGES = {
    "mono8": RNG.integers(0, 256, (7, 11), dtype=np.uint8),
    "bgr8": RNG.integers(0, 256, (7, 11, 3), dtype=np.uint8),
    "rgb8": RNG.integers(0, 256, (7, 11, 3), dtype=np.uint8),
    "mono16": RNG.integers(0, 65536, (7, 11), dtype=np.uint16),
}


@pytest.mark.parametrize("encoding", list(IMAGES))
def test_round_trip(encoding):
    msg = image_to_msg(IMAGES[encoding], encoding, frame_id="camera")
    assert (msg.width, msg.height, msg.encoding, msg.header.frame_id) == (11, 7, encoding, "camera")
    assert msg.step * msg.height == len(msg.data)
    np.testing.assert_array_equal(msg_to_image(msg), IMAGES[encoding])


@pytest.mark.parametrize("encoding", list(IMAGES))
def test_padded_rows_are_dropped(encoding):
    image = IMAGES[encoding]
    row = image.reshape(image.shape[0], -1).view(np.uint8).reshape(image.shape[0], -1)
    padded = np.concatenate([row, np.full((row.shape[0], 5), 77, np.uint8)], axis=1)
    msg = image_to_msg(image, encoding)
    msg.step = padded.shape[1]
    msg.data = padded.tobytes()
    np.testing.assert_array_equal(msg_to_image(msg), image)


def test_big_endian_mono16():
    image = IMAGES["mono16"]
    msg = image_to_msg(image, "mono16")
    msg.is_bigendian = 1
    msg.data = image.astype(">u2").tobytes()
    np.testing.assert_array_equal(msg_to_image(msg), image)


def test_encoding_conversions():
    bgr = IMAGES["bgr8"]
    np.testing.assert_array_equal(msg_to_image(image_to_msg(bgr, "bgr8"), "rgb8"), bgr[:, :, ::-1])
    grey = msg_to_image(image_to_msg(bgr, "bgr8"), "mono8")
    expected = np.clip(0.114 * bgr[..., 0] + 0.587 * bgr[..., 1] + 0.299 * bgr[..., 2] + 0.5, 0, 255).astype(np.uint8)
    assert np.max(np.abs(grey.astype(int) - expected)) <= 1
    np.testing.assert_array_equal(convert_encoding(IMAGES["mono16"], "mono16", "mono8"), IMAGES["mono16"] >> 8)


def test_unknown_encoding_is_refused():
    msg = image_to_msg(IMAGES["mono8"], "mono8")
    msg.encoding = "yuv422"
    with pytest.raises(ConversionError, match="unsupported encoding 'yuv422'"):
        msg_to_image(msg)


def test_short_data_and_step_are_refused():
    msg = image_to_msg(IMAGES["bgr8"], "bgr8")
    msg.data = bytes(len(msg.data) - 40)
    with pytest.raises(ConversionError, match="data holds"):
        msg_to_image(msg)
    msg = image_to_msg(IMAGES["bgr8"], "bgr8")
    msg.step = 10
    with pytest.raises(ConversionError, match="step 10"):
        msg_to_image(msg)
    with pytest.raises(ConversionError, match="empty"):
        msg_to_image(Image(encoding="mono8"))


def test_array_that_does_not_match_the_encoding_is_refused():
    with pytest.raises(ConversionError, match="needs a uint8 array"):
        image_to_msg(IMAGES["mono8"], "bgr8")
    with pytest.raises(ConversionError, match="needs a uint16"):
        image_to_msg(IMAGES["mono8"], "mono16")
    with pytest.raises(ConversionError, match="empty"):
        image_to_msg(np.zeros((0, 4), np.uint8))


def test_camera_info():
    msg = camera_info_msg(640, 480, (800.0, 810.0), (319.5, 239.5), frame_id="camera")
    k = camera_matrix(msg)
    assert k[0, 0] == 800.0 and k[1, 1] == 810.0 and k[0, 2] == 319.5 and k[2, 2] == 1.0
    assert (msg.width, msg.height, msg.distortion_model) == (640, 480, "plumb_bob")
    with pytest.raises(ConversionError):
        camera_info_msg(640, 480, (0.0, 1.0), (0.0, 0.0))
    msg.k = [0.0] * 9
    with pytest.raises(ConversionError, match="not calibrated"):
        camera_matrix(msg)


def test_float_lists_and_stamps():
    assert to_float_list(np.array([1, 2.5])) == [1.0, 2.5]
    assert math.isnan(to_float_list([math.nan])[0])
    with pytest.raises(ConversionError):
        to_float_list([math.nan], allow_nan=False)
    with pytest.raises(ConversionError):
        to_float_list(np.zeros((2, 2)))
    with pytest.raises(ConversionError, match="expected 3"):
        from_float_list([1.0, 2.0], length=3)
    assert stamp_to_seconds(seconds_to_stamp(12.25)) == pytest.approx(12.25)


def test_segment_deflections():
    msg = segment_deflections_msg([1e-3, 2e-3], [0.0, 0.0], True, "ok", "vision", confidence=[1.0, 0.5])
    assert list(msg.dx) == [1e-3, 2e-3] and msg.source == "vision" and msg.header.frame_id == "tentacle_base"
    assert math.isnan(msg.tip_dx)
    with pytest.raises(ConversionError, match="confidence"):
        segment_deflections_msg([1e-3, 2e-3], [0.0, 0.0], True, "ok", "vision", confidence=[1.0])
