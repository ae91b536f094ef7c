"""The recorder: in-process with a context per test, and as a process stopped by SIGTERM/SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from tentacle_core import bags as bagio
from tentacle_lab.recorder import Recorder, record_main
from tentacle_ros.qos import qos_of_kind

REPO = Path(__file__).resolve().parents[2]
PYTHON = sys.executable


@pytest.fixture
def ctx(ros):
    """The shared fixture's context (test/conftest.py): these tests build their own executors."""
    return ros.context


def _spin_until(executor, predicate, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.02)
    return predicate()


def _make(ctx, tmp_path: Path, **params):
    overrides = [Parameter("bag_path", value=str(tmp_path / "bag"))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    recorder = Recorder(context=ctx, parameter_overrides=overrides)
    pub_node = rclpy.create_node("test_publisher", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    executor.add_node(pub_node)
    return recorder, pub_node, executor


def _image(i: int):
    from sensor_msgs.msg import Image

    msg = Image(height=4, width=8, encoding="mono8", step=8)
    msg.data = bytes([i % 256]) * 32
    msg.header.stamp.sec = i
    return msg


def test_records_raw_bytes_decimates_frames_and_keeps_latched_topics(ctx, tmp_path: Path):
    from sensor_msgs.msg import Image

    from tentacle_msgs.msg import TentacleDesign, TrialEvent

    # a latched design published before the recorder exists
    early = rclpy.create_node("early", context=ctx)
    design_pub = early.create_publisher(TentacleDesign, "/trial/design", qos_of_kind("latched"))
    design_pub.publish(TentacleDesign(phi=[0.1, 0.2, 0.3], verified_by="elastica"))
    recorder, node, executor = _make(ctx, tmp_path, camera_decimation=3)
    executor.add_node(early)
    try:
        events = node.create_publisher(TrialEvent, "/trial/events", qos_of_kind("reliable"))
        images = node.create_publisher(Image, "/camera/image_raw", qos_of_kind("sensor"))
        assert _spin_until(executor, lambda: events.get_subscription_count() and images.get_subscription_count())
        for i in range(10):
            events.publish(TrialEvent(event="setpoint", setpoint_index=i))
            images.publish(_image(i))  # best effort: wait for each frame before the next
            assert _spin_until(executor, lambda i=i: recorder.received["/camera/image_raw"] == i + 1)
        assert _spin_until(
            executor,
            lambda: recorder.received["/trial/events"] == 10
            and recorder.received["/camera/image_raw"] == 10
            and recorder.received["/trial/design"] == 1,
        ), recorder.received
        assert recorder.recorded["/camera/image_raw"] == 4, recorder.received  # frames 0, 3, 6, 9
    finally:
        recorder.close()
        for n in (recorder, node, early):
            n.destroy_node()
    contents = bagio.read_messages(tmp_path / "bag", tolerant=False)
    assert [m.decode().setpoint_index for m in contents.on("/trial/events")] == list(range(10))
    assert [m.decode().header.stamp.sec for m in contents.on("/camera/image_raw")] == [0, 3, 6, 9]
    assert list(contents.on("/trial/design")[0].decode().phi) == [0.1, 0.2, 0.3]
    assert contents.topics["/camera/image_raw"].qos == "sensor"
    assert contents.topics["/trial/design"].qos == "latched"


def test_no_camera_frames_when_decimation_is_zero(ctx, tmp_path: Path):
    recorder, node, executor = _make(ctx, tmp_path, camera_decimation=0)
    try:
        assert "/camera/image_raw" not in recorder.received
        assert "/trial/events" in recorder.received
    finally:
        recorder.close()
        recorder.destroy_node()
        node.destroy_node()
    assert "/camera/image_raw" not in bagio.read_messages(tmp_path / "bag").topics


def test_bad_configuration_is_refused_with_a_reason(ctx, tmp_path: Path):
    with pytest.raises(bagio.BagError, match="same length"):
        Recorder(
            context=ctx,
            parameter_overrides=[
                Parameter("bag_path", value=str(tmp_path / "b")),
                Parameter("topic_qos", value=["reliable"]),
            ],
        )
    (tmp_path / "exists").mkdir()
    assert record_main(["-o", str(tmp_path / "exists"), "--duration", "0.1"]) == 1


PUBLISHER = textwrap.dedent("""
    import json, sys, time
    from tentacle_ros.dds import configure_environment
    configure_environment()
    import rclpy
    from sensor_msgs.msg import Image
    from tentacle_msgs.msg import SegmentDeflections, TrialEvent
    from tentacle_ros.qos import qos_of_kind
    rclpy.init()
    node = rclpy.create_node("cross_process_publisher")
    pubs = {"/trial/events": node.create_publisher(TrialEvent, "/trial/events", qos_of_kind("reliable")),
            "/vision/deflections": node.create_publisher(SegmentDeflections, "/vision/deflections", qos_of_kind("reliable")),
            "/camera/image_raw": node.create_publisher(Image, "/camera/image_raw", qos_of_kind("sensor"))}
    end = time.monotonic() + 20
    while time.monotonic() < end and not all(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.05)
    time.sleep(0.3)
    counts = dict.fromkeys(pubs, 0)
    for i in range(int(sys.argv[2])):
        pubs["/trial/events"].publish(TrialEvent(event="setpoint", setpoint_index=i))
        d = SegmentDeflections(dx=[i * 1e-4, 0.0, -i * 1e-4], valid=True, source="vision")
        d.header.stamp.sec = i
        pubs["/vision/deflections"].publish(d)
        img = Image(height=48, width=64, encoding="mono8", step=64, data=bytes([i % 256]) * 3072)
        img.header.stamp.sec = i
        pubs["/camera/image_raw"].publish(img)
        for k in counts: counts[k] += 1
        time.sleep(0.02)
    open(sys.argv[1], "w").write(json.dumps(counts))
    time.sleep(0.5)
    node.destroy_node(); rclpy.shutdown()
""")


def _record_process(tmp_path: Path, n: int) -> tuple[subprocess.Popen, dict]:
    script = tmp_path / "publisher.py"
    script.write_text(PUBLISHER)
    recorder = subprocess.Popen(
        # every frame (the shipped config thins the frames outside measurement windows)
        [PYTHON, "-m", "tentacle_lab.recorder", "-o", str(tmp_path / "bag"), "-p", "camera_outside_period_s:=0.0"],
        cwd=REPO,
        env=os.environ.copy(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    publisher = subprocess.run(
        [PYTHON, str(script), str(tmp_path / "counts.json"), str(n)],
        cwd=REPO,
        env=os.environ.copy(),
        timeout=60,
        capture_output=True,
        text=True,
    )
    assert publisher.returncode == 0, publisher.stderr
    published = json.loads((tmp_path / "counts.json").read_text())
    # the recorder flushes every 0.5 s: wait until everything published is on disk (no fixed wait)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not _all_on_disk(tmp_path / "bag", published):
        time.sleep(0.1)
    return recorder, published


def _all_on_disk(bag: Path, published: dict) -> bool:
    try:
        contents = bagio.read_messages(bag)
    except (bagio.BagError, OSError, ValueError):  # not created yet, or caught mid-write
        return False
    return all(len(contents.on(topic)) >= count for topic, count in published.items())


def test_cross_process_sigterm_leaves_a_closed_bag_both_readers_agree(tmp_path: Path):
    recorder, published = _record_process(tmp_path, 40)
    recorder.send_signal(signal.SIGTERM)
    out, _ = recorder.communicate(timeout=20)
    assert b"closed" in out, out.decode()
    contents = bagio.read_messages(tmp_path / "bag", tolerant=False)
    assert contents.complete
    recorded = {t: len(contents.on(t)) for t in published}
    assert recorded == published  # nothing lost
    theirs = bagio.read_messages_mcap(tmp_path / "bag", topics=list(published))
    assert [(m.topic, m.log_time_ns) for m in contents] == [(t, s) for t, s, _ in theirs]
    ours = [m.decode() for m in contents.on("/vision/deflections")]
    other = [msg for t, _, msg in theirs if t == "/vision/deflections"]
    assert [list(a.dx) for a in ours] == [list(b.dx) for b in other]
    assert [list(a.dx) for a in ours][7] == pytest.approx([7e-4, 0.0, -7e-4])


def test_sigkill_leaves_a_bag_readable_up_to_the_last_flush(tmp_path: Path):
    recorder, published = _record_process(tmp_path, 20)
    recorder.send_signal(signal.SIGKILL)
    recorder.communicate(timeout=20)
    assert not (tmp_path / "bag" / "metadata.yaml").exists()
    contents = bagio.read_messages(tmp_path / "bag")
    assert not contents.complete and "not closed" in contents.warning
    assert {t: len(contents.on(t)) for t in published} == published
    repaired = bagio.repair(tmp_path / "bag")
    assert repaired.messages == sum(published.values())
