"""bagio: the typestore, the writer, the rosbags and mcap readers, truncated bags and repair."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tentacle_core import bags as bagio
from trial_bags import deflection, event

NS = 1_000_000_000


def _image(ts, i: int, height: int = 120, width: int = 160):
    data = np.full(height * width, i % 256, dtype=np.uint8)
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="camera"
    )
    return ts.types["sensor_msgs/msg/Image"](
        header=header, height=height, width=width, encoding="mono8", is_bigendian=0, step=width, data=data
    )


def _fill(writer: bagio.BagWriter, n: int) -> None:
    ts = bagio.typestore()
    writer.add_topic("/trial/events", "tentacle_msgs/msg/TrialEvent", "reliable")
    writer.add_topic("/vision/deflections", "tentacle_msgs/msg/SegmentDeflections", "reliable")
    writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", "sensor")
    for i in range(n):
        writer.write_message("/trial/events", i * NS, event(ts, i, "setpoint", "t", "A", index=i))
        writer.write_message("/vision/deflections", i * NS + 1, deflection(ts, i, [i * 1e-3, 0.0, -i * 1e-3]))
        writer.write_message("/camera/image_raw", i * NS + 2, _image(ts, i))


def test_typestore_knows_our_messages_and_the_standard_ones():
    ts = bagio.typestore()
    for name in ("TrialEvent", "TentacleDesign", "SegmentDeflections", "TentacleShape", "CoilState"):
        assert f"tentacle_msgs/msg/{name}" in ts.fielddefs
    for msgtype, _ in bagio.TRIAL_TOPICS.values():
        assert msgtype in ts.fielddefs


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_roundtrip_keeps_bytes_topics_qos_and_custom_data(tmp_path: Path, storage: str):
    with bagio.BagWriter(tmp_path / "bag", storage=storage, custom_data={"trial_id": "t1"}) as writer:
        _fill(writer, 5)
    contents = bagio.read_messages(tmp_path / "bag", tolerant=False)
    assert contents.complete and contents.warning == ""
    assert contents.custom_data["trial_id"] == "t1"
    assert {t: i.qos for t, i in contents.topics.items()} == {
        "/trial/events": "reliable",
        "/vision/deflections": "reliable",
        "/camera/image_raw": "sensor",
    }
    assert len(contents) == 15
    events = [m.decode() for m in contents.on("/trial/events")]
    assert [e.setpoint_index for e in events] == [0, 1, 2, 3, 4]
    defl = contents.on("/vision/deflections")[3].decode()
    np.testing.assert_array_equal(defl.dx, [3e-3, 0.0, -3e-3])


def test_mcap_library_reads_the_same_messages_with_the_bags_own_definitions(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag") as writer:
        _fill(writer, 6)
    ours = bagio.read_messages(tmp_path / "bag", tolerant=False)
    theirs = bagio.read_messages_mcap(tmp_path / "bag")
    assert [(m.topic, m.log_time_ns) for m in ours] == [(t, s) for t, s, _ in theirs]
    for mine, (_, _, other) in zip(ours, theirs):
        decoded = mine.decode()
        if mine.topic == "/camera/image_raw":
            np.testing.assert_array_equal(decoded.data, other.data)
        elif mine.topic == "/vision/deflections":
            np.testing.assert_array_equal(decoded.dx, other.dx)
        else:
            assert (decoded.event, decoded.setpoint_index) == (other.event, other.setpoint_index)
    # the bag alone describes our custom types
    defs = {i.msgtype: i.msgdef for i in ours.topics.values()}
    assert "tentacle_msgs/msg/TrialEvent" in bagio.typestore_from_definitions(defs).fielddefs


def test_topic_filter(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag") as writer:
        _fill(writer, 3)
    contents = bagio.read_messages(tmp_path / "bag", topics=["/trial/events"])
    assert {m.topic for m in contents} == {"/trial/events"} and len(contents) == 3
    assert set(contents.topics) == {"/trial/events", "/vision/deflections", "/camera/image_raw"}


def test_unclosed_bag_reads_back_up_to_the_last_flush(tmp_path: Path):
    writer = bagio.BagWriter(tmp_path / "bag", chunk_bytes=1 << 26).open()
    _fill(writer, 4)
    writer.flush()
    ts = bagio.typestore()
    writer.write_message("/trial/events", 99 * NS, event(ts, 99, "end", "t", "A"))  # pending, never flushed
    # no close(): as after a SIGKILL
    assert not (tmp_path / "bag" / "metadata.yaml").exists()
    with pytest.raises(bagio.BagError, match="tolerant=True"):
        bagio.read_messages(tmp_path / "bag", tolerant=False)
    contents = bagio.read_messages(tmp_path / "bag")
    assert not contents.complete and "not closed" in contents.warning
    assert len(contents) == 12
    assert [m.decode().event for m in contents.on("/trial/events")] == ["setpoint"] * 4
    writer.close()


def test_truncated_file_reads_back_every_complete_chunk(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag", chunk_bytes=4096) as writer:
        _fill(writer, 10)  # chunks alternate: (event, deflection), (19 kB frame)
    mcap = bagio.storage_file(tmp_path / "bag")
    data = mcap.read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut.mcap").write_bytes(data[: int(len(data) * 0.55)])
    contents = bagio.read_messages(cut)
    assert not contents.complete
    n_events = len(contents.on("/trial/events"))
    assert 3 <= n_events <= 6
    assert len(contents.on("/camera/image_raw")) in (n_events - 1, n_events)  # nothing half-read
    assert contents.bytes_recovered < contents.file_bytes
    assert f"recovered {len(contents)} message(s)" in contents.warning
    # what was recovered is exactly the first messages of the full bag
    full = bagio.read_messages(tmp_path / "bag")
    assert [m.data for m in contents] == [m.data for m in full.messages[: len(contents)]]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_repair_writes_a_bag_both_readers_accept(tmp_path: Path, storage: str):
    writer = bagio.BagWriter(tmp_path / "bag", storage=storage).open()
    _fill(writer, 5)
    writer.flush()  # then "killed"
    report = bagio.repair(tmp_path / "bag")
    assert report.output == tmp_path / "bag_repaired" and report.messages == 15
    repaired = bagio.read_messages(report.output, tolerant=False)
    assert repaired.complete and len(repaired) == 15
    assert repaired.topics["/camera/image_raw"].qos == "sensor"
    assert len(bagio.read_messages_mcap(report.output)) == 15
    with pytest.raises(bagio.BagError, match="exists already"):
        bagio.repair(tmp_path / "bag")
    writer.close()


def test_clear_errors(tmp_path: Path):
    with pytest.raises(bagio.BagError, match="no such bag"):
        bagio.read_messages(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(bagio.BagError, match="no .mcap or .db3"):
        bagio.read_messages(tmp_path / "empty")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(bagio.BagError, match="bad magic"):
        bagio.read_messages(tmp_path / "junk")
    with pytest.raises(bagio.BagError, match="unknown storage"):
        bagio.BagWriter(tmp_path / "x", storage="rosbag1")
    with pytest.raises(bagio.BagError, match="unknown QoS kind"):
        bagio.qos_profiles("fast")
    with bagio.BagWriter(tmp_path / "y") as writer:
        with pytest.raises(bagio.BagError, match="not in the typestore"):
            writer.add_topic("/a", "foo_msgs/msg/Bar")
        with pytest.raises(bagio.BagError, match="add_topic first"):
            writer.write("/b", 0, b"")
    with pytest.raises(bagio.BagError, match="exists already"):
        bagio.BagWriter(tmp_path / "y")
