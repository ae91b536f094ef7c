"""The liveness watch's verdicts (pure logic: arrivals and times in, the first loss out)."""

from __future__ import annotations

import pytest

from tentacle_core.liveness import LivenessWatch


def watch() -> LivenessWatch:
    w = LivenessWatch(stall_periods=10, min_gap_s=1.0)
    w.expect_stream("sim_camera", "/camera/camera_info", 15.0, "stalled")
    w.expect_stream("vision", "/vision/deflections", 15.0, restart_means="without the trial's reference")
    return w


def test_a_silent_stream_is_lost_after_its_gap_and_not_before():
    w = watch()
    assert w.max_gap_s("/camera/camera_info") == 1.0  # 10 periods of 15 Hz is less than the floor
    w.arrived("/camera/camera_info", 0.0, "cam")
    w.arrived("/vision/deflections", 0.0, "vis")
    w.arrived("/camera/camera_info", 0.9, "cam")
    assert w.check(1.0) is None
    loss = w.check(1.05)
    assert loss is not None and loss.node == "vision" and loss.cause == "lost"
    assert loss.sentence("at setpoint 4/11") == "vision lost at setpoint 4/11 (no /vision/deflections for 1.1 s)"


def test_the_first_loss_is_kept_and_upstream_is_named_first():
    w = watch()
    for topic in ("/camera/camera_info", "/vision/deflections"):
        w.arrived(topic, 0.0)
    loss = w.check(5.0)  # both silent: the camera, upstream, is the cause
    assert loss is not None and loss.node == "sim_camera" and loss.cause == "stalled"
    w.process_ended("recorder", -9, 6.0)
    assert w.check(7.0) is loss


def test_a_new_publisher_is_a_restart_and_says_what_it_costs():
    w = watch()
    w.arrived("/vision/deflections", 0.0, "old")
    w.arrived("/vision/deflections", 0.1, "old")
    assert w.check(0.2) is None
    w.arrived("/vision/deflections", 3.3, "new")
    loss = w.check(3.3)
    assert loss is not None and loss.cause == "restarted" and "without the trial's reference" in loss.detail


def test_a_second_publisher_beside_a_live_one_is_a_second_lab_not_a_restart():
    w = watch()
    w.arrived("/vision/deflections", 0.0, "ours")
    w.arrived("/vision/deflections", 0.2, "theirs")
    loss = w.check(0.2)
    assert loss.cause == "doubled" and "another lab or tool on this ROS domain" in loss.detail


def test_faults_processes_and_streams_not_yet_heard():
    w = watch()
    assert w.waiting_for() == ["/camera/camera_info", "/vision/deflections"]
    assert w.check(100.0) is None  # a stream that never arrived is the start-up's business, not a loss
    w.fault("coil_driver", "", 1.0)
    assert w.check(1.0).detail == "a fault without a reason"
    other = watch()
    other.process_ended("recorder", -9, 2.0)
    assert other.check(2.0).sentence() == "recorder stopped (killed by signal 9)"


@pytest.mark.parametrize("periods, gap", [(0, 1.0), (10, float("nan")), (10, -1.0)])
def test_bad_settings_are_refused(periods, gap):
    with pytest.raises(ValueError):
        LivenessWatch(periods, gap)


def test_a_pause_for_a_call_suspends_the_gaps_and_restarts_them_at_the_answer():
    w = watch()
    w.arrived("/camera/camera_info", 0.0, "cam")
    w.pause()
    assert w.check(10.0) is None
    w.resume(10.0)
    assert w.check(10.9) is None
    assert w.check(11.1).node == "sim_camera"


def test_a_stream_slowed_by_load_gets_a_longer_gap_and_a_death_is_lost_at_once():
    w = watch()
    for k in range(200):  # vision keeps 2 Hz, not 15, on a loaded machine
        w.arrived("/vision/deflections", 0.5 * k, "vis")
    assert 4.5 < w.max_gap_s("/vision/deflections") <= 5.0  # 10 observed periods of ~0.5 s
    assert w.check(99.5 + 4.0) is None
    w.node_died("vision", "signal 9", 104.0)
    loss = w.check(104.0)
    assert loss.cause == "lost" and "the lab saw it die: signal 9" in loss.detail and "reference" in loss.detail
    other = watch()
    other.node_died("tentacle_design", "signal 9", 1.0)  # not watched: the trial does not need it now
    assert other.check(1.0) is None


def test_a_stream_that_came_back_from_a_long_silence_gets_twice_that_before_it_is_lost():
    w = watch()
    for t in (0.0, 0.1, 4.1, 4.2):  # a 4 s hiccup (a starved node catching up), then on again
        w.arrived("/vision/deflections", t, "vis")
    assert w.max_gap_s("/vision/deflections") == pytest.approx(8.0)
    assert w.check(4.2 + 7.9) is None and w.check(4.2 + 8.1) is not None
