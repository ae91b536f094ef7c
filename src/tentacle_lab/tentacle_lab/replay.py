"""Replay: republish a bag's topics at the recorded rate (or scaled), so nodes run on recorded data.

Messages go out as the recorded serialized bytes (``Publisher.publish(bytes)``: no deserialisation),
each topic with the QoS kind stored in the bag (transient local for the latched ones, best effort for
cameras). The schedule follows the recorded receive times, divided by ``rate``.

``tentacle replay BAG [--rate 2] [--topics /camera/image_raw ...] [--remap /camera/image_raw:=/cam]``

``tentacle replay BAG --view`` streams the bag to a Foxglove viewer instead (the server of
``tentacle view``, on ws://127.0.0.1:8765 unless ``--view-port`` says otherwise; ``--ros`` publishes
on ROS as well), at the recorded rate, and keeps serving after the end until Ctrl-C.

A damaged bag (a killed recorder, a cut file) is replayed as far as it reads, after a line saying
what was lost (the reader every command shares, :func:`tentacle_core.bags.read_messages`). What is no
bag (missing, empty, another format, nothing recoverable, no messages) is refused with the reason and
exit status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from rclpy.node import Node

from tentacle_core.bags import BagError, BagMessage, TopicInfo, iter_messages, read_messages
from tentacle_lab.recorder import message_class
from tentacle_ros.qos import qos_of_kind


def due_s(log_time_ns: int, first_ns: int, rate: float) -> float:
    """Seconds after the start of the replay at which a message recorded at ``log_time_ns`` is sent."""
    return (log_time_ns - first_ns) * 1e-9 / rate


def on_schedule(
    messages: Iterable[BagMessage], rate: float, should_stop: Callable[[], bool] = lambda: False
) -> Iterator[BagMessage]:
    """The messages, each released at its recorded time after the first, divided by ``rate``.

    Raises:
        BagError: ``rate`` is not positive.
    """
    if not rate > 0:
        raise BagError(f"rate must be > 0, got {rate}")
    start_wall: float | None = None
    first_ns = 0
    for msg in messages:
        if start_wall is None:
            start_wall, first_ns = time.monotonic(), msg.log_time_ns
        delay = start_wall + due_s(msg.log_time_ns, first_ns, rate) - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if should_stop():
            break
        yield msg


def open_bag(
    bag: str | Path, warn: Callable[[str], Any] = lambda text: print(text, file=sys.stderr)
) -> dict[str, TopicInfo]:
    """The topics of a bag to replay; says what a damaged bag lost (through ``warn``).

    Raises:
        BagError: no bag there, or it holds no message.
    """
    contents = read_messages(bag, topics=(), tolerant=True)
    if contents.warning:
        warn(f"replay: warning: {contents.warning}")
    if not any(info.count for info in contents.topics.values()):
        raise BagError(f"{bag}: the bag holds no message: nothing to replay")
    return contents.topics


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """``FROM:=TO`` strings to a mapping.

    Raises:
        BagError: an item is not of that form.
    """
    remaps = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src or not dst:
            raise BagError(f"remap '{item}' is not of the form /from:=/to")
        remaps[src] = dst
    return remaps


class Replayer(Node):
    """Publishers for a bag's topics; :meth:`play` sends the messages on schedule."""

    def __init__(
        self, bag: str | Path, topics: Iterable[str] | None = None, remaps: dict[str, str] | None = None, **kwargs: Any
    ) -> None:
        super().__init__("replay", **kwargs)
        self.bag = Path(bag)
        infos = open_bag(self.bag)
        wanted = list(infos) if topics is None else list(topics)
        missing = [t for t in wanted if t not in infos]
        if missing:
            raise BagError(f"{bag}: no topic {', '.join(missing)} in the bag (it has {', '.join(infos)})")
        remaps = remaps or {}
        self.topics = wanted
        self.publishers_by_topic = {
            topic: self.create_publisher(
                message_class(infos[topic].msgtype), remaps.get(topic, topic), qos_of_kind(infos[topic].qos)
            )
            for topic in wanted
        }
        self.published: dict[str, int] = {t: 0 for t in wanted}

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait until every publisher is matched by at least one subscriber (or the timeout)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if all(p.get_subscription_count() > 0 for p in self.publishers_by_topic.values()):
                return True
            time.sleep(0.05)
        return False

    def play(self, rate: float = 1.0, should_stop: Callable[[], bool] = lambda: False) -> dict[str, int]:
        """Publish every message of the bag on the recorded schedule; returns counts per topic."""
        for msg in on_schedule(iter_messages(self.bag, self.topics), rate, should_stop):
            self.publish_message(msg)
        return dict(self.published)

    def publish_message(self, msg: BagMessage) -> None:
        """Publish one recorded message now."""
        self.publishers_by_topic[msg.topic].publish(msg.data)
        self.published[msg.topic] += 1


def view_bag(bag: str | Path, host: str, port: int, topics: Iterable[str] | None = None) -> Any:
    """A viewer server with a channel for each of the bag's topics (named and typed as recorded).

    Raises:
        BagError: a topic is not in the bag. ViewerError: the port is taken.
    """
    from tentacle_lab.viewer import ViewerServer

    infos = open_bag(bag)
    wanted = list(infos) if topics is None else list(topics)
    missing = [t for t in wanted if t not in infos]
    if missing:
        raise BagError(f"{bag}: no topic {', '.join(missing)} in the bag (it has {', '.join(infos)})")
    latched = tuple(t for t in wanted if infos[t].qos == "latched")
    return ViewerServer(
        {t: infos[t].msgtype for t in wanted}, host, port, latched=latched, name=f"tentacle replay {Path(bag).name}"
    )


def replay_main(argv: list[str] | None = None) -> int:
    """``tentacle replay BAG``: republish a bag; returns an exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from tentacle_ros.dds import configure_environment

    parser = argparse.ArgumentParser(prog="tentacle replay", description=__doc__.splitlines()[0])
    parser.add_argument("bag", help="rosbag2 folder")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (2: twice as fast)")
    parser.add_argument("--topics", nargs="+", default=None, help="only these topics")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO")
    parser.add_argument(
        "--wait-subscribers",
        type=float,
        default=2.0,
        metavar="S",
        help="wait up to S s for subscribers before starting",
    )
    parser.add_argument(
        "--hold",
        type=float,
        default=None,
        metavar="S",
        help="keep publishers alive S s after the end (late joiners get latched topics; "
        "default 1, with --view until Ctrl-C)",
    )
    parser.add_argument("--view", action="store_true", help="stream to a Foxglove viewer instead of ROS")
    parser.add_argument("--ros", action="store_true", help="with --view: publish on ROS as well")
    parser.add_argument("--view-host", default="127.0.0.1", help="viewer address (0.0.0.0: every network)")
    parser.add_argument("--view-port", type=int, default=8765, help="viewer port")
    opts = parser.parse_args(argv)
    if not opts.rate > 0:
        parser.error("--rate must be > 0")
    if opts.view:
        return _replay_to_viewer(opts)
    configure_environment()
    rclpy.init(args=["tentacle_replay"])
    node = None
    try:
        node = Replayer(opts.bag, opts.topics, parse_remaps(opts.remap))
        node.wait_for_subscribers(opts.wait_subscribers)
        counts = node.play(opts.rate, should_stop=lambda: not rclpy.ok())
        time.sleep(max(0.0, 1.0 if opts.hold is None else opts.hold))
        print(" ".join(f"{t}={n}" for t, n in counts.items()))
        return 0
    except BagError as exc:  # a missing or unreadable bag: bad input
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def _replay_to_viewer(opts: argparse.Namespace) -> int:
    """``tentacle replay BAG --view``: the bag on a Foxglove server (and on ROS with ``--ros``)."""
    from tentacle_lab.viewer import ViewerError

    node = None
    server = None
    try:
        server = view_bag(opts.bag, opts.view_host, opts.view_port, opts.topics)
        if opts.ros:
            import rclpy

            from tentacle_ros.dds import configure_environment

            configure_environment()
            rclpy.init(args=["tentacle_replay"])
            node = Replayer(opts.bag, opts.topics, parse_remaps(opts.remap))
        print(f"replay: serving {opts.bag} on {server.url} (Foxglove: open connection, {server.url})", flush=True)
        topics = opts.topics if opts.topics is not None else list(server.channels)
        last_ns, next_refresh = 0, time.monotonic() + 1.0
        for msg in on_schedule(iter_messages(opts.bag, topics), opts.rate):
            server.forward(msg.topic, msg.data, msg.log_time_ns)
            last_ns = msg.log_time_ns
            if time.monotonic() >= next_refresh:  # the design again, for viewers that joined meanwhile
                next_refresh += 1.0
                server.refresh(last_ns)
            if node is not None:
                node.publish_message(msg)
        print(" ".join(f"{t}={n}" for t, n in server.forwarded.items()), flush=True)
        hold_s = float("inf") if opts.hold is None else max(0.0, opts.hold)
        if hold_s > 0:
            print(
                "replay: at the end of the bag; Ctrl-C closes the viewer"
                if hold_s == float("inf")
                else f"replay: serving {hold_s:.0f} s more",
                flush=True,
            )
            end = time.monotonic() + hold_s
            while time.monotonic() < end:
                time.sleep(min(1.0, max(0.0, end - time.monotonic())))
                server.refresh(last_ns)  # on the bag's clock: the design again for late viewers
        return 0
    except BagError as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    except ViewerError as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        if server is not None:
            server.close()
        if node is not None:
            import rclpy

            node.destroy_node()
            rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(replay_main(sys.argv[1:]))
