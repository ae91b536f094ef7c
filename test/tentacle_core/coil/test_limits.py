"""Goal validation and the safety monitor: every rejection and every fault."""

import math
from dataclasses import replace

import pytest

from tentacle_core.coil.backends.base import CoilReading
from tentacle_core.coil.helmholtz import CoilConfigError, field_constant_tesla_per_a, load_coil_config
from tentacle_core.coil.limits import (
    CoilLimits,
    GoalRejected,
    SafetyMonitor,
    admission_error,
    validate_goal,
)

CONFIG = load_coil_config()
LIMITS = CoilLimits.from_config(CONFIG)


def check(setpoints, dwell=0.1, rate=0.0, **kw):
    return validate_goal(setpoints, dwell, rate, LIMITS, CONFIG, **kw)


def test_a_good_goal_resolves_the_configured_rate():
    goal = check([0.005, -0.01, 0.0], dwell=1.0)
    assert goal.setpoints_tesla == (0.005, -0.01, 0.0)
    assert goal.rate_tesla_per_s == LIMITS.max_rate_tesla_per_s
    assert check([0.001], rate=0.01).rate_tesla_per_s == 0.01


@pytest.mark.parametrize(
    "setpoints, dwell, rate, match",
    [
        ([], 0.1, 0.0, "empty setpoint list"),
        ([0.001, math.nan], 0.1, 0.0, r"setpoints_tesla\[1\] = nan is not finite"),
        ([math.inf], 0.1, 0.0, "not finite"),
        ([-math.inf], 0.1, 0.0, "not finite"),
        ([0.001], math.nan, 0.0, "dwell_s = nan is not finite"),
        ([0.001], math.inf, 0.0, "dwell_s = inf is not finite"),
        ([0.001], 0.1, math.nan, "max_rate_tesla_per_s = nan is not finite"),
        ([0.001], -1.0, 0.0, "dwell_s = -1.0 s outside"),
        ([0.001], 1e6, 0.0, "outside"),
        ([0.001], 0.1, -0.01, "must be >= 0"),
        ([0.001], 0.1, 1.0, "exceeds the limit"),
        ([0.011], 0.1, 0.0, "exceeds the field limit"),
        ([0.001], 0.1, 1e-300, "below the minimum"),
        ([0.0, -0.02], 0.1, 0.0, r"setpoint 1 .*field limit"),
        ([0.001] * 1001, 0.0, 0.0, "exceed the limit of 1000"),
    ],
)
def test_rejections_say_why(setpoints, dwell, rate, match):
    with pytest.raises(GoalRejected, match=match):
        check(setpoints, dwell, rate)


def test_current_limit_binds_when_tighter_than_the_field_limit():
    k = field_constant_tesla_per_a(CONFIG.axes[0].coil)
    tight = replace(LIMITS, axes=(replace(LIMITS.axes[0], max_current_a=2.0),))
    validate_goal([1.9 * k], 0.1, 0.0, tight, CONFIG)
    with pytest.raises(GoalRejected, match="current limit of 2.0 A"):
        validate_goal([2.1 * k], 0.1, 0.0, tight, CONFIG)


def test_thermal_prediction_rejects_long_holds_at_full_field_and_hot_starts():
    check([0.010], dwell=60.0)
    with pytest.raises(GoalRejected, match="would heat axis y"):
        check([0.010], dwell=3600.0)
    with pytest.raises(GoalRejected, match="would heat axis y"):
        check([0.010], dwell=300.0, temperatures_c=[78.5])
    check([0.001], dwell=300.0, temperatures_c=[78.5])  # a low field cools a hot coil


def test_admission_refuses_inactive_faulted_and_busy_drivers():
    assert admission_error(True, "", False) is None
    assert "not active" in admission_error(False, "", False)
    assert "reset_fault" in admission_error(True, "over_temperature: hot", False)
    assert "one goal at a time" in admission_error(True, "", True)


def test_limits_looser_than_the_supply_are_a_config_error():
    axis = replace(CONFIG.axes[0], limits={**CONFIG.axes[0].limits, "max_current_a": 50.0})
    bad = replace(CONFIG, axes=(axis,))
    with pytest.raises(CoilConfigError, match="exceeds the supply"):
        CoilLimits.from_config(bad)
    missing = replace(CONFIG, limits={k: v for k, v in CONFIG.limits.items() if k != "max_field_tesla"})
    with pytest.raises(CoilConfigError, match="max_field_tesla"):
        CoilLimits.from_config(missing)


def reading(t=0.0, current=1.0, temperature=30.0, limited=False, faults=()):
    k = field_constant_tesla_per_a(CONFIG.axes[0].coil)
    return CoilReading(t, (current,), (0.0, -k * current, 0.0), (5.0,), (temperature,), True, (limited,), faults)


def test_monitor_faults():
    monitor = SafetyMonitor(LIMITS, CONFIG)
    assert monitor.check(reading(), [1.0]) is None
    assert monitor.check(reading(temperature=81.0), [1.0]).startswith("over_temperature")
    assert monitor.check(reading(current=5.5), [5.0]).startswith("over_current")
    assert monitor.check(reading(current=math.nan), [1.0]).startswith("backend_error")
    assert "disconnected" in monitor.check(reading(faults=("disconnected",)), 1.0)


def test_supply_limit_needs_persistence():
    monitor = SafetyMonitor(LIMITS, CONFIG)
    assert monitor.check(reading(t=0.0, current=0.6, limited=True), [2.0]) is None
    assert monitor.check(reading(t=0.05, current=0.6, limited=True), [2.0]) is None
    assert monitor.check(reading(t=0.2, current=0.6, limited=True), [2.0]).startswith("supply_limit")
    # a voltage-limited supply that still tracks its current is no fault
    monitor = SafetyMonitor(LIMITS, CONFIG)
    for t in (0.0, 0.5, 1.0):
        assert monitor.check(reading(t=t, current=2.0, limited=True), [2.0]) is None


def test_reset_needs_a_cool_coil():
    monitor = SafetyMonitor(LIMITS, CONFIG)
    assert "let it cool" in monitor.reset_error(reading(temperature=75.0))
    assert monitor.reset_error(reading(temperature=30.0)) is None


# -- the whole goal in time (issue 16): present field, dwells, the hold after success ------------
def test_the_thermal_plan_starts_from_the_present_field():
    """After a long hold at 10.5 mT the coil is hot; a slow ramp down from there would overheat it."""
    start = [0.0, -0.0105, 0.0]
    with pytest.raises(GoalRejected, match="during the ramp to setpoint 0"):
        check([0.0], dwell=0.0, rate=1e-5, start_field_vector_tesla=start, temperatures_c=[78.5])
    check([0.0], dwell=0.0, rate=0.0, start_field_vector_tesla=start, temperatures_c=[78.5])  # a fast one is fine
    # the same slow ramp from a cold coil is fine: the prediction follows the field, not just the setpoints
    check([0.0], dwell=0.0, rate=1e-5, start_field_vector_tesla=start, temperatures_c=[25.0])


def test_the_hold_after_success_is_part_of_the_goal():
    goal = check([0.010], dwell=600.0)  # 600 s + the 1200 s hold from cold: 76 degC
    assert goal.hold_limit_s == LIMITS.max_hold_s == 1200.0
    assert 70.0 < max(goal.plan.peak_c) < LIMITS.accept_below_c
    with pytest.raises(GoalRejected, match="the hold after the last setpoint"):
        check([0.0105], dwell=0.0, temperatures_c=[62.0])
    check([0.0105, 0.0], dwell=0.0, temperatures_c=[62.0])  # the same field, not held


def test_goals_that_could_never_finish_are_rejected():
    with pytest.raises(GoalRejected, match="below the minimum"):
        check([0.0], rate=1e-300)
    with pytest.raises(GoalRejected, match="would take 18000 s"):
        check([0.001] * 5, dwell=3600.0)


def test_the_config_claims_about_continuous_operation_hold():
    """config/coil.yaml: continuous up to 9.6 mT (steady 79 degC); 84.5 degC at 10 mT, 92 at 10.5."""
    from tentacle_core.coil.thermal import steady_winding_temperature_c

    axis = CONFIG.axes[0]
    k = axis.field_constant_tesla_per_a

    def steady(b):
        return steady_winding_temperature_c(axis.coil, axis.thermal, b / k)

    assert steady(0.0096) < LIMITS.accept_below_c < steady(0.0097)
    assert steady(0.010) == pytest.approx(84.5, abs=0.05) and steady(0.0105) == pytest.approx(92.2, abs=0.05)


def test_vector_setpoints_on_one_axis():
    same = check([], setpoint_vectors_tesla=[0.0, -0.005, 0.0, 0.0, 0.002, 0.0])
    assert same.setpoints_tesla == (0.005, -0.002) == check([0.005, -0.002]).setpoints_tesla
    with pytest.raises(GoalRejected, match=r"axes \(y\) cannot make this field"):
        check([], setpoint_vectors_tesla=[0.001, -0.005, 0.0])
    with pytest.raises(GoalRejected, match="not both"):
        check([0.001], setpoint_vectors_tesla=[0.0, -0.001, 0.0])
    with pytest.raises(GoalRejected, match="3 per setpoint"):
        check([], setpoint_vectors_tesla=[0.0, -0.001])
    with pytest.raises(GoalRejected, match=r"setpoint_vectors_tesla\[2\] = nan"):
        check([], setpoint_vectors_tesla=[0.0, 0.0, math.nan])
