"""bags.writer: MCAP through the mcap library, zstd chunks, rosbag2 metadata that outside readers accept."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from tentacle_core import bags as bagio
from trial_bags import NS, fill_bag, image


def test_typestore_knows_our_messages_and_the_standard_ones():
    ts = bagio.typestore()
    for name in ("TrialEvent", "TentacleDesign", "SegmentDeflections", "TentacleShape", "CoilState"):
        assert f"tentacle_msgs/msg/{name}" in ts.fielddefs
    for msgtype, _ in bagio.TRIAL_TOPICS.values():
        assert msgtype in ts.fielddefs


def test_chunks_are_zstd_and_frames_get_a_chunk_of_their_own(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag", chunk_bytes=16384) as writer:
        fill_bag(writer, 6)  # 19 kB frames: more than half a chunk each
    with bagio.storage_file(tmp_path / "bag").open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and reader.get_header().profile == "ros2"
        chunks = summary.chunk_indexes
        assert {c.compression for c in chunks} == {"zstd"}
        assert sum(c.compressed_size for c in chunks) < 0.2 * sum(c.uncompressed_size for c in chunks)
        image_channel = next(c.id for c in summary.channels.values() if c.topic == "/camera/image_raw")
        frame_chunks = [c for c in chunks if image_channel in c.message_index_offsets]
        assert len(frame_chunks) == 6 and all(len(c.message_index_offsets) == 1 for c in frame_chunks)
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}


def test_rosbags_public_reader_reads_our_bag_with_counts_qos_and_custom_data(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag", custom_data={"trial_id": "t1"}) as writer:
        fill_bag(writer, 5)
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["message_count"] == 15
    assert meta["custom_data"] == {"trial_id": "t1"}
    with Reader(tmp_path / "bag") as reader:
        assert reader.message_count == 15
        assert {c.topic: c.msgcount for c in reader.connections} == {
            "/trial/events": 5,
            "/vision/deflections": 5,
            "/camera/image_raw": 5,
        }
        by_topic = {c.topic: c for c in reader.connections}
        assert by_topic["/camera/image_raw"].ext.offered_qos_profiles[0].reliability.name == "BEST_EFFORT"
        ts = bagio.typestore()
        frames = [
            ts.deserialize_cdr(d, c.msgtype) for c, _, d in reader.messages(connections=[by_topic["/camera/image_raw"]])
        ]
    np.testing.assert_array_equal(frames[3].data, image(ts, 3).data)


def test_roundtrip_keeps_bytes_topics_qos_and_custom_data(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag", custom_data={"trial_id": "t1"}) as writer:
        fill_bag(writer, 5)
    contents = bagio.read_messages(tmp_path / "bag", tolerant=False)
    assert contents.complete and contents.warning == "" and contents.lost_bytes == 0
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


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_other_compressions_read_back(tmp_path: Path, compression: str):
    with bagio.BagWriter(tmp_path / "bag", compression=compression) as writer:
        fill_bag(writer, 3)
    assert len(bagio.read_messages(tmp_path / "bag", tolerant=False)) == 9
    assert len(bagio.read_messages_mcap(tmp_path / "bag")) == 9


def test_writer_errors_say_what_to_do(tmp_path: Path):
    with pytest.raises(bagio.BagError, match="unknown storage"):
        bagio.BagWriter(tmp_path / "x", storage="sqlite3")
    with pytest.raises(bagio.BagError, match="unknown compression"):
        bagio.BagWriter(tmp_path / "x", compression="gzip")
    with pytest.raises(bagio.BagError, match="chunk_bytes"):
        bagio.BagWriter(tmp_path / "x", chunk_bytes=10)
    with pytest.raises(bagio.BagError, match="unknown QoS kind"):
        bagio.qos_profiles("fast")
    with bagio.BagWriter(tmp_path / "y") as writer:
        with pytest.raises(bagio.BagError, match="not in the typestore"):
            writer.add_topic("/a", "foo_msgs/msg/Bar")
        with pytest.raises(bagio.BagError, match="add_topic first"):
            writer.write("/b", 0, b"")
    with pytest.raises(bagio.BagError, match="exists already"):
        bagio.BagWriter(tmp_path / "y")
    closed = bagio.BagWriter(tmp_path / "z").open()
    closed.add_topic("/trial/events", "tentacle_msgs/msg/TrialEvent")
    closed.close()
    closed.close()  # twice is fine
    with pytest.raises(bagio.BagError, match="not open"):
        closed.write("/trial/events", NS, b"\x00\x01\x00\x00")


def test_a_writer_thread_writes_the_same_bag_and_its_flush_reaches_the_file(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "direct") as writer:
        fill_bag(writer, 8)
    threaded = bagio.BagWriter(tmp_path / "threaded", write_queue=4).open()
    fill_bag(threaded, 8)
    threaded.flush()
    deadline = time.monotonic() + 30.0

    def on_disk() -> int:  # unclosed: read up to the last flush (nothing yet: not a bag yet)
        try:
            return len(bagio.read_messages(tmp_path / "threaded"))
        except bagio.BagError:
            return 0

    while on_disk() < 24:
        assert time.monotonic() < deadline, "the writer thread's flush never reached the file"
        time.sleep(0.01)
    threaded.close()
    direct = bagio.read_messages(tmp_path / "direct", tolerant=False)
    again = bagio.read_messages(tmp_path / "threaded", tolerant=False)
    assert [(m.topic, m.log_time_ns, m.data) for m in direct] == [(m.topic, m.log_time_ns, m.data) for m in again]
    with pytest.raises(bagio.BagError, match="write_queue"):
        bagio.BagWriter(tmp_path / "q", write_queue=-1)
