"""What a running trial knows about its lab: streams that must keep coming from the same publisher,
faults and processes that end it. Pure logic (no ROS): the trial feeds it arrivals and observations
with their times and asks :meth:`LivenessWatch.check` for the first loss.

A stream (a topic some node publishes at a known rate) is lost when no message has come for
``stall_periods`` of its periods (the nominal one, or the longer one it is seen to keep on a loaded
machine), nor for twice the longest silence it already came back from, and never sooner than
``min_gap_s``. A node the lab saw die is lost at once. The first message fixes the stream's
publisher; a message from another publisher means the node restarted (or a second lab publishes the
same topic), and what the old process held (the vision node's reference frame, a running goal) is
gone. The first loss is kept: later ones are consequences (a dead camera also stops the vision node).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: weight of the newest interval in a stream's running mean period
_PERIOD_WEIGHT = 0.1
#: a stream that came back after a silence may be silent twice as long again before it is lost
_LONGEST_GAP_FACTOR = 2.0
#: a publisher heard from this recently is still alive when another appears (no restart: a second one)
_STILL_ALIVE_S = 1.0


@dataclass(frozen=True)
class Loss:
    """Why a trial cannot go on: which node, what happened to it, in words."""

    node: str  # the lab's name for it: "vision", "sim_camera", "coil_driver", "recorder"
    cause: str  # "lost", "stalled", "restarted", "doubled" (a second publisher), "fault", "stopped"
    detail: str  # what was seen, e.g. "no /vision/deflections for 2.1 s"
    at_s: float  # the watch's clock when it was noticed

    def sentence(self, where: str = "") -> str:
        """One line for the operator, e.g. ``vision lost at setpoint 4/11 (no /vision/deflections for 2.1 s)``."""
        return f"{self.node} {self.cause}{' ' + where if where else ''} ({self.detail})"


@dataclass
class _Stream:
    node: str
    topic: str
    period_s: float
    cause: str
    last_s: float | None = None
    #: what a restart of the publisher costs the trial, in words (e.g. the vision's reference)
    restart_means: str = ""
    publisher: str | None = None
    observed_period_s: float = 0.0
    longest_interval_s: float = 0.0  # the longest silence it came back from


class LivenessWatch:
    """The first loss among the watched streams, faults and processes.

    Args:
        stall_periods: periods without a message after which a stream is lost.
        min_gap_s: a stream is never lost sooner than this.

    Raises:
        ValueError: a non-positive or non-finite setting.
    """

    def __init__(self, stall_periods: float = 20.0, min_gap_s: float = 2.0) -> None:
        for name, value in (("stall_periods", stall_periods), ("min_gap_s", min_gap_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        self.stall_periods = float(stall_periods)
        self.min_gap_s = float(min_gap_s)
        self._streams: dict[str, _Stream] = {}
        self.loss: Loss | None = None
        self._paused = False

    # -- what is watched ------------------------------------------------------------------------
    def expect_stream(
        self, node: str, topic: str, rate_hz: float, cause: str = "lost", restart_means: str = ""
    ) -> None:
        """Watch ``topic`` of ``node``, published at ``rate_hz``.

        Args:
            node: the lab's name of the publishing node.
            topic: the topic.
            rate_hz: its publishing rate.
            cause: the word for its silence ("lost"; "stalled" for a camera).
            restart_means: what a new publisher costs, in words (appended to the reason).
        """
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"{topic}: rate_hz must be a positive number, got {rate_hz!r}")
        self._streams[topic] = _Stream(node, topic, 1.0 / rate_hz, cause, restart_means=restart_means)

    def max_gap_s(self, topic: str) -> float:
        """How long ``topic`` may be silent before it is lost: ``stall_periods`` of its nominal period or
        of the period it is seen to keep (a loaded machine slows a node down without it being lost),
        and never less than ``min_gap_s``."""
        stream = self._streams[topic]
        kept = self.stall_periods * max(stream.period_s, stream.observed_period_s)
        return max(self.min_gap_s, kept, _LONGEST_GAP_FACTOR * stream.longest_interval_s)

    def waiting_for(self) -> list[str]:
        """Watched topics that have not delivered a first message."""
        return [s.topic for s in self._streams.values() if s.last_s is None]

    # -- observations ---------------------------------------------------------------------------
    def arrived(self, topic: str, now_s: float, publisher: str = "") -> None:
        """A message of ``topic`` arrived at ``now_s`` from ``publisher`` (an id; "" if unknown)."""
        stream = self._streams.get(topic)
        if stream is None:
            return
        previous_s, stream.last_s = stream.last_s, now_s
        if previous_s is not None:  # a running mean of its period (the last ~10 messages weigh most)
            interval = max(0.0, now_s - previous_s)
            stream.longest_interval_s = max(stream.longest_interval_s, interval)
            if stream.observed_period_s == 0.0:
                stream.observed_period_s = interval
            stream.observed_period_s += _PERIOD_WEIGHT * (interval - stream.observed_period_s)
        if not publisher:
            return
        if stream.publisher is None:
            stream.publisher = publisher
        elif publisher != stream.publisher:
            if previous_s is not None and now_s - previous_s < _STILL_ALIVE_S:  # the first one goes on too
                why = f"a second publisher of {stream.topic}: another lab or tool on this ROS domain?"
                self._lose(Loss(stream.node, "doubled", why, now_s))
            else:
                why = f"a new publisher of {stream.topic}" + (
                    f"; {stream.restart_means}" if stream.restart_means else ""
                )
                self._lose(Loss(stream.node, "restarted", why, now_s))

    def fault(self, node: str, reason: str, now_s: float) -> None:
        """``node`` reports a fault (``reason`` in words; an empty reason is named as such)."""
        self._lose(Loss(node, "fault", reason or "a fault without a reason", now_s))

    def node_died(self, node: str, how: str, now_s: float) -> None:
        """The lab saw ``node`` die (``how``: "signal 9", "exit code 1"); only nodes with a watched stream count."""
        means = [s.restart_means for s in self._streams.values() if s.node == node]
        if means:
            self._lose(Loss(node, "lost", f"the lab saw it die: {how}" + (f"; {means[0]}" if means[0] else ""), now_s))

    def process_ended(self, node: str, exit_code: int, now_s: float) -> None:
        """A process the trial owns ended (negative code: killed by that signal)."""
        how = f"killed by signal {-exit_code}" if exit_code < 0 else f"exit code {exit_code}"
        self._lose(Loss(node, "stopped", how, now_s))

    def pause(self) -> None:
        """A node is busy answering the trial's call (a new scene, a reference frame): the silence of any
        stream does not count until :meth:`resume` (a plant re-solving stops the camera and so the vision)."""
        self._paused = True

    def resume(self, now_s: float) -> None:
        """The call was answered: every stream counts again, its gap from ``now_s`` at the earliest."""
        self._paused = False
        for stream in self._streams.values():
            if stream.last_s is not None:
                stream.last_s = max(stream.last_s, now_s)

    # -- the verdict ----------------------------------------------------------------------------
    def silent_stream(self, now_s: float) -> Loss | None:
        """The first stream silent past its gap at ``now_s``, as a loss not yet kept (None if none).

        A caller whose own process was starved asks this first, takes the messages queued meanwhile,
        and only then calls :meth:`check` (a queued message is no silence of its publisher).
        """
        if self._paused:
            return None
        for stream in self._streams.values():  # in the order given: upstream first
            if stream.last_s is not None and now_s - stream.last_s > self.max_gap_s(stream.topic):
                return Loss(stream.node, stream.cause, f"no {stream.topic} for {now_s - stream.last_s:.1f} s", now_s)
        return None

    def check(self, now_s: float) -> Loss | None:
        """The first loss so far (streams are checked against ``now_s``), or None."""
        if self.loss is None:
            silent = self.silent_stream(now_s)
            if silent is not None:
                self._lose(silent)
        return self.loss

    def _lose(self, loss: Loss) -> None:
        if self.loss is None:
            self.loss = loss
