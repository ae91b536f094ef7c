"""The coil controller on the simulated backend, driven by a test clock (deterministic, no sleeps)."""

import numpy as np
import pytest

from tentacle_core.coil.backends import create_backend
from tentacle_core.coil.controller import ABORTED, CANCELLED, SUCCEEDED, CoilController
from tentacle_core.coil.helmholtz import load_coil_config
from tentacle_core.coil.limits import GoalRejected

DT = 0.01  # the node's default control period


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def rig():
    config = load_coil_config()
    clock = Clock()
    backend = create_backend("sim", config)
    controller = CoilController(config, backend, clock=clock)
    controller.activate()
    return controller, backend, clock


def run_for(controller, clock, seconds, trace=None):
    for _ in range(int(round(seconds / DT))):
        clock.t += DT
        snap = controller.step()
        if trace is not None:
            trace.append(
                (clock.t, snap.setpoint_tesla, snap.field_tesla, controller.run.index if controller.run else -1)
            )
    return controller.snapshot()


def run_goal(controller, clock, setpoints, dwell=0.2, rate=0.0, limit_s=30.0, trace=None):
    run = controller.start(controller.reserve(setpoints, dwell, rate))
    t_end = clock.t + limit_s
    while not run.done and clock.t < t_end:
        run_for(controller, clock, DT, trace)
    return run


def test_field_reaches_every_setpoint_within_one_percent(rig):
    controller, backend, clock = rig
    setpoints = [0.010, -0.006, 0.002, 0.0005]
    trace = []
    run = run_goal(controller, clock, setpoints, dwell=0.2, trace=trace)
    assert run.phase == SUCCEEDED, run.message
    trace = np.array(trace)
    for i, sp in enumerate(setpoints):
        held = trace[trace[:, 3] == i]
        # the last 0.1 s at each setpoint: well after L/R settling (tau = 9.4 ms)
        last = held[-10:, 2]
        assert np.all(np.abs(last - sp) <= 0.01 * abs(sp)), (sp, last)


def test_ramp_respects_the_rate_limit(rig):
    controller, backend, clock = rig
    rate = 0.01  # T/s
    trace = []
    run = run_goal(controller, clock, [0.008], dwell=0.0, rate=rate, trace=trace)
    assert run.phase == SUCCEEDED
    trace = np.array(trace)
    slopes = np.diff(trace[:, 1]) / np.diff(trace[:, 0])
    assert slopes.max() <= rate * (1 + 1e-9)
    assert slopes.max() >= 0.99 * rate  # it does ramp at the rate it was given
    ramp_time = trace[np.argmax(trace[:, 1] >= 0.008), 0] - trace[0, 0] + DT
    assert ramp_time == pytest.approx(0.8, abs=2 * DT)
    # the actual field lags the command by about tau * rate, never more than a few tau
    lag = trace[:, 1] - trace[:, 2]
    assert lag.max() < 5 * controller.config.axes[0].coil.time_constant_s * rate


def test_one_goal_at_a_time(rig):
    controller, _, clock = rig
    run = controller.start(controller.reserve([0.005], 1.0, 0.0))
    with pytest.raises(GoalRejected, match="one goal at a time"):
        controller.reserve([0.001], 0.1, 0.0)
    run_for(controller, clock, 0.2)
    controller.cancel("hold")
    assert run.phase == CANCELLED
    controller.reserve([0.001], 0.1, 0.0)  # free again


def test_cancel_hold_keeps_the_field_and_ramp_to_zero_removes_it(rig):
    controller, backend, clock = rig
    controller.start(controller.reserve([0.010], 1.0, 0.01))
    run_for(controller, clock, 0.5)
    held = controller.commanded_tesla
    controller.cancel("hold")
    after = run_for(controller, clock, 0.3)
    assert 0.004 < held < 0.006 and after.setpoint_tesla == held
    assert after.field_tesla == pytest.approx(held, rel=0.01)
    controller.start(controller.reserve([0.010], 1.0, 0.0))
    run_for(controller, clock, 0.2)
    controller.cancel("ramp_to_zero")
    run_for(controller, clock, 0.5)
    assert controller.at_rest() and abs(backend.true_field_tesla) < 1e-5


def test_over_temperature_ramps_to_zero_and_refuses_goals_until_reset(rig):
    controller, backend, clock = rig
    run = controller.start(controller.reserve([0.008], 5.0, 0.0))
    run_for(controller, clock, 0.5)
    assert backend.true_field_tesla == pytest.approx(0.008, rel=0.01)
    backend.inject_fault("over_temperature")
    trace = []
    run_for(controller, clock, 0.5, trace)
    assert run.phase == ABORTED and "over_temperature" in run.message
    assert controller.fault_reason.startswith("over_temperature")
    commanded = np.array(trace)[:, 1]
    assert np.all(np.diff(commanded) <= 1e-12)  # it ramps down, at the configured limit...
    assert np.max(-np.diff(commanded)) <= controller.limits.max_rate_tesla_per_s * DT * (1 + 1e-9)
    assert abs(backend.true_field_tesla) < 1e-5 and not backend.enabled  # ...to zero, output off
    with pytest.raises(GoalRejected, match="reset_fault"):
        controller.reserve([0.001], 0.1, 0.0)
    ok, message = controller.reset_fault()
    assert not ok and "cool" in message  # the coil is still hot
    backend.clear_fault("over_temperature")
    ok, message = controller.reset_fault()
    assert ok, message
    assert backend.enabled
    assert run_goal(controller, clock, [0.002], dwell=0.05).phase == SUCCEEDED


def test_thermal_fault_from_heating_alone():
    """A coil with a tiny heat capacity overheats under a held field and faults by itself."""
    from dataclasses import replace

    config = load_coil_config()
    axis = config.axes[0]
    small = replace(
        config, axes=(replace(axis, thermal=replace(axis.thermal, heat_capacity_j_per_k=2.0)),)
    )  # tau = 1 s
    clock = Clock()
    backend = create_backend("sim", small)
    controller = CoilController(small, backend, clock=clock)
    controller.activate()
    run = controller.start(controller.reserve([0.004], 10.0, 0.0))  # 1.8 A: 15 W -> +7.8 K
    run_for(controller, clock, 1.0)
    assert not controller.fault_reason
    backend.thermals[0].params = replace(backend.thermals[0].params, ambient_c=78.0)  # a hot room
    run_for(controller, clock, 3.0)
    assert controller.fault_reason.startswith("over_temperature") and run.phase == ABORTED
    assert abs(backend.true_field_tesla) < 1e-5


def test_a_hold_ends_at_max_hold_or_before_the_coil_gets_too_hot(rig):
    """Simulated time: a cancel that holds 8 mT in a hot room ends the hold at 79 degC, not in a fault."""
    from dataclasses import replace

    controller, backend, clock = rig
    backend.max_substep_s = 0.05  # long simulated gaps: the L/R update is exact for any sub-step
    run = run_goal(controller, clock, [0.004], dwell=0.0)
    assert run.phase == SUCCEEDED and "at most 1200 s, then ramping to zero" in run.message
    assert 1199.0 < controller.snapshot().hold_remaining_s <= 1200.0
    run_for(controller, clock, 10.0)
    clock.t += 1200.0  # a long gap: the sim integrates it, the controller sees the hold expire
    controller.step()
    run_for(controller, clock, 0.5)
    assert "for max_hold_s = 1200 s: ramped to zero" in controller.hold_message
    assert abs(backend.true_field_tesla) < 1e-5 and controller.snapshot().hold_remaining_s == -1.0
    run = controller.start(controller.reserve([0.008], 100.0, 0.0))
    run_for(controller, clock, 0.5)
    controller.cancel("hold")
    backend.thermals[0].params = replace(backend.thermals[0].params, ambient_c=85.0)  # the room overheats
    for _ in range(600):
        clock.t += 1.0
        controller.step()
        if abs(backend.true_field_tesla) < 1e-5:
            break
    run_for(controller, clock, 0.5)
    assert "until the coil reached 79" in controller.hold_message, controller.hold_message
    assert not controller.fault_reason and abs(backend.true_field_tesla) < 1e-5


def test_supply_limit_fault(rig):
    controller, backend, clock = rig
    backend.inject_fault("supply_limit")  # 3 V compliance: at most ~0.6 A, 1.4 mT
    run = run_goal(controller, clock, [0.006], dwell=1.0, limit_s=3.0)
    assert run.phase == ABORTED and controller.fault_reason.startswith("supply_limit")
    run_for(controller, clock, 0.3)
    assert abs(backend.true_field_tesla) < 1e-5


@pytest.mark.parametrize("kind", ["backend_error", "disconnect"])
def test_backend_errors_latch_and_the_field_still_goes_to_zero(rig, kind):
    controller, backend, clock = rig
    run = controller.start(controller.reserve([0.005], 2.0, 0.0))
    run_for(controller, clock, 0.3)
    backend.inject_fault(kind)
    run_for(controller, clock, 0.2)
    assert run.phase == ABORTED and controller.fault_reason.startswith("backend_error")
    if kind == "disconnect":
        assert abs(backend.true_field_tesla) > 0.004  # nobody can reach the supply...
        assert not controller.reset_fault()[0]
        backend.clear_fault("disconnect")  # ...until it is back
    run_for(controller, clock, 0.5)
    assert abs(backend.true_field_tesla) < 1e-5
    assert controller.reset_fault()[0]


def test_ramp_to_zero_deactivates():
    """ramp_to_zero is what deactivate and shutdown call: it runs in real time."""
    config = load_coil_config()
    backend = create_backend("sim", config)
    controller = CoilController(config, backend)
    controller.activate()
    controller.start(controller.reserve([0.005], 2.0, 0.0))
    for _ in range(30):
        controller.step()
        __import__("time").sleep(0.01)
    assert abs(backend.true_field_tesla) > 0.001
    assert controller.ramp_to_zero(timeout_s=3.0)
    assert abs(backend.true_field_tesla) < 1e-5 and not backend.enabled
    backend.poll(controller.clock() + 0.05)  # output off: nothing drives the coil any more
    assert abs(backend.true_field_tesla) < 1e-7
    with pytest.raises(GoalRejected, match="not active"):
        controller.reserve([0.001], 0.1, 0.0)
