"""Segmentation on synthetic frames whose truth is known (the camera_calibration pattern)."""

import math

import numpy as np
import pytest

from tentacle_core.scene import load_scene
from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, clothoid_centreline, render_frame
from tentacle_core.vision.segmentation import DeflectionMeter, SegmentationConfig, annotate

SCENE = load_scene()
CONFIG = SegmentationConfig.from_scene(SCENE)
STRAIGHT = arc_centreline(SCENE.length_m, 0.0)
#: (curvature 1/m, curvature rate 1/m^2) of the bent test shapes: both ways, up to ~25 mm at the tip
SHAPES = [(-35.0, 0.0), (-20.0, -300.0), (-8.0, 200.0), (4.0, 0.0), (12.0, -250.0), (25.0, 300.0), (38.0, 0.0)]


def _clean_ok(status):
    """A valid measurement with nothing to report but its scale's source."""
    return status.startswith("ok [scale: ") and ";" not in status


def _rms_error_mm(meter, look, camera, rng, shapes=SHAPES):
    _, ref_truth = render_frame(SCENE, *STRAIGHT, camera, look, rng)
    errors = []
    for k0, k1 in shapes:
        image, truth = render_frame(SCENE, *clothoid_centreline(SCENE.length_m, k0, k1), camera, look, rng)
        result = meter.measure(image)
        assert result.valid, result.status
        d = truth.poi_m - ref_truth.poi_m
        errors.append(np.r_[result.dx_m - d[:, 0], result.dy_m - d[:, 1]])
        np.testing.assert_allclose(np.c_[result.x_m, result.y_m], truth.poi_m, atol=2e-4)
        assert np.all(result.confidence > 0.5)
    return 1e3 * math.sqrt(np.mean(np.square(errors)))


@pytest.mark.parametrize("background", [200.0, 40.0], ids=["light", "dark"])
@pytest.mark.parametrize("px_per_m", [0.0, 20000.0], ids=["scale-from-square", "scale-given"])
def test_deflection_error_at_20_px_per_mm(background, px_per_m):
    rng = np.random.default_rng(11)
    look = Appearance(background_level=background, distractors=True)
    camera = CameraConfig()
    meter = DeflectionMeter(CONFIG, px_per_m=px_per_m)
    image, _ = render_frame(SCENE, *STRAIGHT, camera, look, rng)
    ref = meter.capture_reference(image)
    assert ref.valid, ref.status
    np.testing.assert_allclose(ref.dx_m, 0.0, atol=1e-12)
    assert meter.reference.camera.px_per_m == pytest.approx(20000.0, rel=2e-3)
    assert _rms_error_mm(meter, look, camera, rng) <= 0.05


def test_other_camera_mono_and_dark_cores_on_grey():
    """Another camera: 1280x720 mono at 15 px/mm, grey background, stronger noise and blur."""
    rng = np.random.default_rng(5)
    look = Appearance(background_level=120.0, noise_sigma=4.0, blur_sigma_px=1.5, colour=False)
    camera = CameraConfig(width_px=1280, height_px=720, px_per_m=15000.0, origin_px=(600.0, 50.0))
    meter = DeflectionMeter(CONFIG)
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT, camera, look, rng)[0]).valid
    assert _rms_error_mm(meter, look, camera, rng, SHAPES[2:5]) <= 0.08


def _bad_frames():
    rng = np.random.default_rng(9)
    good, _ = render_frame(SCENE, *arc_centreline(SCENE.length_m, 10.0), rng=rng)
    two_cores, _ = render_frame(SCENE, *STRAIGHT, rng=rng, core_bounds_m=SCENE.segment_bounds_m()[:2])
    no_cores, _ = render_frame(SCENE, *STRAIGHT, look=Appearance(core_level=235.0), rng=rng)
    edge = CameraConfig(origin_px=(1150.0, 123.0))
    leaving, _ = render_frame(SCENE, *arc_centreline(SCENE.length_m, 40.0), edge, rng=rng)
    return {
        "empty": np.zeros((0, 0), np.uint8),
        "black": np.zeros_like(good),
        "dark": np.full_like(good, 6),
        "saturated": np.full_like(good, 255),
        "uniform grey": np.full_like(good, 128),
        "float dtype": good.astype(np.float32),
        "two channels": good[:, :, :2],
        "tiny": good[:10, :10],
        "noise only": rng.integers(0, 256, good.shape, dtype=np.uint8),
        "wrong number of cores": two_cores,
        "no dark cores": no_cores,
        "rod leaves the frame": leaving,
        "wrong size": good[:, :-8],
        "not an array": [[1, 2], [3, 4]],
    }


def test_bad_frames_are_never_valid():
    meter = DeflectionMeter(CONFIG)
    assert meter.measure(render_frame(SCENE, *STRAIGHT)[0]).status.startswith("no reference")
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT, rng=np.random.default_rng(1))[0]).valid
    for name, frame in _bad_frames().items():
        result = meter.measure(frame)
        assert not result.valid, name
        assert result.status and result.status != "ok", name
        assert np.all(np.isnan(result.dx_m)) and np.all(result.confidence == 0), name
    # the meter still works after all that
    assert meter.measure(render_frame(SCENE, *arc_centreline(SCENE.length_m, 10.0))[0]).valid


def test_bad_reference_keeps_the_old_one_and_reset_forgets_it():
    meter = DeflectionMeter(CONFIG, px_per_m=20000.0)
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT)[0]).valid
    failed = meter.capture_reference(np.zeros((1024, 1280, 3), np.uint8))
    assert not failed.valid and "black" in failed.status and meter.has_reference
    meter.reset()
    assert not meter.has_reference and not meter.measure(render_frame(SCENE, *STRAIGHT)[0]).valid


def test_missing_calibration_square_is_reported():
    meter = DeflectionMeter(CONFIG)
    frame, _ = render_frame(SCENE, *STRAIGHT, look=Appearance(square_centre_m=(1.0, 1.0)))
    result = meter.capture_reference(frame)
    assert not result.valid and "calibration square" in result.status


def test_elastica_shapes():
    """Shapes of the forward model (the plant's) rather than synthetic curves."""
    from tentacle_core.physics import get_model
    from tentacle_core.sim.plant import smooth_centreline

    model = get_model("elastica")
    rng = np.random.default_rng(4)
    meter = DeflectionMeter(CONFIG, px_per_m=20000.0)
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT, rng=rng)[0]).valid
    for phi_deg in [(90, 90, 90), (0, 135, 270), (45, 180, 315)]:
        result = model.solve(SCENE, np.radians(phi_deg), 0.005)
        s, xy = smooth_centreline(result.s_m, result.centreline_m)
        image, truth = render_frame(SCENE, s, xy, rng=rng)
        measured = meter.measure(image)
        assert measured.valid, measured.status
        np.testing.assert_allclose(measured.dx_m, result.dx_m, atol=1e-4)


def test_annotate_draws_a_debug_image():
    meter = DeflectionMeter(CONFIG, px_per_m=20000.0)
    frame = render_frame(SCENE, *STRAIGHT)[0]
    result = meter.capture_reference(frame)
    debug = annotate(frame, result, meter.reference, 0.5)
    assert debug.shape == (512, 640, 3) and debug.dtype == np.uint8


def _elastica_frame(scene, phi_deg, field_tesla, rng, camera=CameraConfig(), look=Appearance()):
    """A frame of the elastica equilibrium and the model's result."""
    from tentacle_core.physics import get_model
    from tentacle_core.sim.plant import smooth_centreline

    result = get_model("elastica").solve(scene, np.radians(phi_deg), field_tesla)
    assert result.valid, result.status
    image, truth = render_frame(scene, *smooth_centreline(result.s_m, result.centreline_m), camera, look, rng)
    return image, truth, result


def _check_tips(scene, cases, look=Appearance(), seed=21):
    rng = np.random.default_rng(seed)
    meter = DeflectionMeter(SegmentationConfig.from_scene(scene), px_per_m=20000.0)
    ref = meter.capture_reference(render_frame(scene, *arc_centreline(scene.length_m, 0.0), look=look, rng=rng)[0])
    assert ref.valid and ref.tip_found and _clean_ok(ref.status), ref.status
    assert ref.tip_dx_m == 0.0 and ref.tip_dy_m == 0.0
    for phi_deg, field_tesla in cases:
        image, truth, model = _elastica_frame(scene, phi_deg, field_tesla, rng, look=look)
        measured = meter.measure(image)
        assert measured.valid and measured.tip_found and _clean_ok(measured.status), measured.status
        assert abs(measured.tip_dx_m - model.tip_dx_m) <= 5e-5, (phi_deg, field_tesla)
        assert abs(measured.tip_dy_m - (model.centreline_m[-1, 1] + scene.length_m)) <= 5e-5, (phi_deg, field_tesla)
        np.testing.assert_allclose(measured.tip_px, truth.tip_px, atol=1.0)


def test_tip_of_the_single_specimen():
    """The paper's calibration test: the fully doped 10 mm rod, phi = 90 deg, up to +-10 mT."""
    _check_tips(load_scene("single"), [((90.0,), b * 1e-3) for b in (-10.0, -4.0, 4.0, 10.0)])


@pytest.mark.parametrize("background", [200.0, 40.0], ids=["light", "dark"])
def test_tip_of_the_tentacle(background):
    cases = [((90, 90, 90), 0.005), ((0, 135, 270), -0.008), ((45, 180, 315), 0.010)]
    _check_tips(SCENE, cases, Appearance(background_level=background))


def test_tip_outside_the_frame_is_nan_and_the_cores_stay_valid():
    edge = CameraConfig(origin_px=(1061.0, 123.0))  # the clamp near the right edge of the view
    meter = DeflectionMeter(CONFIG, px_per_m=20000.0)
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT, edge, rng=np.random.default_rng(2))[0]).tip_found
    image, truth = render_frame(SCENE, *arc_centreline(SCENE.length_m, 14.0), edge, rng=np.random.default_rng(3))
    assert truth.tip_px[0] > 1279 and not truth.rod_in_frame
    result = meter.measure(image)
    assert result.valid and np.all(np.isfinite(result.dx_m))
    assert not result.tip_found and np.isnan(result.tip_dx_m) and np.isnan(result.tip_dy_m)
    assert "tip outside the frame" in result.tip_status and "tip outside the frame" in result.status
    # a reference without its tip gives no tip deflections, and says why
    low = CameraConfig(origin_px=(639.5, 200.0))  # the straight rod's tip lies 16 px below the bottom edge
    ref = meter.capture_reference(render_frame(SCENE, *STRAIGHT, low, rng=np.random.default_rng(4))[0])
    assert ref.valid and not ref.tip_found
    lifted, truth = render_frame(SCENE, *arc_centreline(SCENE.length_m, 30.0), low, rng=np.random.default_rng(5))
    assert truth.rod_in_frame
    result = meter.measure(lifted)
    assert result.valid and not result.tip_found and np.isnan(result.tip_dx_m)
    assert "tip not in the reference" in result.tip_status


def test_a_moved_camera_is_refused():
    """The clamp is where the reference saw it: a frame from a moved camera is not measured."""
    meter = DeflectionMeter(CONFIG, px_per_m=20000.0)
    assert meter.capture_reference(render_frame(SCENE, *STRAIGHT, rng=np.random.default_rng(2))[0]).valid
    moved = CameraConfig(origin_px=(639.5, 200.0))
    result = meter.measure(
        render_frame(SCENE, *arc_centreline(SCENE.length_m, 5.0), moved, rng=np.random.default_rng(3))[0]
    )
    assert not result.valid and "camera or the clamp moved" in result.status


def test_invisible_rod_end_gives_nan_tip_with_the_reason():
    """A white rod on a background of its own grey: the cores are found, the end is not."""
    look = Appearance(background_level=235.0, rod_level=235.0)
    meter = DeflectionMeter(CONFIG, px_per_m=20000.0)
    rng = np.random.default_rng(6)
    ref = meter.capture_reference(render_frame(SCENE, *STRAIGHT, look=look, rng=rng)[0])
    assert ref.valid and not ref.tip_found and "differs from the background" in ref.tip_status
    result = meter.measure(render_frame(SCENE, *arc_centreline(SCENE.length_m, 10.0), look=look, rng=rng)[0])
    assert (
        result.valid
        and not result.tip_found
        and np.isnan(result.tip_dx_m)
        and result.status.startswith("ok [scale:")
        and "; tip" in result.status
    )
