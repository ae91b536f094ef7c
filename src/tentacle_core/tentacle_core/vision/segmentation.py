"""Find the tentacle's dark cores in a camera frame and measure their deflections (no rclpy).

Works on any fronto-parallel view with the clamp at the top and a plain background, light or dark:
the cores are found as dark bands *inside* the lighter rod (a black top-hat with a window a little
wider than a core), so the background's own level does not matter, and lighting that varies slowly
across the view cancels. Each core's point is refined at full resolution to sub-pixel precision: the
darkness-weighted centroid, moved onto the core's own centreline by a quadratic fit across its
principal axis (for a bent core the area centroid lies off the centreline, on the inside of the
bend). That point estimates the centreline at the core's mid arc length, the PoI of the forward models.

:class:`DeflectionMeter` holds the reference frame (the unactuated tentacle, field off) and reports
deflections relative to it. A frame it cannot measure gives ``valid = False`` with the reason in
``status`` and NaN in every number, never a made-up value.

The tip (the rod's free end, beyond the last core) is measured too (:func:`find_tip`): the rod is
followed from the last core to its end, and the end point of the centreline is measured by areas to
sub-pixel precision, for the white tentacle and for the fully doped (dark) single specimen alike.
``tip_dx_m``/``tip_dy_m`` are relative to the reference frame's tip; a tip that is not found (outside
the frame or too near its border, no contrast, not in the reference) gives NaN with ``tip_found``
False and the reason in ``tip_status`` (and after "ok; " in ``status``): the cores stay valid.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from tentacle_core.vision.calibration import (
    CalibrationError,
    PlanarCamera,
    find_reference_square,
    origin_from_straight_pose,
)

STATUS_OK = "ok"


class FrameError(ValueError):
    """A frame cannot be measured (wrong type or shape, black, saturated, no contrast)."""


@dataclass(frozen=True)
class SegmentationConfig:
    """What the segmentation knows of the tentacle (the nominal scene) and its thresholds."""

    core_centres_m: tuple[float, ...] = (0.007, 0.021, 0.035)
    core_length_m: float = 0.007
    core_width_m: float = 0.0015
    rod_width_m: float = 0.002
    rod_length_m: float = 0.042
    min_contrast: float = 30.0  # grey levels a core must be darker than the rod around it
    min_confidence: float = 0.2  # a core below this is not counted as found

    @classmethod
    def from_scene(cls, scene: object, **overrides: float) -> SegmentationConfig:
        """The configuration of a :class:`tentacle_core.scene.Scene` (plus overrides)."""
        values = dict(
            core_centres_m=tuple(float(c) for c in scene.cores.centres_m),  # type: ignore[attr-defined]
            core_length_m=float(scene.cores.length_m),  # type: ignore[attr-defined]
            core_width_m=float(scene.cores.diameter_m),  # type: ignore[attr-defined]
            rod_width_m=float(scene.host.diameter_m),  # type: ignore[attr-defined]
            rod_length_m=float(scene.length_m),  # type: ignore[attr-defined]
        )
        values.update(overrides)
        return cls(**values)

    @property
    def n_cores(self) -> int:
        return len(self.core_centres_m)


@dataclass
class CoreBlob:
    """One core found in a frame (pixel coordinates, pixel centres at integers)."""

    point_px: np.ndarray  # (2,) estimate of the centreline at the core's mid arc length
    centroid_px: np.ndarray  # (2,) darkness-weighted area centroid
    area_px: float
    length_px: float  # extent along the principal axis (sqrt(12) x its standard deviation)
    width_px: float
    contrast: float  # grey levels darker than the rod
    confidence: float
    touches_border: bool
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))  # (2,) principal axis (unit)
    normal: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))  # (2,) across it (unit)
    centreline_coef: np.ndarray = field(default_factory=lambda: np.zeros(3))  # b = c0 + c1 a + c2 a^2 about the centroid


def to_gray(frame: np.ndarray) -> np.ndarray:
    """A frame as a (H, W) uint8 grey image; colour frames are taken as BGR.

    Raises:
        FrameError: not an array, empty, wrong shape or dtype.
    """
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"frame must be a numpy array, got {type(frame).__name__}")
    if frame.size == 0:
        raise FrameError(f"frame is empty (shape {frame.shape})")
    if frame.dtype == np.uint16:
        frame = (frame >> 8).astype(np.uint8)
    elif frame.dtype != np.uint8:
        raise FrameError(f"frame must be uint8 or uint16, got {frame.dtype}")
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    if frame.ndim == 3 and frame.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        frame = cv2.cvtColor(frame, code)
    if frame.ndim != 2:
        raise FrameError(f"frame must be (H, W) or (H, W, 3), got shape {frame.shape}")
    if min(frame.shape) < 32:
        raise FrameError(f"frame of {frame.shape[1]}x{frame.shape[0]} px is too small to measure")
    return np.ascontiguousarray(frame)


def check_exposure(gray: np.ndarray) -> None:
    """Refuse frames that are black, saturated or without contrast.

    Raises:
        FrameError: with the reason and what to do.
    """
    hist = cv2.calcHist([gray], [0], None, [256], [0, 256]).ravel()
    n = float(gray.size)
    cdf = np.cumsum(hist) / n
    p01, p99 = int(np.searchsorted(cdf, 0.01)), int(np.searchsorted(cdf, 0.99))
    if p99 < 20:
        raise FrameError("frame is black: check the light, the lens cap and the exposure")
    if hist[255] / n > 0.25 or p01 > 235:
        raise FrameError("frame is saturated: reduce the exposure or the light")
    if p99 - p01 < 15:
        raise FrameError("frame has no contrast: check the focus, the exposure and that the tentacle is in view")


def _odd(n: float) -> int:
    k = max(3, int(math.ceil(n)))
    return k if k % 2 else k + 1


def find_cores(gray: np.ndarray, config: SegmentationConfig, px_per_m: float) -> list[CoreBlob]:
    """Every core-like dark band inside a lighter rod, in no particular order.

    Args:
        gray: (H, W) uint8 frame.
        config: nominal sizes and thresholds.
        px_per_m: image scale (sets the window sizes).
    """
    core_w_px = config.core_width_m * px_per_m
    factor = max(1, int(core_w_px / 6.0))
    h, w = gray.shape
    small = cv2.resize(gray, (w // factor, h // factor), interpolation=cv2.INTER_AREA) if factor > 1 else gray
    k_small = _odd(1.8 * core_w_px / factor)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k_small, k_small))
    hat = cv2.morphologyEx(small, cv2.MORPH_BLACKHAT, kernel)
    _, mask = cv2.threshold(hat, 0.5 * config.min_contrast, 255, cv2.THRESH_BINARY)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    expected_area = config.core_length_m * config.core_width_m * px_per_m**2
    blobs = []
    for i in range(1, n):
        area = stats[i, cv2.CC_STAT_AREA] * factor**2
        if not 0.3 < area / expected_area < 2.5:
            continue
        x, y, bw, bh = (int(v) * factor for v in stats[i, :4])
        blob = _refine(gray, (x, y, x + bw + factor, y + bh + factor), config, px_per_m)
        if blob is not None:
            blobs.append(blob)
    return blobs


def _refine(
    gray: np.ndarray, box: tuple[int, int, int, int], config: SegmentationConfig, px_per_m: float
) -> CoreBlob | None:
    """Sub-pixel point of one candidate core inside ``box`` (None if it is not core-like)."""
    h, w = gray.shape
    k = _odd(1.8 * config.core_width_m * px_per_m)
    pad = k + 3
    x0, y0 = max(0, box[0] - pad), max(0, box[1] - pad)
    x1, y1 = min(w, box[2] + pad), min(h, box[3] + pad)
    roi = gray[y0:y1, x0:x1]
    hat = cv2.morphologyEx(roi, cv2.MORPH_BLACKHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    inner = np.zeros(hat.shape, bool)
    inner[box[1] - y0 : box[3] - y0, box[0] - x0 : box[2] - x0] = True
    peak = float(np.percentile(hat[inner], 97))
    if peak < config.min_contrast:
        return None
    core = ((hat > 0.5 * peak) & inner).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(core, connectivity=8)
    if n < 2:
        return None
    core = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    grow = max(2, int(round(0.12 * config.core_width_m * px_per_m)))
    region = cv2.dilate(core, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1)))
    ring = (region > 0) & (core == 0)
    floor = float(np.median(hat[ring])) if ring.any() else 0.0
    vv, uu = np.nonzero(region)
    weight = np.maximum(hat[vv, uu].astype(np.float64) - floor, 0.0)
    total = weight.sum()
    if total <= 0:
        return None
    cu, cv = (weight * uu).sum() / total, (weight * vv).sum() / total
    du, dv = uu - cu, vv - cv
    cov = np.array([[(weight * du * du).sum(), (weight * du * dv).sum()],
                    [(weight * du * dv).sum(), (weight * dv * dv).sum()]]) / total
    evals, evecs = np.linalg.eigh(cov)
    e_long, e_short = evecs[:, 1], evecs[:, 0]
    a = du * e_long[0] + dv * e_long[1]
    b = du * e_short[0] + dv * e_short[1]
    # weighted least squares b = c0 + c1 a + c2 a^2: the core's own centreline; its point at a = 0
    design = np.stack([np.ones_like(a), a, a * a], axis=1) * np.sqrt(weight)[:, None]
    coef, *_ = np.linalg.lstsq(design, b * np.sqrt(weight), rcond=None)
    point = np.array([cu + x0, cv + y0]) + coef[0] * e_short
    contrast = float(np.median(hat[core > 0])) - floor
    area = total / max(contrast, 1e-9)
    length = math.sqrt(12.0 * max(evals[1], 0.0))
    width = area / max(length, 1e-9)
    length_ratio = length / (config.core_length_m * px_per_m)
    width_ratio = width / (config.core_width_m * px_per_m)
    if not (0.6 < length_ratio < 1.4 and 0.45 < width_ratio < 1.8):
        return None
    shape_score = math.exp(-3.0 * (abs(math.log(length_ratio)) + abs(math.log(width_ratio))))
    confidence = min(1.0, contrast / (2.0 * config.min_contrast)) * shape_score
    touches = bool(core[0, :].any() and y0 == 0 or core[-1, :].any() and y1 == h
                   or core[:, 0].any() and x0 == 0 or core[:, -1].any() and x1 == w)
    return CoreBlob(
        point_px=point,
        centroid_px=np.array([cu + x0, cv + y0]),
        area_px=float(area),
        length_px=float(length),
        width_px=float(width),
        contrast=contrast,
        confidence=float(confidence),
        touches_border=touches,
        axis=e_long.copy(),
        normal=e_short.copy(),
        centreline_coef=np.asarray(coef, dtype=float),
    )


def order_along_rod(blobs: list[CoreBlob], start_px: np.ndarray) -> list[CoreBlob]:
    """Cores from the clamp to the tip: the nearest to ``start_px`` first, then each nearest to the last."""
    rest = list(blobs)
    ordered = []
    here = np.asarray(start_px, dtype=float)
    while rest:
        i = int(np.argmin([np.linalg.norm(b.point_px - here) for b in rest]))
        ordered.append(rest.pop(i))
        here = ordered[-1].point_px
    return ordered


@dataclass(frozen=True)
class TipEstimate:
    """The rod's free end as found in one frame (pixel coordinates); NaN where not found."""

    found: bool
    status: str  # "ok", or why the tip was not measured
    tip_px: np.ndarray  # (2,) estimate of the centreline's end point
    tangent: np.ndarray  # (2,) unit tangent at the end, pointing out of the rod
    width_px: float  # the rod's width just before its end

    @classmethod
    def missing(cls, status: str) -> TipEstimate:
        nan2 = np.full(2, np.nan)
        return cls(False, status, nan2, nan2.copy(), math.nan)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.hypot(v[0], v[1])), 1e-12)


def _cross_profile(gray: np.ndarray, centre: np.ndarray, tangent: np.ndarray, b_px: np.ndarray,
                   rows_px: np.ndarray) -> np.ndarray | None:
    """Grey levels on lines across the rod: (len(rows), len(b)), or None if any sample leaves the image."""
    normal = np.array([-tangent[1], tangent[0]])
    pts = centre + rows_px[:, None, None] * tangent + b_px[None, :, None] * normal  # (rows, b, 2)
    h, w = gray.shape
    if pts[..., 0].min() < 0 or pts[..., 1].min() < 0 or pts[..., 0].max() > w - 1 or pts[..., 1].max() > h - 1:
        return None
    maps = pts.astype(np.float32)
    return cv2.remap(gray, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR).astype(np.float64)


def find_tip(gray: np.ndarray, core: CoreBlob, behind_px: np.ndarray, config: SegmentationConfig,
             px_per_m: float) -> TipEstimate:
    """The free end of the rod beyond its last core ``core``.

    The rod is followed from the last core (from its far end when the rod goes on in host material,
    from its middle when the core reaches the tip, as in the fully doped specimen) by cross profiles
    until it ends. The end is then measured by areas, with no threshold: in a frame aligned with the
    rod's end, the rod's area beyond a line a little inside it divided by its width there is the
    distance to the end face, exact for a blurred, noisy flat end at any tilt; the lateral position is
    the rod's centroid extrapolated to that distance. The result estimates the end of the centreline
    (the centre of the end face; a rounded end gives the centre of the flat end of equal area).

    Args:
        gray: (H, W) uint8 frame.
        core: the core nearest the tip.
        behind_px: a point on the clamp's side of ``core`` (the previous core, or the clamp).
        config: nominal geometry.
        px_per_m: image scale.
    """
    w_px = config.rod_width_m * px_per_m
    e_long, e_short = np.asarray(core.axis, float), np.asarray(core.normal, float)
    c0, c1, c2 = (float(c) for c in core.centreline_coef)
    if np.dot(core.centroid_px - np.asarray(behind_px, float), e_long) < 0:
        e_long, c1 = -e_long, -c1
    core_end_m = config.core_centres_m[-1] + 0.5 * config.core_length_m
    gap_m = config.rod_length_m - core_end_m  # host material between the last core and the tip
    host_tip = gap_m > 0.001
    a0 = (0.5 * config.core_length_m + min(0.0006, 0.3 * gap_m)) * px_per_m if host_tip else 0.0
    tip_len_m = gap_m if host_tip else config.core_length_m  # length of uniform material at the end
    start = core.centroid_px + a0 * e_long + (c0 + c1 * a0 + c2 * a0 * a0) * e_short
    tangent = _unit(e_long + (c1 + 2.0 * c2 * a0) * e_short)
    outside = TipEstimate.missing("tip outside the frame (or too near its border to measure)")

    # levels of the rod's end material and of the background around the start
    b_px = np.arange(-1.5 * w_px, 1.5 * w_px + 0.25, 0.5)
    prof = _cross_profile(gray, start, tangent, b_px, np.array([-1.0, 0.0, 1.0]))
    if prof is None:
        return outside
    prof = prof.mean(axis=0)
    rod_level = float(np.median(prof[np.abs(b_px) < 0.25 * w_px]))
    bg_level = float(np.median(prof[np.abs(b_px) > 0.9 * w_px]))
    if abs(rod_level - bg_level) < 0.5 * config.min_contrast:
        return TipEstimate.missing(
            f"tip not found: the rod's end is only {abs(rod_level - bg_level):.0f} grey levels from the "
            "background (a dark rod needs a light background, a white one any other)")

    # follow the rod until it ends
    step = max(2.0, 0.25 * w_px)
    remaining_px = (config.rod_length_m * px_per_m - a0 - config.core_centres_m[-1] * px_per_m)
    point = start
    for _ in range(int(math.ceil((remaining_px + 2.0 * w_px) / step)) + 1):
        ahead = point + step * tangent
        prof = _cross_profile(gray, ahead, tangent, b_px, np.array([-1.0, 0.0, 1.0]))
        if prof is None:
            return outside
        f = np.clip((prof.mean(axis=0) - bg_level) / (rod_level - bg_level), 0.0, 1.0)
        if 0.5 * f.sum() < 0.5 * w_px:
            break
        nxt = ahead + float((f * b_px).sum() / f.sum()) * np.array([-tangent[1], tangent[0]])
        tangent, point = _unit(nxt - point), nxt
    else:
        return TipEstimate.missing("tip not found: the rod goes on beyond its length (something touches its end?)")
    rows = np.arange(0.0, step + 3.0, 1.0)
    prof = _cross_profile(gray, point, tangent, b_px, rows)
    if prof is None:
        return outside
    width = 0.5 * np.clip((prof - bg_level) / (rod_level - bg_level), 0.0, 1.0).sum(axis=1)
    below = np.nonzero(width < 0.5 * w_px)[0]
    j = int(below[0]) if below.size else rows.size - 1
    end_a = rows[j] if j == 0 else rows[j - 1] + (width[j - 1] - 0.5 * w_px) / max(width[j - 1] - width[j], 1e-9)

    # measure the end by areas, twice (the second time aligned with the first's result)
    margin = 3.0 + 0.15 * w_px
    ell = max(4.0, min(0.001, 0.6 * tip_len_m) * px_per_m)
    result = outside
    for _ in range(2):
        result, point, tangent, end_a = _tip_by_areas(gray, point, tangent, end_a, w_px, margin, ell, config)
        if not result.found:
            return result
    return result


def _tip_by_areas(gray: np.ndarray, point: np.ndarray, tangent: np.ndarray, end_a: float, w_px: float,
                  margin: float, ell: float, config: SegmentationConfig
                  ) -> tuple[TipEstimate, np.ndarray, np.ndarray, float]:
    """One area measurement of the end near ``point + end_a * tangent`` (see :func:`find_tip`)."""
    fail = TipEstimate.missing("tip outside the frame (or too near its border to measure)")
    normal = np.array([-tangent[1], tangent[0]])
    a_ref = end_a - margin
    far = end_a + margin + 2.0
    band, outer = 0.5 * w_px + margin, 1.5 * w_px + margin
    corners = np.array([point + a * tangent + b * normal for a in (a_ref - ell - 1.0, far + 0.5 * w_px + 1.0)
                        for b in (-outer - 1.0, outer + 1.0)])
    h, w = gray.shape
    u0, v0 = np.floor(corners.min(axis=0)).astype(int)
    u1, v1 = np.ceil(corners.max(axis=0)).astype(int) + 1
    if u0 < 0 or v0 < 0 or u1 > w or v1 > h:
        return fail, point, tangent, end_a
    roi = gray[v0:v1, u0:u1].astype(np.float64)
    du = np.arange(u0, u1, dtype=np.float64) - point[0]
    dv = np.arange(v0, v1, dtype=np.float64) - point[1]
    da = du[None, :] * tangent[0] + dv[:, None] * tangent[1]
    db = du[None, :] * normal[0] + dv[:, None] * normal[1]
    adb = np.abs(db)
    in_range = (da > a_ref - ell) & (da < far + 0.5 * w_px)
    bg = in_range & (adb < outer) & ((adb > band + 2.0) | (da > far))
    if bg.sum() < 20:
        return fail, point, tangent, end_a
    # background: a plane fitted to the pixels around the end
    x, y, z = da[bg], db[bg], roi[bg]
    design = np.stack([np.ones_like(x), x, y], axis=1)
    coef = np.linalg.solve(design.T @ design, design.T @ z)
    background = coef[0] + coef[1] * da + coef[2] * db
    slab_w = np.clip(da - (a_ref - ell) + 0.5, 0.0, 1.0) * np.clip(a_ref - da + 0.5, 0.0, 1.0) * (adb < band)
    centre = (slab_w > 0.99) & (adb < 0.25 * w_px)
    if centre.sum() < 4:
        return fail, point, tangent, end_a
    contrast = float(np.median(roi[centre] - background[centre]))
    if abs(contrast) < 0.5 * config.min_contrast:
        return TipEstimate.missing("tip not found: the rod's end has too little contrast"), point, tangent, end_a
    f = (roi - background) / contrast
    beyond_w = np.clip(da - a_ref + 0.5, 0.0, 1.0) * (da < far) * (adb < band)
    width = float((f * slab_w).sum()) / ell
    if not 0.6 * w_px < width < 1.6 * w_px:
        return TipEstimate.missing(
            f"tip not found: the rod is {width / w_px * config.rod_width_m * 1e3:.2f} mm wide near its end, "
            f"expected {config.rod_width_m * 1e3:.2f} mm"), point, tangent, end_a
    tip_a = a_ref + float((f * beyond_w).sum()) / width
    if abs(tip_a - end_a) > margin:
        return TipEstimate.missing("tip not found: the rod's end is not a clean end"), point, tangent, end_a
    # lateral: the rod's centroid in the two halves of the slab, extrapolated to the end
    half_near = slab_w * np.clip(da - (a_ref - 0.5 * ell) + 0.5, 0.0, 1.0)  # soft: no row split in two
    half_far = slab_w - half_near
    fb_near, fb_far = f * half_near, f * half_far
    c_near = float((fb_near * db).sum() / fb_near.sum())
    c_far = float((fb_far * db).sum() / fb_far.sum())
    slope = (c_near - c_far) / (0.5 * ell)
    c_tip = c_near + slope * (tip_a - (a_ref - 0.25 * ell))
    tip = point + tip_a * tangent + c_tip * normal
    new_tangent = _unit(tangent + slope * normal)
    new_point = point + (a_ref - 0.5 * ell) * tangent + 0.5 * (c_near + c_far) * normal
    new_end = float(np.dot(tip - new_point, new_tangent))
    return TipEstimate(True, STATUS_OK, tip, new_tangent, width), new_point, new_tangent, new_end


@dataclass
class Measurement:
    """Deflections of one frame (SI, tentacle_base); NaN everywhere when not valid.

    The tip is measured separately: ``tip_found`` False (``tip_dx_m``/``tip_dy_m`` NaN, the reason in
    ``tip_status`` and appended to ``status``) leaves a valid measurement of the cores valid.
    """

    valid: bool
    status: str
    dx_m: np.ndarray
    dy_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    confidence: np.ndarray
    cores_px: np.ndarray  # (K, 2)
    tip_dx_m: float = math.nan
    tip_dy_m: float = math.nan
    px_per_m: float = math.nan
    elapsed_s: float = 0.0
    extra: dict = field(default_factory=dict)
    tip_found: bool = False
    tip_status: str = "tip not measured"
    tip_px: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))

    @classmethod
    def invalid(cls, n: int, status: str, px_per_m: float = math.nan, **kw: object) -> Measurement:
        """A measurement that says why it failed and carries no numbers."""
        nan = np.full(n, np.nan)
        return cls(False, status, nan.copy(), nan.copy(), nan.copy(), nan.copy(), np.zeros(n),
                   np.full((n, 2), np.nan), px_per_m=px_per_m, **kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Reference:
    """The unactuated tentacle as measured in the reference frame."""

    cores_px: np.ndarray  # (K, 2)
    camera: PlanarCamera
    frame_shape: tuple[int, int]
    tip: TipEstimate = field(default_factory=lambda: TipEstimate.missing("tip not measured"))


class DeflectionMeter:
    """Measures core deflections relative to a reference frame taken with the field off.

    Args:
        config: nominal geometry and thresholds.
        px_per_m: image scale; 0 finds it from the calibration square in the reference frame.
        reference_square_m: side of the calibration square, m.
    """

    def __init__(self, config: SegmentationConfig, px_per_m: float = 0.0, reference_square_m: float = 0.005) -> None:
        if px_per_m < 0 or not math.isfinite(px_per_m):
            raise ValueError(f"px_per_m must be >= 0 (0: from the calibration square), got {px_per_m}")
        self.config = config
        self.px_per_m = float(px_per_m)
        self.reference_square_m = float(reference_square_m)
        self.reference: Reference | None = None

    @property
    def has_reference(self) -> bool:
        return self.reference is not None

    def reset(self) -> None:
        """Forget the reference frame (and the scale found in it)."""
        self.reference = None

    def _cores(self, gray: np.ndarray, px_per_m: float, start_px: np.ndarray | None) -> list[CoreBlob]:
        """The cores in order along the rod; raises FrameError when they are not all there."""
        n = self.config.n_cores
        blobs = [b for b in find_cores(gray, self.config, px_per_m) if b.confidence >= self.config.min_confidence]
        if len(blobs) != n:
            raise FrameError(f"found {len(blobs)} core(s), expected {n}: is the whole tentacle in view and lit?")
        if start_px is None:  # straight pose: the top-most core is next to the clamp
            start_px = min((b.point_px for b in blobs), key=lambda p: p[1])
        blobs = order_along_rod(blobs, start_px)
        for i, b in enumerate(blobs):
            if b.touches_border:
                raise FrameError(f"core {i + 1} touches the image border: the rod leaves the frame")
        spacing_m = np.diff(self.config.core_centres_m)
        for i, arc_m in enumerate(spacing_m):
            chord_px = float(np.linalg.norm(blobs[i + 1].point_px - blobs[i].point_px))
            if chord_px > 1.1 * arc_m * px_per_m + 3.0 or chord_px < 0.3 * arc_m * px_per_m:
                raise FrameError(
                    f"cores {i + 1} and {i + 2} are {chord_px / px_per_m * 1e3:.1f} mm apart, "
                    f"the rod allows at most {arc_m * 1e3:.1f} mm: a foreign dark blob in view?"
                )
        return blobs

    def capture_reference(self, frame: np.ndarray) -> Measurement:
        """Take ``frame`` (field off, tentacle hanging straight) as the reference.

        Returns a valid measurement of zero deflection when the reference was taken, otherwise an
        invalid one whose status says why (the previous reference, if any, is kept).
        """
        t0 = time.perf_counter()
        n = self.config.n_cores
        try:
            gray = to_gray(frame)
            check_exposure(gray)
            scale = self.px_per_m
            if scale <= 0:
                scale = find_reference_square(gray, self.reference_square_m).px_per_m
            blobs = self._cores(gray, scale, None)
        except (FrameError, CalibrationError) as exc:
            return Measurement.invalid(n, f"reference not taken: {exc}", elapsed_s=time.perf_counter() - t0)
        cores = np.array([b.centroid_px for b in blobs])  # SPEC §1: the PoI is the core's centroid
        origin = origin_from_straight_pose(cores, np.asarray(self.config.core_centres_m), scale)
        tip = self._tip(gray, blobs, scale, np.asarray(origin))
        self.reference = Reference(cores, PlanarCamera(scale, origin), gray.shape, tip)
        return self._result(blobs, tip, time.perf_counter() - t0)

    def measure(self, frame: np.ndarray) -> Measurement:
        """Deflections of the cores in ``frame`` relative to the reference frame."""
        t0 = time.perf_counter()
        n = self.config.n_cores
        ref = self.reference
        if ref is None:
            return Measurement.invalid(n, "no reference frame: capture one with the field off")
        try:
            gray = to_gray(frame)
            if gray.shape != ref.frame_shape:
                raise FrameError(
                    f"frame is {gray.shape[1]}x{gray.shape[0]} px but the reference was "
                    f"{ref.frame_shape[1]}x{ref.frame_shape[0]}: capture a new reference"
                )
            check_exposure(gray)
            blobs = self._cores(gray, ref.camera.px_per_m, np.asarray(ref.camera.origin_px))
        except FrameError as exc:
            return Measurement.invalid(n, str(exc), ref.camera.px_per_m, elapsed_s=time.perf_counter() - t0)
        tip = self._tip(gray, blobs, ref.camera.px_per_m, np.asarray(ref.camera.origin_px))
        return self._result(blobs, tip, time.perf_counter() - t0)

    def _tip(self, gray: np.ndarray, blobs: list[CoreBlob], px_per_m: float, origin_px: np.ndarray) -> TipEstimate:
        """The tip beyond the last core (never raises: a failure is a status)."""
        behind = blobs[-2].point_px if len(blobs) > 1 else origin_px
        try:
            return find_tip(gray, blobs[-1], behind, self.config, px_per_m)
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError, cv2.error) as exc:  # a degenerate end
            return TipEstimate.missing(f"tip not found: {exc}")

    def _result(self, blobs: list[CoreBlob], tip: TipEstimate, elapsed_s: float) -> Measurement:
        ref = self.reference
        assert ref is not None
        cam = ref.camera
        cores = np.array([b.centroid_px for b in blobs])  # SPEC §1: the PoI is the core's centroid
        xy = cam.to_metres(cores)
        d_px = cores - ref.cores_px
        tip_status = tip.status
        if tip.found and not ref.tip.found:
            tip_status = f"tip not in the reference ({ref.tip.status}): capture a new reference"
        tip_found = tip.found and ref.tip.found
        d_tip = (tip.tip_px - ref.tip.tip_px) if tip_found else np.full(2, np.nan)
        return Measurement(
            valid=True,
            status=STATUS_OK if tip_found else f"{STATUS_OK}; {tip_status}",
            dx_m=d_px[:, 0] / cam.px_per_m,
            dy_m=-d_px[:, 1] / cam.px_per_m,
            x_m=xy[:, 0],
            y_m=xy[:, 1],
            confidence=np.array([b.confidence for b in blobs]),
            cores_px=cores,
            tip_dx_m=float(d_tip[0]) / cam.px_per_m,
            tip_dy_m=-float(d_tip[1]) / cam.px_per_m,
            px_per_m=cam.px_per_m,
            elapsed_s=elapsed_s,
            tip_found=tip_found,
            tip_status=STATUS_OK if tip_found else tip_status,
            tip_px=tip.tip_px.copy() if tip.found else np.full(2, np.nan),
        )


def annotate(frame: np.ndarray, result: Measurement, reference: Reference | None, scale: float = 1.0) -> np.ndarray:
    """A BGR debug image: reference cores (blue), measured cores (green), deflections, status text."""
    gray = to_gray(frame)
    image = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    if scale != 1.0:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    size = max(4, int(round(0.02 * min(image.shape[:2]))))

    def pt(p: np.ndarray) -> tuple[int, int]:
        return int(round(p[0] * scale)), int(round(p[1] * scale))

    if reference is not None:
        for p in reference.cores_px:
            cv2.drawMarker(image, pt(p), (255, 128, 0), cv2.MARKER_CROSS, size, 1, cv2.LINE_AA)
    if reference is not None and reference.tip.found:
        cv2.drawMarker(image, pt(reference.tip.tip_px), (255, 128, 0), cv2.MARKER_DIAMOND, size, 1, cv2.LINE_AA)
    if result.valid and np.all(np.isfinite(result.tip_px)):
        cv2.drawMarker(image, pt(result.tip_px), (0, 200, 0), cv2.MARKER_DIAMOND, size, 2, cv2.LINE_AA)
        if result.tip_found:
            text = f"tip: dx {result.tip_dx_m * 1e3:+.2f} mm"
            cv2.putText(image, text, (pt(result.tip_px)[0] + size, pt(result.tip_px)[1] + size),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 160, 0), 1, cv2.LINE_AA)
    if result.valid:
        for k, p in enumerate(result.cores_px):
            cv2.drawMarker(image, pt(p), (0, 200, 0), cv2.MARKER_TILTED_CROSS, size, 2, cv2.LINE_AA)
            text = f"{k + 1}: dx {result.dx_m[k] * 1e3:+.2f} mm"
            cv2.putText(image, text, (pt(p)[0] + size, pt(p)[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 160, 0), 1, cv2.LINE_AA)
    colour = (0, 160, 0) if result.valid else (0, 0, 230)
    cv2.putText(image, result.status[:90], (8, image.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return image
