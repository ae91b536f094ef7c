"""The live view: a Foxglove client (subprotocol foxglove.sdk.v1) against the lab's viewer bridge.

The simulated camera and the vision run in-process with the bridge (real nodes over DDS, a real
WebSocket server); a thread plays the viewer. Bags are decoded from their embedded schemas alone
with the ``mcap`` reader and ``mcap-ros2-support`` (no ROS workspace involved).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from rclpy.parameter import Parameter

from tentacle_core import bags as bagio
from tentacle_lab.launcher import LabConfigError, load_lab_config
from tentacle_lab.replay import on_schedule, view_bag
from tentacle_lab.viewer import LAYOUT_FILE, VIEW_TOPICS, ViewerServer, make_bridge
from tentacle_lab.viewer_client import FoxgloveClient, cdr_stamp_ns
from tentacle_lab.viewer_layout import layout_json
from tentacle_lab.viewer_scene import DEFLECTIONS_TOPIC, SCENE_TOPIC

REPO = Path(__file__).resolve().parents[2]
TENTACLE = str(Path(sys.executable).parent / "tentacle")


def decoder(channel: dict):
    """A decoder built from an advertised channel's schema alone (what Foxglove does)."""
    schema = Schema(
        id=1, name=channel["schemaName"], encoding=channel["schemaEncoding"], data=channel["schema"].encode()
    )
    return DecoderFactory().decoder_for(channel["encoding"], schema)


class Viewer(threading.Thread):
    """A viewer in a thread: connect, subscribe, collect until each topic of ``until`` has its count."""

    def __init__(self, url: str, topics: tuple[str, ...], until: dict[str, int], timeout_s: float = 30.0) -> None:
        super().__init__(daemon=True)
        self.url, self.topics, self.until, self.timeout_s = url, topics, until, timeout_s
        self.channels: dict = {}
        self.messages: list = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            with FoxgloveClient(self.url) as client:
                self.channels = dict(client.wait_for_channels(list(self.topics)))
                client.subscribe(*self.topics)
                self.messages = client.receive(
                    self.timeout_s,
                    until=lambda got: all(sum(m.topic == t for m in got) >= n for t, n in self.until.items()),
                )
        except BaseException as exc:
            self.error = exc

    def on(self, topic: str) -> list:
        return [m for m in self.messages if m.topic == topic]


@pytest.mark.ros
def test_viewer_sees_the_running_lab_and_leaving_does_not_disturb_it(ros):
    from sim_camera_node.node import SimCameraNode
    from tentacle_msgs.msg import SegmentDeflections
    from vision_node.node import VisionNode

    ros.add(
        SimCameraNode(
            context=ros.context,
            parameter_overrides=[
                Parameter("rate_hz", value=20.0),
                Parameter("width_px", value=640),
                Parameter("height_px", value=512),
                Parameter("px_per_m", value=10000.0),
                Parameter("phi_deg", value=[90.0, 90.0, 90.0]),
            ],
        )
    )
    ros.add(VisionNode(context=ros.context, parameter_overrides=[Parameter("auto_reference", value=True)]))
    # single-threaded, as `tentacle view` spins it: the bridge drops the frame subscription in a timer
    bridge = ros.add(
        make_bridge(context=ros.context, parameter_overrides=[Parameter("port", value=0)]), single_threaded=True
    )
    lab_side = []
    ros.node("viewer_test_probe").create_subscription(SegmentDeflections, "/vision/deflections", lab_side.append, 10)
    assert bridge.frame_subscriptions() == []  # nobody watches: the camera is not even subscribed

    topics = ("/vision/deflections", "/camera/image_raw")
    viewer = Viewer(bridge.server.url, topics, until=dict.fromkeys(topics, 3))
    viewer.start()
    assert ros.spin_until(lambda: not viewer.is_alive(), timeout_s=40.0)
    assert viewer.error is None, viewer.error
    assert set(VIEW_TOPICS) | {SCENE_TOPIC, DEFLECTIONS_TOPIC} <= set(viewer.channels)
    assert all(viewer.channels[t]["encoding"] == "cdr" for t in VIEW_TOPICS)
    frames, deflections = viewer.on("/camera/image_raw"), viewer.on("/vision/deflections")
    assert len(frames) >= 3 and len(deflections) >= 3
    image = decoder(viewer.channels["/camera/image_raw"])(frames[-1].payload)
    assert (image.width, image.height, image.encoding) == (640, 512, "bgr8")
    assert len(image.data) == 640 * 512 * 3
    measured = decoder(viewer.channels["/vision/deflections"])(deflections[-1].payload)
    assert measured.source == "vision" and len(measured.dx) == 3
    # the header stamp read straight from the CDR bytes is the frame's (the benchmark times the latency)
    assert cdr_stamp_ns(frames[-1].payload) == image.header.stamp.sec * 1_000_000_000 + image.header.stamp.nanosec
    assert 0 <= frames[-1].received_ns - cdr_stamp_ns(frames[-1].payload) < 60_000_000_000

    # the viewer left: the bridge lets go of the camera, and the lab goes on measuring
    assert ros.spin_until(lambda: bridge.frame_subscriptions() == [], timeout_s=5.0)
    before = len(lab_side)
    assert ros.spin_until(lambda: len(lab_side) >= before + 5, timeout_s=10.0)


def test_a_bad_message_is_counted_and_the_viewer_goes_on():
    server = ViewerServer({t: m for t, (m, _k) in VIEW_TOPICS.items()}, port=0)
    try:
        server.forward("/trial/design", b"\x00\x01\x00\x00garbage", time.time_ns())
        assert any(reason.startswith("/trial/design") for reason in server.view_errors)
        server.forward("/no/such/topic", b"", time.time_ns())  # not served: ignored
        assert server.forwarded["/trial/design"] == 1 and "/no/such/topic" not in server.forwarded
    finally:
        server.close()


def test_a_taken_port_is_a_clear_error():
    from tentacle_lab.viewer import ViewerError

    first = ViewerServer({}, port=0)
    try:
        with pytest.raises(ViewerError, match=f"cannot serve on 127.0.0.1:{first.port}"):
            ViewerServer({}, port=first.port)
    finally:
        first.close()


def test_replay_streams_a_bag_to_the_viewer_on_the_recorded_clock(tmp_path):
    from trial_bags import shape_trial_bag

    bag = shape_trial_bag(tmp_path / "trial", "A", [2.0, 6.0, 5.0], [2.1, 6.2, 5.3], [[2.2, 5.8, 5.1]] * 3)
    recorded = [m for m in bagio.iter_messages(bag) if m.topic == "/vision/deflections"]
    server = view_bag(bag, "127.0.0.1", 0)
    try:
        viewer = Viewer(
            server.url,
            ("/vision/deflections", DEFLECTIONS_TOPIC, SCENE_TOPIC),
            until={"/vision/deflections": len(recorded)},
        )
        viewer.start()
        time.sleep(0.5)  # the viewer subscribes; a viewer that comes later sees the rest of the bag
        for msg in on_schedule(bagio.iter_messages(bag), rate=50.0):
            server.forward(msg.topic, msg.data, msg.log_time_ns)
        viewer.join(timeout=20.0)
    finally:
        server.close()
    assert viewer.error is None, viewer.error
    got = viewer.on("/vision/deflections")
    assert [m.log_time_ns for m in got] == [m.log_time_ns for m in recorded]
    assert [m.payload for m in got] == [m.data for m in recorded]
    overview = viewer.on(DEFLECTIONS_TOPIC)[-1].payload
    assert b'"requested_dx_m": [0.002, 0.006, 0.005]' in overview
    assert viewer.on(SCENE_TOPIC), "the designed and measured shapes were drawn"


@pytest.mark.ros
def test_every_channel_of_our_bag_decodes_from_its_embedded_schema(tmp_path):
    """A bag written like the recorder writes it opens in Foxglove: every channel carries its schema."""
    from rclpy.serialization import serialize_message

    from tentacle_lab.recorder import message_class

    samples = {}
    for topic, (msgtype, _kind) in bagio.TRIAL_TOPICS.items():
        msg = message_class(msgtype)()
        if msgtype == "sensor_msgs/msg/Image":
            msg.width, msg.height, msg.encoding, msg.step = 4, 2, "mono8", 4
            msg.data = bytes(range(8))
        samples[topic] = serialize_message(msg)
    with bagio.BagWriter(tmp_path / "bag") as bag:
        for topic, (msgtype, kind) in bagio.TRIAL_TOPICS.items():
            bag.add_topic(topic, msgtype, kind)
            bag.write(topic, 1_000_000_000, samples[topic])
    decoded = {}
    with open(bagio.storage_file(tmp_path / "bag"), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, value in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            decoded[channel.topic] = value
    assert set(decoded) == set(bagio.TRIAL_TOPICS)
    assert bytes(decoded["/camera/image_raw"].data) == bytes(range(8))


def test_shipped_layout_is_current_and_names_served_topics():
    text = LAYOUT_FILE.read_text()
    assert text == layout_json(), "run `python -m tentacle_lab.viewer_layout`"
    for topic in (
        "/vision/debug_image",
        "/camera/image_raw",
        SCENE_TOPIC,
        DEFLECTIONS_TOPIC,
        "/coil_driver/state",
        "/trial/events",
    ):
        assert f'"{topic}' in text
    # the app's import form: every panel the tree (and the tabs) name is configured, and no other
    layout = json.loads(text)
    named: set[str] = set()

    def walk(node) -> None:
        if isinstance(node, dict):
            walk(node["first"])
            walk(node["second"])
            assert 0 < node["splitPercentage"] < 100
        else:
            named.add(node)
            for tab in layout["configById"][node].get("tabs", []):
                walk(tab["layout"])

    walk(layout["layout"])
    assert named == set(layout["configById"]) and {n.split("!")[0] for n in named} == {
        "Tab",
        "Image",
        "3D",
        "Plot",
        "RawMessages",
    }


# -- the lab file --------------------------------------------------------------------------------
def test_lab_file_starts_the_viewer_unless_told_not_to(tmp_path):
    shipped = load_lab_config()
    assert shipped.nodes[-1].name == "viewer" and shipped.nodes[-1].command()[1:3] == ["view", "--ros-args"]
    assert [n.name for n in load_lab_config(only=["vision", "viewer"]).nodes] == ["vision", "viewer"]
    assert [n.name for n in load_lab_config(only=["vision"]).nodes] == ["vision"]
    assert "viewer" not in [n.name for n in load_lab_config(view=False).nodes]

    (tmp_path / "config").mkdir()
    lab = tmp_path / "config" / "lab.yaml"
    lab.write_text(
        "lab: {view: true, view_params_file: config/missing.yaml, nodes: {vision: {executable: vision_node}}}"
    )
    with pytest.raises(LabConfigError, match="lab.view_params_file: no such file"):
        load_lab_config(lab)
    lab.write_text("lab: {nodes: {viewer: {executable: vision_node}}}")
    with pytest.raises(LabConfigError, match="lab.nodes.viewer: the name is the viewer bridge's"):
        load_lab_config(lab)


def _wait_for_line(lines: list[str], needle: str, timeout_s: float = 20.0) -> bool:
    """The bridge is in the ROS graph a moment before its server listens: it logs the address then."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(needle in line for line in lines):
            return True
        time.sleep(0.05)
    return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.ros
@pytest.mark.slow
def test_tentacle_up_serves_the_viewer_and_stops_it(tmp_path):
    port = _free_port()
    params = (REPO / "config" / "viewer.yaml").read_text().replace("port: 8765", f"port: {port}")
    (tmp_path / "config").mkdir()
    (tmp_path / "config" / "viewer.yaml").write_text(params)
    lab = tmp_path / "config" / "lab.yaml"
    lab.write_text(
        textwrap.dedent(f"""
        lab:
          view: true
          view_params_file: config/viewer.yaml
          nodes:
            vision:
              executable: vision_node
              params_file: {REPO / "config" / "vision.yaml"}
    """)
    )
    up = subprocess.Popen(
        [TENTACLE, "up", "--config", str(lab)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(up.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not any("all 2 nodes up" in line for line in lines):
            assert time.monotonic() < deadline and up.poll() is None, "".join(lines)
            time.sleep(0.1)
        assert f"ws://127.0.0.1:{port}" in "".join(lines) or _wait_for_line(lines, f"127.0.0.1:{port}")
        with FoxgloveClient(f"ws://127.0.0.1:{port}") as client:
            assert "/vision/deflections" in client.wait_for_channels(["/vision/deflections"])
        up.send_signal(signal.SIGTERM)
        assert up.wait(timeout=30) == 0
        reader.join(timeout=5)
        assert not any("Traceback" in line for line in lines), "".join(lines)
    finally:
        if up.poll() is None:
            up.kill()
    with pytest.raises(OSError):
        FoxgloveClient(f"ws://127.0.0.1:{port}", timeout_s=2.0)
