"""The one place where numpy arrays become ROS messages and back.

Images (``sensor_msgs/Image``) in the encodings ``mono8``, ``bgr8``, ``rgb8`` and ``mono16`` with
row padding (``step`` > width x bytes per pixel) and either byte order; camera intrinsics
(``sensor_msgs/CameraInfo``); float arrays for the ``float64[]`` fields of our messages; stamps.

Every malformed input raises :class:`ConversionError` with a message that says what was wrong and
what was expected, so that a node can log it and carry on.
"""

from __future__ import annotations

import array
import math
from collections.abc import Iterable, Sequence
from typing import Any, Literal

import numpy as np

#: encoding -> (channels, numpy dtype of one channel)
IMAGE_ENCODINGS: dict[str, tuple[int, np.dtype]] = {
    "mono8": (1, np.dtype(np.uint8)),
    "bgr8": (3, np.dtype(np.uint8)),
    "rgb8": (3, np.dtype(np.uint8)),
    "mono16": (1, np.dtype(np.uint16)),
}


class ConversionError(ValueError):
    """A message or array cannot be converted (wrong encoding, size, shape or dtype)."""


# -- images -----------------------------------------------------------------------------------------
def _default_encoding(image: np.ndarray) -> str:
    if image.ndim == 2:
        return "mono16" if image.dtype == np.uint16 else "mono8"
    return "bgr8"


def image_to_msg(
    image: np.ndarray,
    encoding: str | None = None,
    frame_id: str = "",
    stamp: Any = None,
) -> Any:
    """A ``sensor_msgs/Image`` holding ``image`` (rows packed, no padding, little endian).

    Args:
        image: (H, W) uint8/uint16 or (H, W, 3) uint8 array.
        encoding: one of :data:`IMAGE_ENCODINGS`; by default ``mono8``/``mono16`` for 2-D arrays and
            ``bgr8`` for 3-channel ones. The array is taken to be in that channel order already.
        frame_id: the header's frame id.
        stamp: a ``builtin_interfaces/Time`` (left zero if None).

    Raises:
        ConversionError: the encoding is unknown or does not match the array's shape or dtype.
    """
    from sensor_msgs.msg import Image

    arr = np.asarray(image)
    enc = encoding or _default_encoding(arr)
    if enc not in IMAGE_ENCODINGS:
        raise ConversionError(f"unsupported encoding '{enc}': use one of {', '.join(IMAGE_ENCODINGS)}")
    channels, dtype = IMAGE_ENCODINGS[enc]
    shape_ok = arr.ndim == 2 if channels == 1 else (arr.ndim == 3 and arr.shape[2] == channels)
    if channels == 1 and arr.ndim == 3 and arr.shape[2] == 1:
        arr, shape_ok = arr[:, :, 0], True
    if not shape_ok or arr.dtype != dtype:
        raise ConversionError(
            f"encoding '{enc}' needs a {dtype.name} array of shape (H, W{'' if channels == 1 else ', 3'}),"
            f" got {arr.dtype.name} {arr.shape}"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ConversionError(f"image is empty (shape {arr.shape})")
    msg = Image()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = enc
    msg.is_bigendian = 0
    msg.step = int(arr.shape[1] * channels * dtype.itemsize)
    data = array.array("B")
    data.frombytes(np.ascontiguousarray(arr, dtype=dtype.newbyteorder("<")).tobytes())
    msg.data = data
    return msg


def msg_to_image(msg: Any, desired_encoding: str | None = None) -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image`` as a numpy array (a copy; padding removed).

    Args:
        msg: the image message.
        desired_encoding: convert to this encoding: ``mono8`` (grey from colour, or mono16 scaled
            by 1/256), ``bgr8`` or ``rgb8`` (channel swap, or grey replicated); None keeps the
            message's own encoding.

    Returns:
        (H, W) array for mono encodings, (H, W, 3) for colour ones.

    Raises:
        ConversionError: unknown encoding, empty image, or ``step``/``data`` too small for the size.
    """
    enc = str(msg.encoding).lower()
    if enc not in IMAGE_ENCODINGS:
        raise ConversionError(f"unsupported encoding '{msg.encoding}': publish one of {', '.join(IMAGE_ENCODINGS)}")
    channels, dtype = IMAGE_ENCODINGS[enc]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height == 0 or width == 0:
        raise ConversionError(f"image is empty ({width}x{height})")
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise ConversionError(f"step {step} is smaller than a row of {width} px x {channels} ch ({row_bytes} B)")
    buf = np.frombuffer(msg.data, dtype=np.uint8)
    if buf.size < step * (height - 1) + row_bytes:
        raise ConversionError(
            f"data holds {buf.size} B, a {width}x{height} '{enc}' image with step {step} needs {step * height} B"
        )
    if buf.size < step * height:  # last row unpadded: pad a copy so that the reshape below works
        buf = np.concatenate([buf, np.zeros(step * height - buf.size, np.uint8)])
    rows = buf[: step * height].reshape(height, step)[:, :row_bytes]
    order: Literal[">", "<"] = ">" if msg.is_bigendian else "<"
    pixels = np.ascontiguousarray(rows).view(dtype.newbyteorder(order)).astype(dtype, copy=False)
    image = pixels.reshape(height, width, channels) if channels == 3 else pixels.reshape(height, width)
    image = np.array(image, copy=True)
    return image if desired_encoding is None else convert_encoding(image, enc, desired_encoding)


def convert_encoding(image: np.ndarray, source: str, target: str) -> np.ndarray:
    """Convert pixels between the supported encodings (see :func:`msg_to_image`).

    Raises:
        ConversionError: a conversion that is not supported (e.g. colour to mono16).
    """
    if target not in IMAGE_ENCODINGS:
        raise ConversionError(f"unsupported target encoding '{target}'")
    if source == target:
        return image
    if target == "mono8":
        if source == "mono16":
            return (image >> 8).astype(np.uint8)
        weights = np.array([0.114, 0.587, 0.299] if source == "bgr8" else [0.299, 0.587, 0.114])
        return np.clip(image.astype(np.float32) @ weights.astype(np.float32) + 0.5, 0, 255).astype(np.uint8)
    if target in ("bgr8", "rgb8"):
        if source in ("bgr8", "rgb8"):
            return np.ascontiguousarray(image[:, :, ::-1])
        grey = (image >> 8).astype(np.uint8) if source == "mono16" else image
        return np.repeat(grey[:, :, None], 3, axis=2)
    if target == "mono16" and source == "mono8":
        return image.astype(np.uint16) * 257
    raise ConversionError(f"cannot convert '{source}' to '{target}'")


# -- camera info ------------------------------------------------------------------------------------
def camera_info_msg(
    width: int,
    height: int,
    focal_px: tuple[float, float],
    centre_px: tuple[float, float],
    frame_id: str = "camera",
    stamp: Any = None,
    distortion: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
) -> Any:
    """A ``sensor_msgs/CameraInfo`` of a pinhole camera (plumb_bob, no rectification).

    Raises:
        ConversionError: non-positive size or focal length, or non-finite numbers.
    """
    from sensor_msgs.msg import CameraInfo

    fx, fy = (float(v) for v in focal_px)
    cx, cy = (float(v) for v in centre_px)
    if width <= 0 or height <= 0:
        raise ConversionError(f"camera size must be positive, got {width}x{height}")
    if not (fx > 0 and fy > 0 and math.isfinite(cx) and math.isfinite(cy)):
        raise ConversionError(f"focal lengths must be > 0 and centre finite, got f=({fx},{fy}) c=({cx},{cy})")
    msg = CameraInfo()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.width, msg.height = int(width), int(height)
    msg.distortion_model = "plumb_bob"
    msg.d = [float(v) for v in distortion]
    msg.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def camera_matrix(msg: Any) -> np.ndarray:
    """The 3x3 intrinsic matrix K of a ``sensor_msgs/CameraInfo``.

    Raises:
        ConversionError: K is not nine numbers or has a zero focal length (an uncalibrated camera).
    """
    k = np.asarray(msg.k, dtype=float)
    if k.size != 9:
        raise ConversionError(f"CameraInfo.k must hold 9 numbers, got {k.size}")
    k = k.reshape(3, 3)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ConversionError("CameraInfo.k has a zero focal length: the camera is not calibrated")
    return k


# -- float arrays and stamps --------------------------------------------------------------------
def to_float_list(values: Iterable[float] | np.ndarray, allow_nan: bool = True) -> list[float]:
    """A ``float64[]`` field's value from a 1-D array-like (NaN kept unless ``allow_nan`` is False).

    Raises:
        ConversionError: not 1-D numbers, an infinity, or a NaN where none is allowed.
    """
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConversionError(f"expected numbers, got {values!r}") from exc
    if arr.ndim != 1:
        raise ConversionError(f"expected a 1-D array, got shape {arr.shape}")
    if np.any(np.isinf(arr)) or (not allow_nan and np.any(np.isnan(arr))):
        raise ConversionError(f"array holds non-finite values: {arr.tolist()}")
    return [float(v) for v in arr]


def from_float_list(values: Sequence[float], length: int | None = None) -> np.ndarray:
    """A ``float64[]`` field as a float numpy array, optionally checking its length.

    Raises:
        ConversionError: the length differs from ``length``.
    """
    arr = np.asarray(list(values), dtype=float)
    if length is not None and arr.size != length:
        raise ConversionError(f"expected {length} values, got {arr.size}")
    return arr


def stamp_to_seconds(stamp: Any) -> float:
    """A ``builtin_interfaces/Time`` in seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def seconds_to_stamp(seconds: float) -> Any:
    """A ``builtin_interfaces/Time`` from seconds (non-negative)."""
    from builtin_interfaces.msg import Time

    if not math.isfinite(seconds) or seconds < 0:
        raise ConversionError(f"a stamp needs finite non-negative seconds, got {seconds}")
    sec = int(math.floor(seconds))
    nanosec = min(int(round((seconds - sec) * 1e9)), 999_999_999)
    return Time(sec=sec, nanosec=nanosec)


# -- our messages -----------------------------------------------------------------------------------
def segment_deflections_msg(
    dx_m: Sequence[float] | np.ndarray,
    dy_m: Sequence[float] | np.ndarray,
    valid: bool,
    status: str,
    source: str,
    x_m: Sequence[float] | np.ndarray = (),
    y_m: Sequence[float] | np.ndarray = (),
    confidence: Sequence[float] | np.ndarray = (),
    tip_dx_m: float = math.nan,
    tip_dy_m: float = math.nan,
    header: Any = None,
) -> Any:
    """A ``tentacle_msgs/SegmentDeflections`` (SI; NaN marks numbers that were not measured).

    Raises:
        ConversionError: the per-segment arrays differ in length.
    """
    from tentacle_msgs.msg import SegmentDeflections

    msg = SegmentDeflections()
    if header is not None:
        msg.header = header
    msg.header.frame_id = msg.header.frame_id or "tentacle_base"
    msg.dx, msg.dy = to_float_list(dx_m), to_float_list(dy_m)
    msg.x, msg.y = to_float_list(x_m), to_float_list(y_m)
    msg.confidence = to_float_list(confidence)
    n = len(msg.dx)
    for name in ("dy", "x", "y", "confidence"):
        if len(getattr(msg, name)) not in (0, n):
            raise ConversionError(f"SegmentDeflections.{name} has {len(getattr(msg, name))} values, dx has {n}")
    msg.tip_dx, msg.tip_dy = float(tip_dx_m), float(tip_dy_m)
    msg.valid = bool(valid)
    msg.status = str(status)
    msg.source = str(source)
    return msg
