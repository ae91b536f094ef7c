"""`tentacle measure`: the vision measurement on image files (a lab's own photographs).

    tentacle measure --base U V [--base-direction-deg A] [--px-per-mm S] FRAME.png... [--json]
    tentacle measure --reference REF.png FRAME.png... [--rod cores|uniform]
                     [--px-per-mm S | --rod-length-mm L] [--hangs-towards down|up|left|right] [--roi U0 V0 U1 V1]
                     [--clamp U V]
                     [--lens LENS.json | --calibrate BOARD.png... --board 11x8 --board-square-mm 4
                      [--charuco --marker-mm 3 --dictionary DICT_4X4_50] [--calibrate-out LENS.json]] [--json]

REF is a frame of the unactuated rod (field off, hanging straight); each FRAME is measured against
it with the same code as the vision node (:mod:`tentacle_core.vision.segmentation`). The scale comes
from ``--px-per-mm``, the rod's known length in the reference (``--rod-length-mm``), a checkerboard or
ChArUco lens calibration whose last view lies in the tentacle's plane, or else the calibration square
in the reference. A rod of another length than the scene's is normal: with ``--rod-length-mm`` (or the
length traced in the reference) the points of interest sit at the scene's core centres scaled to it
(``--stations-mm`` to set them). ``--json`` prints a list, one object per frame, SI units (NaN as
null); without it, a table in mm.

With ``--base U V`` there is no reference: each frame is measured on its own, the rod leaving that
point in the direction ``--base-direction-deg`` (on screen, counter-clockwise from +u: 270 straight
down) traced to its tip (:mod:`tentacle_core.vision.from_base`); the JSON keys are the reference
mode's where they mean the same (``valid``, ``status``, ``tip_px``, ``tip_found``, ``centreline_px``,
``px_per_m``, ``scale_source``) plus ``centreline_m`` and ``lateral_offset_m`` with ``--px-per-mm``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--board needs COLSxROWS inner corners, e.g. 11x8, got {text!r}") from exc
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"--board needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


def _add_point(parser: argparse.ArgumentParser, flag: str, help_text: str) -> None:
    """An image point option: ``FLAG U V`` in px."""
    parser.add_argument(flag, type=float, nargs=2, metavar=("U", "V"), help=f"{help_text}, px")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tentacle measure", description="Measure deflections on image files.")
    parser.add_argument("--reference", help="frame of the unactuated rod (field off, hanging straight)")
    _add_point(
        parser,
        "--base",
        "no reference: measure each frame from where the rod leaves its base (clamp edge, catheter exit)",
    )
    parser.add_argument(
        "--base-direction-deg",
        type=float,
        default=270.0,
        help="the direction the rod leaves the base in, on screen, counter-clockwise from +u (default 270: down)",
    )
    parser.add_argument("frames", nargs="+", metavar="FRAME", help="frames to measure against the reference")
    parser.add_argument(
        "--rod",
        choices=("cores", "uniform"),
        default="cores",
        help="cores: dark cores show in the rod; uniform: a rod of one grey (default cores)",
    )
    scale = parser.add_mutually_exclusive_group()
    scale.add_argument("--px-per-mm", type=float, help="image scale, px/mm")
    scale.add_argument("--rod-length-mm", type=float, help="the rod's free length, mm: the scale from the reference")
    parser.add_argument("--square-mm", type=float, default=5.0, help="calibration square side, mm (default 5)")
    parser.add_argument(
        "--hangs-towards",
        choices=("down", "up", "left", "right"),
        default="down",
        help="image direction the rod hangs towards (default down: clamp at the top)",
    )
    parser.add_argument(
        "--scene",
        default="tentacle",
        metavar="NAME|FILE",
        help="the nominal rod: a scene of config/scenes/ (tentacle, single, ...) or a scene file",
    )
    parser.add_argument(
        "--roi",
        type=int,
        nargs=4,
        metavar=("U0", "V0", "U1", "V1"),
        help="where to look for the rod in the reference, px (default: the whole frame)",
    )
    _add_point(parser, "--clamp", "point at the clamp (or a catheter's exit) in the reference when it is ambiguous")
    parser.add_argument("--stations-mm", type=float, nargs="+", help="arc lengths of the points of interest, mm")
    parser.add_argument("--lens", help="lens calibration JSON (from --calibrate-out)")
    parser.add_argument(
        "--calibrate", nargs="+", metavar="BOARD", help="checkerboard views; the last lies in the rod's plane"
    )
    parser.add_argument("--board", type=_board, default=(11, 8), help="inner corners COLSxROWS (default 11x8)")
    parser.add_argument("--board-square-mm", type=float, default=4.0, help="checkerboard square side, mm (default 4)")
    parser.add_argument(
        "--charuco",
        action="store_true",
        help="the board is a ChArUco board: --board gives its squares (COLSxROWS), not inner corners",
    )
    parser.add_argument("--marker-mm", type=float, default=3.0, help="ChArUco marker side, mm (default 3)")
    parser.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco dictionary (default DICT_4X4_50)")
    parser.add_argument(
        "--calibrate-out",
        help="write the lens calibration: FILE.json (--lens), FILE.yaml (camera_info for camera_node)",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON list, one object per frame (SI units)")
    return parser


def _read(path: str) -> np.ndarray | None:
    import cv2

    return cv2.imread(path, cv2.IMREAD_UNCHANGED)


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    if args.base is not None:
        return _measure_from_base(args)
    if not args.reference:
        print("tentacle measure: give --reference REF (a straight reference frame) or --base U V", file=sys.stderr)
        return 2
    from tentacle_core.scene import SceneError, load_scene
    from tentacle_core.vision.calibration import (
        CalibrationError,
        calibrate_charuco,
        calibrate_checkerboard,
        load_lens_calibration,
    )
    from tentacle_core.vision.segmentation import DeflectionMeter, FrameMeasurement, SegmentationConfig, to_gray

    def fail(message: str) -> int:
        print(f"tentacle measure: {message}", file=sys.stderr)
        return 2

    for name in ("px_per_mm", "rod_length_mm", "square_mm", "board_square_mm", "marker_mm"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            return fail(f"--{name.replace('_', '-')} must be a positive number, got {value}")
    try:
        scene = load_scene(args.scene)
        overrides: dict[str, object] = {
            "rod_kind": args.rod,
            "hangs_towards": args.hangs_towards,
            "rod_length_m": args.rod_length_mm * 1e-3 if args.rod_length_mm else 0.0,
        }
        if args.stations_mm:
            overrides["stations_m"] = tuple(v * 1e-3 for v in args.stations_mm)
        config = SegmentationConfig.from_scene(scene, **overrides)
        lens = load_lens_calibration(args.lens) if args.lens else None
        if args.calibrate:
            views = []
            for path in args.calibrate:
                image = _read(path)
                if image is None:
                    return fail(f"cannot read the board view {path}")
                views.append(to_gray(image))
            if args.charuco:
                lens = calibrate_charuco(
                    views,
                    args.board,
                    args.board_square_mm * 1e-3,
                    args.marker_mm * 1e-3,
                    args.dictionary,
                    plane_view=-1,
                )
            else:
                lens = calibrate_checkerboard(views, args.board, args.board_square_mm * 1e-3, plane_view=-1)
            print(f"lens calibrated from {lens.views} views: RMS {lens.rms_px:.3f} px", file=sys.stderr)
            if args.calibrate_out and args.calibrate_out.endswith((".yaml", ".yml")):  # camera_node's camera_info
                from tentacle_core.vision.camera_info import CameraInfo, write_camera_info

                write_camera_info(args.calibrate_out, CameraInfo.from_lens(lens))
            elif args.calibrate_out:
                with open(args.calibrate_out, "w", encoding="utf-8") as handle:
                    json.dump(lens.to_json(), handle, indent=2)
    except (SceneError, CalibrationError, ValueError) as exc:
        return fail(str(exc))
    try:
        meter = DeflectionMeter(
            config,
            px_per_m=(args.px_per_mm or 0.0) * 1e3,
            reference_square_m=args.square_mm * 1e-3,
            lens=lens,
            scale_from_rod_length=bool(args.rod_length_mm) and lens is None,
            roi_px=tuple(args.roi) if args.roi else None,
            clamp_px=(args.clamp[0], args.clamp[1]) if args.clamp else None,
        )
    except ValueError as exc:
        return fail(str(exc))
    reference = _read(args.reference)
    if reference is None:
        return fail(f"cannot read the reference {args.reference}")
    ref = meter.capture_reference(reference)
    if not ref.valid:
        return fail(f"{args.reference}: {ref.status}")
    rows = []
    for path in args.frames:
        image = _read(path)
        result = (
            meter.measure(image)
            if image is not None
            else FrameMeasurement.invalid(config.n_cores, f"cannot read {path}", scale_source=ref.scale_source)
        )
        rows.append((path, result))
    if args.json:
        print(json.dumps([_as_json(path, r) for path, r in rows]))
    else:
        print(f"reference {args.reference}: {ref.status}")
        for path, r in rows:
            numbers = "  ".join(f"dx{k + 1} {v * 1e3:+7.3f}" for k, v in enumerate(r.dx_m)) if r.valid else ""
            tip = f"  tip dx {r.tip_dx_m * 1e3:+7.3f} dy {r.tip_dy_m * 1e3:+7.3f}" if r.tip_found else ""
            print(f"{path}: {'valid' if r.valid else 'refused'} (mm) {numbers}{tip}   {r.status}")
    return 0 if all(r.valid for _, r in rows) else 1


def _measure_from_base(args: argparse.Namespace) -> int:
    """Each frame on its own, from the base point (:mod:`tentacle_core.vision.from_base`)."""
    from tentacle_core.values import json_safe
    from tentacle_core.vision.from_base import measure_from_base

    if args.reference:
        print("tentacle measure: --base measures without a reference: drop --reference", file=sys.stderr)
        return 2
    if args.px_per_mm is not None and not (math.isfinite(args.px_per_mm) and args.px_per_mm > 0):
        print(f"tentacle measure: --px-per-mm must be a positive number, got {args.px_per_mm}", file=sys.stderr)
        return 2
    if not all(math.isfinite(v) for v in (*args.base, args.base_direction_deg)):
        print("tentacle measure: --base and --base-direction-deg must be finite numbers", file=sys.stderr)
        return 2
    rows = []
    for path in args.frames:
        image = _read(path)
        if image is None:
            rows.append({"file": path, "valid": False, "status": f"cannot read {path}"})
            continue
        r = measure_from_base(image, tuple(args.base), args.base_direction_deg, (args.px_per_mm or 0.0) * 1e3)
        rows.append(
            json_safe(
                {
                    "file": path,
                    "valid": bool(r.valid),
                    "status": r.status,
                    "tip_px": r.tip_px,
                    "tip_found": bool(r.tip_found),
                    "tip_uncertainty_px": r.tip_uncertainty_px,
                    "tip_shape": r.tip_shape,
                    "centreline_px": r.centreline_px,
                    "centreline_m": r.centreline_m,
                    "lateral_offset_m": r.lateral_offset_m,
                    "arc_length_m": r.arc_length_m,
                    "tip_x_m": r.tip_x_m,
                    "tip_y_m": r.tip_y_m,
                    "base_px": r.base_px,
                    "base_direction_deg": r.base_direction_deg,
                    "scale_source": r.scale_source,
                    "px_per_m": r.px_per_m,
                    "warnings": list(r.warnings),
                }
            )
        )
    if args.json:
        print(json.dumps(rows))
    else:
        for row in rows:
            tip = row.get("tip_px") or [None, None]
            where = f"tip ({tip[0]:.1f}, {tip[1]:.1f}) px" if row.get("tip_found") else ""
            print(f"{row['file']}: {'valid' if row['valid'] else 'refused'} {where}   {row['status']}")
    return 0 if all(row["valid"] for row in rows) else 1


def _as_json(path: str, r: object) -> dict[str, object]:
    """One frame's result as plain data (SI units; NaN as null)."""
    from tentacle_core.values import json_safe
    from tentacle_core.vision.segmentation import FrameMeasurement

    assert isinstance(r, FrameMeasurement)
    data: dict[str, object] = json_safe(
        {
            "file": path,
            "valid": bool(r.valid),
            "status": r.status,
            "dx_m": r.dx_m,
            "dy_m": r.dy_m,
            "x_m": r.x_m,
            "y_m": r.y_m,
            "poi_px": r.poi_px,
            "tip_px": r.tip_px,
            "tip_dx_m": r.tip_dx_m,
            "tip_dy_m": r.tip_dy_m,
            "tip_found": bool(r.tip_found),
            "centreline_px": r.centreline_px,
            "scale_source": r.scale_source,
            "px_per_m": r.px_per_m,
            "warnings": list(r.warnings),
        }
    )
    return data
