"""Progress lines: rate and time left from a clock we control; throttled, the last report never dropped."""

import io

from tentacle_core.progress import Progress, format_duration


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_rate_and_time_left_and_throttling():
    clock, out = Clock(), io.StringIO()
    meter = Progress(1000, "babble", "designs", stream=out, min_interval_s=1.0, clock=clock)
    clock.t += 2.0
    meter(250)  # 125 designs/s: 750 left take 6 s
    clock.t += 0.5
    meter(300)  # within the interval: skipped
    clock.t += 6.0
    meter(1000)  # the end is always reported
    lines = out.getvalue().splitlines()
    assert lines == [
        "babble: 250/1000 designs (25%), 125 designs/s, 6 s left",
        "babble: 1000/1000 designs (100%), 118 designs/s, done in 8 s",
    ]


def test_emit_and_unknown_total():
    got = []
    meter = Progress(0, "trial A", emit=got.append, min_interval_s=0.0, clock=Clock())
    meter(3, note="phase settling")
    assert got == ["trial A: 3, phase settling"]
    assert format_duration(185) == "3 min 5 s" and format_duration(float("nan")) == "?"
