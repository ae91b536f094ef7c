"""Issue 21: frames that look like real photographs (a background cable, tapering tips, highlights).

The renderer draws these from its own geometry (sim/render.py); the measurement does not know them.
"""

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
    render_frame,
)
from tentacle_core.vision.from_base import measure_from_base
from tentacle_core.vision.segmentation import DeflectionMeter, SegmentationConfig

SCENE = load_scene()
STRAIGHT = arc_centreline(SCENE.length_m, 0.0)
BENT = [(-30.0, 0.0), (12.0, -250.0), (36.0, 0.0)]
TOLERANCE_MM = 0.05


def _measure(look, kind="cores", seed=3, scale_from_rod_length=False):
    """Per bent frame: (valid, tip found, worst PoI error mm, tip error mm or NaN)."""
    rng = np.random.default_rng(seed)
    meter = DeflectionMeter(
        SegmentationConfig.from_scene(SCENE, rod_kind=kind),
        px_per_m=0.0 if scale_from_rod_length else 20000.0,
        scale_from_rod_length=scale_from_rod_length,
    )
    image, ref_truth = render_frame(SCENE, *STRAIGHT, CameraConfig(), look, rng)
    ref = meter.capture_reference(image)
    assert ref.valid, ref.status
    rows = []
    for k0, k1 in BENT:
        image, truth = render_frame(SCENE, *clothoid_centreline(SCENE.length_m, k0, k1), CameraConfig(), look, rng)
        r = meter.measure(image)
        d, d_tip = truth.poi_m - ref_truth.poi_m, truth.tip_m - ref_truth.tip_m
        poi = 1e3 * float(np.abs(np.r_[r.dx_m - d[:, 0], r.dy_m - d[:, 1]]).max()) if r.valid else math.nan
        tip = 1e3 * max(abs(r.tip_dx_m - d_tip[0]), abs(r.tip_dy_m - d_tip[1])) if r.tip_found else math.nan
        rows.append((r.valid, r.tip_found, poi, tip, r.status))
    return rows


#: a dark cable 6 px wide down one side of the view, 3 mm clear of the most bent rod's tip
CABLE = Appearance(background_cable_px=6.0, background_cable_clearance_m=0.030)


def test_a_background_cable_is_not_taken_for_the_rod():
    """Every frame valid, the points of interest and the tip within 0.05 mm."""
    for valid, found, poi, tip, status in _measure(CABLE):
        assert valid and found, status
        assert poi <= TOLERANCE_MM and tip <= TOLERANCE_MM, (poi, tip, status)


def test_a_cable_touching_the_tip_is_named():
    """The bent rod's tip runs into a cable 8 mm beside the hanging axis: the points stay valid, the
    tip is refused and the refusal says what touches it."""
    rows = _measure(Appearance(background_cable_px=6.0, background_cable_clearance_m=0.008))
    touched = [status for valid, found, _, _, status in rows if valid and not found]
    assert touched and all("something long touches the rod" in s for s in touched), touched
    assert all(valid for valid, *_ in rows)


def test_a_rounded_tip_is_found_within_the_tolerance():
    """A 1 mm rounded cap (a semicircle on the 2 mm rod): not taken for a square cut, whose
    half-width point lies 0.13 mm before the end."""
    rows = _measure(Appearance(tip_shape="round", tip_length_m=0.001))
    for valid, found, poi, tip, status in rows:
        assert valid and found, status
        assert poi <= TOLERANCE_MM and tip <= TOLERANCE_MM, (poi, tip)


@pytest.mark.parametrize(
    "look, kind",
    [
        (Appearance(tip_shape="taper", tip_length_m=0.003), "cores"),
        (Appearance(rod_style="uniform", rod_level=60.0, tip_shape="taper", tip_length_m=0.008), "uniform"),
    ],
    ids=["cored-3mm", "uniform-4-widths"],
)
def test_a_tapering_tip_is_found_within_the_tolerance(look, kind):
    """A tip whose width falls to zero over 3 mm (cored: clear of the last core) or 4 rod widths."""
    for valid, found, poi, tip, status in _measure(look, kind):
        assert valid and found, status
        assert poi <= TOLERANCE_MM and tip <= TOLERANCE_MM, (poi, tip)


def test_a_ribbon_tapering_after_its_neck_sets_the_scale_from_its_length():
    """A twisted ribbon (necks where it is seen edge-on) tapering over 3 mm, beside a cable and phantom
    walls, its scale from the rod's length in the reference: the tip there is its true end, so every
    later frame is within the tolerance (the end's width taken behind a neck put the tip 15 px past
    the end: 20.35 instead of 20 px/mm)."""
    look = replace(
        RIBBON_LOOK,
        tip_shape="taper",
        tip_length_m=0.003,
        background_cable_px=6.0,
        background_cable_clearance_m=0.030,
        phantom_walls=2,
    )
    for valid, found, poi, tip, status in _measure(look, "uniform", scale_from_rod_length=True):
        assert valid and found, status
        assert poi <= TOLERANCE_MM and tip <= TOLERANCE_MM, (poi, tip, status)


def test_from_a_base_point_without_a_reference():
    """The rod traced from the clamp's edge (given), its tip against the rendered truth, no reference."""
    look = Appearance(rod_style="uniform", rod_level=60.0, phantom_walls=2, tint_bgr=(0.6, 1.0, 0.8), vignetting=0.3)
    image, truth = render_frame(
        SCENE, *clothoid_centreline(SCENE.length_m, 12.0, -250.0), CameraConfig(), look, np.random.default_rng(5)
    )
    r = measure_from_base(image, truth.origin_px, 270.0, px_per_m=20000.0)
    assert r.valid and r.tip_found, r.status
    assert np.linalg.norm(r.tip_px - truth.tip_px) / 20.0 <= TOLERANCE_MM, (r.tip_px, truth.tip_px)
    assert r.arc_length_m == pytest.approx(SCENE.length_m, abs=5e-4)
    assert r.centreline_m[-1, 1] < 0  # the rod lies at y < 0 of the base frame


def test_from_a_base_point_refuses_a_point_on_nothing():
    image, truth = render_frame(SCENE, *STRAIGHT, CameraConfig(), Appearance(), np.random.default_rng(6))
    r = measure_from_base(image, (50.0, 900.0), 270.0)
    assert not r.valid and "no rod at the base point" in r.status and math.isnan(r.tip_px[0])
    with pytest.raises(ValueError, match="base_px"):
        measure_from_base(image, (float("nan"), 1.0))


def test_clamp_point_given_by_the_operator():
    """--clamp / clamp_px: the rod is the long thin thing whose end lies at the point; a point on
    nothing says so (a cored rod then falls back on its cores, without the traced rod and its tip)."""
    image, truth = render_frame(SCENE, *STRAIGHT, CameraConfig(), CABLE, np.random.default_rng(9))
    config = SegmentationConfig.from_scene(SCENE)
    meter = DeflectionMeter(config, px_per_m=20000.0, clamp_px=truth.origin_px)
    ref = meter.capture_reference(image)
    assert ref.valid, ref.status
    assert np.linalg.norm(meter.reference.clamp_px - np.array(truth.origin_px)) < 1.0
    far = DeflectionMeter(config, px_per_m=20000.0, clamp_px=(100.0, 900.0)).capture_reference(image)
    assert "no rod ends near the clamp point" in far.status and not far.tip_found
    with pytest.raises(ValueError, match="clamp_px"):
        DeflectionMeter(config, clamp_px=(float("nan"), 1.0))
