"""The synthetic camera: exact coverage, the camera convention, and the truth it reports."""

import numpy as np
import pytest

from tentacle_core.scene import load_scene
from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, polygon_coverage, render_frame

SCENE = load_scene()
CLEAN = Appearance(noise_sigma=0.0, blur_sigma_px=0.0, lighting_gradient=0.0, vignetting=0.0, colour=False)


def _moments(cov):
    vv, uu = np.mgrid[0 : cov.shape[0], 0 : cov.shape[1]]
    total = cov.sum()
    return total, (cov * uu).sum() / total, (cov * vv).sum() / total


@pytest.mark.parametrize("reverse", [False, True])
def test_rectangle_coverage_is_exact(reverse):
    rect = np.array([[10.3, 20.0], [50.3, 20.0], [50.3, 60.6], [10.3, 60.6]])
    cov = polygon_coverage(rect[::-1] if reverse else rect, (0, 0, 80, 80))
    area, cu, cv = _moments(cov)
    assert area == pytest.approx(40.0 * 40.6, abs=40.0 / 16)  # rows sampled on 16 sub-rows
    assert cu == pytest.approx(30.3, abs=1e-6)
    assert cv == pytest.approx(40.3, abs=0.02)
    assert cov.max() <= 1.0 and cov.min() >= 0.0


def test_circle_coverage_is_exact():
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    circle = np.c_[30.2 + 10 * np.cos(t), 40.7 + 10 * np.sin(t)]
    area, cu, cv = _moments(polygon_coverage(circle, (0, 0, 80, 80)))
    assert area == pytest.approx(np.pi * 100, rel=2e-4)
    assert (cu, cv) == pytest.approx((30.2, 40.7), abs=0.01)


def test_straight_rod_truth_follows_the_camera_convention():
    s, xy = arc_centreline(SCENE.length_m, 0.0)
    cam = CameraConfig(width_px=400, height_px=1000, px_per_m=20000.0, origin_px=(200.0, 80.0))
    image, truth = render_frame(SCENE, s, xy, cam, CLEAN, np.random.default_rng(0))
    assert image.shape == (1000, 400) and image.dtype == np.uint8
    centres = np.asarray(SCENE.cores.centres_m)
    np.testing.assert_allclose(truth.poi_px, np.c_[np.full(3, 200.0), 80.0 + centres * 20000.0], atol=1e-9)
    np.testing.assert_allclose(truth.core_centroid_px, truth.poi_px, atol=0.02)
    assert truth.rod_in_frame
    # the rod is bright, a core is dark, the background in between
    v = int(round(truth.poi_px[0, 1]))
    assert image[v, 200] < 60 and image[v - 100, 200] > 225 and 190 < image[v, 350] < 210


def test_bending_to_plus_x_moves_right_and_up_in_the_image():
    s, xy = arc_centreline(SCENE.length_m, 20.0)  # bends towards +x
    image, truth = render_frame(SCENE, s, xy, look=Appearance(), rng=np.random.default_rng(1))
    assert image.shape == (1024, 1280, 3)
    straight = np.asarray(SCENE.cores.centres_m) * truth.px_per_m + truth.origin_px[1]
    assert np.all(truth.poi_px[:, 0] > truth.origin_px[0])
    assert np.all(truth.poi_px[:, 1] < straight)  # y up = smaller row
    assert np.all(truth.poi_m[:, 0] > 0)


def test_rod_leaving_the_frame_is_reported():
    s, xy = arc_centreline(SCENE.length_m, 0.0)
    _, truth = render_frame(SCENE, s, xy, CameraConfig(width_px=300, height_px=600), CLEAN)
    assert not truth.rod_in_frame


def test_noise_is_seeded():
    s, xy = arc_centreline(SCENE.length_m, 5.0)
    a, _ = render_frame(SCENE, s, xy, rng=np.random.default_rng(7))
    b, _ = render_frame(SCENE, s, xy, rng=np.random.default_rng(7))
    c, _ = render_frame(SCENE, s, xy, rng=np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
