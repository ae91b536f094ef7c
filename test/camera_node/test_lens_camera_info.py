"""`tentacle measure --calibrate ... --calibrate-out lens.yaml` writes the camera_info that camera_node reads."""

import cv2
import numpy as np
import pytest

from tentacle_core.scene import load_scene
from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, render_board, render_frame
from tentacle_core.vision.camera_info import read_camera_info
from tentacle_lab.measure import main as measure


@pytest.mark.slow  # six board views, calibrateCamera and a measurement: ~40 s on the loaded 2-core machine
def test_checkerboard_calibration_becomes_camera_info(tmp_path, capsys):
    camera = CameraConfig(distortion=(-0.2, 0.0))
    look = Appearance(background_level=200.0, colour=False, noise_sigma=1.0)
    rotations = [(0.35, 0, 0), (-0.35, 0, 0), (0, 0.35, 0), (0, -0.35, 0), (0.25, 0.25, 0.2), (0, 0, 0)]
    boards = []
    for i, r in enumerate(rotations):
        path = tmp_path / f"board_{i}.png"
        cv2.imwrite(str(path), render_board(camera, look, rotation_rad=r, rng=np.random.default_rng(i))[0])
        boards.append(str(path))
    scene = load_scene()
    for name, curvature in (("ref", 0.0), ("bent", 10.0)):
        s, xy = arc_centreline(scene.length_m, curvature)
        cv2.imwrite(
            str(tmp_path / f"{name}.png"), render_frame(scene, s, xy, camera, Appearance(), np.random.default_rng(9))[0]
        )
    out = tmp_path / "lens.yaml"
    measure(
        [
            "--reference",
            str(tmp_path / "ref.png"),
            str(tmp_path / "bent.png"),
            "--calibrate",
            *boards,
            "--board",
            "11x8",
            "--board-square-mm",
            "4",
            "--calibrate-out",
            str(out),
            "--json",
        ]
    )
    info = read_camera_info(out)
    focal = camera.px_per_m * camera.working_distance_m  # the renderer's pinhole: 4000 px
    assert (info.width_px, info.height_px) == (1280, 1024)
    assert info.k[0] == pytest.approx(focal, rel=0.02) and info.k[4] == pytest.approx(focal, rel=0.02)
    assert info.d[0] == pytest.approx(-0.2, abs=0.05) and info.distortion_model == "plumb_bob"
