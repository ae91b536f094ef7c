"""The liveness watch a trial holds on its lab: ROS subscriptions feeding
:class:`tentacle_core.liveness.LivenessWatch`.

Watched while a trial runs (settings in ``config/lab.yaml``, ``lab.watch``):

* the camera (``/camera/camera_info``, one per frame): stalled after ``stall_periods`` frames;
* the vision node (``/vision/deflections``, one per frame): lost when silent, restarted when a new
  process publishes (its reference frame died with the old one);
* the coil driver (``/coil_driver/state``): lost when silent, restarted when a new process publishes
  (a running goal died with it), a latched fault, or not active;
* the recorder process the trial started: stopped when it exits;
* ``/lab/events`` of `tentacle up`: a watched node the launcher saw die is lost at once.

:meth:`LabWatch.raise_if_lost` is called from every wait of the trial (``RosSession.guard``), so a
loss ends the trial within one spin of being noticed.
"""

from __future__ import annotations

import contextlib
import json
import math
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from tentacle_core.config import CONFIG_DIR
from tentacle_core.liveness import LivenessWatch, Loss

DEFAULT_LAB_FILE = CONFIG_DIR / "lab.yaml"
#: where `tentacle up` announces a node's death (tentacle_lab.launcher.LAB_EVENTS; not imported: the
#: launcher pulls in the lab file machinery a trial does not need)
LAB_EVENTS = "/lab/events"
#: at most this many queued callbacks are taken before a silent stream is judged
_DRAIN_MAX = 500
#: the coil is at zero when |B| is below this (the coil driver's absolute settling tolerance)
ZERO_FIELD_TESLA = 2e-5


class LabLost(RuntimeError):
    """A node the trial needs was lost; ``loss`` says which and how."""

    def __init__(self, loss: Loss, where: str) -> None:
        super().__init__(loss.sentence(where))
        self.loss = loss
        self.where = where


@dataclass(frozen=True)
class WatchSettings:
    """``lab.watch`` of the lab file (docs/trials.md)."""

    stall_periods: float = 12.0
    min_gap_s: float = 5.0
    camera_rate_hz: float = 15.0
    coil_state_rate_hz: float = 10.0
    first_message_timeout_s: float = 30.0


def load_watch_settings(path: str | Path | None = None) -> WatchSettings:
    """``lab.watch`` of ``path`` (default ``config/lab.yaml``); defaults where it is absent.

    Raises:
        ValueError: a key that is not a setting, or a value that is not a positive number (names the file
            and key).
    """
    file = Path(path) if path is not None else DEFAULT_LAB_FILE
    try:
        data = yaml.safe_load(file.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{file}: cannot read the lab file ({exc})") from exc
    section = (data.get("lab") or {}).get("watch") if isinstance(data, dict) else None
    if section is None:
        return WatchSettings()
    if not isinstance(section, dict):
        raise ValueError(f"{file}: lab.watch: expected a mapping")
    known = WatchSettings.__dataclass_fields__
    values: dict[str, float] = {}
    for key, value in section.items():
        if key not in known:
            raise ValueError(f"{file}: lab.watch.{key}: unknown key (expected {sorted(known)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{file}: lab.watch.{key}: expected a positive number, got {value!r}")
        values[key] = float(value)
    return WatchSettings(**values)


def _gid(info: Any) -> str:
    """The publisher's GID from a subscription's message info, as hex ("" if the RMW gives none)."""
    gid = info.get("publisher_gid") if isinstance(info, dict) else None
    data = gid.get("data") if isinstance(gid, dict) else None
    return bytes(data).hex() if data is not None else ""


class LabWatch:
    """Subscriptions on ``node`` that feed a :class:`LivenessWatch`; see the module docstring."""

    def __init__(
        self,
        node: Any,
        settings: WatchSettings,
        where: Callable[[], str] = lambda: "",
        recorder: subprocess.Popen[bytes] | None = None,
        clock: Callable[[], float] = time.monotonic,
        drain: Callable[[], None] | None = None,
    ) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import CameraInfo
        from std_msgs.msg import String

        from tentacle_msgs.msg import CoilState, SegmentDeflections
        from tentacle_ros.qos import RELIABLE, SENSOR, STATE

        self.settings, self.where, self.recorder, self.clock = settings, where, recorder, clock
        self.liveness = LivenessWatch(settings.stall_periods, settings.min_gap_s)
        self.coil_state: Any = None
        self.coil_state_at: float | None = None  # when it arrived (the watch's clock)
        #: the coil driver's /diagnostics values (``last_rejection`` says why a goal was refused)
        self.coil_diagnostics: dict[str, str] = {}
        self.armed = False
        self.arrivals = 0  # messages taken so far (a drain stops when no more come)
        #: takes one ready callback without waiting (the session's executor); see :meth:`raise_if_lost`
        self.drain = drain
        streams = (
            ("sim_camera", "/camera/camera_info", CameraInfo, SENSOR, settings.camera_rate_hz, "stalled", ""),
            (
                "vision",
                "/vision/deflections",
                SegmentDeflections,
                STATE,
                settings.camera_rate_hz,
                "lost",
                "a restarted vision has no reference frame of this trial (it died with the old process)",
            ),
            (
                "coil_driver",
                "/coil_driver/state",
                CoilState,
                STATE,
                settings.coil_state_rate_hz,
                "lost",
                "a goal it was running died with the old process",
            ),
        )
        self._subscriptions = []
        for name, topic, msg_type, qos, rate_hz, cause, restart_means in streams:
            self.liveness.expect_stream(name, topic, rate_hz, cause, restart_means)
            self._subscriptions.append(node.create_subscription(msg_type, topic, self._on_message(topic), qos))
        self._subscriptions.append(
            node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, RELIABLE)
        )
        self._subscriptions.append(node.create_subscription(String, LAB_EVENTS, self._on_lab_event, RELIABLE))

    def _on_lab_event(self, msg: Any) -> None:
        """The launcher saw a node die: a node the trial needs is lost at once (not after its gap)."""
        try:
            event = json.loads(msg.data)
        except ValueError:
            return
        if isinstance(event, dict) and event.get("event") == "died":
            self.liveness.node_died(str(event.get("node", "?")), str(event.get("how", "")), self.clock())

    def _on_message(self, topic: str) -> Callable[[Any, Any], None]:
        def callback(msg: Any, info: Any) -> None:
            self.arrivals += 1
            self.liveness.arrived(topic, self.clock(), _gid(info))
            if topic == "/coil_driver/state":
                self.coil_state, self.coil_state_at = msg, self.clock()
                if self.armed and msg.fault:
                    self.liveness.fault("coil_driver", msg.fault_reason, self.clock())
                elif self.armed and msg.lifecycle_state != "active":
                    self.liveness.fault("coil_driver", f"the driver is {msg.lifecycle_state}, not active", self.clock())

        return callback

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if "last_rejection" in values:  # the coil driver's health status
                self.coil_diagnostics = values

    # -- the trial's side -----------------------------------------------------------------------
    def missing_streams(self) -> list[str]:
        """Watched topics with no first message yet."""
        return self.liveness.waiting_for()

    @contextlib.contextmanager
    def busy(self) -> Iterator[None]:
        """While the trial waits on a call (a node computing its answer): silent streams are no loss."""
        self.liveness.pause()
        try:
            yield
        finally:
            self.liveness.resume(self.clock())

    def arm(self) -> None:
        """From now on faults and an inactive driver count (before, the trial is still setting up)."""
        self.armed = True

    def loss(self) -> Loss | None:
        """The first loss so far (the recorder's exit included)."""
        if self.recorder is not None and self.recorder.poll() is not None:
            self.liveness.process_ended("recorder", self.recorder.returncode, self.clock())
        return self.liveness.check(self.clock())

    def raise_if_lost(self) -> None:
        """Raise :class:`LabLost` once something the trial needs is lost (the guard of every wait).

        Before a silent stream counts, the messages queued while this process was not scheduled are
        taken (``drain``): on a loaded machine the trial itself, not the node, is often the late one.
        """
        if self.drain is not None and self.liveness.loss is None and self.liveness.silent_stream(self.clock()):
            for _ in range(_DRAIN_MAX):
                before = self.arrivals
                self.drain()
                if self.arrivals == before:
                    break
        loss = self.loss()
        if loss is not None:
            raise LabLost(loss, self.where())

    def field_magnitude_tesla(self) -> float:
        """|B| the coil driver last reported (NaN before its first state)."""
        state = self.coil_state
        if state is None:
            return math.nan
        vector = list(state.field_vector_tesla)
        return math.sqrt(sum(v * v for v in vector)) if vector else abs(state.field_tesla)
