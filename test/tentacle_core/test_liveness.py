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
    w.arrived("/vision/deflections", 0.3, "new")
    loss = w.check(0.3)
    assert loss is not None and loss.cause == "restarted" and "without the trial's reference" in loss.detail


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
