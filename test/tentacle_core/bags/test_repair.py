"""bags.repair: a closed copy of a damaged bag that rosbags and the mcap library both read."""

from __future__ import annotations

from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader

from tentacle_core import bags as bagio
from trial_bags import fill_bag


def _outside_readers_count(bag: Path) -> tuple[int, int]:
    with Reader(bag) as reader:
        n_rosbags = sum(1 for _ in reader.messages())
    return n_rosbags, len(bagio.read_messages_mcap(bag))


def test_repair_of_a_killed_writer_gives_a_bag_both_outside_readers_accept(tmp_path: Path):
    writer = bagio.BagWriter(tmp_path / "bag", custom_data={"trial_id": "t7"}).open()
    fill_bag(writer, 5)
    writer.flush()  # then "killed": no summary, no metadata.yaml
    with pytest.raises(bagio.BagError):
        bagio.read_messages_mcap(tmp_path / "bag")
    report = bagio.repair(tmp_path / "bag")
    assert report.output == tmp_path / "bag_repaired" and report.messages == 15 and not report.was_complete
    assert "not closed" in report.warning
    repaired = bagio.read_messages(report.output, tolerant=False)
    assert repaired.complete and len(repaired) == 15
    assert repaired.topics["/camera/image_raw"].qos == "sensor"
    assert repaired.custom_data["repaired_from"] == str((tmp_path / "bag").resolve())
    assert _outside_readers_count(report.output) == (15, 15)
    with pytest.raises(bagio.BagError, match="exists already"):
        bagio.repair(tmp_path / "bag")
    writer.close()


def test_repair_of_a_cut_file_keeps_the_metadata_and_names_the_loss(tmp_path: Path):
    with bagio.BagWriter(tmp_path / "bag", chunk_bytes=4096, compression="none", custom_data={"trial_id": "t8"}) as w:
        fill_bag(w, 10)
    mcap = bagio.storage_file(tmp_path / "bag")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    report = bagio.repair(tmp_path / "bag", tmp_path / "fixed")
    assert 0 < report.messages < 30 and sum(report.lost_counts.values()) == 30 - report.messages
    repaired = bagio.read_messages(tmp_path / "fixed", tolerant=False)
    assert repaired.custom_data["trial_id"] == "t8"
    assert _outside_readers_count(tmp_path / "fixed") == (report.messages, report.messages)


def test_repair_refuses_what_is_no_bag(tmp_path: Path):
    (tmp_path / "x.mcap").write_bytes(b"\x00" * 1000)
    with pytest.raises(bagio.BagError, match="not a bag"):
        bagio.repair(tmp_path / "x.mcap")
    assert not (tmp_path / "x_repaired").exists()
