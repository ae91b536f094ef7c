"""bags.frames: every frame of a measurement window and the reference candidates kept, the rest thinned."""

from __future__ import annotations

from tentacle_core import bags as bagio
from trial_bags import NS, image

MS = 1_000_000


def _frame(t_ms: int) -> bytes:
    ts = bagio.typestore()
    msg = image(ts, 0, 4, 4)
    msg.header.stamp.sec, msg.header.stamp.nanosec = t_ms // 1000, (t_ms % 1000) * MS
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))


def test_header_stamp_is_read_from_the_cdr_bytes():
    assert bagio.header_stamp_ns(_frame(12_345)) == 12_345 * MS
    assert bagio.header_stamp_ns(b"\x00\x01") is None


def test_window_frames_and_reference_candidates_are_kept_the_rest_every_nth():
    keeper = bagio.FrameKeeper(every=10, lookback_s=0.3)
    kept: list[int] = []

    def frames(t0_ms: int, t1_ms: int) -> None:  # 10 fps, arriving 20 ms after their stamp
        for t in range(t0_ms, t1_ms, 100):
            kept.extend(bagio.header_stamp_ns(d) // MS for _, d in keeper.on_frame((t + 20) * MS, _frame(t)))

    def event(name: str, t_ms: int) -> None:
        kept.extend(bagio.header_stamp_ns(d) // MS for _, d in keeper.on_event(name, t_ms * MS))

    frames(0, 2000)
    event("reference", 1950)  # claims the held frames stamped 1650..1950
    event("setpoint", 2000)
    frames(2000, 4000)
    frames(3950, 3960)
    frames(4000, 4050)  # the frame stamped 4000 arrives before the event that opens its window
    event("settled", 4000)
    frames(4100, 4500)
    event("end", 4500)
    frames(4500, 6000)
    assert sorted(kept) == [0, 1000, 1700, 1800, 1900, 2000, 3000, 3950, 4000, 4100, 4200, 4300, 4400, 4900, 5900]
    assert keeper.kept_measured == 8 and keeper.kept_decimated == 7 and keeper.seen == 61
    assert keeper.dropped == 46


def test_every_one_keeps_all_and_zero_keeps_only_the_measured():
    everything = bagio.FrameKeeper(every=1)
    assert all(everything.on_frame(t * NS, _frame(t * 1000)) for t in range(5))
    measured_only = bagio.FrameKeeper(every=0)
    assert not any(measured_only.on_frame(t * NS, _frame(t * 1000)) for t in range(5))
    assert measured_only.on_event("settled", 4 * NS)[0][0] == 4 * NS
    plain = bagio.FrameKeeper(every=3, keep_measured=False)
    assert [bool(plain.on_frame(t, _frame(t))) for t in range(6)] == [True, False, False, True, False, False]
    assert plain.on_event("settled", 0) == []


def test_reference_candidates_are_the_last_measured_frames_and_the_rest_is_rate_limited():
    keeper = bagio.FrameKeeper(every=1, outside_period_s=1.0, reference_candidates=2)
    kept = []
    for t in range(0, 3000, 100):  # 10 fps for 3 s, each measured 50 ms after its stamp
        kept += [bagio.header_stamp_ns(d) // MS for _, d in keeper.on_frame(t * MS, _frame(t))]
        keeper.on_measurement(t * MS)
    # the capture took the frame stamped 2800 or 2900; the event comes 30 ms after the last one
    kept += [bagio.header_stamp_ns(d) // MS for _, d in keeper.on_event("reference", 2930 * MS)]
    assert kept == [0, 1000, 2000, 2800, 2900]
