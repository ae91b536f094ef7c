"""What a running trial tells the operator: its phase, and the latest measurement while it settles."""

import math
from types import SimpleNamespace

from tentacle_lab.trial import PHASES, TrialRunner


def _measurement(dx_m, valid=True, status="ok"):
    return SimpleNamespace(dx=dx_m, valid=valid, status=status)


def test_latest_measurement_in_mm_or_why_not():
    runner = SimpleNamespace(measurements=[])
    assert TrialRunner.latest_measurement(runner) == "no measurement yet"
    runner.measurements.append(_measurement([0.0021, -0.0005, math.nan], valid=False, status="no reference frame"))
    assert TrialRunner.latest_measurement(runner) == "invalid (no reference frame)"
    runner.measurements.append(_measurement([0.0021, -0.0005, 0.01234]))
    assert TrialRunner.latest_measurement(runner) == "dx = +2.100, -0.500, +12.340 mm"


def test_phase_lines_name_the_setpoint_from_one_in_mt():
    assert PHASES["setpoint"].format(index=2, mt=5.0) == "phase: setpoint 2, ramping to +5.00 mT"
    assert {"start", "reference", "setpoint", "end"} <= set(PHASES)
