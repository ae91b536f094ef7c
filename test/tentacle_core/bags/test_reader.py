"""bags.reader: closed bags, unclosed and cut ones (what was recovered, what was lost), and non-bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tentacle_core import bags as bagio
from trial_bags import NS, event, fill_bag


def test_mcap_library_reads_the_same_messages_with_the_bags_own_definitions(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag") as writer:
        fill_bag(writer, 6)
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


def test_topic_filter_and_streaming(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag") as writer:
        fill_bag(writer, 3)
    contents = bagio.read_messages(tmp_path / "bag", topics=["/trial/events"])
    assert {m.topic for m in contents} == {"/trial/events"} and len(contents) == 3
    assert set(contents.topics) == {"/trial/events", "/vision/deflections", "/camera/image_raw"}
    streamed = list(bagio.iter_messages(tmp_path / "bag", ["/camera/image_raw"]))
    assert [m.log_time_ns for m in streamed] == [2, NS + 2, 2 * NS + 2]
    assert bagio.bag_topics(tmp_path / "bag")["/camera/image_raw"].count == 3


def test_messages_written_late_come_back_in_log_time_order(tmp_path: Path):
    """A frame a trial event claims after the fact is written after newer messages."""
    ts = bagio.typestore()
    with bagio.BagWriter(tmp_path / "bag", chunk_bytes=4096) as writer:
        writer.add_topic("/trial/events", "tentacle_msgs/msg/TrialEvent")
        for t in (1, 3, 2, 5, 4):
            writer.write_message("/trial/events", t * NS, event(ts, t, "setpoint", "t", "A", index=t))
            writer.flush()
    for times in (
        [m.log_time_ns for m in bagio.read_messages(tmp_path / "bag")],
        [m.log_time_ns for m in bagio.iter_messages(tmp_path / "bag")],
        [t for _, t, _ in bagio.read_messages_mcap(tmp_path / "bag")],
    ):
        assert times == [t * NS for t in (1, 2, 3, 4, 5)]


def test_unclosed_bag_reads_back_up_to_the_last_flush(tmp_path: Path):
    writer = bagio.BagWriter(tmp_path / "bag", chunk_bytes=1 << 26).open()
    fill_bag(writer, 4)
    writer.flush()
    ts = bagio.typestore()
    writer.write_message("/trial/events", 99 * NS, event(ts, 99, "end", "t", "A"))  # pending, never flushed
    # no close(): as after a SIGKILL
    assert not (tmp_path / "bag" / "metadata.yaml").exists()
    with pytest.raises(bagio.BagError, match="tolerant=True"):
        bagio.read_messages(tmp_path / "bag", tolerant=False)
    contents = bagio.read_messages(tmp_path / "bag")
    assert not contents.complete and "not closed" in contents.warning
    assert len(contents) == 12 and "recovered 12 message(s) covering 3.0 s" in contents.warning
    assert [m.decode().event for m in contents.on("/trial/events")] == ["setpoint"] * 4
    writer.close()


def test_cut_bag_reads_back_every_complete_chunk_and_counts_what_was_lost(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag", chunk_bytes=4096, compression="none") as writer:
        fill_bag(writer, 10)  # chunks alternate: (event, deflection), (19 kB frame)
    mcap = bagio.storage_file(tmp_path / "bag")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.55)])  # cut short after closing: metadata.yaml stays
    contents = bagio.read_messages(tmp_path / "bag")
    assert not contents.complete and "damaged" in contents.warning
    n_events = len(contents.on("/trial/events"))
    assert 3 <= n_events <= 6
    assert len(contents.on("/camera/image_raw")) in (n_events - 1, n_events)  # nothing half-read
    assert contents.lost_bytes == contents.file_bytes - contents.bytes_recovered > 0
    assert f"recovered {len(contents)} message(s)" in contents.warning
    assert contents.lost_counts == {t: 10 - len(contents.on(t)) for t in contents.topics if len(contents.on(t)) < 10}
    assert f"{sum(contents.lost_counts.values())} message(s) (/camera/image_raw" in contents.warning
    # what was recovered is exactly the first messages of the full bag
    (tmp_path / "full.mcap").write_bytes(data)
    full = bagio.read_messages(tmp_path / "full.mcap")
    assert [m.data for m in contents] == [m.data for m in full.messages[: len(contents)]]
    # the other readers of the package recover the same
    assert len(list(bagio.iter_messages(tmp_path / "bag"))) == len(contents)
    assert bagio.bag_topics(tmp_path / "bag")["/trial/events"].count == n_events


def test_a_cut_summary_loses_no_message(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag") as writer:
        fill_bag(writer, 4)
    mcap = bagio.storage_file(tmp_path / "bag")
    mcap.write_bytes(mcap.read_bytes()[:-40])  # the footer and a piece of the summary
    contents = bagio.read_messages(tmp_path / "bag")
    assert len(contents) == 12 and not contents.complete and "every message recovered" in contents.warning


def test_sqlite3_bags_of_other_tools_are_read(tmp_path: Path):
    """A .db3 bag as ros2 bag (or older versions of this lab) wrote it, through rosbags' public Writer."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = bagio.typestore()
    with Writer(tmp_path / "old", version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection("/trial/events", "tentacle_msgs/msg/TrialEvent", typestore=ts)
        for i in range(3):
            msg = event(ts, i, "setpoint", "t", "A", index=i)
            writer.write(conn, i * NS, ts.serialize_cdr(msg, conn.msgtype))
    contents = bagio.read_messages(tmp_path / "old", tolerant=False)
    assert contents.complete and [m.decode().setpoint_index for m in contents] == [0, 1, 2]


def test_non_bags_are_refused_with_the_reason(tmp_path: Path):
    with pytest.raises(bagio.BagError, match="no such bag"):
        bagio.read_messages(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(bagio.BagError, match="no .mcap or .db3"):
        bagio.read_messages(tmp_path / "empty")
    (tmp_path / "zero.mcap").write_bytes(b"")
    with pytest.raises(bagio.BagError, match="empty"):
        bagio.read_messages(tmp_path / "zero.mcap")
    (tmp_path / "junk.mcap").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(bagio.BagError, match="not a bag"):
        bagio.read_messages(tmp_path / "junk.mcap")
    with bagio.BagWriter(tmp_path / "bag") as writer:
        fill_bag(writer, 3)
    (tmp_path / "start.mcap").write_bytes(bagio.storage_file(tmp_path / "bag").read_bytes()[:60])
    with pytest.raises(bagio.BagError, match="nothing recoverable"):
        bagio.read_messages(tmp_path / "start.mcap")
    with pytest.raises(bagio.BagError, match="bag repair"):
        bagio.read_messages_mcap(tmp_path / "start.mcap")


def test_mcap_ros2_decoder_reads_our_frames_and_custom_types_from_the_schemas(tmp_path: Path):
    """mcap-ros2-support parses the ros2msg schemas itself, as Foxglove does: no rosbags involved."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with bagio.BagWriter(tmp_path / "bag") as writer:
        fill_bag(writer, 3)
    with bagio.storage_file(tmp_path / "bag").open("rb") as stream:
        decoded = list(make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    by_topic = {}
    for _schema, channel, _message, msg in decoded:
        by_topic.setdefault(channel.topic, []).append(msg)
    assert [e.setpoint_index for e in by_topic["/trial/events"]] == [0, 1, 2]
    frame = by_topic["/camera/image_raw"][2]
    assert (frame.width, frame.height, frame.encoding) == (160, 120, "mono8") and set(bytes(frame.data)) == {2}
    assert list(by_topic["/vision/deflections"][1].dx) == [1e-3, 0.0, -1e-3]
