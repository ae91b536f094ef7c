"""Image scale from the calibration square, and the planar camera model."""

import numpy as np
import pytest

from tentacle_core.scene import load_scene
from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, render_frame
from tentacle_core.vision.calibration import (
    CalibrationError,
    PlanarCamera,
    find_reference_square,
    origin_from_straight_pose,
)
from tentacle_core.vision.segmentation import to_gray

SCENE = load_scene()


def test_planar_camera_round_trip_and_convention():
    cam = PlanarCamera(20000.0, (640.0, 120.0))
    uv = cam.to_pixels(np.array([[0.001, -0.002]]))
    np.testing.assert_allclose(uv, [[660.0, 160.0]])
    np.testing.assert_allclose(cam.to_metres(uv), [[0.001, -0.002]])
    with pytest.raises(CalibrationError):
        PlanarCamera(0.0, (0.0, 0.0))


def test_origin_from_straight_pose():
    centres = np.asarray(SCENE.cores.centres_m)
    cores = np.c_[np.full(3, 321.0), 100.0 + centres * 15000.0]
    assert origin_from_straight_pose(cores, centres, 15000.0) == pytest.approx((321.0, 100.0))


@pytest.mark.parametrize("background", [200.0, 40.0])
@pytest.mark.parametrize("px_per_m", [12000.0, 20000.0, 31000.0])
def test_scale_from_square(background, px_per_m):
    s, xy = arc_centreline(SCENE.length_m, 10.0)
    cam = CameraConfig(width_px=1600, height_px=1600, px_per_m=px_per_m)
    image, _ = render_frame(
        SCENE, s, xy, cam, Appearance(background_level=background, distractors=True), np.random.default_rng(2)
    )
    est = find_reference_square(to_gray(image), 0.005)
    assert est.px_per_m == pytest.approx(px_per_m, rel=1.5e-3)


def test_no_square_in_view():
    s, xy = arc_centreline(SCENE.length_m, 0.0)
    image, _ = render_frame(SCENE, s, xy, look=Appearance(square_centre_m=(1.0, 1.0)))  # far outside the view
    with pytest.raises(CalibrationError, match="no calibration square"):
        find_reference_square(to_gray(image), 0.005)


@pytest.mark.slow  # six supersampled board renders: ~20 s on a loaded 2-core machine
def test_charuco_calibration_recovers_the_lens_and_the_plane():
    """A ChArUco board (its corners identified by markers, so it may be cut by the frame's edge)."""
    import cv2

    from tentacle_core.sim.render import render_bitmap_board
    from tentacle_core.vision.calibration import calibrate_charuco

    board = cv2.aruco.CharucoBoard((11, 8), 0.004, 0.003, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    bitmap = board.generateImage((11 * 48, 8 * 48), marginSize=0, borderBits=1)
    camera = CameraConfig(distortion=(-0.4, 0.0))
    look = Appearance(background_level=200.0, colour=False, noise_sigma=1.0)
    rotations = [(0.35, 0, 0), (-0.35, 0, 0), (0, 0.35, 0), (0, -0.35, 0), (0.25, 0.25, 0.2), (0, 0, 0)]
    views = [
        render_bitmap_board(bitmap, (0.044, 0.032), camera, look, (0.004, -0.02), r, np.random.default_rng(i))
        for i, r in enumerate(rotations)
    ]
    lens = calibrate_charuco(views, (11, 8), 0.004, 0.003)
    assert lens.rms_px < 0.2 and lens.views == 6
    assert lens.dist_coeffs[0] == pytest.approx(-0.4, abs=0.05)
    assert lens.camera_matrix[0, 0] == pytest.approx(camera.px_per_m * camera.working_distance_m, rel=0.01)
    from tentacle_core.vision.calibration import local_scale_px_per_m

    assert local_scale_px_per_m(lens.plane_homography, np.array([640.0, 500.0])) == pytest.approx(20000.0, rel=5e-3)
    with pytest.raises(CalibrationError, match="unknown ArUco dictionary"):
        calibrate_charuco(views, (11, 8), 0.004, 0.003, dictionary="DICT_NOPE")
