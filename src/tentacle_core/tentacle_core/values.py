"""Plain values in and out: real numbers and arrays from callers, float lists, JSON-safe data.

Every entry point (library, CLI, services) checks what it is given with :func:`real_number` and
:func:`real_array`, so that a string, a boolean, a nested list or a NaN is refused with the same
words everywhere; :func:`json_safe` is the one NaN -> ``null`` conversion of every JSON output.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def real_number(value: Any, what: str, error: type[Exception] = ValueError) -> float:
    """``value`` as a finite float; a string, a boolean, a list or NaN/inf is refused.

    Raises:
        error: the message names ``what`` and says what was given.
    """
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if not _is_real(value):
        raise error(f"{what} must be a number, got {type(value).__name__} {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise error(f"{what} must be finite (got {number})")
    return number


def real_array(value: Any, what: str, error: type[Exception] = ValueError) -> np.ndarray:
    """``value`` as a finite float array (any shape; the caller checks it); strings and booleans are refused.

    Raises:
        error: not numbers (strings, booleans, ragged lists), or NaN/inf anywhere.
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nesting
        raise error(f"{what} must be numbers, got {value!r}") from exc
    if raw.dtype.kind not in "iuf":
        raise error(f"{what} must be numbers, got {value!r}")
    array = raw.astype(float)
    if not np.all(np.isfinite(array)):
        raise error(f"{what} must be finite (got NaN or inf)")
    return array


def float_list(values: Any) -> list[float]:
    """Plain Python floats of an array-like, flattened (for messages and JSON)."""
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]


def json_safe(value: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays become Python values, NaN and inf become None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value
