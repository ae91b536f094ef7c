"""The live view: a Foxglove WebSocket server that serves the lab's topics (``tentacle view``).

:class:`ViewerServer` (no rclpy) owns the server and one channel per topic, named as in ROS. Messages
go out as the CDR bytes they arrived in, each channel carrying the full ``ros2msg`` definition, so
Foxglove decodes our ``tentacle_msgs`` without a ROS workspace and nothing is deserialised on the
way. Derived channels (``/viewer/scene``, ``/viewer/deflections``) come from
:mod:`tentacle_lab.viewer_scene`.

:class:`ViewerBridge` is the rclpy node that feeds it in the running lab: its own process (started by
``tentacle up`` when the lab file says ``view: true``), raw subscriptions, best effort for everything
but the latched design, and camera frames subscribed only while a viewer watches them (the vision
draws ``/vision/debug_image`` only when someone subscribes). A slow viewer never slows the lab: the
server queues at most ``message_backlog`` messages per client and drops the oldest, and a best-effort
reader never holds up a writer; ``tentacle view`` also runs at a lower CPU priority (nice +10), so
where the CPU is short the lab goes first. Replays stream into the same kind of server
(``tentacle replay BAG --view``).

``tentacle view [--host 127.0.0.1] [--port 8765]``; parameters in ``config/viewer.yaml``.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any, cast

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from tentacle_core.bags import BagError, typestore
from tentacle_core.config import CONFIG_DIR
from tentacle_lab.viewer_scene import DerivedViews

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_NICE = 10  # `tentacle view` runs below the lab's CPU priority
DEFAULT_BACKLOG = 24  # messages per client: ~1 s of the lab's traffic, at most ~24 frames in memory
DEFAULT_PARAMS_FILE = CONFIG_DIR / "viewer.yaml"
LAYOUT_FILE = CONFIG_DIR / "foxglove_layout.json"
SUBPROTOCOL = "foxglove.sdk.v1"

#: how the bridge subscribes: ``frames`` (best effort, depth 1, only while a viewer subscribes),
#: ``stream`` (best effort, depth 10), ``latched`` (reliable, transient local: late joiners get it)
SUBSCRIPTION_KINDS = ("frames", "stream", "latched")

#: the lab's topics on the viewer: topic -> (message type, subscription kind)
VIEW_TOPICS: dict[str, tuple[str, str]] = {
    "/camera/image_raw": ("sensor_msgs/msg/Image", "frames"),
    "/vision/debug_image": ("sensor_msgs/msg/Image", "frames"),
    "/camera/camera_info": ("sensor_msgs/msg/CameraInfo", "stream"),
    "/vision/deflections": ("tentacle_msgs/msg/SegmentDeflections", "stream"),
    "/sim_camera/ground_truth": ("tentacle_msgs/msg/SegmentDeflections", "stream"),
    "/sim_camera/shape": ("tentacle_msgs/msg/TentacleShape", "stream"),
    "/coil_driver/field": ("sensor_msgs/msg/MagneticField", "stream"),
    "/coil_driver/state": ("tentacle_msgs/msg/CoilState", "stream"),
    "/trial/events": ("tentacle_msgs/msg/TrialEvent", "stream"),
    "/trial/design": ("tentacle_msgs/msg/TentacleDesign", "latched"),
    "/tentacle_design/current_design": ("tentacle_msgs/msg/TentacleDesign", "latched"),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "stream"),
}


class ViewerError(RuntimeError):
    """The viewer cannot start (port taken, unknown message type); the message says what to do."""


def ros2msg_schema(msgtype: str) -> foxglove.Schema:
    """The Foxglove schema of a ROS 2 message type: its full definition with every dependency.

    Raises:
        ViewerError: the type is not in the core's typestore.
    """
    try:
        definition, _md5 = typestore().generate_msgdef(msgtype, ros_version=2)
    except (KeyError, BagError) as exc:
        raise ViewerError(f"message type '{msgtype}' is unknown (not in the typestore)") from exc
    return foxglove.Schema(name=msgtype, encoding="ros2msg", data=definition.encode())


class ViewerServer:
    """A Foxglove WebSocket server with one CDR channel per topic, plus the derived views.

    Args:
        topics: topic -> message type (``pkg/msg/Name``).
        host: address to bind (``127.0.0.1``: this machine only; ``0.0.0.0`` opens it to the network).
        port: TCP port (0: any free one; see :attr:`port`).
        message_backlog: messages queued per client before the oldest is dropped.
        latched: topics whose last message is sent again by :meth:`refresh` (for late viewers).
        name: the server name viewers show.
        playback_time_range: (start, end) in ns for a replay (Foxglove then shows a time bar).

    Raises:
        ViewerError: the port is taken or the address cannot be bound.
    """

    def __init__(
        self,
        topics: Mapping[str, str],
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        message_backlog: int = DEFAULT_BACKLOG,
        latched: tuple[str, ...] = (),
        name: str = "tentacle lab",
        playback_time_range: tuple[int, int] | None = None,
    ) -> None:
        self.context = foxglove.Context()
        self.channels = {
            topic: foxglove.Channel(topic, message_encoding="cdr", schema=ros2msg_schema(msgtype), context=self.context)
            for topic, msgtype in topics.items()
        }
        self.views = DerivedViews(self.context)
        self._latched = set(latched)
        self._last_latched: dict[str, bytes] = {}
        self._lock = threading.Lock()
        self._watchers: Counter[str] = Counter()
        self.forwarded: Counter[str] = Counter()
        self.view_errors: Counter[str] = Counter()
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self.context,
                # the SDK calls only the callbacks a listener defines (subscribe, unsubscribe here)
                server_listener=cast(ServerListener, self),
                message_backlog_size=message_backlog,
                playback_time_range=playback_time_range,
            )
        except (RuntimeError, OSError) as exc:
            raise ViewerError(
                f"cannot serve on {host}:{port} ({exc}); is another viewer running there? choose another --port"
            ) from exc
        self.host = host

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # -- the server's listener (called from its own thread) -------------------------------------
    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._watchers[channel.topic] += 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._watchers[channel.topic] = max(0, self._watchers[channel.topic] - 1)

    def watched(self, topic: str) -> bool:
        """Whether any viewer is subscribed to ``topic`` now."""
        with self._lock:
            return self._watchers[topic] > 0

    # -- messages -------------------------------------------------------------------------------
    def forward(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Send one serialized message to every viewer subscribed to ``topic`` and update the views.

        Never raises for a message the views cannot use: the reason is counted in ``view_errors``.
        """
        channel = self.channels.get(topic)
        if channel is None:
            return
        if not isinstance(data, bytes):  # rclpy and the bag readers give bytes; no copy for those
            data = bytes(data)
        channel.log(data, log_time=log_time_ns)
        self.forwarded[topic] += 1
        if topic in self._latched:
            self._last_latched[topic] = data
        try:
            self.views.handle(topic, data, log_time_ns)
        except Exception as exc:
            self.view_errors[f"{topic}: {type(exc).__name__}: {exc}"] += 1
        for reason in self.views.errors:
            self.view_errors[reason] += 1
        self.views.errors.clear()

    def refresh(self, log_time_ns: int) -> None:
        """Send the latched topics and the designed shape again, for viewers that came later."""
        for topic, data in list(self._last_latched.items()):
            self.channels[topic].log(data, log_time=log_time_ns)
        self.views.refresh(log_time_ns)

    def close(self) -> None:
        self.server.stop()
        for channel in self.channels.values():
            channel.close()


def topic_table(topics: list[str], types: list[str], kinds: list[str]) -> dict[str, tuple[str, str]]:
    """Parallel parameter lists to ``topic -> (type, kind)``.

    Raises:
        ViewerError: the lists differ in length or a kind is unknown.
    """
    if not len(topics) == len(types) == len(kinds):
        raise ViewerError("topics, topic_types and topic_kinds must have the same length (one entry per topic)")
    bad = [k for k in kinds if k not in SUBSCRIPTION_KINDS]
    if bad:
        raise ViewerError(f"unknown subscription kind '{bad[0]}': expected one of {', '.join(SUBSCRIPTION_KINDS)}")
    return {t: (m, k) for t, m, k in zip(topics, types, kinds)}


def _bridge_node_class() -> Any:
    """The rclpy node class (built on first use, so that :class:`ViewerServer` needs no rclpy)."""
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from tentacle_lab.recorder import message_class
    from tentacle_ros.params import declare
    from tentacle_ros.qos import LATCHED

    # the viewer's own profiles: it may lose any message, so it never asks a writer to resend
    profiles = {
        "frames": QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT),
        "stream": QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT),
        "latched": LATCHED,
    }

    class ViewerBridge(Node):
        """Subscribes to the lab's topics (raw CDR) and forwards them to a :class:`ViewerServer`."""

        def __init__(self, **kwargs: Any) -> None:
            super().__init__("viewer", **kwargs)
            topics, types, kinds = (list(c) for c in zip(*[(t, m, k) for t, (m, k) in VIEW_TOPICS.items()]))
            host = declare(self, "host", DEFAULT_HOST, "address to serve on (0.0.0.0: every network, see README)")
            port = declare(self, "port", DEFAULT_PORT, "WebSocket port (0: any free port)", (0, 65535))
            backlog = declare(
                self,
                "message_backlog",
                DEFAULT_BACKLOG,
                "messages queued per viewer before the oldest is dropped",
                (1, 10000),
            )
            refresh_s = declare(self, "latched_refresh_s", 1.0, "resend latched topics this often, s", (0.1, 60.0))
            max_frame_hz = declare(
                self,
                "max_frame_rate_hz",
                20.0,
                "frames per second per frame topic to viewers (0: every frame)",
                (0.0, 1000.0),
            )
            self._min_frame_interval_ns = int(1e9 / max_frame_hz) if max_frame_hz > 0 else 0
            table = topic_table(
                list(declare(self, "topics", topics, "topics served")),
                list(declare(self, "topic_types", types, "message type of each topic")),
                list(declare(self, "topic_kinds", kinds, "frames, stream or latched, per topic")),
            )
            self.table = table
            self.server = ViewerServer(
                {t: m for t, (m, _k) in table.items()},
                host,
                port,
                backlog,
                latched=tuple(t for t, (_m, k) in table.items() if k == "latched"),
            )
            self._classes = {t: message_class(m) for t, (m, _k) in table.items()}
            self._viewer_subscriptions: dict[str, Any] = {}
            for topic, (_m, kind) in table.items():
                if kind != "frames":
                    self._subscribe(topic)
            self.create_timer(0.1, self._follow_viewers)
            self.create_timer(refresh_s, self._refresh)
            self._reported_errors: set[str] = set()
            self.get_logger().info(
                f"viewer: serving {len(table)} topics on {self.server.url} "
                f"(Foxglove: open connection, {self.server.url})"
            )

        def _subscribe(self, topic: str) -> None:
            kind = self.table[topic][1]
            next_due_ns = [0]

            def forward(data: bytes) -> None:
                self.server.forward(topic, data, time.time_ns())

            def forward_frame(data: bytes) -> None:
                """At most max_frame_rate_hz on average: the viewer does not need every frame, the lab does."""
                now = time.time_ns()
                if now >= next_due_ns[0]:
                    # the schedule advances by the interval (30 fps capped at 20 gives 20, not 15)
                    next_due_ns[0] = max(
                        next_due_ns[0] + self._min_frame_interval_ns, now - self._min_frame_interval_ns
                    )
                    self.server.forward(topic, data, now)

            self._viewer_subscriptions[topic] = self.create_subscription(
                self._classes[topic], topic, forward_frame if kind == "frames" else forward, profiles[kind], raw=True
            )

        def _follow_viewers(self) -> None:
            """Subscribe to camera frames while a viewer watches them, and only then."""
            for topic, (_m, kind) in self.table.items():
                if kind != "frames":
                    continue
                wanted = self.server.watched(topic)
                if wanted and topic not in self._viewer_subscriptions:
                    self._subscribe(topic)
                elif not wanted and topic in self._viewer_subscriptions:
                    # safe on the single-threaded executor the bridge runs on (the executor looks at the
                    # subscriptions only after this timer returns); a multi-threaded one races it
                    # (ros2/rclpy#1206: InvalidHandle in the executor)
                    self.destroy_subscription(self._viewer_subscriptions.pop(topic))
            for reason in set(self.server.view_errors) - self._reported_errors:
                self._reported_errors.add(reason)
                self.get_logger().warning(f"viewer: {reason}")

        def _refresh(self) -> None:
            self.server.refresh(time.time_ns())

        def frame_subscriptions(self) -> list[str]:
            """The frame topics subscribed now (the others are subscribed always)."""
            return [t for t in self._viewer_subscriptions if self.table[t][1] == "frames"]

        def destroy_node(self) -> None:
            self.server.close()
            super().destroy_node()

    return ViewerBridge


def make_bridge(**kwargs: Any) -> Any:
    """A ``ViewerBridge`` node (``context=``, ``parameter_overrides=`` as for any rclpy node).

    Raises:
        ViewerError: the server cannot start or the topic parameters are inconsistent.
    """
    return _bridge_node_class()(**kwargs)


def _probe(url: str, duration_s: float) -> int:
    import json

    from tentacle_lab.viewer_client import probe

    try:
        print(json.dumps(probe(url, duration_s), indent=2))
    except (OSError, TimeoutError) as exc:
        print(f"tentacle view --probe: nothing answers at {url} ({exc})", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """``tentacle view``: serve the running lab to Foxglove until Ctrl-C; returns an exit code."""
    parser = argparse.ArgumentParser(prog="tentacle view", description=__doc__.splitlines()[0])
    parser.add_argument("--host", default=None, help=f"address to serve on (default {DEFAULT_HOST}: this machine only)")
    parser.add_argument("--port", type=int, default=None, help=f"WebSocket port (default {DEFAULT_PORT})")
    parser.add_argument("--params-file", default=str(DEFAULT_PARAMS_FILE))
    parser.add_argument(
        "--nice",
        type=int,
        default=DEFAULT_NICE,
        help=f"CPU priority below the lab's (default +{DEFAULT_NICE}; 0: the same)",
    )
    parser.add_argument(
        "--probe",
        nargs="?",
        const=f"ws://{DEFAULT_HOST}:{DEFAULT_PORT}",
        default=None,
        metavar="URL",
        help="do not serve: connect to a running viewer as a client and print its channels and rates",
    )
    parser.add_argument("--probe-s", type=float, default=3.0, help="how long --probe listens, s")
    opts, ros_args = parser.parse_known_args(argv)
    if opts.port is not None and not 0 <= opts.port <= 65535:
        parser.error("--port must be within 0..65535")
    if opts.probe is not None:
        return _probe(opts.probe, opts.probe_s)
    args = ["tentacle_view", "--ros-args", "--params-file", opts.params_file]
    for name, value in (("host", opts.host), ("port", opts.port)):
        if value is not None:
            args += ["-p", f"{name}:={value}"]
    args += [a for a in ros_args if a != "--ros-args"]

    from tentacle_ros.spin import spin_node

    if opts.nice > 0:
        os.nice(opts.nice)  # where CPU is short the vision and the recorder go first, the viewer waits
    try:
        spin_node(make_bridge, args)
    except ViewerError as exc:
        print(f"tentacle view: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
