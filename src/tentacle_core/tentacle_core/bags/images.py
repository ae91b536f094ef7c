"""Camera frames stored smaller without loss: a colour frame whose three channels are equal as mono8.

A grey camera delivered as ``bgr8`` (a mono sensor behind a driver that replicates the channels, a
simulated camera with no tint) carries every pixel three times; ``mono8`` holds the same pixels once,
so zstd has a third of the bytes to compress (a 1280x1024 frame with sensor noise: 1.28 MB as bgr8,
0.75 MB as mono8, both after zstd). Nothing is lost: a grey ``bgr8``/``rgb8`` frame *is* its mono8
frame with the channel repeated, and the vision's grey conversion (OpenCV's fixed-point
``BGR2GRAY``, whose weights sum to exactly one) gives the same grey image from either, so running the
vision again on the stored frame gives the live numbers. A frame with any pixel whose channels differ
is stored as it came.

The stored frame is an ordinary ``sensor_msgs/Image`` (same header, ``encoding: mono8``), which
rosbags, the ``mcap`` library and Foxglove read as they read any other.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tentacle_core.bags.schema import typestore

IMAGE_TYPE = "sensor_msgs/msg/Image"
#: colour encodings whose grey frames are stored as mono8
COLOUR_ENCODINGS = ("bgr8", "rgb8")


def _colour_pixels(msg: Any) -> np.ndarray | None:
    """The (H, W, 3) pixels of a well-formed 8-bit colour image message, else None."""
    if str(msg.encoding).lower() not in COLOUR_ENCODINGS:
        return None
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if height <= 0 or width <= 0 or step < 3 * width or data.size < height * step:
        return None  # a malformed frame is stored as it came; the reader reports it
    return data[: height * step].reshape(height, step)[:, : 3 * width].reshape(height, width, 3)


def is_grey(pixels: np.ndarray) -> bool:
    """True when every pixel of an (H, W, 3) image has three equal channels.

    The first row is checked first, so a colour frame is rejected in microseconds.
    """
    first = pixels[:1]
    if not (np.array_equal(first[..., 0], first[..., 1]) and np.array_equal(first[..., 0], first[..., 2])):
        return False
    return bool(np.array_equal(pixels[..., 0], pixels[..., 1]) and np.array_equal(pixels[..., 0], pixels[..., 2]))


def mono8_if_grey(cdr: bytes | memoryview) -> bytes | None:
    """The serialized mono8 ``sensor_msgs/Image`` of a grey bgr8/rgb8 frame; None for any other frame.

    Args:
        cdr: a serialized ``sensor_msgs/Image`` (CDR, as a subscription with ``raw=True`` gets it).

    Returns:
        The mono8 message (same header, ``step == width``) when all three channels of every pixel
        are equal, else None (a colour frame, another encoding, or bytes that do not parse: store
        those as they came).
    """
    store = typestore()
    try:
        msg = store.deserialize_cdr(bytes(cdr), IMAGE_TYPE)
    except Exception:  # rosbags raises SerdeError, from a private module: bad bytes stay as they came
        return None
    pixels = _colour_pixels(msg)
    if pixels is None or not is_grey(pixels):
        return None
    mono = store.types[IMAGE_TYPE](
        header=msg.header,
        height=msg.height,
        width=msg.width,
        encoding="mono8",
        is_bigendian=0,
        step=msg.width,
        data=np.ascontiguousarray(pixels[..., 0]).reshape(-1),
    )
    return bytes(store.serialize_cdr(mono, IMAGE_TYPE))
