"""Measurement without a reference frame: the rod leaving a known base point, traced to its tip (no rclpy).

A lab's rig often has no straight reference: a tentacle leaving a catheter in a phantom never hangs
straight. Given where the rod leaves its base (the clamp's edge, the catheter's exit) and the
direction it leaves in, each frame is measured on its own, in named steps:

1. :func:`rod_at_base`: a cross-profile just beyond the base point says the rod's side (which run of
   pixels differs from the local background nearest the base axis), its width and polarity.
2. :func:`rod_evidence`: the frame's difference from its local background at the rod's scale (a
   morphological closing, for a dark rod, or opening, for a light one, with a window ~3 rod widths):
   phantom walls, a coloured vessel, vignetting and a catheter wider than the window fall to 0;
   the rod and things as thin as it stay.
3. :func:`tentacle_core.vision.rod.trace_rod` on that evidence from the base, along the direction,
   and :func:`tentacle_core.vision.rod.find_free_end` for the tip (square, tapering or rounded).

Directions are on screen, counter-clockwise from the image's +u axis (270: straight down). With a
scale, the centreline is also given in metres in the base frame: y along the base axis, pointing
back from the rod (the rod lies at y < 0, as a hanging rod does in tentacle_base), x across it (+u
for a rod leaving straight down), and each point's lateral offset from the base axis is its x.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from tentacle_core.vision.rod import RodError, RodTrace, find_free_end, trace_rod
from tentacle_core.vision.segmentation import FrameError, check_exposure, to_gray

STATUS_OK = "ok"
CENTRELINE_POINTS = 64


def direction_from_degrees(direction_deg: float) -> np.ndarray:
    """The unit image vector (du, dv) of a direction on screen, counter-clockwise from +u (v grows down)."""
    angle = math.radians(float(direction_deg))
    return np.array([math.cos(angle), -math.sin(angle)])


@dataclass
class BaseMeasurement:
    """One frame measured from a base point; NaN numbers and ``valid`` False when it cannot be."""

    valid: bool
    status: str
    base_px: np.ndarray
    base_direction_deg: float
    tip_px: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    tip_found: bool = False
    tip_status: str = "tip not measured"
    tip_uncertainty_px: float = math.nan
    tip_shape: str = ""
    centreline_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # resampled by arc length
    rod_width_px: float = math.nan
    px_per_m: float = math.nan
    centreline_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (x, y) in the base frame
    lateral_offset_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # each point's x
    arc_length_m: float = math.nan  # base to tip along the centreline
    tip_x_m: float = math.nan
    tip_y_m: float = math.nan
    poi_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (x, y) at the stations (NaN beyond)
    elapsed_s: float = 0.0
    scale_source: str = ""
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class RodAtBase:
    """The rod where it leaves the base: a point on its centreline, its width and its polarity."""

    start_px: np.ndarray
    width_px: float
    polarity: float  # +1 lighter than its background, -1 darker
    contrast: float


def rod_at_base(gray: np.ndarray, base_px: np.ndarray, direction: np.ndarray, search_px: float = 80.0) -> RodAtBase:
    """The rod just beyond the base point (module docstring, step 1).

    Raises:
        RodError: nothing that differs from the background there.
    """
    h, w = gray.shape
    normal = np.array([-direction[1], direction[0]])
    b = np.arange(-search_px, search_px + 0.5, 1.0)
    best: RodAtBase | None = None
    for beyond in (6.0, 12.0, 20.0):
        centre = np.asarray(base_px, float) + beyond * direction
        pts = centre[None, :] + b[:, None] * normal[None, :]
        inside = (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)
        if inside.sum() < 10:
            continue
        maps = pts.astype(np.float32)
        prof = cv2.remap(gray, maps[:, 0].reshape(1, -1), maps[:, 1].reshape(1, -1), cv2.INTER_LINEAR).ravel()
        prof = prof.astype(float)
        prof[~inside] = np.nan
        bg = float(np.nanmedian(prof))
        middle = np.abs(b) <= 3.0
        at_axis = float(np.nanmedian(prof[middle] - bg))
        polarity = 1.0 if at_axis > 0 else -1.0
        diff = np.nan_to_num(polarity * (prof - bg))
        # the run around the axis beyond half the contrast seen at the axis
        peak = float(np.max(diff[np.abs(b) <= 8.0]))
        if peak < 12.0:
            continue
        on = diff >= 0.5 * peak
        i0 = int(np.argmax(np.where(np.abs(b) <= 8.0, diff, -np.inf)))
        lo, hi = i0, i0
        while lo > 0 and on[lo - 1]:
            lo -= 1
        while hi < len(b) - 1 and on[hi + 1]:
            hi += 1
        width = float(b[hi] - b[lo] + 1.0)
        if lo == 0 or hi == len(b) - 1:
            continue  # wider than the search: not a rod here
        found = RodAtBase(centre + 0.5 * (b[lo] + b[hi]) * normal, width, polarity, peak)
        if best is None or found.contrast > best.contrast:
            best = found
    if best is None:
        raise RodError(
            "no rod at the base point: nothing thin differs from the background just beyond it "
            "(check --base and --base-direction-deg: the direction is on screen, counter-clockwise "
            "from +u, 270 straight down)"
        )
    return best


def rod_evidence(gray: np.ndarray, polarity: float, width_px: float) -> np.ndarray:
    """How much each pixel differs from its local background at the rod's scale (step 2), uint8."""
    k = int(2 * round(1.5 * width_px + 3.0) + 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    op = cv2.MORPH_BLACKHAT if polarity < 0 else cv2.MORPH_TOPHAT
    return cv2.morphologyEx(gray, op, kernel)


def _trace_across_gaps(
    evidence: np.ndarray, start_px: np.ndarray, direction: np.ndarray, half: float, limit: float, gaps: int = 3
) -> RodTrace:
    """The rod traced on, past a short break (a reflection across it, a wall's ridge): where the rod
    shows again within two widths straight ahead of a trace's end, tracing resumes from there."""
    trace = trace_rod(evidence, start_px, direction, half, limit)
    for _ in range(gaps):
        if trace.ended != "end" or len(trace.points_px) < 4:
            break
        pts = trace.points_px
        tangent = pts[-1] - pts[-4]
        tangent = tangent / max(float(np.linalg.norm(tangent)), 1e-9)
        h, w = evidence.shape
        resumed, broken = None, False
        for ahead in np.arange(1.0, 4.0 * half + 2.0, 1.0):
            p = pts[-1] + ahead * tangent
            if not (0 <= p[0] <= w - 1 and 0 <= p[1] <= h - 1):
                break
            level = float(evidence[int(round(p[1])), int(round(p[0]))])
            broken = broken or level < 0.3 * trace.contrast
            if broken and level > 0.6 * trace.contrast:
                resumed = p + 0.5 * half * tangent
                break
        if resumed is None:
            break
        try:
            more = trace_rod(evidence, resumed, tangent, half, limit, contrast=trace.contrast)
        except RodError:
            break
        if len(more.points_px) < 4:
            break
        joined = np.vstack([pts, more.points_px])
        trace = RodTrace(
            joined,
            np.concatenate([trace.width_px, more.width_px]),
            trace.background,
            trace.contrast,
            max(trace.saturated_fraction, more.saturated_fraction),
            more.ended,
            trace.polarity,
            np.concatenate([trace.centre_level, more.centre_level]),
        )
    return trace


def measure_from_base(
    frame: np.ndarray,
    base_px: np.ndarray | tuple[float, float],
    base_direction_deg: float = 270.0,
    px_per_m: float = 0.0,
    max_length_px: float | None = None,
    stations_m: np.ndarray | tuple[float, ...] = (),
) -> BaseMeasurement:
    """Measure one frame from a base point (module docstring).

    Args:
        frame: (H, W) or (H, W, 3) uint8/uint16 frame.
        base_px: (u, v) where the rod leaves its base (clamp edge, catheter exit).
        base_direction_deg: the direction it leaves in, on screen, counter-clockwise from +u (270: down).
        px_per_m: image scale (0: none, no metric numbers).
        max_length_px: the longest rod followed (default: the frame's diagonal).
        stations_m: arc lengths from the base of points of interest (``poi_m``; needs a scale).

    Returns:
        A :class:`BaseMeasurement`; invalid (with the reason in ``status``) when the rod is not found.
    """
    t0 = time.perf_counter()
    base = np.asarray(base_px, float).reshape(-1)
    angle = float(base_direction_deg)
    if base.shape != (2,) or not np.all(np.isfinite(base)):
        raise ValueError(f"base_px must be two finite pixel coordinates (u, v), got {base_px!r}")
    if not math.isfinite(angle):
        raise ValueError(f"base_direction_deg must be a finite angle, got {base_direction_deg!r}")
    if not (math.isfinite(px_per_m) and px_per_m >= 0):
        raise ValueError(f"px_per_m must be >= 0 (0: no scale), got {px_per_m}")
    stations = np.asarray(stations_m, float).reshape(-1)
    result = BaseMeasurement(False, "", base.copy(), angle % 360.0, px_per_m=px_per_m if px_per_m > 0 else math.nan)
    result.poi_m = np.full((len(stations), 2), np.nan)
    try:
        gray = to_gray(frame)
        check_exposure(gray)
        h, w = gray.shape
        if not (0 <= base[0] <= w - 1 and 0 <= base[1] <= h - 1):
            raise FrameError(f"the base point ({base[0]:.0f}, {base[1]:.0f}) lies outside the {w}x{h} frame")
        direction = direction_from_degrees(angle)
        at_base = rod_at_base(gray, base, direction)
        evidence = rod_evidence(gray, at_base.polarity, at_base.width_px)
        half = 0.5 * at_base.width_px + 1.0
        limit = float(max_length_px) if max_length_px else float(math.hypot(w, h))
        trace = _trace_across_gaps(evidence, at_base.start_px, direction, half, limit)
        tip = find_free_end(evidence, trace, half)
    except (FrameError, RodError) as exc:
        result.status = str(exc)
        result.elapsed_s = time.perf_counter() - t0
        return result
    points = np.vstack([base, trace.points_px])
    if tip.found:
        points = np.vstack([base, trace.points_px[: tip.base_index + 1], tip.end_px])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    q = np.linspace(0.0, arc[-1], CENTRELINE_POINTS)
    centreline = np.stack([np.interp(q, arc, points[:, 0]), np.interp(q, arc, points[:, 1])], axis=1)
    result.valid = True
    result.status = STATUS_OK if tip.found else f"{STATUS_OK}; {tip.status}"
    result.tip_found = tip.found
    result.tip_status = STATUS_OK if tip.found else tip.status
    result.tip_px = tip.end_px.copy() if tip.found else np.full(2, np.nan)
    result.tip_uncertainty_px = float(tip.uncertainty_px) if tip.found else math.nan
    result.tip_shape = tip.shape if tip.found else ""
    result.centreline_px = centreline
    result.rod_width_px = at_base.width_px
    if px_per_m > 0:
        result.scale_source = f"px_per_m {px_per_m / 1e3:.2f} px/mm"
        across = np.array([direction[1], -direction[0]])  # +u for a rod leaving straight down
        rel = (centreline - base) / px_per_m
        result.centreline_m = np.stack([rel @ across, -(rel @ direction)], axis=1)
        result.lateral_offset_m = result.centreline_m[:, 0].copy()
        result.arc_length_m = float(arc[-1]) / px_per_m if tip.found else math.nan
        if tip.found:
            result.tip_x_m, result.tip_y_m = (float(v) for v in result.centreline_m[-1])
        arc_m = q / px_per_m
        inside = stations <= arc_m[-1]
        result.poi_m[inside] = np.stack(
            [
                np.interp(stations[inside], arc_m, result.centreline_m[:, 0]),
                np.interp(stations[inside], arc_m, result.centreline_m[:, 1]),
            ],
            axis=1,
        )
    result.elapsed_s = time.perf_counter() - t0
    return result
