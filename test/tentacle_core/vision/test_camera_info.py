"""The camera_info YAML file: round trip, the format ROS tools write, errors that name the key."""

import numpy as np
import pytest

from tentacle_core.vision.calibration import LensCalibration
from tentacle_core.vision.camera_info import CameraInfo, CameraInfoError, read_camera_info, write_camera_info

#: as camera_calibration_parsers writes it (ROS's camera_calibration), verbatim
ROS_WRITTEN = """image_width: 1280
image_height: 1024
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [4012.5, 0, 639.2, 0, 4010.1, 511.7, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.12, 0.05, 0.001, -0.0005, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [4000.0, 0, 640.0, 0, 0, 4000.0, 512.0, 0, 0, 0, 1, 0]
"""


def test_reads_the_file_ros_tools_write(tmp_path):
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_WRITTEN)
    info = read_camera_info(path)
    assert (info.width_px, info.height_px, info.camera_name) == (1280, 1024, "narrow_stereo")
    assert info.camera_matrix[0, 0] == 4012.5 and info.camera_matrix[1, 2] == 511.7
    assert info.d == (-0.12, 0.05, 0.001, -0.0005, 0.0)
    assert info.projection[0] == 4000.0 and info.calibrated


def test_round_trip_from_a_lens_calibration(tmp_path):
    k = np.array([[2000.0, 0.0, 640.0], [0.0, 2001.0, 512.0], [0.0, 0.0, 1.0]])
    lens = LensCalibration(k, np.array([-0.1, 0.02, 0.0, 0.0, 0.003]), (1280, 1024))
    info = CameraInfo.from_lens(lens)
    path = tmp_path / "lens.yaml"
    write_camera_info(path, info)
    again = read_camera_info(path)
    assert again == info
    assert np.array_equal(again.camera_matrix, k)
    assert again.projection[:3] == (2000.0, 0.0, 640.0)  # [K | 0] when no rectified projection is given


def test_uncalibrated_is_all_zero():
    info = CameraInfo.uncalibrated(640, 480)
    assert not info.calibrated and info.k == (0.0,) * 9 and info.projection == (0.0,) * 12


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("", "image_width"),
        ("image_width: 10\nimage_height: 10\n", "camera_matrix"),
        ("image_width: 10\nimage_height: 10\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n", "3 x 3"),
        (
            "image_width: -4\nimage_height: 10\ncamera_matrix: {rows: 3, cols: 3, data: [1,0,0,0,1,0,0,0,1]}\n",
            "positive",
        ),
        (
            "image_width: 10\nimage_height: 10\ncamera_matrix: {rows: 3, cols: 3, data: [.nan,0,0,0,1,0,0,0,1]}\n",
            "finite",
        ),
        ("image_width: 10\nimage_height: 10\ncamera_matrix: {rows: 3, cols: 3, data: [-5,0,0,0,1,0,0,0,1]}\n", "focal"),
        ("image_width: [\n", "malformed"),
    ],
)
def test_bad_files_say_what_is_wrong(tmp_path, text, words):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CameraInfoError, match=words):
        read_camera_info(path)


def test_missing_file(tmp_path):
    with pytest.raises(CameraInfoError, match="cannot read"):
        read_camera_info(tmp_path / "none.yaml")
