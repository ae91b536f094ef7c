"""Which camera frames a bag keeps: every frame the trial measures, and every n-th of the rest.

A trial measures the frames whose header stamp lies in a measurement window ``[settled, next
setpoint/end/error)`` (the analysis reads the deflections of exactly those frames), and the vision
takes its reference from the last frame before the ``reference`` event. :class:`FrameKeeper` keeps all
of these, so running the vision again on a bag's frames gives the live numbers, and thins out the
rest (the ramps between setpoints, the waits) to every n-th frame, and at most one every
``outside_period_s``: the bag shrinks and the replay still shows the whole trial, at a lower frame
rate between the windows.

The reference candidates are the frames of the last ``reference_candidates`` measurements (the
``/vision/deflections`` stamps, which are their frames' stamps) before the ``reference`` event: the
vision takes the frame it measured last when the capture is asked for, and the trial announces the
capture right after. Without measurements, the frames of the last ``lookback_s`` are kept instead.

Frames are stored as they arrived (raw ``sensor_msgs/Image``, lossless); nothing is re-encoded.
Because an event may arrive a little after the frames it opens a window on, the frames not kept are
held for ``lookback_s`` and written when an event claims them.
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field

#: events that open a measurement window (at their header stamp)
WINDOW_START_EVENTS = ("settled",)
#: events that end a measurement window
WINDOW_END_EVENTS = ("setpoint", "end", "error")
#: the event that follows the vision's reference capture (the reference is a frame shortly before)
REFERENCE_EVENT = "reference"


def header_stamp_ns(cdr: bytes | memoryview) -> int | None:
    """The header stamp of a serialized message that starts with a ``std_msgs/Header``.

    ``sensor_msgs/Image`` and ``tentacle_msgs/SegmentDeflections`` do: after the 4-byte CDR
    encapsulation come ``int32 sec`` and ``uint32 nanosec``. None when the bytes are too short.
    """
    if len(cdr) < 12:
        return None
    order = "<" if cdr[1] == 1 else ">"  # encapsulation 0x0001: little-endian CDR
    sec, nanosec = struct.unpack_from(f"{order}iI", cdr, 4)
    return int(sec) * 1_000_000_000 + int(nanosec)


@dataclass
class FrameKeeper:
    """Decides, frame by frame and event by event, which camera frames go into the bag.

    Args:
        every: outside the measurement windows keep every n-th frame (0: none, 1: all).
        keep_measured: keep every frame in a measurement window and the reference candidates.
        lookback_s: how long a frame not kept is held for an event that may still claim it (and
            how far before the ``reference`` event its candidates reach without measurements).
        outside_period_s: outside the windows, at most one frame per this many seconds (0: no limit).
        reference_candidates: how many of the last measured frames before ``reference`` are kept.
    """

    every: int = 1
    keep_measured: bool = True
    lookback_s: float = 0.5
    outside_period_s: float = 0.0
    reference_candidates: int = 2
    kept_measured: int = 0
    kept_decimated: int = 0
    seen: int = 0
    _ranges: list[list[int | None]] = field(default_factory=list)  # [start, end or None] in stamp ns
    _held: deque[tuple[int, int, bytes]] = field(default_factory=deque)  # stamp, log time, data
    _measured: deque[int] = field(default_factory=lambda: deque(maxlen=16))  # stamps of measured frames
    _last_outside_ns: int | None = None

    def __post_init__(self) -> None:
        if self.every < 0:
            raise ValueError(f"every must be >= 0 (0: no frames outside the windows), got {self.every}")
        if not 0.0 <= self.lookback_s <= 10.0:
            raise ValueError(f"lookback_s must be within 0..10 s, got {self.lookback_s}")
        if not 0.0 <= self.outside_period_s <= 3600.0:
            raise ValueError(f"outside_period_s must be within 0..3600 s, got {self.outside_period_s}")
        if not 1 <= self.reference_candidates <= 16:
            raise ValueError(f"reference_candidates must be within 1..16, got {self.reference_candidates}")

    @property
    def dropped(self) -> int:
        """Frames seen and not (yet) kept."""
        return self.seen - self.kept_measured - self.kept_decimated

    def _claimed(self, stamp: int) -> bool:
        return any(start is not None and start <= stamp and (end is None or stamp < end) for start, end in self._ranges)

    def on_frame(self, log_time_ns: int, data: bytes) -> list[tuple[int, bytes]]:
        """A frame arrived: the ``(log time, data)`` frames to write now (this one or none)."""
        self.seen += 1
        stamp = header_stamp_ns(data)
        n = self.seen - 1
        if self.keep_measured and stamp is not None and self._claimed(stamp):
            self.kept_measured += 1
            return [(log_time_ns, data)]
        when = stamp if stamp is not None else log_time_ns
        if self.every and n % self.every == 0 and self._outside_due(when):
            self.kept_decimated += 1
            self._last_outside_ns = when
            return [(log_time_ns, data)]
        if self.keep_measured and stamp is not None:
            self._held.append((stamp, log_time_ns, data))
            while self._held and self._held[0][0] < stamp - int(self.lookback_s * 1e9):
                self._held.popleft()
        return []

    def _outside_due(self, when_ns: int) -> bool:
        last = self._last_outside_ns
        return self.outside_period_s <= 0 or last is None or when_ns - last >= self.outside_period_s * 1e9

    def on_measurement(self, stamp_ns: int) -> None:
        """A measurement of the frame stamped ``stamp_ns`` arrived (a ``/vision/deflections``)."""
        self._measured.append(int(stamp_ns))

    def on_event(self, event: str, stamp_ns: int) -> list[tuple[int, bytes]]:
        """A trial event arrived: the held frames it claims, to write now (in arrival order)."""
        if not self.keep_measured:
            return []
        if event in WINDOW_END_EVENTS:
            for window in self._ranges:
                if window[1] is None:
                    window[1] = stamp_ns
        if event in WINDOW_START_EVENTS:
            self._ranges.append([stamp_ns, None])
        elif event == REFERENCE_EVENT:
            candidates = [t for t in self._measured if t <= stamp_ns][-self.reference_candidates :]
            if candidates:
                self._ranges.extend([t, t + 1] for t in candidates)
            else:
                self._ranges.append([stamp_ns - int(self.lookback_s * 1e9), stamp_ns + 1])
        else:
            return []
        del self._ranges[:-32]  # stamps only grow: old windows claim nothing any more
        claimed = [(t, d) for s, t, d in self._held if self._claimed(s)]
        self._held = deque(h for h in self._held if not self._claimed(h[0]))
        self.kept_measured += len(claimed)
        return claimed
