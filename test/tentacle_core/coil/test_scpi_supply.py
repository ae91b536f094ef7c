"""The ``scpi`` backend and the controller against the supply simulator over real TCP sockets.

The simulator (tentacle_core.sim.supply) is our model of the instrument: it reads the coil file on
its own and integrates the coil's L/R behind a current loop; nothing of the backend is replaced.
"""

import time
from dataclasses import replace

import numpy as np
import pytest

from tentacle_core.coil.backends import BackendDisconnected, BackendError, create_backend
from tentacle_core.coil.controller import ABORTED, SUCCEEDED, CoilController
from tentacle_core.coil.helmholtz import load_coil_config
from tentacle_core.coil.thermal import predict_temperature_c
from tentacle_core.config import CONFIG_DIR
from tentacle_core.sim.supply import SupplySimulator, models_from_coil_file


@pytest.fixture
def sim():
    simulator = SupplySimulator(models_from_coil_file()).start()
    yield simulator
    simulator.stop()


def scpi_config(sim, **options):
    config = load_coil_config()
    scpi = {**config.backends["scpi"], "resources": sim.resources, **options}
    return replace(config, backends={**config.backends, "scpi": scpi})


def drive(controller, run, timeout_s=10.0):
    """Step the controller in real time until the goal ends (or the deadline)."""
    deadline = time.monotonic() + timeout_s
    while not run.done and time.monotonic() < deadline:
        controller.step()
        time.sleep(0.005)
    return run


def ramp(controller, setpoints, dwell_s=0.2, timeout_s=10.0):
    goal = controller.reserve(setpoints, dwell_s, 0.0)
    return drive(controller, controller.start(goal), timeout_s)


@pytest.fixture
def rig(sim):
    backend = create_backend("scpi", scpi_config(sim))
    controller = CoilController(backend.config, backend)
    controller.activate()
    yield controller, backend, sim
    backend.close()


def test_identifies_and_initialises_the_supply(sim):
    backend = create_backend("scpi", scpi_config(sim))
    state = sim.supplies[0].snapshot()
    assert backend.identities[0].startswith("KEPCO,BOP")
    assert not state["output_on"] and state["setpoint_a"] == 0.0
    assert sim.supplies[0].compliance_v == pytest.approx(backend.config.axes[0].supply.max_voltage_v)
    backend.close()


def test_ramp_to_5_mT_ends_within_1_percent_by_the_read_back(rig):
    controller, backend, sim = rig
    run = ramp(controller, [0.005])
    assert run.phase == SUCCEEDED, run.message
    reading = backend.poll(time.monotonic())
    k = backend.config.axes[0].field_constant_tesla_per_a
    assert reading.currents_a[0] * k == pytest.approx(0.005, rel=0.01)
    assert reading.field_tesla == pytest.approx(0.005, rel=0.01)
    # the supply's own state agrees (the simulator's true coil current)
    assert sim.supplies[0].snapshot()["current_a"] * k == pytest.approx(0.005, rel=0.01)


def test_field_and_temperature_follow_the_measured_current(rig):
    controller, backend, sim = rig
    assert ramp(controller, [0.004]).phase == SUCCEEDED
    axis = backend.config.axes[0]
    first = backend.poll(time.monotonic())
    assert first.field_vector_tesla[1] == pytest.approx(
        backend.calibration_matrix[1, 0] * first.currents_a[0], rel=1e-12
    )
    # the thermal model integrates the measured I^2 R(T): 750 s (one time constant) in one poll
    start_c = backend.thermals[0].temperature_c
    later = backend.poll(first.time_s + 750.0)
    power = later.currents_a[0] ** 2 * axis.coil.resistance_at(start_c)
    expected = predict_temperature_c(axis.thermal, start_c, power, 750.0)
    assert later.temperatures_c[0] == pytest.approx(expected, abs=0.5)
    assert later.temperatures_c[0] > start_c + 3.0  # 15 W for one time constant: +4.8 K


def test_close_leaves_zero_current_and_the_output_off(rig):
    controller, backend, sim = rig
    assert ramp(controller, [0.003]).phase == SUCCEEDED
    assert controller.ramp_to_zero(timeout_s=5.0)
    backend.close()
    state = sim.supplies[0].snapshot()
    assert abs(state["current_a"]) < 1e-3 and not state["output_on"]


@pytest.mark.parametrize(
    ("kind", "words"),
    [
        ("hang", "no reply to"),
        ("drop", "link lost"),
        ("garbage", "garbled reply"),
        ("error-queue", "error 301"),
    ],
)
def test_each_fault_ends_the_goal_with_its_reason_and_reset_reconnects(rig, kind, words):
    controller, backend, sim = rig
    goal = controller.reserve([0.005], 5.0, 0.0)  # a long dwell: the fault comes during it
    run = controller.start(goal)
    deadline = time.monotonic() + 10.0
    while not run.settled and time.monotonic() < deadline:
        controller.step()
        time.sleep(0.005)
    assert run.settled
    sim.inject(kind)
    t0 = time.monotonic()
    drive(controller, run, timeout_s=10.0)
    elapsed = time.monotonic() - t0
    assert run.phase == ABORTED
    assert words in run.message, run.message
    assert elapsed < 2.0, f"{kind}: fault after {elapsed:.2f} s"
    assert words in controller.fault_reason
    assert words in backend.axis_fault_reasons[0] or kind == "error-queue"
    ok, message = controller.reset_fault()
    assert not ok, "reset must fail while the supply still misbehaves"
    sim.clear()
    deadline = time.monotonic() + 5.0
    while not ok and time.monotonic() < deadline:  # the fault's own ramp to zero must finish first
        controller.step()
        ok, message = controller.reset_fault()
        time.sleep(0.02)
    assert ok, message
    assert backend.axis_fault_reasons == ("",)
    run = ramp(controller, [0.002])
    assert run.phase == SUCCEEDED, run.message


def test_a_hung_supply_fails_fast_after_the_first_timeout(rig):
    controller, backend, sim = rig
    sim.inject("hang")
    with pytest.raises(BackendDisconnected, match="no reply"):
        backend.poll(time.monotonic())
    t0 = time.monotonic()
    with pytest.raises(BackendDisconnected, match="reset the fault"):
        backend.poll(time.monotonic())
    assert time.monotonic() - t0 < 0.1  # no second timeout per tick


def test_wrong_model_is_refused_at_configure(sim):
    with pytest.raises(BackendError, match="not a keysight_n6700"):
        create_backend("scpi", scpi_config(sim, model="keysight_n6700"))


def test_no_supply_listening_is_a_clear_error(sim):
    port = sim.ports[0]
    sim.stop()
    with pytest.raises(BackendDisconnected, match="axis y .*(cannot open the link|Connection refused)"):
        create_backend("scpi", scpi_config(sim, resources=[f"TCPIP0::127.0.0.1::{port}::SOCKET"]))


@pytest.mark.parametrize("resources", [[], ["a", "b"], "TCPIP0::x::1::SOCKET", [""]])
def test_resources_must_be_one_per_axis(sim, resources):
    with pytest.raises(BackendError, match="one per axis"):
        create_backend("scpi", scpi_config(sim, resources=resources))


def test_supply_that_refuses_the_compliance_is_refused_at_configure():
    models = [replace(m, max_voltage_v=10.0) for m in models_from_coil_file()]  # a 10 V supply, 30 V asked
    simulator = SupplySimulator(models).start()
    try:
        with pytest.raises(BackendError, match="refused its initialisation.*-222"):
            create_backend("scpi", scpi_config(simulator))
    finally:
        simulator.stop()


# -- a unipolar supply behind a polarity relay --------------------------------------------------------


@pytest.fixture
def unipolar():
    simulator = SupplySimulator(models_from_coil_file(model="keysight_n6700")).start()
    yield simulator
    simulator.stop()


@pytest.fixture
def slow_unipolar():
    """A unipolar supply whose current loop lags (0.1 s): at a zero crossing of the command the coil
    still carries current, so only waiting for the measured current keeps the relay safe."""
    models = [replace(m, loop_time_constant_s=0.1) for m in models_from_coil_file(model="keysight_n6700")]
    simulator = SupplySimulator(models).start()
    yield simulator
    simulator.stop()


def reverse_through_the_relay(simulator, model, models=None):
    backend = create_backend("scpi", scpi_config(simulator, model=model, models=models or {}))
    controller = CoilController(backend.config, backend)
    controller.activate()
    try:
        run = ramp(controller, [0.003, -0.003, 0.002], dwell_s=0.2, timeout_s=20.0)
        return run, controller.snapshot(), simulator.supplies[0]
    finally:
        backend.close()


@pytest.mark.parametrize("fixture", ["unipolar", "slow_unipolar"])
def test_unipolar_supply_ramps_to_zero_before_the_relay_flips(request, fixture):
    run, snap, supply = reverse_through_the_relay(request.getfixturevalue(fixture), "keysight_n6700")
    assert run.phase == SUCCEEDED, run.message
    assert len(supply.relay_flips) == 2  # + -> - -> +
    assert supply.relay_hot_switches == 0
    assert max(current for _, current in supply.relay_flips) < 0.05
    assert snap.field_tesla == pytest.approx(0.002, rel=0.01)


def test_relay_flipped_under_load_is_what_the_table_entry_prevents(slow_unipolar):
    # the same reversal with a switching threshold far above the coil's current flips the relay hot
    careless = {"careless": {"base": "keysight_n6700", "relay_switch_below_a": 10.0}}
    _, _, supply = reverse_through_the_relay(slow_unipolar, "careless", careless)
    assert supply.relay_hot_switches >= 1


def test_unipolar_supply_without_relay_refuses_negative_current(unipolar):
    config = scpi_config(
        unipolar, model="one_sign", models={"one_sign": {"base": "keysight_n6700", "polarity_command": ""}}
    )
    backend = create_backend("scpi", config)
    with pytest.raises(BackendError, match="unipolar.*polarity relay"):
        backend.set_currents(np.array([-0.5]))
    backend.close()


def test_three_axes_one_supply_each():
    three = CONFIG_DIR / "coil_3axis.yaml"
    simulator = SupplySimulator(models_from_coil_file(three)).start()
    config = load_coil_config(three)
    config = replace(
        config, backends={**config.backends, "scpi": {**config.backends["scpi"], "resources": simulator.resources}}
    )
    backend = create_backend("scpi", config)
    controller = CoilController(config, backend)
    controller.activate()
    try:
        target = np.array([0.004, -0.006, 0.003])
        goal = controller.reserve([], 0.2, 0.0, target.tolist())
        run = drive(controller, controller.start(goal), timeout_s=15.0)
        assert run.phase == SUCCEEDED, run.message
        field = np.asarray(backend.poll(time.monotonic()).field_vector_tesla)
        assert np.linalg.norm(field - target) <= 0.01 * np.linalg.norm(target)
        expected = np.linalg.pinv(config.calibration_matrix()) @ target  # each supply its own share
        assert [s.snapshot()["current_a"] for s in simulator.supplies] == pytest.approx(expected, rel=0.01, abs=0.02)
    finally:
        backend.close()
        simulator.stop()
