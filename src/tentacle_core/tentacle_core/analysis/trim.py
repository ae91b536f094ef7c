"""Closed-loop field trim: with the tentacle made, the field that brings its measured shape nearest the request.

No rclpy. The one free input once a tentacle exists is the field. :func:`trim_field` minimises
|dx(B) - r|^2 over B within the coil's limit from measurements only (no model): a first step by the
best scale of the measured shape to the request (s = d.r / d.d, as the paper's normalisation), then
secant steps on the linearised shape dx(B) ~ dx_a + (B - B_a) g through the last two measurements,
B* = B_b + g.(r - dx_b) / g.g, each step bounded. It stops when the field moves less than
``tolerance_tesla``, when a step does not improve the error (it then returns to the best field), at
the limit, or after ``max_steps``. A field trim can fix the size of a shape, not its form: what it
cannot close needs a redesign.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

#: a step changes the field by at most this fraction of it
MAX_STEP_FRACTION = 0.5


@dataclass
class TrimStep:
    """One field the trim tried and what the vision measured there."""

    field_tesla: float
    dx_m: list[float] | None
    raw_mape: float | None
    elapsed_s: float = 0.0


@dataclass
class TrimResult:
    """Every step, the best field and why the trim stopped."""

    steps: list[TrimStep]
    best_field_tesla: float
    best_dx_m: list[float] | None
    start_raw_mape: float | None
    best_raw_mape: float | None
    converged: bool
    reason: str
    extra: dict[str, float] = field(default_factory=dict)


def raw_mape(dx_m: Sequence[float] | np.ndarray, requested_m: Sequence[float] | np.ndarray) -> float:
    """sum|d - r| / sum|r| of one shape (the paper's raw MAPE, a fraction)."""
    from tentacle_core.analysis.compute import mape_raw

    return mape_raw([[float(v) for v in dx_m]], [[float(v) for v in requested_m]])


def trim_field(
    measure: Callable[[float], np.ndarray | None],
    requested_m: Sequence[float],
    start_field_tesla: float,
    start_dx_m: Sequence[float],
    limit_tesla: float,
    tolerance_tesla: float = 2e-6,
    max_steps: int = 8,
) -> TrimResult:
    """Trim the field from ``start_field_tesla`` (where ``start_dx_m`` was measured).

    Args:
        measure: sets the field (T), waits until the measurement settles and returns dx (m), or
            None when no valid measurement came.
        requested_m: the requested dx per segment.
        limit_tesla: |field| never exceeds this.

    Raises:
        ValueError: a non-finite start or request, or a limit that excludes the start.
    """
    r = np.asarray(requested_m, dtype=float)
    d0 = np.asarray(start_dx_m, dtype=float)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(d0)) and math.isfinite(start_field_tesla)):
        raise ValueError("trim needs a finite request, start field and start measurement")
    if not 0.0 < abs(start_field_tesla) <= limit_tesla:
        raise ValueError(f"start field {start_field_tesla * 1e3:.3g} mT outside (0, {limit_tesla * 1e3:.3g}] mT")
    start_error = raw_mape(d0, r)
    steps = [TrimStep(float(start_field_tesla), d0.tolist(), start_error)]
    history = [(float(start_field_tesla), d0)]
    best = 0

    def clamp(b_new: float, b_old: float) -> float:
        span = MAX_STEP_FRACTION * abs(b_old)
        return float(np.clip(np.clip(b_new, b_old - span, b_old + span), -limit_tesla, limit_tesla))

    dd = float(d0 @ d0)
    scale = float(d0 @ r) / dd if dd > 0 else 1.0
    b_next = clamp(start_field_tesla * (scale if scale > 0 else 1.0), start_field_tesla)
    reason, converged = f"{max_steps} steps", False
    for _ in range(max_steps):
        b_prev = history[-1][0]
        if abs(b_next - b_prev) < tolerance_tesla:
            reason, converged = "converged: the field moved less than the tolerance", True
            break
        measured = measure(b_next)
        if measured is None or not np.all(np.isfinite(measured)):
            steps.append(TrimStep(b_next, None, None))
            reason = "no valid measurement at the last field"
            break
        error = raw_mape(measured, r)
        steps.append(TrimStep(b_next, np.asarray(measured).tolist(), error))
        history.append((b_next, np.asarray(measured, dtype=float)))
        if error < (steps[best].raw_mape or math.inf):
            best = len(steps) - 1
        elif len(history) > 2:
            reason, converged = "converged: the last step did not improve the error", True
            break
        (b_a, d_a), (b_b, d_b) = history[-2], history[-1]
        g = (d_b - d_a) / (b_b - b_a)
        gg = float(g @ g)
        if gg == 0.0:
            reason = "the shape does not change with the field"
            break
        b_next = clamp(b_b + float(g @ (r - d_b)) / gg, b_b)
        if abs(b_next) >= limit_tesla and abs(b_b) >= limit_tesla * (1 - 1e-9):
            reason = "at the coil's limit"
            break
    chosen = steps[best]
    if steps[-1] is not chosen and chosen.dx_m is not None:
        measure(chosen.field_tesla)  # leave the tentacle at the best field
    return TrimResult(steps, chosen.field_tesla, chosen.dx_m, start_error, chosen.raw_mape, converged, reason)
