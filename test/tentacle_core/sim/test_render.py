"""The synthetic camera: exact coverage, the camera convention, and the truth it reports."""

import numpy as np
import pytest

from tentacle_core.scene import load_scene
from tentacle_core.sim.render import (
    Appearance,
    CameraConfig,
    arc_centreline,
    polygon_coverage,
    render_frame,
    ribbon_half_width_m,
)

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


def test_the_renderer_shares_nothing_with_the_measurement():
    """It must not test the vision code with the vision code's own assumptions."""
    import subprocess
    import sys

    code = "import sys, tentacle_core.sim.render; print(any(m.startswith('tentacle_core.vision') for m in sys.modules))"
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
        == "False"
    )


def test_roll_turns_the_image_about_the_clamp():
    s, xy = arc_centreline(SCENE.length_m, 0.0)
    cam = CameraConfig(roll_deg=90.0, origin_px=(1100.0, 500.0))
    _, truth = render_frame(SCENE, s, xy, cam, CLEAN, np.random.default_rng(0))
    # hanging along -y turns into the image's -u (left) at 90 deg, length preserved
    np.testing.assert_allclose(truth.tip_px, [1100.0 - SCENE.length_m * 20000.0, 500.0], atol=1e-6)
    upside = CameraConfig(roll_deg=180.0, origin_px=(640.0, 900.0))
    _, truth = render_frame(SCENE, s, xy, upside, CLEAN, np.random.default_rng(0))
    np.testing.assert_allclose(truth.tip_px, [640.0, 900.0 - SCENE.length_m * 20000.0], atol=1e-6)


def test_lens_distortion_is_radial_about_the_image_centre():
    cam = CameraConfig(distortion=(-0.5, 0.0)).camera()
    centre = np.array(cam.centre_px)
    ideal = CameraConfig().camera()
    for xy in ([0.0, 0.0], [0.01, -0.03], [-0.02, -0.04]):
        a, b = cam.to_pixels(np.array(xy)) - centre, ideal.to_pixels(np.array(xy)) - centre
        r2 = float(np.sum((b / cam.focal_px) ** 2))
        np.testing.assert_allclose(a, b * (1.0 - 0.5 * r2), atol=1e-9)  # barrel: pulled towards the centre


def test_twisted_ribbon_width_swings_between_thickness_and_width():
    look = Appearance(rod_style="ribbon")
    s = np.linspace(0.0, SCENE.length_m, 4001)
    width = 2.0 * ribbon_half_width_m(s, look)
    assert width.min() == pytest.approx(look.ribbon_thickness_m, rel=1e-3)
    assert width.max() == pytest.approx(
        np.hypot(look.ribbon_width_m, look.ribbon_thickness_m), rel=1e-3
    )  # a rectangle seen askew
    narrow = width[1:-1] < 0.5 * (look.ribbon_width_m + look.ribbon_thickness_m)  # edge-on, not face-on
    necks = np.nonzero((width[1:-1] < width[:-2]) & (width[1:-1] < width[2:]) & narrow)[0]
    assert np.allclose(np.diff(s[necks + 1]), look.ribbon_half_turn_m, atol=2e-5)  # a neck every half turn
    image, truth = render_frame(
        SCENE,
        *arc_centreline(SCENE.length_m, 0.0),
        look=Appearance(rod_style="ribbon", rod_level=95.0, background_level=261.0, noise_sigma=0.0, colour=False),
        rng=np.random.default_rng(0),
    )
    assert np.all(np.isnan(truth.core_centroid_px))  # no cores drawn
    assert 0.3 < np.mean(image == 255) < 0.7  # an over-exposed background clips (about half of it, as in the issue)


def test_exposure_gain_scales_the_frame():
    s, xy = arc_centreline(SCENE.length_m, 0.0)
    look = Appearance(noise_sigma=0.0, colour=False)
    from tentacle_core.sim.render import expose, render_clean

    clean, _ = render_clean(SCENE, s, xy, look=look, rng=np.random.default_rng(0))
    a = expose(clean, look, np.random.default_rng(0)).astype(float)
    b = expose(clean, Appearance(noise_sigma=0.0, colour=False, exposure_gain=0.5), np.random.default_rng(0)).astype(
        float
    )
    assert abs(np.median(b) - 0.5 * np.median(a)) <= 1.0


def test_checkerboard_truth_matches_opencv():
    import cv2

    from tentacle_core.sim.render import render_board

    image, truth = render_board(CameraConfig(), Appearance(colour=False, noise_sigma=1.0), rng=np.random.default_rng(0))
    found, corners = cv2.findChessboardCornersSB(image, truth.pattern_size, flags=cv2.CALIB_CB_ACCURACY)
    assert found
    corners = corners.reshape(-1, 2)
    if np.linalg.norm(corners[0] - truth.corners_px[0]) > np.linalg.norm(corners[-1] - truth.corners_px[0]):
        corners = corners[::-1]  # OpenCV may start from either end
    np.testing.assert_allclose(corners, truth.corners_px, atol=0.1)


def test_tip_shapes_narrow_the_rod_to_its_centreline_end():
    """Issue 21: a tapering or rounded tip ends where the centreline ends (the truth's tip stays)."""
    from tentacle_core.scene import load_scene
    from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, render_clean, tip_narrowing

    scene = load_scene()
    s, xy = arc_centreline(scene.length_m, 0.0)
    look = Appearance(tip_shape="taper", tip_length_m=0.004, noise_sigma=0.0, lighting_gradient=0.0, vignetting=0.0)
    assert tip_narrowing(
        np.array([0.0, scene.length_m - 0.002, scene.length_m]), scene.length_m, look
    ) == pytest.approx([1.0, 0.5, 0.0])
    square, truth = render_clean(
        scene, s, xy, CameraConfig(), Appearance(noise_sigma=0.0, lighting_gradient=0.0, vignetting=0.0)
    )
    tapered, truth_t = render_clean(scene, s, xy, CameraConfig(), look)
    np.testing.assert_allclose(truth.tip_px, truth_t.tip_px)
    u, v = (int(round(c)) for c in truth.tip_px)
    # 1 mm before the end (20 px) the taper is a quarter as wide: less of the host's light above the background
    row = v - 20
    host_square = float(np.sum(square[row, u - 30 : u + 31] - 200.0))
    host_taper = float(np.sum(tapered[row, u - 30 : u + 31] - 200.0))
    assert host_taper == pytest.approx(0.25 * host_square, rel=0.1)
    with pytest.raises(ValueError, match="tip_shape"):
        tip_narrowing(np.zeros(1), 0.04, Appearance(tip_shape="pointy"))


def test_background_cable_walls_and_tint_are_opt_in():
    from tentacle_core.scene import load_scene
    from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, render_frame

    scene = load_scene()
    s, xy = arc_centreline(scene.length_m, 0.0)
    rng = np.random.default_rng(0)
    plain, _ = render_frame(scene, s, xy, CameraConfig(), Appearance(noise_sigma=0.0), rng)
    cable, _ = render_frame(scene, s, xy, CameraConfig(), Appearance(noise_sigma=0.0, background_cable_px=6.0), rng)
    column = int(round(639.5 + 0.008 * 20000.0))
    assert cable[600, column, 1] < 0.5 * plain[600, column, 1]  # the cable, 8 mm beside the rod
    tinted, _ = render_frame(scene, s, xy, CameraConfig(), Appearance(noise_sigma=0.0, tint_bgr=(0.5, 1.0, 0.5)), rng)
    assert tinted[600, 100, 0] < 0.6 * tinted[600, 100, 1]  # a green background
