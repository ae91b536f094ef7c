"""Image scale and origin: the planar camera model and the calibration reference.

Camera convention (docs/contract.md): fronto-parallel; image column u grows to the right = +x of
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


def origin_from_straight_pose(cores_px: np.ndarray, core_centres_m: np.ndarray, px_per_m: float) -> tuple[float, float]:
    """The clamp's pixel position from the cores seen in the reference (straight, hanging) pose.

    In the unactuated pose the rod hangs straight down (docs/contract.md), so core k lies at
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
        inside = [
            gray[cv, x + inset_u],
            gray[cv, x + bw - 1 - inset_u],
            gray[y + inset_v, cu],
            gray[y + bh - 1 - inset_v, cu],
        ]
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


def find_reference_square(gray: np.ndarray, side_m: float, min_side_px: float = 12.0) -> ScaleEstimate:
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
            "no calibration square in view: put the black-square card in the tentacle's plane, or set px_per_m"
        )
    best = max(candidates, key=cv2.contourArea)
    side_px, centre = _weighted_side_px(gray, best)
    corners = cv2.boxPoints(cv2.minAreaRect(best))
    return ScaleEstimate(px_per_m=side_px / side_m, side_px=side_px, centre_px=centre, corners_px=corners)


# --- the lens and the plane: checkerboard calibration, undistortion, image -> plane metres ---------


@dataclass
class LensCalibration:
    """Intrinsics and distortion of the camera (OpenCV's model), and where the tentacle's plane is.

    ``plane_homography`` maps board metres in the tentacle's plane (x right, y up) to *undistorted*
    pixels; it is the view of a board lying in that plane (None: the plane's scale comes from
    elsewhere). Frames are undistorted with the same camera matrix, as image_pipeline's
    camera_calibration does, before anything is measured.
    """

    camera_matrix: np.ndarray  # (3, 3)
    dist_coeffs: np.ndarray  # (n,)
    image_size: tuple[int, int]  # (width, height)
    rms_px: float = 0.0
    views: int = 0
    plane_homography: np.ndarray | None = None
    _maps: tuple[np.ndarray, np.ndarray] | None = None

    def undistort(self, gray: np.ndarray) -> np.ndarray:
        """The frame as an ideal pinhole camera with the same matrix would see it."""
        h, w = gray.shape[:2]
        if (w, h) != tuple(self.image_size):
            raise CalibrationError(
                f"frame is {w}x{h} px but the lens was calibrated at {self.image_size[0]}x{self.image_size[1]}"
            )
        if self._maps is None:
            self._maps = cv2.initUndistortRectifyMap(
                self.camera_matrix, self.dist_coeffs, None, self.camera_matrix, (w, h), cv2.CV_16SC2
            )
        return cv2.remap(gray, self._maps[0], self._maps[1], cv2.INTER_LINEAR)

    def undistort_points(self, uv_px: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of the frame as the camera took it -> where :meth:`undistort` puts them."""
        uv = np.asarray(uv_px, float)
        flat = uv.reshape(-1, 1, 2)
        out = cv2.undistortPoints(flat, self.camera_matrix, self.dist_coeffs, P=self.camera_matrix)
        return np.asarray(out, float).reshape(uv.shape)

    def distort_points(self, uv_px: np.ndarray) -> np.ndarray:
        """Undistorted pixels (..., 2) -> where they lie in the frame as the camera took it (NaN kept)."""
        uv = np.asarray(uv_px, float)
        flat = uv.reshape(-1, 2)
        out = np.full_like(flat, np.nan)
        ok = np.all(np.isfinite(flat), axis=1)
        if ok.any():
            k = self.camera_matrix
            xn = (flat[ok] - k[:2, 2]) / np.array([k[0, 0], k[1, 1]])
            obj = np.c_[xn, np.ones(len(xn))].reshape(-1, 1, 3)
            img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), k, self.dist_coeffs)
            out[ok] = img.reshape(-1, 2)
        return out.reshape(uv.shape)

    def to_json(self) -> dict[str, object]:
        """A plain-data form (the file :func:`load_lens_calibration` reads)."""
        return {
            "camera_matrix": self.camera_matrix.tolist(),
            "dist_coeffs": self.dist_coeffs.ravel().tolist(),
            "image_size": list(self.image_size),
            "rms_px": self.rms_px,
            "views": self.views,
            "plane_homography": None if self.plane_homography is None else self.plane_homography.tolist(),
        }


def load_lens_calibration(path: str) -> LensCalibration:
    """Read a lens calibration written by ``json.dump(calibration.to_json())``.

    Raises:
        CalibrationError: missing file or key, with the file's name.
    """
    import json

    try:
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
        plane = data.get("plane_homography")
        return LensCalibration(
            np.array(data["camera_matrix"], float),
            np.array(data["dist_coeffs"], float),
            (int(data["image_size"][0]), int(data["image_size"][1])),
            float(data.get("rms_px", 0.0)),
            int(data.get("views", 0)),
            None if plane is None else np.array(plane, float),
        )
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise CalibrationError(f"{path}: not a lens calibration ({exc})") from exc


def find_board_corners(gray: np.ndarray, pattern_size: tuple[int, int]) -> np.ndarray | None:
    """Inner corners (N, 2) of a checkerboard with ``pattern_size`` (columns, rows) inner corners."""
    found, corners = cv2.findChessboardCornersSB(gray, pattern_size, flags=cv2.CALIB_CB_ACCURACY)
    return corners.reshape(-1, 2).astype(np.float64) if found else None


def calibrate_checkerboard(
    views: list[np.ndarray], pattern_size: tuple[int, int], square_m: float, plane_view: int | None = -1
) -> LensCalibration:
    """Intrinsics and distortion from checkerboard views (cv2.calibrateCamera).

    Args:
        views: grey frames of the board at several orientations (at least 3 found).
        pattern_size: inner corners (columns, rows).
        square_m: the board's square side, m.
        plane_view: the index of the view whose board lies in the tentacle's plane (it sets the
            plane's scale and tilt); None: no plane.

    Raises:
        CalibrationError: too few views with the whole board found, or a bad fit.
    """
    cols, rows = pattern_size
    board = np.array([[c * square_m, r * square_m, 0.0] for r in range(rows) for c in range(cols)], np.float32)
    image_points, object_points, found_index = [], [], []
    for i, gray in enumerate(views):
        corners = find_board_corners(gray, pattern_size)
        if corners is not None:
            image_points.append(corners.astype(np.float32).reshape(-1, 1, 2))
            object_points.append(board)
            found_index.append(i)
    if len(image_points) < 3:
        raise CalibrationError(
            f"the {cols}x{rows} board was found in {len(image_points)} of {len(views)} views; "
            "calibration needs at least 3 (tilt the board between views, keep it whole in view)"
        )
    plane = None
    if plane_view is not None:
        index = plane_view % len(views)
        if index not in found_index:
            raise CalibrationError(f"the board was not found in the plane view (view {index})")
        plane = (np.c_[board[:, 0], -board[:, 1]], image_points[found_index.index(index)].reshape(-1, 2))  # y up
    h, w = views[0].shape[:2]
    return _lens_from_points(object_points, image_points, (w, h), plane)


def _lens_from_points(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    image_size: tuple[int, int],
    plane: tuple[np.ndarray, np.ndarray] | None,
) -> LensCalibration:
    """cv2.calibrateCamera on matched board points; ``plane`` (board xy, image points) sets the plane."""
    flags = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
    rms, matrix, dist, _, _ = cv2.calibrateCamera(object_points, image_points, image_size, None, None, flags=flags)
    if not np.isfinite(rms) or rms > 2.0:
        raise CalibrationError(f"board calibration fits badly (RMS {rms:.2f} px): check the board's size")
    lens = LensCalibration(matrix, dist.ravel(), image_size, float(rms), len(image_points))
    if plane is not None:
        board_xy, corners = plane
        ideal = cv2.undistortPoints(corners.reshape(-1, 1, 2).astype(np.float64), matrix, dist, P=matrix).reshape(-1, 2)
        lens.plane_homography, _ = cv2.findHomography(board_xy.astype(np.float64), ideal)
    return lens


def calibrate_charuco(
    views: list[np.ndarray],
    squares: tuple[int, int],
    square_m: float,
    marker_m: float,
    dictionary: str = "DICT_4X4_50",
    plane_view: int | None = -1,
) -> LensCalibration:
    """Intrinsics and distortion from ChArUco board views (cv2.aruco.CharucoDetector + calibrateCamera).

    Unlike a checkerboard, a ChArUco board need not be whole in view: each corner is identified by
    its markers. Args as :func:`calibrate_checkerboard`; ``squares`` is the board's (columns, rows)
    of squares, ``marker_m`` its markers' side, ``dictionary`` the cv2.aruco dictionary's name.

    Raises:
        CalibrationError: an unknown dictionary, too few views with enough corners, or a bad fit.
    """
    if not hasattr(cv2.aruco, dictionary):
        raise CalibrationError(f"unknown ArUco dictionary {dictionary!r} (e.g. DICT_4X4_50, DICT_5X5_100)")
    board = cv2.aruco.CharucoBoard(
        tuple(squares), square_m, marker_m, cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    )
    detector = cv2.aruco.CharucoDetector(board)
    object_points, image_points, plane = [], [], None
    for i, gray in enumerate(views):
        corners, ids, _, _ = detector.detectBoard(gray)
        if corners is None or len(corners) < 6:
            continue
        obj, img = board.matchImagePoints(corners, ids)  # type: ignore[call-overload]  # the stubs want a list
        object_points.append(obj.astype(np.float32))
        image_points.append(img.astype(np.float32))
        if plane_view is not None and i == plane_view % len(views):
            plane = (np.c_[obj.reshape(-1, 3)[:, 0], -obj.reshape(-1, 3)[:, 1]], img.reshape(-1, 2))
    if len(image_points) < 3:
        raise CalibrationError(
            f"the ChArUco board was found in {len(image_points)} of {len(views)} views; "
            "calibration needs at least 3 (tilt the board between views)"
        )
    if plane_view is not None and plane is None:
        raise CalibrationError("the ChArUco board was not found in the plane view")
    h, w = views[0].shape[:2]
    return _lens_from_points(object_points, image_points, (w, h), plane)


@dataclass(frozen=True)
class PlaneMapping:
    """Undistorted pixels -> metres in the tentacle's plane (x right, y up, origin arbitrary).

    A fronto-parallel camera is a scale (``homography`` None); a board in the plane gives a
    homography (a tilted camera).
    """

    px_per_m: float  # the scale near the rod (for window sizes)
    source: str  # where the scale came from, in words
    homography: np.ndarray | None = None  # plane metres -> pixels

    def to_plane(self, uv_px: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv_px, dtype=float)
        if self.homography is None:
            return np.stack([uv[..., 0] / self.px_per_m, -uv[..., 1] / self.px_per_m], axis=-1)
        flat = uv.reshape(-1, 1, 2).astype(np.float64)
        return cv2.perspectiveTransform(flat, np.linalg.inv(self.homography)).reshape(uv.shape)

    def to_image(self, xy_m: np.ndarray) -> np.ndarray:
        """Plane metres (..., 2) -> undistorted pixels (the inverse of :meth:`to_plane`)."""
        xy = np.asarray(xy_m, dtype=float)
        if self.homography is None:
            return np.stack([xy[..., 0] * self.px_per_m, -xy[..., 1] * self.px_per_m], axis=-1)
        return cv2.perspectiveTransform(xy.reshape(-1, 1, 2).astype(np.float64), self.homography).reshape(xy.shape)


def local_scale_px_per_m(homography: np.ndarray, at_px: np.ndarray) -> float:
    """Pixels per metre of a plane homography near the pixel ``at_px`` (the root of its Jacobian's determinant)."""
    inv = np.linalg.inv(homography)
    p = np.asarray(at_px, float)
    pts = np.array([p, p + [1.0, 0.0], p + [0.0, 1.0]]).reshape(-1, 1, 2)
    m = cv2.perspectiveTransform(pts, inv).reshape(-1, 2)
    jac = np.c_[m[1] - m[0], m[2] - m[0]]
    return float(1.0 / np.sqrt(abs(np.linalg.det(jac))))


@dataclass(frozen=True)
class TentacleFrame:
    """``tentacle_base`` in the plane: the clamp and the hanging direction measured in the reference."""

    clamp_m: np.ndarray  # (2,) in plane metres
    hanging: np.ndarray  # (2,) unit vector from the clamp towards the tip (tentacle_base -y)

    def to_base(self, plane_xy_m: np.ndarray) -> np.ndarray:
        """(..., 2) plane metres -> (..., 2) tentacle_base (x across the hanging direction, y up)."""
        d = np.asarray(plane_xy_m, float) - self.clamp_m
        e_y = -self.hanging
        e_x = np.array([e_y[1], -e_y[0]])
        return np.stack([d[..., 0] * e_x[0] + d[..., 1] * e_x[1], d[..., 0] * e_y[0] + d[..., 1] * e_y[1]], axis=-1)
