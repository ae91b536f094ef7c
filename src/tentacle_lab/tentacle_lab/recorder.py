"""The recorder node: serialized messages of the configured topics straight into a rosbag2 bag.

Subscriptions are ``raw=True``: the CDR bytes go into the bag without being deserialised. Each topic
is subscribed with the QoS kind of its publishers (``sensor`` for cameras). Chunks are zstd-compressed
(``compression``). Camera frames are kept as they arrive (raw, lossless): every frame the trial
measures (its measurement windows and the vision's reference, see
:class:`tentacle_core.bags.FrameKeeper`), and of the rest every n-th (``camera_decimation``; 0: no
frames at all) and at most one every ``camera_outside_period_s``. A kept colour frame whose three
channels are equal (a grey camera delivered as bgr8) is stored as mono8, the same pixels in a third of
the bytes (``camera_grey_as_mono8``; :func:`tentacle_core.bags.mono8_if_grey`). The bag is flushed every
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

from tentacle_core.bags import (
    COMPRESSIONS,
    TRIAL_TOPICS,
    BagError,
    BagWriter,
    FrameKeeper,
    header_stamp_ns,
    mono8_if_grey,
    typestore,
)
from tentacle_core.config import CONFIG_DIR
from tentacle_ros.params import declare
from tentacle_ros.qos import qos_of_kind

DEFAULT_PARAMS_FILE = CONFIG_DIR / "recorder.yaml"
#: the topic whose events open and close the measurement windows, and the measured frames' topic
EVENTS_TOPIC = "/trial/events"
MEASUREMENTS_TOPIC = "/vision/deflections"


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
        storage = declare(self, "storage", "mcap", "rosbag2 storage: mcap (old .db3 bags are still read)")
        compression = declare(self, "compression", "zstd", f"MCAP chunk compression: {', '.join(COMPRESSIONS)}")
        self.topics = list(declare(self, "topics", list(topics), "topics to record"))
        self.types = list(declare(self, "topic_types", list(types), "message type of each topic"))
        self.kinds = list(declare(self, "topic_qos", list(kinds), "QoS kind of each topic: reliable, latched, sensor"))
        self.camera_topics = set(
            declare(self, "camera_topics", ["/camera/image_raw"], "topics decimated as camera frames")
        )
        self.decimation = declare(
            self, "camera_decimation", 1, "outside the measurement windows every n-th frame (0: no frames)", (0, 1000)
        )
        keep_measured = declare(self, "camera_keep_measured", True, "keep every frame the trial measures")
        self.grey_as_mono8 = declare(
            self, "camera_grey_as_mono8", True, "store a bgr8/rgb8 frame with three equal channels as mono8 (lossless)"
        )
        self.frames_as_mono8 = 0
        outside_period_s = declare(
            self,
            "camera_outside_period_s",
            0.0,
            "outside the windows at most one frame per this (s; 0: no limit)",
            (0.0, 3600.0),
        )
        lookback_s = declare(
            self, "camera_lookback_s", 0.5, "hold frames this long for an event that claims them (s)", (0.0, 10.0)
        )
        chunk_bytes = declare(
            self, "chunk_bytes", 262144, "MCAP chunk size (a SIGKILL loses at most this)", (4096, 1 << 26)
        )
        flush_period_s = declare(self, "flush_period_s", 0.5, "flush the bag this often (s)", (0.05, 60.0))
        write_queue = declare(
            self, "write_queue", 64, "messages handed to the bag's writer thread (0: write in the callback)", (0, 10000)
        )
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
            compression=compression,
            write_queue=write_queue,
        )
        self.frame_keepers = {
            topic: FrameKeeper(self.decimation, keep_measured, lookback_s, outside_period_s)
            for topic in self.camera_topics
        }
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
        keeper = self.frame_keepers.get(topic)

        def callback(data: bytes) -> None:
            """Append one serialized message (the frames the keeper keeps, for cameras), stamped on receipt."""
            self.received[topic] += 1
            if self.bag.closed:
                return
            now_ns = self.get_clock().now().nanoseconds
            if keeper is not None:
                for log_time_ns, frame in keeper.on_frame(now_ns, data):
                    self.bag.write(topic, log_time_ns, self._stored_frame(frame))
                return
            self.bag.write(topic, now_ns, data)
            if topic == MEASUREMENTS_TOPIC:
                stamp = header_stamp_ns(data)
                for frames in self.frame_keepers.values():
                    if stamp is not None:
                        frames.on_measurement(stamp)
            elif topic == EVENTS_TOPIC:
                self._on_event(data)

        return callback

    def _on_event(self, data: bytes) -> None:
        """A trial event: write the held frames it claims (a window's first frames, the reference)."""
        try:
            msg = typestore().deserialize_cdr(data, "tentacle_msgs/msg/TrialEvent")
        except (ValueError, KeyError, IndexError) as exc:  # a malformed event claims nothing
            self.get_logger().warning(f"unreadable trial event ({exc}); no frames claimed")
            return
        stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        for topic, frames in self.frame_keepers.items():
            if topic in self.received:
                for log_time_ns, frame in frames.on_event(str(msg.event), stamp_ns):
                    self.bag.write(topic, log_time_ns, self._stored_frame(frame))

    def _stored_frame(self, data: bytes) -> bytes:
        """The bytes a kept frame is stored as: mono8 when it is a grey colour frame, else as it came."""
        if not self.grey_as_mono8:
            return data
        mono = mono8_if_grey(data)
        if mono is None:
            return data
        self.frames_as_mono8 += 1
        return mono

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
            if self.frames_as_mono8:
                text += f", {self.frames_as_mono8} grey frame(s) stored as mono8"
            if self.context.ok():
                self.get_logger().info(text)
            else:  # after SIGINT/SIGTERM the context is gone, and with it /rosout
                print(f"[recorder] {text}", file=sys.stderr)


def _spin_once_unless_shut_down(executor: Any) -> None:
    """One spin; a SIGINT/SIGTERM that shuts the context down between the loop's ``rclpy.ok()`` and
    the spin makes rclpy raise ("the given context is not valid"): that is the ordinary end of a
    recording, not a failure (the bag is closed in ``finally`` and the exit code is 0)."""
    import rclpy

    try:
        executor.spin_once(timeout_sec=0.1)
    except Exception:
        if rclpy.ok():
            raise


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
            _spin_once_unless_shut_down(executor)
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
    parser.add_argument("--storage", choices=["mcap"], default=None)
    parser.add_argument(
        "--camera-every",
        type=int,
        default=None,
        metavar="N",
        help="outside the measurement windows every N-th camera frame (0: no frames, 1: all, as config allows)",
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
    from tentacle_lab.command_exit import exit_command_now

    # the bag is closed by now: the trial waiting on this process need not wait for the teardown too
    return exit_command_now("record", main(args, duration_s=opts.duration))


if __name__ == "__main__":
    sys.exit(record_main(sys.argv[1:]))
