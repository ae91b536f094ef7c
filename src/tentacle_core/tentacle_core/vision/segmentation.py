"""Measure a tentacle's deflections in camera frames (no rclpy).

Two kinds of rod (``SegmentationConfig.rod_kind``):

* ``cores``: dark magnetised cores inside the rod (lighter or darker than its background). Each core
  is found as a dark band *inside* the rod (a black top-hat a little wider than a core) and its
  point is the darkness-weighted centroid of its silhouette, to sub-pixel precision.
* ``uniform``: a rod whose cores do not show (or that is magnetic along its whole length), round or
  a twisted ribbon. Its points of interest lie at arc-length stations of the traced centreline
  (the scene's core centres by default); each is the mean of the centreline over the station's arc
  (a core's length), which is the core centroid of docs/contract.md for a core centred on the station.

For both, the rod itself is followed (:mod:`tentacle_core.vision.rod`): the rod component attached to
the clamp, its centreline traced from the clamp by cross-profiles against the local background and
resampled by arc length, and its free end (the tip) where the centreline ends, accepted only if
background continues beyond it and the traced length agrees with the reference's (a neck or a fleck
never ends the rod: the trace looks past it).

**Geometry measured, not assumed.** The reference frame (field off, rod hanging straight) gives the
clamp point and the hanging direction, so a rolled camera still measures ``tentacle_base`` (x across
the hanging direction, y up) right. The configured ``hangs_towards`` says which way the rod hangs in
the image; a rod hanging another way (an upside-down or sideways camera) is refused with the reason.
Cores are ordered by their arc length along the traced rod from the clamp, never by image position,
so segments are never reported reversed.

**Scale and lens.** In order: a lens calibration with a board in the tentacle's plane (checkerboard
or ChArUco, ``cv2.calibrateCamera``; frames are undistorted first, and the plane's homography also undoes a
tilted camera), ``px_per_m``, the rod's known length in the reference, or the calibration square
(:mod:`tentacle_core.vision.calibration`). The source is named in every measurement's ``status``
(``"ok [scale: ...]"``), so it is recorded in every bag.

**Light.** Saturation is judged on the rod, not over the frame (a clipped white background is
fine); a frame whose background or rod level differs from the reference's gets a warning in its
status; a refusal names the cause.

:class:`DeflectionMeter` holds the reference frame and reports deflections relative to it. A frame it
cannot measure gives ``valid = False`` with the reason in ``status`` and NaN in every number. A tip
that is not found (outside the frame, something touching it, not in the reference) gives NaN tip
numbers with the reason in ``tip_status`` (and after "; " in ``status``): the points stay valid.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from tentacle_core.vision.calibration import (
    CalibrationError,
    LensCalibration,
    PlanarCamera,
    PlaneMapping,
    TentacleFrame,
    find_reference_square,
    local_scale_px_per_m,
)
from tentacle_core.vision.rod import (
    HANGING_DIRECTIONS,
    EndEstimate,
    OrientationError,
    RodError,
    RodTrace,
    find_clamp_edge,
    find_free_end,
    find_rod,
    trace_rod,
)

STATUS_OK = "ok"
ROD_KINDS = ("cores", "uniform")


class FrameError(ValueError):
    """A frame cannot be measured (wrong type or shape, black, saturated, no contrast)."""


@dataclass(frozen=True)
class SegmentationConfig:
    """What the segmentation knows of the tentacle (the nominal scene) and its thresholds."""

    core_centres_m: tuple[float, ...] = (0.007, 0.021, 0.035)
    core_length_m: float = 0.007
    core_width_m: float = 0.0015
    rod_width_m: float = 0.002
    rod_length_m: float = 0.042  # 0: not known (measured in the reference; stations scale with it)
    min_contrast: float = 30.0  # grey levels a core must be darker than the rod around it
    min_confidence: float = 0.2  # a core below this is not counted as found
    rod_kind: str = "cores"  # cores or uniform (module docstring)
    stations_m: tuple[float, ...] | None = None  # arc lengths of the points of interest (None: core centres)
    hangs_towards: str = "down"  # image direction the rod hangs towards (down, up, left, right)
    scene_length_m: float = 0.042  # the scene's rod length (stations scale with a rod of another length)

    def __post_init__(self) -> None:
        if self.rod_kind not in ROD_KINDS:
            raise ValueError(f"rod_kind must be one of {ROD_KINDS}, got {self.rod_kind!r}")
        if self.hangs_towards not in HANGING_DIRECTIONS:
            raise ValueError(f"hangs_towards must be one of {sorted(HANGING_DIRECTIONS)}, got {self.hangs_towards!r}")

    @classmethod
    def from_scene(cls, scene: object, **overrides: object) -> SegmentationConfig:
        """The configuration of a :class:`tentacle_core.scene.Scene` (plus overrides)."""
        values: dict[str, object] = dict(
            core_centres_m=tuple(float(c) for c in scene.cores.centres_m),  # type: ignore[attr-defined]
            core_length_m=float(scene.cores.length_m),  # type: ignore[attr-defined]
            core_width_m=float(scene.cores.diameter_m),  # type: ignore[attr-defined]
            rod_width_m=float(scene.host.diameter_m),  # type: ignore[attr-defined]
            rod_length_m=float(scene.length_m),  # type: ignore[attr-defined]
            scene_length_m=float(scene.length_m),  # type: ignore[attr-defined]
        )
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]

    @property
    def n_cores(self) -> int:
        """Points of interest per frame (cores, or stations of a uniform rod)."""
        return len(self.stations_m if self.stations_m is not None else self.core_centres_m)

    def stations_for(self, rod_length_m: float) -> np.ndarray:
        """The stations' arc lengths on a rod of ``rod_length_m`` (the scene's centres scaled to it)."""
        if self.stations_m is not None:
            return np.asarray(self.stations_m, float)
        return np.asarray(self.core_centres_m, float) * (rod_length_m / self.scene_length_m)


@dataclass
class CoreBlob:
    """One core found in a frame (pixel coordinates, pixel centres at integers)."""

    point_px: (
        np.ndarray
    )  # (2,) the core's fitted centreline across from its centroid (ordering only; the PoI is centroid_px)
    centroid_px: np.ndarray  # (2,) darkness-weighted area centroid
    area_px: float
    length_px: float  # extent along the principal axis (sqrt(12) x its standard deviation)
    width_px: float
    contrast: float  # grey levels darker than the rod
    confidence: float
    touches_border: bool
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0]))  # (2,) principal axis (unit)
    normal: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))  # (2,) across it (unit)
    centreline_coef: np.ndarray = field(
        default_factory=lambda: np.zeros(3)
    )  # b = c0 + c1 a + c2 a^2 about the centroid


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
    """Refuse frames that are black, wholly over-exposed or without contrast (the rod is judged later).

    Raises:
        FrameError: with the reason and what to do.
    """
    sample = gray[::3, ::3]  # the levels' distribution, at a ninth of the cost
    hist = cv2.calcHist([sample], [0], None, [256], [0, 256]).ravel()
    cdf = np.cumsum(hist) / float(sample.size)
    p01, p99 = int(np.searchsorted(cdf, 0.01)), int(np.searchsorted(cdf, 0.99))
    if p99 < 20:
        raise FrameError("frame is black: check the light, the lens cap and the exposure")
    if p01 > 235:
        raise FrameError("frame is saturated: reduce the exposure or the light")
    if p99 - p01 < 15:
        raise FrameError("frame has no contrast: check the focus, the exposure and that the tentacle is in view")


def _odd(n: float) -> int:
    k = max(3, int(math.ceil(n)))
    return k if k % 2 else k + 1


def find_cores(
    gray: np.ndarray, config: SegmentationConfig, px_per_m: float, oversized: list[float] | None = None
) -> list[CoreBlob]:
    """Every core-like dark band inside a rod (lighter or darker than its background), in no order.

    The threshold is relative to the darkest bands in view, so a rod a little darker than its
    background (whose own black top-hat is small) does not merge with its cores.

    Args:
        gray: (H, W) uint8 frame.
        config: nominal sizes and thresholds.
        px_per_m: image scale (sets the window sizes).
        oversized: if given, receives the area (in core areas) of every dark band too big for a core.
    """
    core_w_px = config.core_width_m * px_per_m
    factor = max(1, int(core_w_px / 6.0))
    h, w = gray.shape
    small = cv2.resize(gray, (w // factor, h // factor), interpolation=cv2.INTER_AREA) if factor > 1 else gray
    k_small = _odd(1.8 * core_w_px / factor)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k_small, k_small))
    hat = cv2.morphologyEx(small, cv2.MORPH_BLACKHAT, kernel)
    level = max(0.5 * config.min_contrast, 0.4 * float(np.percentile(hat, 99.8)))
    _, mask = cv2.threshold(hat, level, 255, cv2.THRESH_BINARY)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    expected_area = config.core_length_m * config.core_width_m * px_per_m**2
    blobs = []
    for i in range(1, n):
        area = stats[i, cv2.CC_STAT_AREA] * factor**2
        if area / expected_area >= 2.5 and oversized is not None:
            oversized.append(float(area / expected_area))
        if not 0.3 < area / expected_area < 2.5:
            continue
        x, y, bw, bh = (int(v) * factor for v in stats[i, :4])
        blob = _refine(gray, (x, y, x + bw + factor, y + bh + factor), config, px_per_m)
        if blob is not None:
            blobs.append(blob)
    return blobs


def _sorted_at(values: np.ndarray, positions: list[int]) -> list[float]:
    """The values at ``positions`` of ``values`` sorted (uint8: by counting, far cheaper than a sort)."""
    x = np.ravel(values)
    if x.dtype == np.uint8:
        cumulative = np.cumsum(np.bincount(x, minlength=256))
        return [float(v) for v in np.searchsorted(cumulative, positions, side="right")]
    part = np.partition(x, positions)
    return [float(part[i]) for i in positions]


def _percentile(values: np.ndarray, q: float) -> float:
    """``np.percentile(values, q)`` (linear interpolation), exactly, without a full sort."""
    n = int(np.size(values))
    pos = q / 100.0 * (n - 1)
    lo = int(math.floor(pos))
    low, high = _sorted_at(values, [lo, min(lo + 1, n - 1)])
    return low + (pos - lo) * (high - low)


def _median(values: np.ndarray) -> float:
    """``np.median(values)``, exactly, without a full sort."""
    n = int(np.size(values))
    low, high = _sorted_at(values, [(n - 1) // 2, n // 2])
    return 0.5 * (low + high)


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
    # the box inside the padded window: the core is looked for there only
    bx0, by0 = box[0] - x0, box[1] - y0
    bx1, by1 = min(box[2] - x0, hat.shape[1]), min(box[3] - y0, hat.shape[0])
    in_box = hat[by0:by1, bx0:bx1]
    if in_box.size == 0:
        return None
    peak = _percentile(in_box, 97)
    if peak < config.min_contrast:
        return None
    n, labels, stats, _ = cv2.connectedComponentsWithStats((in_box > 0.5 * peak).astype(np.uint8), connectivity=8)
    if n < 2:
        return None
    core = np.zeros(hat.shape, np.uint8)
    core[by0:by1, bx0:bx1] = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    grow = max(2, int(round(0.12 * config.core_width_m * px_per_m)))
    # the core and a ring around it, in a window just large enough for the ring
    gx0, gy0 = max(0, bx0 - grow), max(0, by0 - grow)
    gx1, gy1 = min(hat.shape[1], bx1 + grow), min(hat.shape[0], by1 + grow)
    near_core, near_hat = core[gy0:gy1, gx0:gx1], hat[gy0:gy1, gx0:gx1]
    region = cv2.dilate(near_core, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1)))
    ring = (region > 0) & (near_core == 0)
    floor = _median(near_hat[ring]) if ring.any() else 0.0
    vv, uu = np.nonzero(region)
    weight = np.maximum(near_hat[vv, uu].astype(np.float64) - floor, 0.0)
    vv, uu = vv + gy0, uu + gx0
    total = weight.sum()
    if total <= 0:
        return None
    cu, cv = (weight * uu).sum() / total, (weight * vv).sum() / total
    du, dv = uu - cu, vv - cv
    wdu, wdv = weight * du, weight * dv
    cov = np.array([[(wdu * du).sum(), (wdu * dv).sum()], [(wdu * dv).sum(), (wdv * dv).sum()]]) / total
    evals, evecs = np.linalg.eigh(cov)
    e_long, e_short = evecs[:, 1], evecs[:, 0]
    a = du * e_long[0] + dv * e_long[1]
    b = du * e_short[0] + dv * e_short[1]
    # weighted least squares b = c0 + c1 a + c2 a^2: the core's own centreline; its point at a = 0
    powers = np.stack([np.ones_like(a), a, a * a])
    weighted = powers * weight
    coef = np.linalg.lstsq(weighted @ powers.T, weighted @ b, rcond=None)[0]  # the normal equations, 3x3
    point = np.array([cu + x0, cv + y0]) + coef[0] * e_short
    contrast = _median(near_hat[near_core > 0]) - floor
    area = total / max(contrast, 1e-9)
    length = math.sqrt(12.0 * max(evals[1], 0.0))
    width = area / max(length, 1e-9)
    length_ratio = length / (config.core_length_m * px_per_m)
    width_ratio = width / (config.core_width_m * px_per_m)
    if not (0.6 < length_ratio < 1.4 and 0.45 < width_ratio < 1.8):
        return None
    shape_score = math.exp(-3.0 * (abs(math.log(length_ratio)) + abs(math.log(width_ratio))))
    confidence = min(1.0, contrast / (2.0 * config.min_contrast)) * shape_score
    touches = bool(
        core[0, :].any()
        and y0 == 0
        or core[-1, :].any()
        and y1 == h
        or core[:, 0].any()
        and x0 == 0
        or core[:, -1].any()
        and x1 == w
    )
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


@dataclass
class FrameMeasurement:
    """Deflections of one frame's points of interest (SI, tentacle_base); NaN everywhere when not valid.

    Pixel coordinates are those of the frame as given (distorted, when a lens calibration undistorts
    it for measuring). The tip is measured separately: ``tip_found`` False (``tip_dx_m``/``tip_dy_m``
    NaN, the reason in ``tip_status`` and appended to ``status``) leaves the points valid.
    """

    valid: bool
    status: str
    dx_m: np.ndarray
    dy_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    confidence: np.ndarray
    poi_px: np.ndarray  # (K, 2)
    tip_dx_m: float = math.nan
    tip_dy_m: float = math.nan
    px_per_m: float = math.nan
    elapsed_s: float = 0.0
    extra: dict[str, object] = field(default_factory=dict)
    tip_found: bool = False
    tip_status: str = "tip not measured"
    tip_px: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    centreline_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # resampled by arc length
    scale_source: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def cores_px(self) -> np.ndarray:
        """The points of interest in pixels (the cores' centroids for a cored rod)."""
        return self.poi_px

    @classmethod
    def invalid(cls, n: int, status: str, px_per_m: float = math.nan, **kw: object) -> FrameMeasurement:
        """A measurement that says why it failed and carries no numbers."""
        nan = np.full(n, np.nan)
        return cls(
            False,
            status,
            nan.copy(),
            nan.copy(),
            nan.copy(),
            nan.copy(),
            np.zeros(n),
            np.full((n, 2), np.nan),
            px_per_m=px_per_m,
            **kw,  # type: ignore[arg-type]
        )


@dataclass(frozen=True)
class Reference:
    """The unactuated tentacle as measured in the reference frame (pixels undistorted)."""

    camera: PlanarCamera  # the scale near the rod and the clamp pixel
    frame_shape: tuple[int, int]
    mapping: PlaneMapping
    frame: TentacleFrame
    clamp_px: np.ndarray  # (2,)
    hanging_px: np.ndarray  # (2,) unit image direction from the clamp to the tip
    half_width_px: float  # half the rod's widest apparent width
    stations_m: np.ndarray  # (K,) arc lengths of the points of interest
    traced: bool  # False: the rod itself could not be followed (cores only)
    trace_limit_px: float = math.inf  # a trace longer than this has run past the rod's end
    background: float = math.nan
    contrast: float = math.nan
    rod_length_m: float = math.nan  # traced, clamp to tip (NaN: tip not seen)
    poi_base_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    poi_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    tip_base_m: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    tip: EndEstimate = field(default_factory=lambda: EndEstimate.missing("tip not measured"))
    note: str = ""  # why the rod was not traced

    @property
    def start_offset_px(self) -> float:
        """Traces start this far from the clamp along the hanging direction (clear of the block's blur)."""
        return 4.0

    @property
    def cores_px(self) -> np.ndarray:
        return self.poi_px


@dataclass
class _Points:
    """One frame's points before they become deflections (base coordinates and undistorted pixels)."""

    poi_base: np.ndarray
    poi_px: np.ndarray
    confidence: np.ndarray
    trace: RodTrace | None
    tip: EndEstimate
    tip_base: np.ndarray
    tip_status: str
    length_m: float = math.nan
    warnings: list[str] = field(default_factory=list)


def _principal_direction(points: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """Unit direction of the best line through ``points``, oriented along ``towards``."""
    centred = points - points.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    d = vecs[:, 1]
    return d if float(np.dot(d, towards)) >= 0 else -d


def _end_unlike_reference(end: EndEstimate, reference_end: EndEstimate) -> str:
    """Why a frame's end cannot be this rod's ("" when it can): an end keeps its shape as the rod bends,
    so one that narrows over a length unlike the reference's was fitted on something else (rows
    swept along the rod where a cable crossed its last stretch: a square cut 1 mm off a 2 mm taper)."""
    if not (end.found and reference_end.found):
        return ""
    here, there = end.narrowing_px, reference_end.narrowing_px
    if not (math.isfinite(here) and math.isfinite(there)):
        return ""
    blur = end.side_blur_px if math.isfinite(end.side_blur_px) else 1.0
    if abs(here - there) <= max(0.5 * max(here, there), 3.0 * blur + 4.0):
        return ""
    return f"its end narrows over {here:.0f} px here and {there:.0f} px in the reference"


class DeflectionMeter:
    """Measures deflections relative to a reference frame taken with the field off.

    Args:
        config: nominal geometry, rod kind, orientation and thresholds.
        px_per_m: image scale; 0: from another source (see the module docstring).
        reference_square_m: side of the calibration square, m.
        lens: a lens calibration (frames are undistorted; with a plane, it also gives the scale).
        scale_from_rod_length: take the scale from the rod's known length (``config.rod_length_m``)
            in the reference (when ``px_per_m`` is 0 and the lens has no plane).
        roi_px: (u0, v0, u1, v1) where the reference looks for the rod (None: the whole frame).
        clamp_px: (u, v) the clamp, pointed at by the operator when the reference is ambiguous (None: found).
    """

    def __init__(
        self,
        config: SegmentationConfig,
        px_per_m: float = 0.0,
        reference_square_m: float = 0.005,
        lens: LensCalibration | None = None,
        scale_from_rod_length: bool = False,
        roi_px: tuple[int, int, int, int] | None = None,
        clamp_px: tuple[float, float] | None = None,
    ) -> None:
        if px_per_m < 0 or not math.isfinite(px_per_m):
            raise ValueError(f"px_per_m must be >= 0 (0: from the calibration square), got {px_per_m}")
        if scale_from_rod_length and not config.rod_length_m > 0:
            raise ValueError("a scale from the rod's length needs rod_length_m > 0")
        self.config = config
        self.px_per_m = float(px_per_m)
        self.reference_square_m = float(reference_square_m)
        self.lens = lens
        self.scale_from_rod_length = bool(scale_from_rod_length)
        if roi_px is not None and not (len(roi_px) == 4 and 0 <= roi_px[0] < roi_px[2] and 0 <= roi_px[1] < roi_px[3]):
            raise ValueError(f"roi_px must be (u0, v0, u1, v1) with u0 < u1 and v0 < v1, got {roi_px}")
        self.roi_px = None if roi_px is None else tuple(int(v) for v in roi_px)
        if clamp_px is not None and not (len(clamp_px) == 2 and all(math.isfinite(float(v)) for v in clamp_px)):
            raise ValueError(f"clamp_px must be (u, v), two finite pixel coordinates, got {clamp_px}")
        self.clamp_px = None if clamp_px is None else np.asarray(clamp_px, float)
        self.reference: Reference | None = None

    @property
    def has_reference(self) -> bool:
        return self.reference is not None

    def reset(self) -> None:
        """Forget the reference frame (and the scale found in it)."""
        self.reference = None

    # --- frames ---------------------------------------------------------------------------------

    def _prepare(self, frame: np.ndarray) -> np.ndarray:
        gray = frame if frame.ndim == 2 and frame.dtype == np.uint8 else to_gray(frame)
        check_exposure(gray)
        if self.lens is not None:
            try:
                gray = self.lens.undistort(gray)
            except CalibrationError as exc:
                raise FrameError(str(exc)) from exc
        return gray

    def _to_frame_px(self, uv: np.ndarray) -> np.ndarray:
        """Undistorted pixels -> the pixels of the frame as given."""
        return self.lens.distort_points(uv) if self.lens is not None else np.asarray(uv, float)

    # --- the reference --------------------------------------------------------------------------

    def capture_reference(self, frame: np.ndarray) -> FrameMeasurement:
        """Take ``frame`` (field off, tentacle hanging straight) as the reference.

        Returns a valid measurement of zero deflection when the reference was taken, otherwise an
        invalid one whose status says why (the previous reference, if any, is kept).
        """
        t0 = time.perf_counter()
        n = self.config.n_cores
        try:
            gray = self._prepare(frame)
            reference = self._locate(gray)
            points = self._points(gray, reference)
        except (FrameError, CalibrationError, RodError) as exc:
            return FrameMeasurement.invalid(n, f"reference not taken: {exc}", elapsed_s=time.perf_counter() - t0)
        length = math.nan
        if points.tip.found:
            length = points.length_m
        self.reference = replace(
            reference,
            poi_base_m=points.poi_base,
            poi_px=points.poi_px,
            tip=points.tip,
            tip_base_m=points.tip_base,
            rod_length_m=length,
            background=points.trace.background if points.trace else math.nan,
        )
        return self._result(points, time.perf_counter() - t0)

    def _locate(self, gray: np.ndarray) -> Reference:
        """Clamp, hanging direction, scale and stations from the straight reference frame."""
        config = self.config
        try:
            return self._locate_by_rod(gray)
        except OrientationError:
            raise
        except RodError as exc:
            if config.rod_kind != "cores":
                raise
            note = str(exc)
        # a cored rod whose host does not show: the cores alone, hanging as configured
        mapping = self._scale(gray, None, None)
        down = np.asarray(HANGING_DIRECTIONS[config.hangs_towards])
        blobs = self._find_cores(gray, mapping.px_per_m)
        blobs.sort(key=lambda blob: float(np.dot(blob.centroid_px, down)))
        poi_m = mapping.to_plane(np.array([b.centroid_px for b in blobs]))
        hanging_m = _principal_direction(poi_m, mapping.to_plane(down) - mapping.to_plane(np.zeros(2)))
        stations = config.stations_for(config.rod_length_m if config.rod_length_m > 0 else config.scene_length_m)
        clamp_m = (poi_m - stations[:, None] * hanging_m).mean(axis=0)
        clamp_px = mapping.to_image(clamp_m)
        hanging_px = _principal_direction(np.array([b.centroid_px for b in blobs]), down)
        half = 0.5 * config.rod_width_m * mapping.px_per_m + 2.0
        # a clamp block seen at the far end, none at the near one: the camera is upside down
        length_px = (config.rod_length_m if config.rod_length_m > 0 else config.scene_length_m) * mapping.px_per_m
        near = find_clamp_edge(gray, clamp_px + 4.0 * hanging_px, hanging_px, half)
        far = find_clamp_edge(gray, clamp_px + (length_px - 4.0) * hanging_px, -hanging_px, half)
        if far is not None and near is None:
            raise OrientationError(
                f"the cores hang from a clamp at the far end: is the camera upside down or "
                f"rotated? set hangs_towards (now {config.hangs_towards})"
            )
        return Reference(
            PlanarCamera(mapping.px_per_m, (float(clamp_px[0]), float(clamp_px[1]))),
            gray.shape,
            mapping,
            TentacleFrame(clamp_m, hanging_m),
            clamp_px,
            hanging_px,
            half,
            stations,
            False,
            note=note,
        )

    def _locate_by_rod(self, gray: np.ndarray) -> Reference:
        config = self.config
        roi = None
        if self.roi_px is not None:
            h, w = gray.shape
            u0, v0, u1, v1 = self.roi_px
            roi = (min(u0, w - 1), min(v0, h - 1), min(u1, w), min(v1, h))
        clamp = (
            self.clamp_px if self.clamp_px is None or self.lens is None else self.lens.undistort_points(self.clamp_px)
        )
        sighting = find_rod(gray, config.hangs_towards, roi, clamp)
        half = 0.5 * sighting.max_width_px + 1.0
        rough = sighting.free_end_px - sighting.clamp_end_px
        span_px = float(np.linalg.norm(rough))
        back = trace_rod(gray, sighting.free_end_px, -rough, half, 1.5 * span_px + 10.0 * half)
        along = back.points_px[::-1]
        hanging_px = _principal_direction(along, rough)
        clamp_px = self._clamp_point(gray, back, hanging_px, half)
        start = clamp_px + 4.0 * hanging_px
        forward = trace_rod(gray, start, hanging_px, half, 1.5 * span_px + 10.0 * half, contrast=back.contrast)
        tip = find_free_end(gray, forward, half)
        mapping = self._scale(gray, clamp_px, tip)
        points_m = mapping.to_plane(forward.points_px)
        hanging_m = _principal_direction(points_m, points_m[-1] - points_m[0])
        clamp_m = mapping.to_plane(clamp_px)
        if config.rod_length_m > 0:
            rod_length = config.rod_length_m
            if tip.found and "rod length" not in mapping.source:
                # the tip is measured precisely, the clamp block's edge less so: the clamp lies a rod's length above the tip
                clamp_m = mapping.to_plane(tip.end_px) - rod_length * hanging_m
        elif tip.found:
            rod_length = float(np.dot(mapping.to_plane(tip.end_px) - clamp_m, hanging_m))
        else:
            raise RodError(f"the rod's length is not known and its tip is not seen in the reference ({tip.status})")
        stations = config.stations_for(rod_length)
        if config.rod_kind == "cores":
            blobs = self._cores_on_trace(gray, forward, mapping.px_per_m) or self._find_cores(
                gray, mapping.px_per_m, forward, half
            )
            blobs.sort(key=lambda blob: float(np.dot(blob.centroid_px - clamp_px, hanging_px)))
            poi_m = mapping.to_plane(np.array([b.centroid_px for b in blobs]))
            clamp_m = (poi_m - stations[:, None] * hanging_m).mean(axis=0)
        clamp_px = mapping.to_image(clamp_m)
        return Reference(
            PlanarCamera(mapping.px_per_m, (float(clamp_px[0]), float(clamp_px[1]))),
            gray.shape,
            mapping,
            TentacleFrame(clamp_m, hanging_m),
            clamp_px,
            hanging_px,
            half,
            stations,
            True,
            1.5 * span_px + 10.0 * half,
            contrast=forward.contrast,
        )

    def _clamp_point(self, gray: np.ndarray, back: RodTrace, hanging_px: np.ndarray, half: float) -> np.ndarray:
        """Where the rod leaves the clamp: the block's edge, or the rod's own end there, on the rod's axis."""
        near = back.points_px[-1]
        edge = find_clamp_edge(gray, near, hanging_px, half)
        if edge is None:
            end = find_free_end(gray, back, half, max_narrowing_px=half)
            edge = end.end_px if end.found else near
        axis_point = back.points_px.mean(axis=0)
        return axis_point + float(np.dot(edge - axis_point, hanging_px)) * hanging_px

    def _scale(self, gray: np.ndarray, clamp_px: np.ndarray | None, tip: EndEstimate | None) -> PlaneMapping:
        """The image scale and where it came from (module docstring: Scale and lens)."""
        lens = self.lens
        if lens is not None and lens.plane_homography is not None:
            at = clamp_px if clamp_px is not None else np.array([gray.shape[1] / 2.0, gray.shape[0] / 2.0])
            scale = local_scale_px_per_m(lens.plane_homography, at)
            return PlaneMapping(
                scale,
                f"checkerboard plane, lens RMS {lens.rms_px:.2f} px over {lens.views} views, {scale / 1e3:.2f} px/mm",
                lens.plane_homography,
            )
        if self.px_per_m > 0:
            return PlaneMapping(self.px_per_m, f"px_per_m {self.px_per_m / 1e3:.2f} px/mm")
        if self.scale_from_rod_length:
            if tip is None or clamp_px is None or not tip.found:
                why = tip.status if tip is not None else "the rod is not traced"
                raise RodError(f"the scale from the rod's length needs its tip in the reference ({why})")
            length_px = float(np.linalg.norm(tip.end_px - clamp_px))
            scale = length_px / self.config.rod_length_m
            return PlaneMapping(
                scale, f"rod length {self.config.rod_length_m * 1e3:.1f} mm in the reference, {scale / 1e3:.2f} px/mm"
            )
        square = find_reference_square(gray, self.reference_square_m)
        return PlaneMapping(
            square.px_per_m,
            f"calibration square {self.reference_square_m * 1e3:.1f} mm, {square.px_per_m / 1e3:.2f} px/mm",
        )

    # --- the points of a frame ------------------------------------------------------------------

    def _find_cores(
        self, gray: np.ndarray, px_per_m: float, trace: RodTrace | None = None, half_width_px: float = 0.0
    ) -> list[CoreBlob]:
        """Exactly the configured number of confident cores (on the traced rod, if given), or a
        FrameError naming the cause."""
        n = self.config.n_cores
        oversized: list[float] = []
        blobs = [
            b for b in find_cores(gray, self.config, px_per_m, oversized) if b.confidence >= self.config.min_confidence
        ]
        if trace is not None and len(trace.points_px) > 2:
            blobs = [
                b
                for b in blobs
                if float(np.min(np.linalg.norm(trace.points_px - b.centroid_px, axis=1))) < half_width_px + 3.0
            ]
        if len(blobs) != n:
            hint = ": is the whole tentacle in view and lit?"
            if oversized and len(blobs) < n:
                hint = (
                    f"; a dark band {max(oversized):.0f}x a core's area is in view: a uniform rod? "
                    "set rod_kind: uniform"
                )
            raise FrameError(f"found {len(blobs)} core(s), expected {n}{hint}")
        for i, b in enumerate(blobs):
            if b.touches_border:
                raise FrameError(f"a core touches the image border: the rod leaves the frame (core {i + 1} found)")
        return blobs

    def _points(self, gray: np.ndarray, ref: Reference) -> _Points:
        """The points of interest, the centreline and the tip of one (undistorted) frame."""
        config = self.config
        mapping, frame = ref.mapping, ref.frame
        warnings: list[str] = []
        trace = None
        arc_m = points_base = np.zeros(0)
        if ref.traced:
            start = ref.clamp_px + ref.start_offset_px * ref.hanging_px
            limit = ref.trace_limit_px
            if math.isfinite(ref.rod_length_m):
                limit = 1.25 * ref.rod_length_m * mapping.px_per_m + 4.0 * ref.half_width_px
            try:
                trace = trace_rod(gray, start, ref.hanging_px, ref.half_width_px, limit, contrast=ref.contrast)
            except RodError as exc:
                raise FrameError(f"{exc}") from exc
            if trace.saturated_fraction > 0.05:
                raise FrameError(
                    f"the rod is saturated ({trace.saturated_fraction:.0%} of its pixels clipped): "
                    "reduce the exposure or the light"
                )
            if trace.contrast < 0.4 * ref.contrast:
                raise FrameError(
                    f"the rod is only {trace.contrast:.0f} grey levels from its background "
                    f"({ref.contrast:.0f} in the reference): the light or the exposure changed"
                )
            if math.isfinite(ref.background) and abs(trace.background - ref.background) > max(
                8.0, 0.06 * ref.background
            ):
                warnings.append(
                    f"exposure differs from the reference (background {trace.background:.0f}, "
                    f"reference {ref.background:.0f})"
                )
            points_m = mapping.to_plane(trace.points_px)
            points_base = frame.to_base(points_m)
            steps = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
            arc_m = float(np.linalg.norm(points_m[0] - frame.clamp_m)) + np.concatenate([[0.0], np.cumsum(steps)])
        if config.rod_kind == "cores":
            blobs = self._cores_on_trace(gray, trace, mapping.px_per_m) if trace is not None else None
            if blobs is None:
                blobs = self._find_cores(gray, mapping.px_per_m, trace, ref.half_width_px)
            blobs = self._order_cores(blobs, ref, trace, arc_m)
            poi_px = np.array([b.centroid_px for b in blobs])  # docs/contract.md: the PoI is the core's centroid
            poi_base = frame.to_base(mapping.to_plane(poi_px))
            confidence = np.array([b.confidence for b in blobs])
        else:
            assert trace is not None
            half_arc = 0.5 * config.core_length_m
            needed = float(ref.stations_m[-1]) + half_arc
            if arc_m[-1] < needed - 0.5 / mapping.px_per_m:
                raise FrameError(
                    f"the rod was followed only {arc_m[-1] * 1e3:.1f} mm from the clamp (it "
                    f"{_ENDINGS[trace.ended]}); the last point of interest needs {needed * 1e3:.1f} mm"
                )
            poi_base = np.array(
                [
                    np.stack(
                        [np.interp(q, arc_m, points_base[:, 0]), np.interp(q, arc_m, points_base[:, 1])], axis=1
                    ).mean(axis=0)
                    for q in (np.linspace(s - half_arc, s + half_arc, 201) for s in ref.stations_m)
                ]
            )
            poi_px = np.stack(
                [
                    np.interp(ref.stations_m, arc_m, trace.points_px[:, 0]),
                    np.interp(ref.stations_m, arc_m, trace.points_px[:, 1]),
                ],
                axis=1,
            )
            confidence = np.ones(len(ref.stations_m))
        tip, tip_base, length = (
            EndEstimate.missing(f"tip not measured: {ref.note}" if ref.note else "tip not measured"),
            np.full(2, np.nan),
            math.nan,
        )
        tip_status = tip.status
        if trace is not None:
            # the optics' blur, measured once in the reference (a property of the lens and its focus)
            tip = find_free_end(gray, trace, ref.half_width_px, side_blur_px=ref.tip.side_blur_px)
            tip_status = tip.status
            unlike = _end_unlike_reference(tip, ref.tip)
            if unlike:
                tip_status = f"tip not found: {unlike} (something crosses it, or its rows ran off the rod?)"
                tip = EndEstimate.missing(tip_status)
            if (
                not tip.found
                and trace.ended in ("border", "too long")
                and math.isfinite(ref.rod_length_m)
                and arc_m[-1] > 1.05 * ref.rod_length_m
            ):
                # followed well past the rod's length: something long touches its end and leads on
                tip_status = (
                    f"tip not found: something long touches the rod near its end (a cable, an edge?): "
                    f"followed {arc_m[-1] * 1e3:.1f} mm, the rod is {ref.rod_length_m * 1e3:.1f} mm"
                )
                tip = EndEstimate.missing(tip_status)
            if tip.found:
                tip_m = mapping.to_plane(tip.end_px)
                base = tip.base_index
                length = float(arc_m[base] + np.linalg.norm(tip_m - mapping.to_plane(trace.points_px[base])))
                tolerance = max(3.0 / mapping.px_per_m, 0.01 * ref.rod_length_m)
                if math.isfinite(ref.rod_length_m) and abs(length - ref.rod_length_m) > tolerance:
                    tip_status = (
                        f"tip not found: the rod traced to its end is {length * 1e3:.2f} mm long, "
                        f"{ref.rod_length_m * 1e3:.2f} mm in the reference (its end hidden or touched?)"
                    )
                    tip = EndEstimate.missing(tip_status)
                else:
                    tip_base = frame.to_base(tip_m)
        return _Points(poi_base, poi_px, confidence, trace, tip, tip_base, tip_status, length, warnings)

    def _cores_on_trace(self, gray: np.ndarray, trace: RodTrace, px_per_m: float) -> list[CoreBlob] | None:
        """The cores as dark stretches of the traced centreline, each refined in its own box.

        Much cheaper than a search of the whole frame; None (search the frame) unless exactly the
        configured number of confident cores is found this way.
        """
        levels = trace.centre_level
        if levels.size < 4:
            return None
        host = float(np.percentile(levels, 90))
        dark = levels < host - self.config.min_contrast
        edges = np.diff(np.r_[0, dark.astype(np.int8), 0])
        starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
        if len(starts) != self.config.n_cores:
            return None
        pad = 0.5 * self.config.core_width_m * px_per_m + 3.0
        # a stretch may be short of its core (the trace on one edge of the rod): the box reaches a
        # third of a core's length beyond the stretch, and a core cut short is not accepted
        reach = int(round(self.config.core_length_m / 3.0 * px_per_m / 2.0))  # trace points are 2 px apart
        h, w = gray.shape
        blobs = []
        for i0, i1 in zip(starts, stops):
            run = trace.points_px[max(0, i0 - reach) : i1 + reach]
            u0, v0 = np.floor(run.min(axis=0) - pad).astype(int)
            u1, v1 = np.ceil(run.max(axis=0) + pad).astype(int)
            box = (max(0, int(u0)), max(0, int(v0)), min(w, int(u1)), min(h, int(v1)))
            blob = _refine(gray, box, self.config, px_per_m)
            if blob is None or blob.confidence < self.config.min_confidence or blob.touches_border:
                return None
            if not 0.85 < blob.length_px / (self.config.core_length_m * px_per_m) < 1.2:
                return None
            blobs.append(blob)
        return blobs

    def _order_cores(
        self, blobs: list[CoreBlob], ref: Reference, trace: RodTrace | None, arc_m: np.ndarray
    ) -> list[CoreBlob]:
        """Cores from the clamp to the tip: by arc length along the traced rod (else from the clamp)."""
        if trace is None or len(trace.points_px) < 3:
            return order_along_rod(blobs, ref.clamp_px)
        placed = []
        for b in blobs:
            gaps = np.linalg.norm(trace.points_px - b.centroid_px, axis=1)
            i = int(np.argmin(gaps))
            if gaps[i] > ref.half_width_px + 3.0:
                raise FrameError(
                    "a core-like dark band lies off the traced rod: a foreign dark blob in view, "
                    f"or the rod was lost (it {_ENDINGS[trace.ended]})"
                )
            placed.append((float(arc_m[i]), b))
        placed.sort(key=lambda item: item[0])
        spacing = float(np.min(np.diff(ref.stations_m))) if len(ref.stations_m) > 1 else self.config.core_length_m
        for k, (s, _) in enumerate(placed):
            if abs(s - float(ref.stations_m[k])) > 0.4 * spacing:
                raise FrameError(
                    f"core {k + 1} lies {s * 1e3:.1f} mm along the rod, expected "
                    f"{ref.stations_m[k] * 1e3:.1f} mm: a foreign dark blob, or the rod is not the reference's"
                )
        return [b for _, b in placed]

    # --- deflections ----------------------------------------------------------------------------

    def measure(self, frame: np.ndarray) -> FrameMeasurement:
        """Deflections of the points of interest in ``frame`` relative to the reference frame."""
        t0 = time.perf_counter()
        n = self.config.n_cores
        ref = self.reference
        if ref is None:
            return FrameMeasurement.invalid(n, "no reference frame: capture one with the field off")
        try:
            gray = to_gray(frame)
            if gray.shape != ref.frame_shape:
                raise FrameError(
                    f"frame is {gray.shape[1]}x{gray.shape[0]} px but the reference was "
                    f"{ref.frame_shape[1]}x{ref.frame_shape[0]}: capture a new reference"
                )
            points = self._points(self._prepare(gray), ref)
        except FrameError as exc:
            return FrameMeasurement.invalid(
                n, str(exc), ref.camera.px_per_m, elapsed_s=time.perf_counter() - t0, scale_source=ref.mapping.source
            )
        return self._result(points, time.perf_counter() - t0)

    def _result(self, points: _Points, elapsed_s: float) -> FrameMeasurement:
        ref = self.reference
        assert ref is not None
        d = points.poi_base - ref.poi_base_m if len(ref.poi_base_m) else np.zeros_like(points.poi_base)
        tip_status = points.tip_status
        tip_found = points.tip.found and ref.tip.found
        if points.tip.found and not ref.tip.found:
            tip_status = f"tip not in the reference ({ref.tip.status}): capture a new reference"
        d_tip = points.tip_base - ref.tip_base_m if tip_found else np.full(2, np.nan)
        status = f"{STATUS_OK} [scale: {ref.mapping.source}]"
        status += "".join(f"; warning: {w}" for w in points.warnings)
        if not tip_found:
            status += f"; {tip_status}"
        centreline = np.zeros((0, 2))
        if points.trace is not None:
            trace_px = points.trace.points_px
            if points.tip.found:  # up to the tip, not the trace's last points over the end
                trace_px = np.vstack([trace_px[: points.tip.base_index + 1], points.tip.end_px])
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(trace_px, axis=0), axis=1))])
            q = np.linspace(0.0, arc[-1], 64)
            centreline = np.stack([np.interp(q, arc, trace_px[:, 0]), np.interp(q, arc, trace_px[:, 1])], axis=1)
        return FrameMeasurement(
            valid=True,
            status=status,
            dx_m=d[:, 0],
            dy_m=d[:, 1],
            x_m=points.poi_base[:, 0],
            y_m=points.poi_base[:, 1],
            confidence=points.confidence,
            poi_px=self._to_frame_px(points.poi_px),
            tip_dx_m=float(d_tip[0]),
            tip_dy_m=float(d_tip[1]),
            px_per_m=ref.mapping.px_per_m,
            elapsed_s=elapsed_s,
            tip_found=tip_found,
            tip_status=STATUS_OK if tip_found else tip_status,
            tip_px=self._to_frame_px(points.tip.end_px) if points.tip.found else np.full(2, np.nan),
            centreline_px=self._to_frame_px(centreline),
            scale_source=ref.mapping.source,
            warnings=points.warnings,
        )


_ENDINGS = {
    "end": "ends there",
    "border": "leaves the frame",
    "blob": "runs into something",
    "too long": "goes on beyond its length",
}


def annotate(
    frame: np.ndarray, result: FrameMeasurement, reference: Reference | None, scale: float = 1.0
) -> np.ndarray:
    """A BGR debug image: the centreline (yellow), reference points (blue), measured points (green), status."""
    gray = to_gray(frame)
    image = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    if scale != 1.0:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    size = max(4, int(round(0.02 * min(image.shape[:2]))))

    def pt(p: np.ndarray) -> tuple[int, int]:
        return int(round(p[0] * scale)), int(round(p[1] * scale))

    if result.valid and len(result.centreline_px) > 1 and np.all(np.isfinite(result.centreline_px)):
        cv2.polylines(
            image, [np.round(result.centreline_px * scale).astype(np.int32)], False, (0, 200, 230), 1, cv2.LINE_AA
        )
    if reference is not None:
        for p in reference.poi_px:
            cv2.drawMarker(image, pt(p), (255, 128, 0), cv2.MARKER_CROSS, size, 1, cv2.LINE_AA)
        if reference.tip.found:
            cv2.drawMarker(image, pt(reference.tip.end_px), (255, 128, 0), cv2.MARKER_DIAMOND, size, 1, cv2.LINE_AA)
    if result.valid and np.all(np.isfinite(result.tip_px)):
        cv2.drawMarker(image, pt(result.tip_px), (0, 200, 0), cv2.MARKER_DIAMOND, size, 2, cv2.LINE_AA)
        if result.tip_found:
            text = f"tip: dx {result.tip_dx_m * 1e3:+.2f} mm"
            cv2.putText(
                image,
                text,
                (pt(result.tip_px)[0] + size, pt(result.tip_px)[1] + size),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (0, 160, 0),
                1,
                cv2.LINE_AA,
            )
    if result.valid:
        for k, p in enumerate(result.poi_px):
            cv2.drawMarker(image, pt(p), (0, 200, 0), cv2.MARKER_TILTED_CROSS, size, 2, cv2.LINE_AA)
            text = f"{k + 1}: dx {result.dx_m[k] * 1e3:+.2f} mm"
            cv2.putText(
                image, text, (pt(p)[0] + size, pt(p)[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 160, 0), 1, cv2.LINE_AA
            )
    colour = (0, 160, 0) if result.valid else (0, 0, 230)
    cv2.putText(
        image, result.status[:90], (8, image.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA
    )
    return image
