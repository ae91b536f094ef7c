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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from .calibration import CalibrationError, PlanarCamera, find_reference_square, origin_from_straight_pose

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
    def from_scene(cls, scene: object, **overrides: float) -> "SegmentationConfig":
        """The configuration of a :class:`tentacle_design_node.scene.Scene` (plus overrides)."""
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
class Measurement:
    """Deflections of one frame (SI, tentacle_base); NaN everywhere when not valid."""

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

    @classmethod
    def invalid(cls, n: int, status: str, px_per_m: float = math.nan, **kw: object) -> "Measurement":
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
        self.reference = Reference(cores, PlanarCamera(scale, origin), gray.shape)
        return self._result(blobs, time.perf_counter() - t0)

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
        return self._result(blobs, time.perf_counter() - t0)

    def _result(self, blobs: list[CoreBlob], elapsed_s: float) -> Measurement:
        ref = self.reference
        assert ref is not None
        cam = ref.camera
        cores = np.array([b.centroid_px for b in blobs])  # SPEC §1: the PoI is the core's centroid
        xy = cam.to_metres(cores)
        d_px = cores - ref.cores_px
        return Measurement(
            valid=True,
            status=STATUS_OK,
            dx_m=d_px[:, 0] / cam.px_per_m,
            dy_m=-d_px[:, 1] / cam.px_per_m,
            x_m=xy[:, 0],
            y_m=xy[:, 1],
            confidence=np.array([b.confidence for b in blobs]),
            cores_px=cores,
            px_per_m=cam.px_per_m,
            elapsed_s=elapsed_s,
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
    if result.valid:
        for k, p in enumerate(result.cores_px):
            cv2.drawMarker(image, pt(p), (0, 200, 0), cv2.MARKER_TILTED_CROSS, size, 2, cv2.LINE_AA)
            text = f"{k + 1}: dx {result.dx_m[k] * 1e3:+.2f} mm"
            cv2.putText(image, text, (pt(p)[0] + size, pt(p)[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 160, 0), 1, cv2.LINE_AA)
    colour = (0, 160, 0) if result.valid else (0, 0, 230)
    cv2.putText(image, result.status[:90], (8, image.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return image
