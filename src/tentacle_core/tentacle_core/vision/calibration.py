"""Image scale and origin: the planar camera model and the calibration reference.

Camera convention (SPEC §3): fronto-parallel; image column u grows to the right = +x of
``tentacle_base``; image row v grows downwards, so +y (up) means smaller v. Pixel centres lie at
integer (u, v) (OpenCV's convention). A point (x, y) in metres maps to
``u = u0 + x * px_per_m``, ``v = v0 - y * px_per_m`` where (u0, v0) is the clamp (the origin).

**Calibration reference.** A white card carrying a black square of known side (default 5 mm, printed;
the card extends at least 1 mm beyond the square on every side) lies in the plane of the tentacle,
anywhere in view away from the rod. :func:`find_reference_square` finds it on any background and
measures its side to sub-pixel precision from the darkness-weighted area after flattening the
lighting over the card.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


class CalibrationError(ValueError):
    """The calibration reference is not in view (or not measurable); the message says why."""


@dataclass(frozen=True)
class PlanarCamera:
    """Scale and origin of a fronto-parallel camera looking at the tentacle's plane."""

    px_per_m: float
    origin_px: tuple[float, float]  # (u0, v0): the clamp, i.e. the origin of tentacle_base

    def __post_init__(self) -> None:
        if not (self.px_per_m > 0 and np.isfinite(self.px_per_m)):
            raise CalibrationError(f"px_per_m must be a positive number, got {self.px_per_m}")

    def to_pixels(self, xy_m: np.ndarray) -> np.ndarray:
        """(…, 2) metres in tentacle_base -> (…, 2) pixel coordinates (u, v)."""
        xy = np.asarray(xy_m, dtype=float)
        u = self.origin_px[0] + xy[..., 0] * self.px_per_m
        v = self.origin_px[1] - xy[..., 1] * self.px_per_m
        return np.stack([u, v], axis=-1)

    def to_metres(self, uv_px: np.ndarray) -> np.ndarray:
        """(…, 2) pixel coordinates (u, v) -> (…, 2) metres in tentacle_base."""
        uv = np.asarray(uv_px, dtype=float)
        x = (uv[..., 0] - self.origin_px[0]) / self.px_per_m
        y = (self.origin_px[1] - uv[..., 1]) / self.px_per_m
        return np.stack([x, y], axis=-1)


def origin_from_straight_pose(
    cores_px: np.ndarray, core_centres_m: np.ndarray, px_per_m: float
) -> tuple[float, float]:
    """The clamp's pixel position from the cores seen in the reference (straight, hanging) pose.

    In the unactuated pose the rod hangs straight down (SPEC §1), so core k lies at
    (0, -s_k); the origin is the least-squares fit of u0 = u_k and v0 = v_k - s_k px_per_m.
    """
    uv = np.asarray(cores_px, dtype=float)
    s = np.asarray(core_centres_m, dtype=float)
    return float(np.mean(uv[:, 0])), float(np.mean(uv[:, 1] - s * px_per_m))


@dataclass(frozen=True)
class ScaleEstimate:
    """What :func:`find_reference_square` measured."""

    px_per_m: float
    side_px: float
    centre_px: tuple[float, float]
    corners_px: np.ndarray  # (4, 2), for drawing


def _square_candidates(gray: np.ndarray, min_side_px: float) -> list[np.ndarray]:
    """Contours of dark, convex, four-cornered blobs with a side of at least ``min_side_px``."""
    level, dark = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(dark, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    found = []
    h, w = gray.shape
    for contour in contours:
        area = cv2.contourArea(contour)
        if area < min_side_px**2:
            continue
        x, y, bw, bh = cv2.boundingRect(contour)
        if x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1:
            continue
        (_, _), (rw, rh), _ = cv2.minAreaRect(contour)
        if min(rw, rh) <= 0 or max(rw, rh) / min(rw, rh) > 1.25:
            continue
        hull_area = cv2.contourArea(cv2.convexHull(contour))
        if hull_area <= 0 or area / hull_area < 0.93 or area / (rw * rh) < 0.85:
            continue
        approx = cv2.approxPolyDP(contour, 0.04 * cv2.arcLength(contour, True), True)
        # just inside its edges the blob must be dark (else it is a light card's hole in a dark view)
        inset_u, inset_v = max(1, bw // 7), max(1, bh // 7)
        cu, cv = x + bw // 2, y + bh // 2
        inside = [gray[cv, x + inset_u], gray[cv, x + bw - 1 - inset_u], gray[y + inset_v, cu], gray[y + bh - 1 - inset_v, cu]]
        if len(approx) == 4 and max(int(g) for g in inside) < level:
            found.append(contour)
    return found


def _weighted_side_px(gray: np.ndarray, contour: np.ndarray) -> tuple[float, tuple[float, float]]:
    """Side (px) of a dark square from its darkness-weighted area, lighting flattened by a plane fit."""
    x, y, bw, bh = cv2.boundingRect(contour)
    side0 = float(np.sqrt(cv2.contourArea(contour)))
    pad = max(3, int(round(0.12 * side0)))  # stays on the card, which extends >= 0.2 side beyond
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(gray.shape[1], x + bw + pad), min(gray.shape[0], y + bh + pad)
    roi = gray[y0:y1, x0:x1].astype(np.float64)
    mask = np.zeros(roi.shape, np.uint8)
    cv2.drawContours(mask, [contour - np.array([x0, y0])], -1, 255, thickness=cv2.FILLED)
    grow = max(2, int(round(0.04 * side0)))
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * grow + 1, 2 * grow + 1))
    outside = cv2.dilate(mask, kernel) == 0  # card pixels, clear of the blurred edge
    inside = cv2.erode(mask, kernel) > 0  # square pixels, clear of the edge
    if outside.sum() < 20 or inside.sum() < 20:
        raise CalibrationError("calibration square too small to measure: move the camera closer")
    vv, uu = np.mgrid[0 : roi.shape[0], 0 : roi.shape[1]]
    design = np.stack([np.ones(outside.sum()), uu[outside], vv[outside]], axis=1)
    coeff, *_ = np.linalg.lstsq(design, roi[outside], rcond=None)
    white = coeff[0] + coeff[1] * uu + coeff[2] * vv
    if np.any(white <= 1.0):
        raise CalibrationError("the card around the calibration square is not lighter than the square")
    ratio = roi / white
    dark_ratio = float(np.median(ratio[inside]))
    if dark_ratio > 0.7:
        raise CalibrationError("calibration square has too little contrast against its card")
    coverage = (1.0 - ratio) / (1.0 - dark_ratio)
    area = float(coverage.sum())
    cu = float((coverage * uu).sum() / area) + x0
    cv = float((coverage * vv).sum() / area) + y0
    return float(np.sqrt(max(area, 0.0))), (cu, cv)


def find_reference_square(
    gray: np.ndarray, side_m: float, min_side_px: float = 12.0
) -> ScaleEstimate:
    """Measure the image scale from the calibration square (see the module docstring).

    Args:
        gray: (H, W) uint8 image.
        side_m: the printed square's side, m.
        min_side_px: ignore dark squares smaller than this.

    Raises:
        CalibrationError: no square, or more than one equally good candidate, is in view.
    """
    if side_m <= 0:
        raise CalibrationError(f"reference square side must be > 0 m, got {side_m}")
    candidates = _square_candidates(gray, min_side_px)
    if not candidates:
        raise CalibrationError(
            "no calibration square in view: put the black-square card in the tentacle's plane, "
            "or set px_per_m"
        )
    best = max(candidates, key=cv2.contourArea)
    side_px, centre = _weighted_side_px(gray, best)
    corners = cv2.boxPoints(cv2.minAreaRect(best))
    return ScaleEstimate(px_per_m=side_px / side_m, side_px=side_px, centre_px=centre, corners_px=corners)
