"""Vision on a lab's own photographs: tips against a hand-made truth, and a contact sheet to look at.

    python -m bench.vision_real --photos DIR [--truth FILE] [--px-per-mm S]

``DIR`` holds the photos; ``FILE`` (default ``DIR/truth.json``) lists them, each with how to measure
it and, where known, the truth (docs/vision.md, "Checking on your own photographs"):

    {"frames": [
      {"file": "a.png", "base_px": [217, 636], "base_direction_deg": 270, "tip_px": [724.5, 705]},
      {"file": "b.png", "reference": "ref.png", "rod": "uniform", "rod_length_mm": 54, "tip_px": [..]}
    ]}

A frame with ``base_px`` is measured from that base point (no reference); one with ``reference`` against
that reference frame (the rod's length for the scale). ``tip_px`` (optional) is the truth: the tip's
error is reported and counted within 12, 15 and 25 px. Writes bench/results/vision_real.json (the
figures, no image data), bench/results/vision_real.png (a chart of the tips' errors) and, next to the
photos, ``DIR/vision_real_contact.png``: each frame with its traced centreline (yellow), the measured
tip (green), the truth (magenta) and the status. The photos stay where they are (never in the
repository: a photograph's licence is its owner's). Without ``--photos`` it says so and does nothing
(``make bench`` runs it that way).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
THRESHOLDS_PX = (12.0, 15.0, 25.0)
TILE_PX = 480


def _measure(photos: Path, entry: dict, px_per_mm: float) -> dict:
    """One frame's measurement (base or reference mode) as plain numbers."""
    from tentacle_core.scene import load_scene
    from tentacle_core.vision.from_base import measure_from_base
    from tentacle_core.vision.segmentation import DeflectionMeter, SegmentationConfig

    image = cv2.imread(str(photos / entry["file"]), cv2.IMREAD_COLOR)
    if image is None:
        return {"valid": False, "status": f"cannot read {entry['file']}", "mode": "none"}
    t0 = time.perf_counter()
    if "base_px" in entry:
        r = measure_from_base(image, entry["base_px"], float(entry.get("base_direction_deg", 270.0)), px_per_mm * 1e3)
        return {
            "mode": "base",
            "valid": r.valid,
            "status": r.status,
            "tip_found": r.tip_found,
            "tip_px": r.tip_px.tolist(),
            "tip_uncertainty_px": r.tip_uncertainty_px,
            "tip_shape": r.tip_shape,
            "centreline_px": r.centreline_px.tolist(),
            "elapsed_s": time.perf_counter() - t0,
        }
    reference = cv2.imread(str(photos / entry["reference"]), cv2.IMREAD_COLOR)
    if reference is None:
        return {"valid": False, "status": f"cannot read the reference {entry['reference']}", "mode": "reference"}
    length_m = float(entry.get("rod_length_mm", 0.0)) * 1e-3
    config = SegmentationConfig.from_scene(
        load_scene(entry.get("scene", "tentacle")),
        rod_kind=entry.get("rod", "uniform"),
        rod_length_m=length_m,
        hangs_towards=entry.get("hangs_towards", "down"),
    )
    meter = DeflectionMeter(config, px_per_m=px_per_mm * 1e3, scale_from_rod_length=length_m > 0 and px_per_mm <= 0)
    ref = meter.capture_reference(reference)
    r = meter.measure(image) if ref.valid and entry["reference"] != entry["file"] else ref
    return {
        "mode": "reference",
        "valid": r.valid,
        "status": r.status,
        "tip_found": r.tip_found,
        "tip_px": r.tip_px.tolist(),
        "tip_uncertainty_px": math.nan,
        "tip_shape": "",
        "centreline_px": r.centreline_px.tolist(),
        "elapsed_s": time.perf_counter() - t0,
    }


def _tile(photos: Path, entry: dict, row: dict) -> np.ndarray:
    image = cv2.imread(str(photos / entry["file"]), cv2.IMREAD_COLOR)
    if image is None:
        image = np.zeros((TILE_PX, TILE_PX, 3), np.uint8)
    scale = TILE_PX / max(image.shape[:2])
    tile = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    canvas = np.zeros((TILE_PX + 40, TILE_PX, 3), np.uint8)
    canvas[: tile.shape[0], : tile.shape[1]] = tile
    line = np.asarray(row.get("centreline_px") or [], float)
    if len(line) > 1 and np.all(np.isfinite(line)):
        cv2.polylines(canvas, [np.round(line * scale).astype(np.int32)], False, (0, 220, 255), 2, cv2.LINE_AA)
    if "base_px" in entry:
        u, v = (int(round(c * scale)) for c in entry["base_px"])
        cv2.drawMarker(canvas, (u, v), (255, 160, 0), cv2.MARKER_SQUARE, 10, 2)
    if "tip_px" in entry:
        u, v = (int(round(c * scale)) for c in entry["tip_px"])
        cv2.drawMarker(canvas, (u, v), (255, 0, 255), cv2.MARKER_TILTED_CROSS, 14, 2)
    tip = np.asarray(row.get("tip_px") or [math.nan, math.nan], float)
    if np.all(np.isfinite(tip)):
        cv2.drawMarker(canvas, tuple(int(round(c * scale)) for c in tip), (0, 220, 0), cv2.MARKER_DIAMOND, 14, 2)
    err = row.get("tip_error_px")
    head = (
        f"{entry['file'][:28]}  err {err:.1f}px"
        if isinstance(err, float) and math.isfinite(err)
        else entry["file"][:40]
    )
    colour = (0, 200, 0) if row.get("valid") else (0, 0, 230)
    cv2.putText(canvas, head, (4, TILE_PX + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    cv2.putText(canvas, str(row.get("status", ""))[:70], (4, TILE_PX + 34), cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1)
    return canvas


def _contact_sheet(tiles: list[np.ndarray], columns: int = 3) -> np.ndarray:
    rows = []
    for k in range(0, len(tiles), columns):
        group = tiles[k : k + columns]
        group += [np.zeros_like(tiles[0])] * (columns - len(group))
        rows.append(np.hstack(group))
    return np.vstack(rows)


def _chart(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["file"] for r in rows]
    errors = [r.get("tip_error_px") if isinstance(r.get("tip_error_px"), float) else math.nan for r in rows]
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(rows)), 3.5))
    ax.bar(range(len(rows)), [e if math.isfinite(e) else 0.0 for e in errors], color="tab:blue")
    for x, e in enumerate(errors):
        if not math.isfinite(e):
            ax.text(x, 0.5, "no tip", ha="center", rotation=90, fontsize=8)
    for t in THRESHOLDS_PX:
        ax.axhline(t, ls="--", lw=0.8, color="grey")
    ax.set_xticks(range(len(rows)), names, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("tip error, px")
    ax.set_title("Tips on real photographs against a hand-made truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photos", help="folder of photographs (outside the repository)")
    parser.add_argument("--truth", help="the frames and their truth (default PHOTOS/truth.json)")
    parser.add_argument("--px-per-mm", type=float, default=0.0, help="image scale for metric numbers (optional)")
    parser.add_argument("--quick", action="store_true", help="the same (the photos set the size)")
    parser.add_argument("--full", action="store_true", help="the same (the photos set the size)")
    args = parser.parse_args(argv)
    if not args.photos:
        print("bench.vision_real: skipped: no --photos DIR given (it measures a lab's own photographs)")
        return 0
    photos = Path(args.photos)
    truth_path = Path(args.truth) if args.truth else photos / "truth.json"
    if not photos.is_dir():
        print(f"bench.vision_real: {photos} is not a folder", file=sys.stderr)
        return 2
    if truth_path.is_file():
        try:
            spec = json.loads(truth_path.read_text(encoding="utf-8"))
            entries = list(spec["frames"])
        except (ValueError, KeyError, TypeError) as exc:
            print(f"bench.vision_real: {truth_path} is not a truth file ({exc}): see docs/vision.md", file=sys.stderr)
            return 2
    else:
        print(f"bench.vision_real: no truth file {truth_path}: see docs/vision.md for its format", file=sys.stderr)
        return 2
    rows, tiles = [], []
    for entry in entries:
        if "file" not in entry or not ("base_px" in entry or "reference" in entry):
            print(f"bench.vision_real: {entry!r} needs a file and base_px or reference", file=sys.stderr)
            return 2
        row = {"file": entry["file"], **_measure(photos, entry, args.px_per_mm)}
        if "tip_px" in entry:
            tip = np.asarray(row.get("tip_px") or [math.nan] * 2, float)
            row["truth_tip_px"] = list(entry["tip_px"])
            row["tip_error_px"] = float(np.linalg.norm(tip - np.asarray(entry["tip_px"], float)))
        rows.append(row)
        tiles.append(_tile(photos, entry, row))
        err = row.get("tip_error_px", math.nan)
        print(
            f"{entry['file']:28s} {row['mode']:9s} {'valid' if row['valid'] else 'refused':7s} "
            f"tip error {err:6.1f} px  {row['status'][:80]}"
        )
    judged = [r for r in rows if "tip_error_px" in r]
    summary: dict[str, object] = {"frames": len(rows), "with_truth": len(judged)}
    for mode in ("base", "reference"):
        group = [r for r in judged if r["mode"] == mode]
        if not group:
            continue
        errs = np.array([r["tip_error_px"] for r in group], float)
        summary[mode] = {
            "frames": len(group),
            **{f"within_{int(t)}_px": int(np.sum(errs <= t)) for t in THRESHOLDS_PX},
            "valid_over_25_px": int(sum(1 for r in group if r["valid"] and r["tip_found"] and r["tip_error_px"] > 25)),
            "tip_missing": int(sum(1 for r in group if not r["tip_found"])),
            "median_error_px": float(np.nanmedian(errs)) if np.isfinite(errs).any() else None,
        }
    RESULTS.mkdir(exist_ok=True)
    out = {
        "what": "tips on a lab's photographs against a hand-made truth (no image data here)",
        "photos": str(photos),
        "truth": str(truth_path),
        "summary": summary,
        "frames": [{k: v for k, v in r.items() if k != "centreline_px"} for r in rows],
    }
    from tentacle_core.values import json_safe

    (RESULTS / "vision_real.json").write_text(json.dumps(json_safe(out), indent=2), encoding="utf-8")
    _chart(rows, RESULTS / "vision_real.png")
    sheet = photos / "vision_real_contact.png"
    cv2.imwrite(str(sheet), _contact_sheet(tiles))
    print(json.dumps(json_safe(summary), indent=2))
    print(f"contact sheet: {sheet}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
