"""Reading numbers out of our YAML config files, with errors that name the file and key."""

from __future__ import annotations

import math
from typing import Any


def read_number(section: dict[str, Any], key: str, where: str, error: type[Exception] = ValueError,
                positive: bool = True) -> float:
    """``section[key]`` as a finite float (and > 0 unless ``positive`` is False).

    Raises:
        error: the key is missing, not a number, not finite, or not positive; the message says
            ``<where>.<key>`` so a user finds the line to fix.
    """
    if key not in section:
        raise error(f"{where}: missing key '{key}'")
    try:
        value = float(section[key])
    except (TypeError, ValueError) as exc:
        raise error(f"{where}.{key}: expected a number, got {section[key]!r}") from exc
    if not math.isfinite(value):
        raise error(f"{where}.{key}: must be finite, got {value}")
    if positive and value <= 0.0:
        raise error(f"{where}.{key}: must be > 0, got {value}")
    return value
