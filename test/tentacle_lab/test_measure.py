"""`tentacle measure` on image files: a lab's photographs of a rod unlike ours, and bad input."""

import json
from dataclasses import replace

import cv2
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
from tentacle_lab.measure import main

SCENE = load_scene()
#: like the issue's photographs: a dark twisted ribbon on an over-exposed white background, a white clamp block
RIBBON = replace(RIBBON_LOOK, specular_flecks=10, colour=False)


def _write(tmp_path, name, image):
    path = tmp_path / name
    assert cv2.imwrite(str(path), image)
    return str(path)


def test_json_per_frame_with_the_scale_from_the_rod_length(tmp_path, capsys):
    rng = np.random.default_rng(7)
    camera = CameraConfig(roll_deg=3.0)
    reference, ref_truth = render_frame(SCENE, *arc_centreline(SCENE.length_m, 0.0), camera, RIBBON, rng)
    bent, truth = render_frame(SCENE, *clothoid_centreline(SCENE.length_m, 25.0, -200.0), camera, RIBBON, rng)
    files = [_write(tmp_path, "ref.png", reference), _write(tmp_path, "bent.png", bent)]
    code = main(
        [
            "--reference",
            files[0],
            files[1],
            str(tmp_path / "missing.png"),
            "--rod",
            "uniform",
            "--rod-length-mm",
            "42",
            "--json",
        ]
    )
    assert code == 1  # one frame could not be read
    rows = json.loads(capsys.readouterr().out)
    assert [r["file"] for r in rows] == [files[1], str(tmp_path / "missing.png")]
    good, missing = rows
    assert good["valid"] and good["status"].startswith("ok [scale: rod length 42.0 mm")
    assert "rod length" in good["scale_source"] and "rod length" in missing["scale_source"]
    d = truth.poi_m - ref_truth.poi_m
    np.testing.assert_allclose(good["dx_m"], d[:, 0], atol=5e-5)
    np.testing.assert_allclose(good["dy_m"], d[:, 1], atol=5e-5)
    d_tip = truth.tip_m - ref_truth.tip_m
    assert good["tip_dx_m"] == pytest.approx(d_tip[0], abs=5e-5) and good["tip_dy_m"] == pytest.approx(
        d_tip[1], abs=5e-5
    )
    np.testing.assert_allclose(good["tip_px"], truth.tip_px, atol=1.0)
    assert len(good["centreline_px"]) == 64 and len(good["centreline_px"][0]) == 2
    assert not missing["valid"] and "cannot read" in missing["status"] and missing["dx_m"] == [None, None, None]


def test_refused_reference_names_the_cause(tmp_path, capsys):
    rng = np.random.default_rng(8)
    upside_down = CameraConfig(roll_deg=180.0, origin_px=(639.5, 900.0))
    reference, _ = render_frame(SCENE, *arc_centreline(SCENE.length_m, 0.0), upside_down, rng=rng)
    frame, _ = render_frame(SCENE, *arc_centreline(SCENE.length_m, 10.0), upside_down, rng=rng)
    files = [_write(tmp_path, "ref.png", reference), _write(tmp_path, "frame.png", frame)]
    assert main(["--reference", files[0], files[1], "--px-per-mm", "20", "--json"]) == 2
    assert "upside down? set hangs_towards: up" in capsys.readouterr().err
    assert main(["--reference", files[0], files[1], "--px-per-mm", "20", "--hangs-towards", "up"]) == 0
    out = capsys.readouterr().out
    assert "frame.png: valid" in out and "px_per_m 20.00 px/mm" in out


def test_bad_arguments_are_refused(tmp_path, capsys):
    assert main(["--reference", str(tmp_path / "none.png"), "x.png", "--px-per-mm", "-3"]) == 2
    assert "--px-per-mm must be a positive number" in capsys.readouterr().err
    assert main(["--reference", str(tmp_path / "none.png"), "x.png"]) == 2
    assert "cannot read the reference" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--reference", "a.png", "b.png", "--px-per-mm", "20", "--rod-length-mm", "42"])


def test_base_point_without_a_reference(tmp_path, capsys):
    """Issue 21: --base U V measures each frame on its own; the reference mode's keys where they mean the same."""
    scene = load_scene()
    look = Appearance(rod_style="uniform", rod_level=60.0)
    image, truth = render_frame(
        scene, *clothoid_centreline(scene.length_m, 20.0, 0.0), CameraConfig(), look, np.random.default_rng(4)
    )
    path = _write(tmp_path, "frame.png", image)
    u, v = truth.origin_px
    code = main(["--base", str(u), str(v), "--base-direction-deg", "270", "--px-per-mm", "20", path, "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert code == 0 and rows[0]["valid"] and rows[0]["tip_found"], rows
    assert np.linalg.norm(np.array(rows[0]["tip_px"]) - truth.tip_px) < 1.0
    assert {"status", "centreline_px", "px_per_m", "scale_source", "lateral_offset_m", "centreline_m"} <= set(rows[0])
    assert rows[0]["lateral_offset_m"][-1] == pytest.approx(truth.tip_m[0], abs=5e-5)
    assert main(["--base", "5", "5", path, "--reference", path]) == 2
