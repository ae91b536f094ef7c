"""Issue 13: uniform rods, twisted ribbons, cameras that are not upright, lenses, light (rendered truth)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from tentacle_core.scene import load_scene
from tentacle_core.sim.render import (
    RIBBON_LOOK,
    Appearance,
    CameraConfig,
    arc_centreline,
    clothoid_centreline,
    render_board,
    render_frame,
)
from tentacle_core.vision.calibration import calibrate_checkerboard
from tentacle_core.vision.segmentation import DeflectionMeter, SegmentationConfig

SCENE = load_scene()
STRAIGHT = arc_centreline(SCENE.length_m, 0.0)
BENT = [(-30.0, 0.0), (12.0, -250.0), (36.0, 0.0)]  # (curvature 1/m, rate 1/m^2): both ways, strongly bent


def _errors_mm(meter, camera, look, seed=1, shapes=BENT, reference_look=None):
    """PoI and tip errors (mm) of bent frames against the rendered truth; every frame must be valid."""
    rng = np.random.default_rng(seed)
    image, ref_truth = render_frame(SCENE, *STRAIGHT, camera, reference_look or look, rng)
    ref = meter.capture_reference(image)
    assert ref.valid, ref.status
    poi, tip, results = [], [], []
    for k0, k1 in shapes:
        image, truth = render_frame(SCENE, *clothoid_centreline(SCENE.length_m, k0, k1), camera, look, rng)
        result = meter.measure(image)
        assert result.valid and result.tip_found, result.status
        d = truth.poi_m - ref_truth.poi_m
        poi.append(np.r_[result.dx_m - d[:, 0], result.dy_m - d[:, 1]])
        d_tip = truth.tip_m - ref_truth.tip_m
        tip.append([result.tip_dx_m - d_tip[0], result.tip_dy_m - d_tip[1]])
        results.append(result)
    return 1e3 * math.sqrt(np.mean(np.square(poi))), 1e3 * math.sqrt(np.mean(np.square(tip))), results


def test_twisted_ribbon_on_a_clipped_background_scaled_by_its_length():
    """The issue's photographs: no cores, necks every 6 mm, flecks, ~half the frame at 255, no scale in view."""
    config = SegmentationConfig.from_scene(SCENE, rod_kind="uniform")
    meter = DeflectionMeter(config, scale_from_rod_length=True)
    poi, tip, results = _errors_mm(meter, CameraConfig(), RIBBON_LOOK)
    assert poi <= 0.05 and tip <= 0.05, (poi, tip)
    assert meter.reference.camera.px_per_m == pytest.approx(20000.0, rel=3e-3)
    assert all("rod length 42.0 mm" in r.status and "rod length" in r.scale_source for r in results)
    # the rod's centreline, resampled by arc length from the clamp
    line = results[0].centreline_px
    assert line.shape == (64, 2) and np.ptp(np.linalg.norm(np.diff(line, axis=0), axis=1)) < 0.5


def test_rolled_camera_measures_tentacle_base():
    """A 5 deg roll: x across the measured hanging direction, not across the image."""
    meter = DeflectionMeter(SegmentationConfig.from_scene(SCENE), px_per_m=20000.0)
    poi, tip, _ = _errors_mm(meter, CameraConfig(roll_deg=5.0), Appearance())
    assert poi <= 0.05 and tip <= 0.05, (poi, tip)


@pytest.mark.parametrize("roll_deg, hangs", [(180.0, "up"), (90.0, "left")], ids=["upside-down", "sideways"])
def test_upside_down_or_sideways_is_refused_unless_configured(roll_deg, hangs):
    origin = (639.5, 900.0) if roll_deg == 180.0 else (1200.0, 512.0)
    camera = CameraConfig(roll_deg=roll_deg, origin_px=origin)
    image, _ = render_frame(SCENE, *STRAIGHT, camera, rng=np.random.default_rng(2))
    refused = DeflectionMeter(SegmentationConfig.from_scene(SCENE), px_per_m=20000.0).capture_reference(image)
    assert not refused.valid and "set hangs_towards: " in refused.status and hangs in refused.status
    meter = DeflectionMeter(SegmentationConfig.from_scene(SCENE, hangs_towards=hangs), px_per_m=20000.0)
    poi, tip, _ = _errors_mm(meter, camera, Appearance(), shapes=[(-15.0, 0.0), (12.0, -250.0)])
    assert poi <= 0.05 and tip <= 0.05, (poi, tip)


@pytest.mark.slow  # six board views and calibrateCamera: ~15 s on a loaded 2-core machine
def test_lens_distortion_undone_by_a_checkerboard_calibration():
    camera = CameraConfig(distortion=(-0.5, 0.0))
    board_look = Appearance(background_level=200.0, colour=False, noise_sigma=1.0)
    rotations = [(0.35, 0, 0), (-0.35, 0, 0), (0, 0.35, 0), (0, -0.35, 0), (0.25, 0.25, 0.2), (0, 0, 0)]
    views = [
        render_board(camera, board_look, rotation_rad=r, rng=np.random.default_rng(i))[0]
        for i, r in enumerate(rotations)
    ]
    lens = calibrate_checkerboard(views, (11, 8), 0.004, plane_view=-1)
    assert lens.rms_px < 0.1 and lens.dist_coeffs[0] == pytest.approx(-0.5, abs=0.05)
    meter = DeflectionMeter(SegmentationConfig.from_scene(SCENE, rod_kind="uniform"), lens=lens)
    poi, tip, results = _errors_mm(
        meter, camera, Appearance(rod_style="uniform", rod_level=95.0, background_level=230.0), shapes=BENT[:2]
    )
    assert poi <= 0.05 and tip <= 0.05, (poi, tip)
    assert "checkerboard" in results[0].status


def test_uniform_rod_lighter_than_its_background():
    meter = DeflectionMeter(SegmentationConfig.from_scene(SCENE, rod_kind="uniform"), px_per_m=20000.0)
    look = Appearance(rod_style="uniform", rod_level=235.0, background_level=110.0)
    poi, tip, _ = _errors_mm(meter, CameraConfig(), look, shapes=BENT[:2])
    assert poi <= 0.05 and tip <= 0.05, (poi, tip)


def test_refusals_name_the_cause():
    rng = np.random.default_rng(3)
    uniform = Appearance(rod_style="uniform", rod_level=95.0, background_level=230.0)
    as_cored = DeflectionMeter(SegmentationConfig.from_scene(SCENE), px_per_m=20000.0)
    refused = as_cored.capture_reference(render_frame(SCENE, *STRAIGHT, look=uniform, rng=rng)[0])
    assert not refused.valid and "uniform rod? set rod_kind: uniform" in refused.status
    config = SegmentationConfig.from_scene(SCENE, rod_kind="uniform")
    elsewhere = DeflectionMeter(config, scale_from_rod_length=True, roi_px=(0, 0, 300, 1024))  # left of the rod
    missed = elsewhere.capture_reference(render_frame(SCENE, *STRAIGHT, look=RIBBON_LOOK, rng=rng)[0])
    assert not missed.valid and "no rod in view" in missed.status and "region of interest" in missed.status
    meter = DeflectionMeter(config, scale_from_rod_length=True, roi_px=(400, 0, 900, 1024))
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT, look=RIBBON_LOOK, rng=rng)[0]).valid
    bent = clothoid_centreline(SCENE.length_m, 20.0, 0.0)
    darker = meter.measure(render_frame(SCENE, *bent, look=replace(RIBBON_LOOK, exposure_gain=0.85), rng=rng)[0])
    assert darker.valid and "warning: exposure differs from the reference" in darker.status
    saturated = meter.measure(render_frame(SCENE, *bent, look=replace(RIBBON_LOOK, exposure_gain=3.0), rng=rng)[0])
    assert not saturated.valid and "saturated" in saturated.status and np.all(np.isnan(saturated.dx_m))


def test_cores_are_never_reported_reversed():
    """Cores are ordered along the rod from the measured clamp, whatever their image positions."""
    meter = DeflectionMeter(SegmentationConfig.from_scene(SCENE, hangs_towards="up"), px_per_m=20000.0)
    camera = CameraConfig(roll_deg=180.0, origin_px=(639.5, 900.0))
    rng = np.random.default_rng(4)
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT, camera, rng=rng)[0]).valid
    image, truth = render_frame(SCENE, *arc_centreline(SCENE.length_m, 25.0), camera, rng=rng)
    result = meter.measure(image)
    assert result.valid, result.status
    np.testing.assert_allclose(result.poi_px, truth.poi_px, atol=0.5)
    np.testing.assert_allclose(np.c_[result.x_m, result.y_m], truth.poi_m, atol=5e-5)
