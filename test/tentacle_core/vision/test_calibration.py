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
    image, _ = render_frame(SCENE, s, xy, cam, Appearance(background_level=background, distractors=True),
                            np.random.default_rng(2))
    est = find_reference_square(to_gray(image), 0.005)
    assert est.px_per_m == pytest.approx(px_per_m, rel=1.5e-3)


def test_no_square_in_view():
    s, xy = arc_centreline(SCENE.length_m, 0.0)
    image, _ = render_frame(SCENE, s, xy, look=Appearance(square_centre_m=(1.0, 1.0)))  # far outside the view
    with pytest.raises(CalibrationError, match="no calibration square"):
        find_reference_square(to_gray(image), 0.005)
