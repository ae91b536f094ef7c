"""Vision benchmark: deflection error against the rendered truth, and frames per second.

1. Error: core (PoI) and tip deflections against the truth; random designs of the dataset grid (15 deg) at random fields in [-10, 10] mT, shapes from
   the ``elastica`` model (synthetic clothoids if it is unavailable), rendered across scales (px/mm),
   noise levels and light/dark backgrounds; the scale comes from the calibration square.
   The single specimen's tip (the paper's calibration test, docs/contract.md) against elastica, light background.
2. Conditions (issue 13), 20 px/mm: rolled, upside-down and sideways cameras (refused unless
   configured), lens distortion (with and without a checkerboard or ChArUco calibration), a tilted camera, rods
   darker and lighter than their background, uniform rods, twisted ribbons with necks and specular
   flecks on an over-exposed (clipped) background with a white clamp block and the scale from the
   rod's length, an exposure change after the reference, a saturated rod, clutter near the rod, and a
   uniform rod measured as a cored one; and (issue 21) what real photographs show: a background
   cable, tips tapering over up to 4 rod widths or rounded, a specular stripe, a soft shadow, phantom
   walls with a coloured tint and strong vignetting. Each reports PoI and tip errors and counts the
   frames reported valid with an error above 0.5 mm (the target: none, anywhere).
3. Segmentation alone at 1280x720 on one core (``cv2.setNumThreads(1)``): cored, uniform and ribbon rods.
4. End to end across processes: ``sim_camera_node`` -> ``vision_node`` (config/fastdds.xml), the rate
   of /camera/image_raw and /vision/deflections seen by a third process.

Run: ``.venv/bin/python -m bench.vision [--quick | --full]``; writes bench/results/vision.json and
vision.png (``--quick``: vision_quick.*, ``--full``: vision_full.*). The default size (192 error-study
frames, 12 a condition, 150 timed frames a rod kind, 8 s end to end) takes about 1.5 min on a quiet
2-core machine (about 80 s of CPU); ``--full`` (528, 40, 300, 15 s) about three times that. The JSON's ``run`` says the
size, the confidence that size gives, the time of each stage and the machine's load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tentacle_core.scene import load_scene
from tentacle_core.sim.plant import smooth_centreline
from tentacle_core.sim.render import (
    RIBBON_LOOK,
    Appearance,
    CameraConfig,
    arc_centreline,
    clothoid_centreline,
    render_bitmap_board,
    render_board,
    render_frame,
)
from tentacle_core.vision.calibration import LensCalibration, calibrate_charuco, calibrate_checkerboard
from tentacle_core.vision.segmentation import DeflectionMeter, SegmentationConfig

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]


def _camera(px_per_mm: float) -> CameraConfig:
    """A view 64 mm wide and tall enough for the hanging rod, at ``px_per_mm``."""
    ppm = px_per_mm * 1e3
    height = int(math.ceil(0.052 * ppm / 8.0) * 8)
    return CameraConfig(width_px=int(0.064 * ppm), height_px=height, px_per_m=ppm, origin_px=(0.032 * ppm, 0.005 * ppm))


def _shapes(scene, n: int, rng: np.random.Generator):
    """(s, xy, source) of n random equilibria."""
    try:
        from tentacle_core.physics import get_model

        model = get_model("elastica")
    except Exception:
        model = None
    out = []
    while len(out) < n:
        if model is not None:
            phi = np.radians(rng.integers(0, 24, scene.n_segments) * 15.0)
            result = model.solve(scene, phi, rng.uniform(-0.010, 0.010))
            if not result.valid:
                continue
            s, xy = smooth_centreline(result.s_m, result.centreline_m)
            out.append((s, xy, "elastica"))
        else:
            s, xy = clothoid_centreline(scene.length_m, rng.uniform(-40, 40), rng.uniform(-400, 400))
            out.append((s, xy, "clothoid"))
    return out


def accuracy(n_frames: int, rng: np.random.Generator) -> dict:
    """Deflection error over n_frames frames across scales, noise levels and backgrounds."""
    scene = load_scene()
    config = SegmentationConfig.from_scene(scene)
    grid = [(ppmm, noise, bg) for ppmm in (10.0, 15.0, 20.0, 25.0) for noise in (1.0, 2.0, 4.0) for bg in (200.0, 40.0)]
    per_cell = max(1, n_frames // len(grid))
    shapes = _shapes(scene, per_cell * len(grid), rng)
    cells, k = [], 0
    for ppmm, noise, bg in grid:
        cam, look = _camera(ppmm), Appearance(background_level=bg, noise_sigma=noise, distractors=True)
        meter = DeflectionMeter(config)
        ref_img, ref_truth = render_frame(scene, *arc_centreline(scene.length_m, 0.0), cam, look, rng)
        ref = meter.capture_reference(ref_img)
        errors, tip_errors, invalid, out_of_frame, false_valid, tip_missed = [], [], 0, 0, 0, 0
        over = 0
        for s, xy, _ in shapes[k : k + per_cell]:
            image, truth = render_frame(scene, s, xy, cam, look, rng)
            result = meter.measure(image)
            if result.valid:  # every valid frame, in view or not, counts against the 0.5 mm bound
                d = truth.poi_m - ref_truth.poi_m
                worst = np.abs(np.r_[result.dx_m - d[:, 0], result.dy_m - d[:, 1]]).max()
                if result.tip_found:
                    d_tip = truth.tip_m - ref_truth.tip_m
                    worst = max(worst, abs(result.tip_dx_m - d_tip[0]), abs(result.tip_dy_m - d_tip[1]))
                over += int(worst > 0.0005)
            if not truth.rod_in_frame:
                out_of_frame += 1
                cores_in = np.all((truth.poi_px >= 0) & (truth.poi_px < [cam.width_px, cam.height_px]))
                false_valid += int(result.valid and not cores_in)  # a core outside yet "valid"
                continue
            if not result.valid:
                invalid += 1
                continue
            d = truth.poi_m - ref_truth.poi_m
            errors.append(np.r_[result.dx_m - d[:, 0], result.dy_m - d[:, 1]])
            if result.tip_found:
                d_tip = truth.tip_m - ref_truth.tip_m
                tip_errors.append([result.tip_dx_m - d_tip[0], result.tip_dy_m - d_tip[1]])
            else:
                tip_missed += 1
        k += per_cell
        t = np.abs(np.array(tip_errors)) * 1e3 if tip_errors else np.zeros((0, 2))
        e = np.abs(np.array(errors)) * 1e3 if errors else np.zeros((0, 6))
        cells.append(
            {
                "px_per_mm": ppmm,
                "noise_sigma": noise,
                "background": bg,
                "reference_ok": bool(ref.valid),
                "scale_error_rel": (meter.reference.camera.px_per_m / cam.px_per_m - 1.0)
                if meter.has_reference
                else None,
                "frames": per_cell,
                "measured": len(errors),
                "invalid_in_frame": invalid,
                "out_of_frame": out_of_frame,
                "valid_with_a_core_outside": false_valid,
                "valid_with_error_over_0_5_mm": over,
                "rms_error_mm": float(np.sqrt(np.mean(e**2))) if e.size else None,
                "p95_error_mm": float(np.percentile(e, 95)) if e.size else None,
                "max_error_mm": float(e.max()) if e.size else None,
                "tip_measured": len(tip_errors),
                "tip_missed_in_frame": tip_missed,
                "tip_rms_error_mm": float(np.sqrt(np.mean(t**2))) if t.size else None,
                "tip_max_error_mm": float(t.max()) if t.size else None,
            }
        )
        print(
            f"  {ppmm:4.0f} px/mm noise {noise:.0f} bg {bg:3.0f}: rms {cells[-1]['rms_error_mm']} mm, "
            f"tip rms {cells[-1]['tip_rms_error_mm']} mm, invalid {invalid}, tip missed {tip_missed}, "
            f"out of frame {out_of_frame}",
            flush=True,
        )
    return {"shapes": shapes[0][2], "frames": per_cell * len(grid), "cells": cells}


def single_specimen_tip(fields_tesla: np.ndarray, rng: np.random.Generator) -> dict:
    """Tip error on the paper's calibration specimen (docs/contract.md), elastica shapes, light background.

    The fully doped rod is dark: it is measured on a light background only (on a dark one it has no
    contrast). The error is measured - elastica's tip deflection, in both axes.
    """
    from tentacle_core.physics import get_model

    scene = load_scene("single")
    config = SegmentationConfig.from_scene(scene)
    model = get_model("elastica")
    shapes = []
    for b in fields_tesla:
        r = model.solve(scene, np.radians([90.0]), float(b))
        if r.valid:
            shapes.append((float(b), r, smooth_centreline(r.s_m, r.centreline_m)))
    cells = []
    for ppmm in (20.0, 25.0):
        for noise in (1.0, 2.0, 4.0):
            cam, look = _camera(ppmm), Appearance(background_level=200.0, noise_sigma=noise, distractors=True)
            meter = DeflectionMeter(config)
            ref = meter.capture_reference(render_frame(scene, *arc_centreline(scene.length_m, 0.0), cam, look, rng)[0])
            errors, missed = [], 0
            for _, r, (s, xy) in shapes:
                result = meter.measure(render_frame(scene, s, xy, cam, look, rng)[0])
                if not (result.valid and result.tip_found):
                    missed += 1
                    continue
                errors.append(
                    [result.tip_dx_m - r.tip_dx_m, result.tip_dy_m - (r.centreline_m[-1, 1] + scene.length_m)]
                )
            e = np.abs(np.array(errors)) * 1e3 if errors else np.zeros((0, 2))
            cells.append(
                {
                    "px_per_mm": ppmm,
                    "noise_sigma": noise,
                    "reference_ok": bool(ref.valid and ref.tip_found),
                    "reference_status": ref.status,
                    "frames": len(shapes),
                    "tip_measured": len(errors),
                    "tip_missed": missed,
                    "tip_rms_error_mm": float(np.sqrt(np.mean(e**2))) if e.size else None,
                    "tip_max_error_mm": float(e.max()) if e.size else None,
                }
            )
            print(
                f"  single {ppmm:4.0f} px/mm noise {noise:.0f}: tip rms {cells[-1]['tip_rms_error_mm']} mm, "
                f"max {cells[-1]['tip_max_error_mm']} mm, missed {missed}",
                flush=True,
            )
    return {"fields_mT": [1e3 * b for b, _, _ in shapes], "cells": cells}


def _lens(camera: CameraConfig, board: str = "checkerboard") -> LensCalibration:
    """A board calibration of ``camera``: six tilted views and one in the tentacle's plane."""
    look = Appearance(background_level=200.0, colour=False, noise_sigma=1.0)
    rotations = [
        (0.35, 0, 0),
        (-0.35, 0, 0),
        (0, 0.35, 0),
        (0, -0.35, 0),
        (0.25, 0.25, 0.2),
        (-0.2, 0.3, -0.1),
        (0, 0, 0),
    ]
    if board == "charuco":  # larger than the view at some poses: a ChArUco board need not be whole
        charuco = cv2.aruco.CharucoBoard(
            (14, 10), 0.004, 0.003, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_100)
        )
        bitmap = charuco.generateImage((14 * 48, 10 * 48), marginSize=0, borderBits=1)
        views = [
            render_bitmap_board(bitmap, (0.056, 0.040), camera, look, (0.0, -0.021), r, np.random.default_rng(i))
            for i, r in enumerate(rotations)
        ]
        return calibrate_charuco(views, (14, 10), 0.004, 0.003, "DICT_4X4_100", plane_view=-1)
    views = [
        render_board(camera, look, rotation_rad=r, rng=np.random.default_rng(i))[0] for i, r in enumerate(rotations)
    ]
    return calibrate_checkerboard(views, (11, 8), 0.004, plane_view=-1)


def _conditions() -> list[dict]:
    """Every condition of the study: camera, look, what the meter is told, and what should happen."""
    upright = CameraConfig()
    return [
        {"name": "cored, upright", "camera": upright, "look": Appearance(distractors=True)},
        {"name": "cored, roll 3 deg", "camera": CameraConfig(roll_deg=3.0), "look": Appearance()},
        {"name": "cored, roll -5 deg", "camera": CameraConfig(roll_deg=-5.0), "look": Appearance()},
        {
            "name": "cored, upside-down camera",
            "camera": CameraConfig(roll_deg=180.0, origin_px=(639.5, 900.0)),
            "look": Appearance(),
            "expect": "refused",
        },
        {
            "name": "cored, upside-down, configured",
            "camera": CameraConfig(roll_deg=180.0, origin_px=(639.5, 900.0)),
            "look": Appearance(),
            "hangs_towards": "up",
        },
        {
            "name": "cored, rotated 90 deg",
            "camera": CameraConfig(roll_deg=90.0, origin_px=(1200.0, 512.0)),
            "look": Appearance(),
            "expect": "refused",
        },
        {
            "name": "cored, rotated 90 deg, configured",
            "camera": CameraConfig(roll_deg=90.0, origin_px=(1200.0, 512.0)),
            "look": Appearance(),
            "hangs_towards": "left",
        },
        {
            "name": "cored, lens distortion, no calibration",
            "camera": CameraConfig(distortion=(-0.5, 0.0)),
            "look": Appearance(),
            "target": False,
        },
        {
            "name": "cored, lens distortion, checkerboard",
            "camera": CameraConfig(distortion=(-0.5, 0.0)),
            "look": Appearance(),
            "lens": True,
        },
        {
            "name": "cored, lens distortion, ChArUco",
            "camera": CameraConfig(distortion=(-0.5, 0.0)),
            "look": Appearance(),
            "lens": "charuco",
        },
        {
            "name": "cored, tilted 10 deg, checkerboard",
            "camera": CameraConfig(tilt_deg=10.0),
            "look": Appearance(),
            "lens": True,
            "target": False,
        },
        {"name": "cored, rod darker than background", "camera": upright, "look": Appearance(rod_level=175.0)},
        {"name": "cored, dark background", "camera": upright, "look": Appearance(background_level=40.0)},
        {
            "name": "cored, clutter 1.5 mm from the rod",
            "camera": upright,
            "look": Appearance(distractors=True, clutter=12, distractor_clearance_m=0.0015),
        },
        {
            "name": "uniform dark rod",
            "camera": upright,
            "look": Appearance(rod_style="uniform", rod_level=95.0, background_level=230.0),
            "rod_kind": "uniform",
        },
        {
            "name": "uniform light rod on grey",
            "camera": upright,
            "look": Appearance(rod_style="uniform", rod_level=235.0, background_level=110.0),
            "rod_kind": "uniform",
        },
        {
            "name": "uniform rod measured as cored",
            "camera": upright,
            "look": Appearance(rod_style="uniform", rod_level=95.0, background_level=230.0),
            "expect": "refused",
        },
        {
            "name": "ribbon, clipped background, white clamp, scale from rod length",
            "camera": upright,
            "look": RIBBON_LOOK,
            "rod_kind": "uniform",
            "scale": "rod_length",
        },
        {
            "name": "ribbon, exposure change after the reference",
            "camera": upright,
            "look": replace(RIBBON_LOOK, exposure_gain=0.85),
            "reference_look": RIBBON_LOOK,
            "rod_kind": "uniform",
            "scale": "rod_length",
        },
        {
            "name": "ribbon, roll 4 deg, lens distortion, checkerboard",
            "camera": CameraConfig(roll_deg=4.0, distortion=(-0.4, 0.0)),
            "look": RIBBON_LOOK,
            "rod_kind": "uniform",
            "lens": True,
        },
        # issue 21: what real photographs show
        {
            "name": "cored, background cable 6 px wide beside the rod",
            "camera": upright,
            "look": Appearance(background_cable_px=6.0),
            "real_look": True,
        },
        {
            "name": "cored, tip tapering over 3 mm",
            "camera": upright,
            "look": Appearance(tip_shape="taper", tip_length_m=0.003),
            "real_look": True,
        },
        {
            "name": "cored, rounded tip",
            "camera": upright,
            "look": Appearance(tip_shape="round", tip_length_m=0.001),
            "real_look": True,
        },
        {
            "name": "uniform dark rod, tip tapering over 4 widths (8 mm)",
            "camera": upright,
            "look": Appearance(rod_style="uniform", rod_level=60.0, tip_shape="taper", tip_length_m=0.008),
            "rod_kind": "uniform",
            "real_look": True,
        },
        {
            "name": "uniform dark rod, specular stripe along it",
            "camera": upright,
            "look": Appearance(rod_style="uniform", rod_level=60.0, highlight_level=255.0),
            "rod_kind": "uniform",
            "real_look": True,
        },
        {
            "name": "uniform dark rod, soft shadow beside it",
            "camera": upright,
            "look": Appearance(rod_style="uniform", rod_level=60.0, shadow_offset_m=(0.0004, 0.0)),
            "rod_kind": "uniform",
            "real_look": True,
        },
        {
            "name": "cored, phantom walls, green tint, strong vignetting",
            "camera": upright,
            "look": Appearance(phantom_walls=3, tint_bgr=(0.6, 1.0, 0.8), vignetting=0.3),
            "real_look": True,
        },
        {
            "name": "ribbon, tapering end, cable, walls",
            "camera": upright,
            "look": replace(
                RIBBON_LOOK, tip_shape="taper", tip_length_m=0.003, background_cable_px=6.0, phantom_walls=2
            ),
            "rod_kind": "uniform",
            "scale": "rod_length",
            "real_look": True,
        },
        {
            "name": "ribbon, saturated rod",
            "camera": upright,
            "look": replace(RIBBON_LOOK, exposure_gain=3.0),
            "reference_look": RIBBON_LOOK,
            "rod_kind": "uniform",
            "scale": "rod_length",
            "expect": "refused",
        },
    ]


def conditions(per_condition: int, rng: np.random.Generator) -> dict:
    """PoI and tip errors per condition at 20 px/mm; frames valid with an error above 0.5 mm counted."""
    scene = load_scene()
    shapes = _shapes(scene, per_condition, rng)
    rows = []
    for cond in _conditions():
        camera, look = cond["camera"], cond["look"]
        config = SegmentationConfig.from_scene(
            scene, rod_kind=cond.get("rod_kind", "cores"), hangs_towards=cond.get("hangs_towards", "down")
        )
        lens = (
            _lens(camera, "charuco" if cond.get("lens") == "charuco" else "checkerboard") if cond.get("lens") else None
        )
        by_length = cond.get("scale") == "rod_length"
        meter = DeflectionMeter(
            config, px_per_m=0.0 if (lens or by_length) else camera.px_per_m, lens=lens, scale_from_rod_length=by_length
        )
        ref_img, ref_truth = render_frame(
            scene, *arc_centreline(scene.length_m, 0.0), camera, cond.get("reference_look", look), rng
        )
        ref = meter.capture_reference(ref_img)
        errors, tip_errors, valid, invalid, out_of_frame, over = [], [], 0, 0, 0, 0
        statuses: dict[str, int] = {}
        for s, xy, _ in shapes:
            image, truth = render_frame(scene, s, xy, camera, look, rng)
            result = meter.measure(image)
            if not truth.rod_in_frame:
                out_of_frame += 1
            if not result.valid:
                invalid += 1
                key = result.status.split(":")[0][:70]
                statuses[key] = statuses.get(key, 0) + 1
                continue
            valid += 1
            d = truth.poi_m - ref_truth.poi_m
            e = np.abs(np.r_[result.dx_m - d[:, 0], result.dy_m - d[:, 1]]) * 1e3
            worst = float(e.max())
            if truth.rod_in_frame:
                errors.append(e)
            if result.tip_found:
                d_tip = truth.tip_m - ref_truth.tip_m
                t = np.abs([result.tip_dx_m - d_tip[0], result.tip_dy_m - d_tip[1]]) * 1e3
                tip_errors.append(t)
                worst = max(worst, float(np.max(t)))
            over += int(worst > 0.5)
        e = np.array(errors) if errors else np.zeros((0, 6))
        t = np.array(tip_errors) if tip_errors else np.zeros((0, 2))
        row = {
            "name": cond["name"],
            "expect": cond.get("expect", "measured"),
            "in_target": cond.get("target", True),
            "real_look": bool(cond.get("real_look", False)),
            "reference_ok": bool(ref.valid),
            "reference_status": ref.status,
            "frames": len(shapes),
            "valid": valid,
            "invalid": invalid,
            "rod_out_of_frame": out_of_frame,
            "invalid_reasons": statuses,
            "valid_with_error_over_0_5_mm": over,
            "rms_error_mm": float(np.sqrt(np.mean(e**2))) if e.size else None,
            "max_error_mm": float(e.max()) if e.size else None,
            "tip_measured": len(tip_errors),
            "tip_rms_error_mm": float(np.sqrt(np.mean(t**2))) if t.size else None,
            "tip_max_error_mm": float(t.max()) if t.size else None,
            "lens_rms_px": lens.rms_px if lens else None,
        }
        rows.append(row)
        print(
            f"  {cond['name']:<62} ref {'ok' if ref.valid else 'refused'}: valid {valid}/{len(shapes)}, "
            f"rms {row['rms_error_mm']}, tip rms {row['tip_rms_error_mm']}, > 0.5 mm {over}"
            + ("" if ref.valid else f" ({ref.status[:90]})"),
            flush=True,
        )
    return {"px_per_mm": 20.0, "frames_per_condition": per_condition, "shapes": shapes[0][2], "conditions": rows}


def segmentation_fps(n: int, rng: np.random.Generator) -> dict:
    """Frames per second of DeflectionMeter.measure alone at 1280x720 bgr8, one thread, per rod kind."""
    scene = load_scene()
    cv2.setNumThreads(1)
    cam = CameraConfig(width_px=1280, height_px=720, px_per_m=15000.0, origin_px=(640.0, 50.0))
    kinds = {
        "cored": ("cores", Appearance()),
        "uniform": ("uniform", Appearance(rod_style="uniform", rod_level=95.0, background_level=230.0)),
        "ribbon": ("uniform", RIBBON_LOOK),
    }
    out = {
        "resolution": "1280x720 bgr8",
        "threads": 1,
        "frames": n,
        "includes": "points of interest, centreline and tip",
    }
    try:
        for name, (kind, look) in kinds.items():
            meter = DeflectionMeter(SegmentationConfig.from_scene(scene, rod_kind=kind), px_per_m=cam.px_per_m)
            ref = meter.capture_reference(render_frame(scene, *arc_centreline(scene.length_m, 0.0), cam, look, rng)[0])
            assert ref.valid, ref.status
            frames = [
                render_frame(scene, *clothoid_centreline(scene.length_m, k, 0.0), cam, look, rng)[0]
                for k in np.linspace(-30, 30, 10)
            ]
            times, cpu, tips = [], [], 0
            for i in range(n):
                t0, c0 = time.perf_counter(), time.process_time()
                result = meter.measure(frames[i % len(frames)])
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                assert result.valid, result.status
                tips += int(result.tip_found)
            t, c = np.array(times), np.array(cpu)
            # wall-clock time counts the other jobs on a shared machine; CPU time is this process's own
            out[name] = {
                "median_ms": 1e3 * float(np.median(t)),
                "p95_ms": 1e3 * float(np.percentile(t, 95)),
                "fps_median": 1.0 / float(np.median(t)),
                "cpu_ms_mean": 1e3 * float(np.mean(c)),
                "fps_cpu": 1.0 / max(float(np.mean(c)), 1e-9),
                "tip_found_fraction": tips / n,
            }
    finally:
        cv2.setNumThreads(-1)
    out["fps_median"] = out["cored"]["fps_median"]
    return out


def end_to_end(duration_s: float) -> dict:
    """sim_camera_node -> vision_node across processes, counted by this process."""
    from tentacle_ros.dds import configure_environment

    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    configure_environment(env)
    os.environ.update(
        {
            k: env[k]
            for k in ("ROS_DOMAIN_ID", "FASTDDS_DEFAULT_PROFILES_FILE", "ROS_AUTOMATIC_DISCOVERY_RANGE")
            if k in env
        }
    )
    bin_dir = Path(sys.executable).parent
    sim = [
        str(bin_dir / "sim_camera_node"),
        "--ros-args",
        "--params-file",
        str(ROOT / "config/sim_camera.yaml"),
        "-p",
        "width_px:=1280",
        "-p",
        "height_px:=720",
        "-p",
        "px_per_m:=15000.0",
        "-p",
        "origin_v_px:=50.0",
        "-p",
        "origin_u_px:=640.0",
        "-p",
        "rate_hz:=30.0",
        "-p",
        "phi_deg:=[90.0,90.0,90.0]",
        "-p",
        "initial_field_tesla:=0.0",
    ]  # field off: the first frame is a valid (straight) reference
    vis = [
        str(bin_dir / "vision_node"),
        "--ros-args",
        "--params-file",
        str(ROOT / "config/vision.yaml"),
        "-p",
        "auto_reference:=true",
        "-p",
        "publish_debug:=false",
    ]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for cmd in (sim, vis)]
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from tentacle_msgs.msg import SegmentDeflections

    rclpy.init()
    node = rclpy.create_node("bench_vision_probe")
    images, results = [], []
    node.create_subscription(
        Image, "/camera/image_raw", lambda m: images.append(time.perf_counter()), qos_profile_sensor_data
    )
    node.create_subscription(
        SegmentDeflections, "/vision/deflections", lambda m: results.append((time.perf_counter(), m.valid)), 10
    )
    try:
        warm = time.perf_counter() + 20.0
        while not results and time.perf_counter() < warm:
            rclpy.spin_once(node, timeout_sec=0.05)
        images.clear(), results.clear()
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < duration_s:
            rclpy.spin_once(node, timeout_sec=0.02)
        elapsed = time.perf_counter() - t0
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    return {
        "resolution": "1280x720 bgr8",
        "camera_rate_setting_hz": 30.0,
        "duration_s": elapsed,
        "camera_fps_received": len(images) / elapsed,
        "deflections_fps": len(results) / elapsed,
        "valid_fraction": (sum(v for _, v in results) / len(results)) if results else 0.0,
    }


def chart(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(17, 5), gridspec_kw={"width_ratios": [1.0, 0.8, 1.4]})
    cells = report["accuracy"]["cells"]
    for noise in sorted({c["noise_sigma"] for c in cells}):
        for bg, style in ((200.0, "-o"), (40.0, "--s")):
            pts = [
                (c["px_per_mm"], c["rms_error_mm"])
                for c in cells
                if c["noise_sigma"] == noise and c["background"] == bg and c["rms_error_mm"] is not None
            ]
            if pts:
                axes[0].plot(*zip(*pts), style, label=f"noise {noise:.0f}, {'light' if bg > 128 else 'dark'}")
    for bg, style in ((200.0, "-^"), (40.0, "--v")):
        pts = [
            (c["px_per_mm"], c["tip_rms_error_mm"])
            for c in cells
            if c["noise_sigma"] == 2.0 and c["background"] == bg and c["tip_rms_error_mm"] is not None
        ]
        if pts:
            axes[0].plot(*zip(*pts), style, color="grey", label=f"tip, noise 2, {'light' if bg > 128 else 'dark'}")
    single = [
        (c["px_per_mm"], c["tip_rms_error_mm"])
        for c in report.get("single_specimen_tip", {}).get("cells", [])
        if c["noise_sigma"] == 2.0 and c["tip_rms_error_mm"] is not None
    ]
    if single:
        axes[0].plot(*zip(*single), "k*", label="tip, single specimen, noise 2")
    axes[0].axhline(0.05, color="k", lw=0.8, ls=":", label="target 0.05 mm (>= 20 px/mm)")
    axes[0].set(
        xlabel="scale, px/mm", ylabel="RMS deflection error, mm", title=f"error ({report['accuracy']['shapes']} shapes)"
    )
    axes[0].legend(fontsize=7)
    fps = report["segmentation_fps"]
    bars = {f"{kind}, wall": fps[kind]["fps_median"] for kind in ("cored", "uniform", "ribbon") if kind in fps}
    bars.update(
        {
            f"{kind}, CPU time": fps[kind]["fps_cpu"]
            for kind in ("cored", "uniform", "ribbon")
            if "fps_cpu" in fps.get(kind, {})
        }
    )
    if report.get("end_to_end"):
        bars["camera across processes"] = report["end_to_end"]["camera_fps_received"]
        bars["deflections end to end"] = report["end_to_end"]["deflections_fps"]
    axes[1].bar(list(bars), list(bars.values()), color="tab:blue")
    axes[1].axhline(60, color="k", lw=0.8, ls=":", label="target: 60 fps cored")
    axes[1].axhline(30, color="grey", lw=0.8, ls="--", label="target: 30 fps uniform")
    axes[1].set(ylabel="frames per second", title="1280x720 bgr8 (shared 2-core machine)")
    axes[1].tick_params(axis="x", labelsize=7, labelrotation=60)
    axes[1].legend(fontsize=7)
    rows = report.get("conditions", {}).get("conditions", [])
    if rows:
        y = np.arange(len(rows))
        poi = [r["rms_error_mm"] or 0.0 for r in rows]
        tip = [r["tip_rms_error_mm"] or 0.0 for r in rows]
        axes[2].barh(y - 0.2, poi, 0.4, label="PoI RMS")
        axes[2].barh(y + 0.2, tip, 0.4, label="tip RMS")
        for i, r in enumerate(rows):
            note = f"valid {r['valid']}/{r['frames']}, >0.5 mm: {r['valid_with_error_over_0_5_mm']}"
            if r["expect"] == "refused":
                note = f"expected refused: valid {r['valid']}/{r['frames']}"
            axes[2].text(0.002, i, "  " + note, va="center", fontsize=6)
        axes[2].set_yticks(y, [r["name"] for r in rows], fontsize=6)
        axes[2].set_xscale("symlog", linthresh=0.01)
        axes[2].axvline(0.05, color="k", lw=0.8, ls=":", label="target 0.05 mm")
        axes[2].invert_yaxis()
        axes[2].set(xlabel="RMS error, mm (20 px/mm)", title="conditions")
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


#: (error-study frames, single-specimen field step T, frames per condition, fps frames, end-to-end s)
SIZES = {
    "quick": (48, 0.008, 6, 30, 4.0),
    "default": (192, 0.004, 12, 150, 8.0),
    "full": (528, 0.002, 40, 300, 15.0),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a small version for smoke tests (< 1 min)")
    size.add_argument("--full", action="store_true", help="the long version (~4x the default's frames)")
    parser.add_argument("--frames", type=int, default=0, help="frames of the error study (default 192)")
    parser.add_argument("--no-end-to-end", action="store_true", help="skip the cross-process part")
    args = parser.parse_args(argv)
    name = "quick" if args.quick else "full" if args.full else "default"
    n_default, field_step, per, n_fps, e2e_s = SIZES[name]
    rng = np.random.default_rng(2024)
    n = args.frames or n_default
    started = time.perf_counter()
    elapsed: dict[str, float] = {}

    def stage(key: str, t0: float) -> None:
        elapsed[key] = time.perf_counter() - t0

    print(f"accuracy over {n} frames", flush=True)
    t0 = time.perf_counter()
    report: dict[str, Any] = {"accuracy": accuracy(n, rng)}
    stage("accuracy", t0)
    t0 = time.perf_counter()
    fields = np.array([-0.010, -0.004, 0.004, 0.010]) if args.quick else np.arange(-0.010, 0.0101, field_step)
    report["single_specimen_tip"] = single_specimen_tip(fields, rng)
    stage("single_specimen_tip", t0)
    print(f"conditions, {per} frames each", flush=True)
    t0 = time.perf_counter()
    report["conditions"] = conditions(per, rng)
    stage("conditions", t0)
    t0 = time.perf_counter()
    report["segmentation_fps"] = segmentation_fps(n_fps, rng)
    stage("segmentation_fps", t0)
    fps = report["segmentation_fps"]
    print(
        "segmentation (1 thread): "
        + ", ".join(
            f"{k} {fps[k]['fps_median']:.1f} fps wall, {fps[k]['fps_cpu']:.1f} by CPU time"
            for k in ("cored", "uniform", "ribbon")
        ),
        flush=True,
    )
    if not args.no_end_to_end:
        t0 = time.perf_counter()
        report["end_to_end"] = end_to_end(e2e_s)
        stage("end_to_end", t0)
        print(f"end to end: {report['end_to_end']}", flush=True)
    report["run"] = {
        "size": name,
        "error_study_frames": n,
        "single_specimen_fields_mT": len(fields),
        "frames_per_condition": per,
        "fps_frames_per_rod_kind": n_fps,
        "end_to_end_s": None if args.no_end_to_end else e2e_s,
        "confidence": (
            f"an RMS over N frames has a relative standard error of about 1/sqrt(2N): {1 / math.sqrt(2 * per):.0%} "
            f"per condition ({per} frames), {1 / math.sqrt(2 * max(n // 24, 1)):.0%} per error-study cell; "
            "counts of frames over 0.5 mm bound the rate only to ~1/N (--full: 40 frames a condition)"
        ),
        "elapsed_s": elapsed,
        "total_s": time.perf_counter() - started,
        "load_average_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
    }
    cells = [
        c
        for c in report["accuracy"]["cells"]
        if c["px_per_mm"] >= 20 and c["noise_sigma"] <= 2 and c["rms_error_mm"] is not None
    ]
    tip_cells = [c for c in cells if c["tip_rms_error_mm"] is not None]
    single = [
        c for c in report["single_specimen_tip"]["cells"] if c["noise_sigma"] <= 2 and c["tip_rms_error_mm"] is not None
    ]
    report["summary"] = {
        "rms_error_mm_at_ge_20_px_per_mm_default_noise": max(c["rms_error_mm"] for c in cells) if cells else None,
        "tip_rms_error_mm_at_ge_20_px_per_mm_default_noise": max(c["tip_rms_error_mm"] for c in tip_cells)
        if tip_cells
        else None,
        "tip_max_error_mm_at_ge_20_px_per_mm_default_noise": max(c["tip_max_error_mm"] for c in tip_cells)
        if tip_cells
        else None,
        "single_tip_rms_error_mm_at_ge_20_px_per_mm_default_noise": max(c["tip_rms_error_mm"] for c in single)
        if single
        else None,
        "single_tip_max_error_mm_at_ge_20_px_per_mm_default_noise": max(c["tip_max_error_mm"] for c in single)
        if single
        else None,
        "tip_missed_in_frame": sum(c["tip_missed_in_frame"] for c in report["accuracy"]["cells"]),
        "conditions_worst_rms_error_mm_in_target": max(
            (
                c["rms_error_mm"]
                for c in report["conditions"]["conditions"]
                if c["in_target"] and c["expect"] == "measured" and c["rms_error_mm"] is not None
            ),
            default=None,
        ),
        "conditions_worst_tip_rms_error_mm_in_target": max(
            (
                c["tip_rms_error_mm"]
                for c in report["conditions"]["conditions"]
                if c["in_target"] and c["expect"] == "measured" and c["tip_rms_error_mm"] is not None
            ),
            default=None,
        ),
        "real_looks_worst_rms_error_mm": max(
            (
                c["rms_error_mm"]
                for c in report["conditions"]["conditions"]
                if c["real_look"] and c["rms_error_mm"] is not None
            ),
            default=None,
        ),
        "real_looks_worst_tip_rms_error_mm": max(
            (
                c["tip_rms_error_mm"]
                for c in report["conditions"]["conditions"]
                if c["real_look"] and c["tip_rms_error_mm"] is not None
            ),
            default=None,
        ),
        "real_looks_frames_refused": sum(c["invalid"] for c in report["conditions"]["conditions"] if c["real_look"]),
        "real_looks_tips_missed": sum(
            c["valid"] - c["tip_measured"] for c in report["conditions"]["conditions"] if c["real_look"]
        ),
        "valid_with_error_over_0_5_mm_all_conditions": sum(
            c["valid_with_error_over_0_5_mm"] for c in report["conditions"]["conditions"]
        ),
        "valid_with_error_over_0_5_mm_accuracy_grid": sum(
            c["valid_with_error_over_0_5_mm"] for c in report["accuracy"]["cells"]
        ),
        "valid_in_conditions_expected_refused": sum(
            c["valid"] for c in report["conditions"]["conditions"] if c["expect"] == "refused"
        ),
        "segmentation_fps_cored": fps["cored"]["fps_median"],
        "segmentation_fps_uniform": fps["uniform"]["fps_median"],
        "segmentation_fps_ribbon": fps["ribbon"]["fps_median"],
        "segmentation_fps_cpu_cored": fps["cored"]["fps_cpu"],
        "segmentation_fps_cpu_uniform": fps["uniform"]["fps_cpu"],
        "segmentation_fps_cpu_ribbon": fps["ribbon"]["fps_cpu"],
        "invalid_in_frame": sum(c["invalid_in_frame"] for c in report["accuracy"]["cells"]),
        "note": "timings on a shared 2-core machine with other work running: noisy",
        "quick": bool(args.quick),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = {"quick": "vision_quick", "full": "vision_full", "default": "vision"}[name]
    (RESULTS / f"{stem}.json").write_text(json.dumps(report, indent=2))
    chart(report, RESULTS / f"{stem}.png")
    print(json.dumps(report["summary"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
