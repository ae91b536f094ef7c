"""The recorder node: serialized messages of the configured topics straight into a rosbag2 bag.

Subscriptions are ``raw=True``: the CDR bytes go into the bag without being deserialised. Each topic
is subscribed with the QoS kind of its publishers (``sensor`` for cameras). Camera frames are
recorded all, every n-th, or not at all (``camera_decimation``). The bag is flushed every
``flush_period_s`` and closed in ``finally``, so Ctrl-C, SIGTERM or a crash of a callback leave a
closed bag, and a SIGKILL leaves one that :func:`tentacle_core.bags.read_messages` reads up to the
last flush.

Run it with ``python -m tentacle_lab.recorder --ros-args --params-file config/recorder.yaml`` or
``tentacle record -o BAG``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Any

from rclpy.node import Node

from tentacle_core.bags import TRIAL_TOPICS, BagError, BagWriter
from tentacle_core.config import CONFIG_DIR
from tentacle_ros.params import declare
from tentacle_ros.qos import qos_of_kind

DEFAULT_PARAMS_FILE = CONFIG_DIR / "recorder.yaml"


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``.

    Raises:
        BagError: the package or type is not installed.
    """
    pkg, _, name = msgtype.partition("/msg/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise BagError(f"message type '{msgtype}' is not installed (is the package built?)") from exc


class Recorder(Node):
    """Writes every configured topic into one bag; :meth:`close` ends the recording."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder", **kwargs)
        topics, types, kinds = zip(*[(t, m, k) for t, (m, k) in TRIAL_TOPICS.items()])
        bag_path = declare(self, "bag_path", "", "bag folder to create ('' = bags/trial_<time>)")
        storage = declare(self, "storage", "mcap", "rosbag2 storage: mcap or sqlite3")
        self.topics = list(declare(self, "topics", list(topics), "topics to record"))
        self.types = list(declare(self, "topic_types", list(types), "message type of each topic"))
        self.kinds = list(declare(self, "topic_qos", list(kinds), "QoS kind of each topic: reliable, latched, sensor"))
        self.camera_topics = set(
            declare(self, "camera_topics", ["/camera/image_raw"], "topics decimated as camera frames")
        )
        self.decimation = declare(
            self, "camera_decimation", 1, "record every n-th camera frame (0: none, 1: all)", (0, 1000)
        )
        chunk_bytes = declare(
            self, "chunk_bytes", 262144, "MCAP chunk size (a SIGKILL loses at most this)", (4096, 1 << 26)
        )
        flush_period_s = declare(self, "flush_period_s", 0.5, "flush the bag this often (s)", (0.05, 60.0))
        trial_id = declare(self, "trial_id", "", "trial id stored in the bag's metadata")
        if not (len(self.topics) == len(self.types) == len(self.kinds)):
            raise BagError("topics, topic_types and topic_qos must have the same length (one entry per topic)")
        if not bag_path:
            bag_path = time.strftime("bags/trial_%Y%m%d_%H%M%S")
        self.bag = BagWriter(
            bag_path,
            storage=storage,
            chunk_bytes=chunk_bytes,
            custom_data={"trial_id": trial_id, "recorder": "tentacle_lab.recorder"},
        )
        self.bag.open()
        self.received: dict[str, int] = {}
        self._bag_subscriptions = []
        for topic, msgtype, kind in zip(self.topics, self.types, self.kinds):
            if topic in self.camera_topics and self.decimation == 0:
                continue
            self.bag.add_topic(topic, msgtype, kind)
            self.received[topic] = 0
            self._bag_subscriptions.append(
                self.create_subscription(
                    message_class(msgtype),
                    topic,
                    self._make_callback(topic),
                    qos_of_kind(kind, recording=True),
                    raw=True,
                )
            )
        self.create_timer(flush_period_s, self._on_flush_timer)
        self.get_logger().info(f"recording {len(self._bag_subscriptions)} topic(s) into {self.bag.path}")

    def _make_callback(self, topic: str) -> Any:
        every = self.decimation if topic in self.camera_topics else 1

        def callback(data: bytes) -> None:
            """Append one serialized message (every n-th for cameras), stamped on receipt."""
            n = self.received[topic]
            self.received[topic] = n + 1
            if n % every == 0 and not self.bag.closed:
                self.bag.write(topic, self.get_clock().now().nanoseconds, data)

        return callback

    def _on_flush_timer(self) -> None:
        """Push the pending chunk to disk."""
        self.bag.flush()

    @property
    def recorded(self) -> dict[str, int]:
        """Messages written per topic."""
        return dict(self.bag.counts)

    def close(self) -> None:
        """Close the bag (summary and metadata.yaml); further messages are ignored."""
        if not self.bag.closed:
            self.bag.close()
            text = f"closed {self.bag.path}: {sum(self.bag.counts.values())} message(s)"
            if self.context.ok():
                self.get_logger().info(text)
            else:  # after SIGINT/SIGTERM the context is gone, and with it /rosout
                print(f"[recorder] {text}", file=sys.stderr)


def main(args: list[str] | None = None, duration_s: float = 0.0) -> int:
    """Run the recorder until Ctrl-C, SIGTERM or ``duration_s`` (0: forever); the bag is closed."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from tentacle_ros.dds import configure_environment

    configure_environment()
    rclpy.init(args=args)
    node = None
    try:
        node = Recorder()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        end = time.monotonic() + duration_s if duration_s > 0 else float("inf")
        while rclpy.ok() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def record_main(argv: list[str] | None = None) -> int:
    """``tentacle record``: record the trial topics into a new bag; returns an exit code."""
    parser = argparse.ArgumentParser(prog="tentacle record", description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default="", help="bag folder to create (default bags/trial_<time>)")
    parser.add_argument("--storage", choices=["mcap", "sqlite3"], default=None)
    parser.add_argument(
        "--camera-every", type=int, default=None, metavar="N", help="record every N-th camera frame (0: none, 1: all)"
    )
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: Ctrl-C)")
    parser.add_argument("--params-file", default=str(DEFAULT_PARAMS_FILE))
    opts, ros_args = parser.parse_known_args(argv)
    if opts.camera_every is not None and opts.camera_every < 0:
        parser.error("--camera-every must be >= 0")
    args = ["tentacle_record", "--ros-args", "--params-file", opts.params_file]
    for name, value in (
        ("bag_path", opts.output or None),
        ("storage", opts.storage),
        ("camera_decimation", opts.camera_every),
    ):
        if value is not None:
            args += ["-p", f"{name}:={value}"]
    extra = [a for a in ros_args if a != "--ros-args"]
    if extra:
        args += extra
    return main(args, duration_s=opts.duration)


if __name__ == "__main__":
    sys.exit(record_main(sys.argv[1:]))
