"""Replay: schedule, remaps, and replayed-then-re-recorded bags that analyse to the same digits."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from tentacle_core import bags as bagio
from tentacle_core.analysis import compute as analysis
from tentacle_lab.recorder import Recorder
from tentacle_lab.replay import Replayer, due_s, parse_remaps, replay_main
from trial_bags import FRAMES_A, shape_trial_bag


@pytest.fixture
def ctx(ros):
    """The shared fixture's context (test/conftest.py): these tests build their own executors."""
    return ros.context


def test_schedule_follows_recorded_times_scaled_by_rate():
    assert due_s(3_500_000_000, 1_000_000_000, 1.0) == pytest.approx(2.5)
    assert due_s(3_500_000_000, 1_000_000_000, 2.0) == pytest.approx(1.25)


def test_remaps_parse_and_reject_nonsense():
    assert parse_remaps(["/camera/image_raw:=/cam/image"]) == {"/camera/image_raw": "/cam/image"}
    with pytest.raises(bagio.BagError, match="/from:=/to"):
        parse_remaps(["/camera/image_raw"])


def _replay_into_recorder(ctx, source: Path, target: Path, rate: float, **kwargs) -> tuple[dict, Recorder]:
    recorder = Recorder(context=ctx, parameter_overrides=[Parameter("bag_path", value=str(target))])
    replayer = Replayer(source, context=ctx, **kwargs)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        assert replayer.wait_for_subscribers(60.0)
        counts = replayer.play(rate)
        end = time.monotonic() + 10.0
        while sum(recorder.received.values()) < sum(counts.values()) and time.monotonic() < end:
            time.sleep(0.02)
    finally:
        executor.shutdown()
        thread.join(timeout=5)
        recorder.close()
        recorder.destroy_node()
        replayer.destroy_node()
    return counts, recorder


def test_replayed_bag_analyses_to_the_same_digits(ctx, tmp_path: Path):
    live = shape_trial_bag(tmp_path / "live", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A, rng_seed=7)
    t0 = time.monotonic()
    counts, _ = _replay_into_recorder(ctx, live, tmp_path / "replayed", rate=4.0)
    elapsed = time.monotonic() - t0
    recorded = bagio.read_messages(tmp_path / "replayed", tolerant=False)
    original = bagio.read_messages(live)
    assert {t: len(recorded.on(t)) for t in counts} == {t: len(original.on(t)) for t in counts}
    assert sorted(m.data for m in recorded) == sorted(m.data for m in original)  # bytes unchanged
    assert recorded.topics["/trial/design"].qos == "latched"
    # the recorded span is ~5.4 s; at rate 4 the replay needs more than a second (not instant)
    assert elapsed > 1.0
    live_json, replay_json = analysis.analyze([live]).to_json(), analysis.analyze([tmp_path / "replayed"]).to_json()
    for t in (live_json, replay_json):
        t["trials"][0].pop("path")
    assert live_json == replay_json
    assert replay_json["mape_raw"] == pytest.approx(0.5 / 13, rel=1e-12)


def test_topic_subset_and_remap(ctx, tmp_path: Path):
    live = shape_trial_bag(tmp_path / "live", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A)
    from tentacle_msgs.msg import TrialEvent

    node = rclpy.create_node("listener", context=ctx)
    got: list = []
    node.create_subscription(TrialEvent, "/other/events", got.append, 100)
    replayer = Replayer(live, topics=["/trial/events"], remaps={"/trial/events": "/other/events"}, context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        assert replayer.wait_for_subscribers(60.0)
        counts = replayer.play(rate=20.0)
        end = time.monotonic() + 5
        while len(got) < counts["/trial/events"] and time.monotonic() < end:
            time.sleep(0.02)
    finally:
        executor.shutdown()
        thread.join(timeout=5)
        replayer.destroy_node()
        node.destroy_node()
    assert list(counts) == ["/trial/events"]
    assert [e.event for e in got] == ["start", "design", "setpoint", "settled", "setpoint", "settled", "end"]


def test_unknown_topic_and_bad_rate_are_refused(ctx, tmp_path: Path, capsys):
    live = shape_trial_bag(tmp_path / "live", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A)
    with pytest.raises(bagio.BagError, match="no topic /nope"):
        Replayer(live, topics=["/nope"], context=ctx)
    replayer = Replayer(live, context=ctx)
    with pytest.raises(bagio.BagError, match="rate must be > 0"):
        replayer.play(rate=0.0)
    replayer.destroy_node()
    assert replay_main([str(tmp_path / "missing")]) == 2  # bad input
    assert "no such bag" in capsys.readouterr().err


# -- damaged bags and non-bags through the command line (the reader every command shares) -------------
def _tentacle(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tentacle_lab.cli", *args], capture_output=True, text=True, timeout=timeout_s
    )


def _cut_trial_bag(tmp_path: Path) -> tuple[Path, int]:
    """A trial bag cut to 60 % of its MCAP file (as a full disk leaves it); and its message count."""
    bag = shape_trial_bag(tmp_path / "trial", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A)
    total = len(bagio.read_messages(bag))
    mcap = bagio.storage_file(bag)
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    return bag, total


@pytest.mark.slow
def test_replay_analyze_and_repair_of_a_cut_bag_say_what_was_lost(tmp_path: Path):
    bag, total = _cut_trial_bag(tmp_path)
    recovered = len(bagio.read_messages(bag))
    assert 0 < recovered < total
    replay = _tentacle("replay", str(bag), "--rate", "50", "--wait-subscribers", "0", "--hold", "0")
    assert replay.returncode == 0, replay.stderr
    assert "replay: warning:" in replay.stderr and "lost the last" in replay.stderr
    assert sum(int(kv.split("=")[1]) for kv in replay.stdout.split()) == recovered
    analyze = _tentacle("analyze", str(bag), "-o", str(tmp_path / "report"))
    assert analyze.returncode == 0, analyze.stderr
    assert "lost the last" in analyze.stderr
    repair = _tentacle("bag", "repair", str(bag))
    assert repair.returncode == 0, repair.stderr
    assert f"wrote {tmp_path / 'trial_repaired'} ({recovered} message(s)" in repair.stdout
    from rosbags.rosbag2 import Reader

    with Reader(tmp_path / "trial_repaired") as reader:
        assert reader.message_count == recovered
    assert len(bagio.read_messages_mcap(tmp_path / "trial_repaired")) == recovered


@pytest.mark.slow
@pytest.mark.parametrize("content", ["zeros", "empty", "mcap-start"], ids=["1000-byte", "0-byte", "no-chunk"])
def test_non_bags_exit_2_with_the_reason_in_every_command(tmp_path: Path, content: str):
    file = tmp_path / "x.mcap"
    if content == "zeros":
        file.write_bytes(b"\x00" * 1000)
    elif content == "empty":
        file.write_bytes(b"")
    else:
        bag = shape_trial_bag(tmp_path / "trial", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A)
        file.write_bytes(bagio.storage_file(bag).read_bytes()[:120])  # the header, part of a schema
    reason = {"zeros": "not a bag", "empty": "empty", "mcap-start": "nothing recoverable"}[content]
    for args in (
        ["replay", str(file)],
        ["analyze", str(file)],
        ["bag", "repair", str(file)],
        ["bag", "info", str(file)],
    ):
        result = _tentacle(*args)
        assert result.returncode == 2, (args, result.stdout, result.stderr)
        assert reason in result.stderr, (args, result.stderr)


def test_a_1000_byte_file_is_refused_with_exit_2_in_process(tmp_path: Path, capsys):
    from tentacle_lab import analyze, bag_tool, calibrate

    file = tmp_path / "x.mcap"
    file.write_bytes(b"\x00" * 1000)
    assert replay_main([str(file)]) == 2
    assert analyze.main([str(file)]) == 2
    assert calibrate.main([str(file)]) == 2
    assert bag_tool.main(["repair", str(file)]) == 2
    err = capsys.readouterr().err
    assert err.count("not a bag (1000 bytes that are neither MCAP nor sqlite3)") == 4


def test_analysis_of_a_cut_bag_carries_what_was_lost_for_calibrate_and_campaign(tmp_path: Path):
    bag, _total = _cut_trial_bag(tmp_path)
    damaged = analysis.analyze_bag(bag)
    assert not damaged.complete and "lost the last" in damaged.bag_damage
    whole = analysis.analyze_bag(shape_trial_bag(tmp_path / "whole", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A))
    assert whole.complete and whole.bag_damage == ""
