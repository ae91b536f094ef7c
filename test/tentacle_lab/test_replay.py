"""Replay: schedule, remaps, and replayed-then-re-recorded bags that analyse to the same digits."""

from __future__ import annotations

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
