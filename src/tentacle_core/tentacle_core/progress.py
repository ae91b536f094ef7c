"""Progress where people wait: one line with done/total, rate and time left, at most every second.

Used by the babble, the surrogate's training, the benchmarks and a running trial. On a terminal the
line is redrawn in place; into a log or a pipe each report is a line of its own (so a launcher's
prefixed output stays readable)::

    babble elastica +5.0 mT: 6912/13824 designs (50%), 7210 designs/s, 1 s left
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO


def format_duration(seconds: float) -> str:
    """``42 s``, ``3 min 5 s``, ``1 h 2 min``; ``?`` when unknown."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s"
    return f"{s // 3600} h {s % 3600 // 60} min"


class Progress:
    """Reports ``done`` out of ``total`` with the rate and the time left.

    Args:
        total: units of work in all (0 or less: unknown, no percentage or time left).
        label: what is being done, e.g. ``"babble elastica +5.0 mT"``.
        unit: the unit's name in the plural (``"designs"``, ``"epochs"``).
        stream: where to write (default stderr).
        min_interval_s: reports closer together than this are skipped (the last one never is).
        emit: called with each line instead of writing to ``stream`` (e.g. a ROS logger).
        clock: seconds, monotonic (tests pass their own).
    """

    def __init__(
        self,
        total: int,
        label: str,
        unit: str = "",
        stream: TextIO | None = None,
        min_interval_s: float = 1.0,
        emit: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.total = int(total)
        self.label = label
        self.unit = unit
        self._stream = stream
        self._emit = emit
        self._min_interval_s = float(min_interval_s)
        self._clock = clock
        self._t0 = clock()
        self._last_report = -math.inf
        self._in_place = emit is None and bool(getattr(self.stream, "isatty", lambda: False)())

    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    def elapsed_s(self) -> float:
        return self._clock() - self._t0

    def line(self, done: int, note: str = "") -> str:
        """The report for ``done`` units (without printing it)."""
        elapsed = self.elapsed_s()
        rate = done / elapsed if elapsed > 0 else math.nan
        unit = f" {self.unit}" if self.unit else ""
        parts = [f"{done}/{self.total}{unit} ({100.0 * done / self.total:.0f}%)" if self.total > 0 else f"{done}{unit}"]
        if math.isfinite(rate):
            parts.append(f"{rate:.3g}{unit}/s")
        if self.total > 0:
            left = (self.total - done) / rate if rate and math.isfinite(rate) and rate > 0 else math.nan
            parts.append(
                f"{format_duration(left)} left" if done < self.total else f"done in {format_duration(elapsed)}"
            )
        if note:
            parts.append(note)
        return f"{self.label}: " + ", ".join(parts)

    def __call__(self, done: int, total: int | None = None, note: str = "") -> None:
        """Report progress (the ``(done, total)`` callback form the babble uses)."""
        if total is not None:
            self.total = int(total)
        now = self._clock()
        finished = self.total > 0 and done >= self.total
        if not finished and now - self._last_report < self._min_interval_s:
            return
        self._last_report = now
        text = self.line(done, note)
        if self._emit is not None:
            self._emit(text)
            return
        if self._in_place:
            self.stream.write("\r" + text + ("\n" if finished else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
