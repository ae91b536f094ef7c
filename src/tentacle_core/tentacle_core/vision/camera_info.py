"""The ROS ``camera_info`` YAML file (camera_calibration_parsers' format): read, write, build.

The file ``camera_node`` publishes as ``/camera/camera_info`` and ``tentacle measure --calibrate``
writes (``--calibrate-out lens.yaml``)::

    image_width: 1280
    image_height: 1024
    camera_name: camera
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.config import read_yaml_file
from tentacle_core.vision.calibration import LensCalibration


class CameraInfoError(ValueError):
    """A camera_info file is missing, malformed or unphysical; the message names the file and key."""


@dataclass(frozen=True)
class CameraInfo:
    """Intrinsics of one camera as ROS's CameraInfo carries them (row-major lists)."""

    width_px: int
    height_px: int
    k: tuple[float, ...]  # 3 x 3 camera matrix
    d: tuple[float, ...]  # distortion coefficients
    r: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    p: tuple[float, ...] = ()  # 3 x 4 projection; empty: [K | 0] (filled in)
    distortion_model: str = "plumb_bob"
    camera_name: str = "camera"

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise CameraInfoError(f"camera_info: image size must be positive, got {self.width_px}x{self.height_px}")
        for key, size in (("k", 9), ("r", 9)):
            if len(getattr(self, key)) != size:
                raise CameraInfoError(f"camera_info: {key} needs {size} numbers, got {len(getattr(self, key))}")
        if not self.p:  # ROS's convention for an unrectified monocular camera: P = [K | 0]
            k = self.k
            object.__setattr__(self, "p", (k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0))
        if len(self.p) != 12:
            raise CameraInfoError(f"camera_info: p needs 12 numbers, got {len(self.p)}")
        values = self.k + self.d + self.r + self.p
        if not all(math.isfinite(v) for v in values):
            raise CameraInfoError("camera_info: every number must be finite")
        if self.calibrated and not (self.k[0] > 0 and self.k[4] > 0):
            raise CameraInfoError(f"camera_info: focal lengths must be > 0, got fx={self.k[0]}, fy={self.k[4]}")

    @property
    def calibrated(self) -> bool:
        """False for the all-zero K that ROS uses for an uncalibrated camera."""
        return any(v != 0.0 for v in self.k)

    @property
    def projection(self) -> tuple[float, ...]:
        """P (3 x 4, row-major)."""
        return self.p

    @property
    def camera_matrix(self) -> np.ndarray:
        return np.asarray(self.k, dtype=float).reshape(3, 3)

    @classmethod
    def uncalibrated(cls, width_px: int, height_px: int, camera_name: str = "camera") -> CameraInfo:
        """The ROS convention for a camera with no calibration: K, P all zero."""
        return cls(width_px, height_px, (0.0,) * 9, (), p=(0.0,) * 12, camera_name=camera_name)

    @classmethod
    def from_lens(cls, lens: LensCalibration, camera_name: str = "camera") -> CameraInfo:
        """The camera_info of a lens calibration (OpenCV's model is ROS's plumb_bob for 5 coefficients)."""
        d = tuple(float(v) for v in np.asarray(lens.dist_coeffs, float).ravel())
        model = "plumb_bob" if len(d) <= 5 else "rational_polynomial"
        k = tuple(float(v) for v in np.asarray(lens.camera_matrix, float).ravel())
        width, height = (int(v) for v in lens.image_size)
        return cls(width, height, k, d, distortion_model=model, camera_name=camera_name)

    def to_yaml_dict(self) -> dict[str, Any]:
        """The mapping of the camera_info YAML format."""

        def matrix(rows: int, cols: int, data: tuple[float, ...]) -> dict[str, Any]:
            return {"rows": rows, "cols": cols, "data": [float(v) for v in data]}

        return {
            "image_width": int(self.width_px),
            "image_height": int(self.height_px),
            "camera_name": self.camera_name,
            "camera_matrix": matrix(3, 3, self.k),
            "distortion_model": self.distortion_model,
            "distortion_coefficients": matrix(1, len(self.d), self.d),
            "rectification_matrix": matrix(3, 3, self.r),
            "projection_matrix": matrix(3, 4, self.projection),
        }


def _matrix(data: dict[str, Any], key: str, file: Path, rows: int | None, cols: int | None) -> tuple[float, ...]:
    entry = data.get(key)
    if not isinstance(entry, dict) or not isinstance(entry.get("data"), list):
        raise CameraInfoError(f"{file}: {key} must be a mapping with rows, cols and a data list")
    values = entry["data"]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise CameraInfoError(f"{file}: {key}.data must be numbers")
    want_rows = entry.get("rows", rows) if rows is None else rows
    want_cols = entry.get("cols", cols) if cols is None else cols
    if isinstance(want_rows, int) and isinstance(want_cols, int) and len(values) != want_rows * want_cols:
        raise CameraInfoError(f"{file}: {key} needs {want_rows} x {want_cols} numbers, got {len(values)}")
    return tuple(float(v) for v in values)


def read_camera_info(path: str | Path) -> CameraInfo:
    """Read a camera_info YAML file.

    Raises:
        CameraInfoError: unreadable file, a key missing or of the wrong shape, unphysical values.
    """
    file = Path(path)
    data = read_yaml_file(file, "camera_info YAML", CameraInfoError)
    if not isinstance(data, dict):
        raise CameraInfoError(f"{file}: expected a mapping (the camera_info YAML format)")
    size = [data.get("image_width"), data.get("image_height")]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in size):
        raise CameraInfoError(f"{file}: image_width and image_height must be integers, got {size}")
    try:
        return CameraInfo(
            width_px=int(data["image_width"]),
            height_px=int(data["image_height"]),
            k=_matrix(data, "camera_matrix", file, 3, 3),
            d=_matrix(data, "distortion_coefficients", file, None, None) if "distortion_coefficients" in data else (),
            r=_matrix(data, "rectification_matrix", file, 3, 3) if "rectification_matrix" in data else CameraInfo.r,
            p=_matrix(data, "projection_matrix", file, 3, 4) if "projection_matrix" in data else (),
            distortion_model=str(data.get("distortion_model", "plumb_bob")),
            camera_name=str(data.get("camera_name", "camera")),
        )
    except CameraInfoError as exc:
        raise CameraInfoError(f"{file}: {exc}") from exc


def write_camera_info(path: str | Path, info: CameraInfo) -> None:
    """Write ``info`` as a camera_info YAML file.

    Raises:
        CameraInfoError: the file cannot be written.
    """
    import yaml

    try:
        Path(path).write_text(yaml.safe_dump(info.to_yaml_dict(), sort_keys=False, default_flow_style=None))
    except OSError as exc:
        raise CameraInfoError(f"{path}: cannot write camera_info ({exc.strerror})") from exc
