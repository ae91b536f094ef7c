"""The backend registry and the simulated supply's physics."""

import math

import pytest

from tentacle_core.coil.backends import (
    BACKENDS,
    BackendDisconnected,
    BackendError,
    CoilBackend,
    UnknownBackendError,
    create_backend,
    register_backend,
)
from tentacle_core.coil.backends.sim import SimCoilBackend
from tentacle_core.coil.helmholtz import load_coil_config

CONFIG = load_coil_config()


def test_registry_by_name_and_by_path():
    assert isinstance(create_backend("sim", CONFIG), SimCoilBackend)
    assert isinstance(create_backend("tentacle_core.coil.backends.sim:SimCoilBackend", CONFIG), SimCoilBackend)
    with pytest.raises(UnknownBackendError, match="known are"):
        create_backend("nosuch", CONFIG)
    with pytest.raises(UnknownBackendError, match="cannot be imported"):
        create_backend("nosuch.module:Thing", CONFIG)


def test_a_registered_factory_is_used():
    class Quiet(SimCoilBackend):
        name = "quiet"

    register_backend("quiet", lambda config, options: Quiet(config, {"current_noise_a": 0.0}))
    try:
        backend = create_backend("quiet", CONFIG)
        assert backend.name == "quiet" and backend.current_noise_a == 0.0
    finally:
        BACKENDS.pop("quiet")


def test_interface_is_abstract():
    with pytest.raises(TypeError):
        CoilBackend(CONFIG)  # type: ignore[abstract]


def test_sim_current_follows_l_over_r():
    sim = SimCoilBackend(CONFIG, {"current_noise_a": 0.0, "seed": 1})
    sim.poll(0.0)
    sim.enable()
    sim.set_currents([2.0])
    axis = CONFIG.axes[0]
    tau = axis.coil.inductance_h / axis.coil.resistance_at(axis.thermal.ambient_c)
    sim.poll(tau)
    # one time constant: 63 % (the coil starts at ambient; R barely changes in 9 ms)
    assert sim.currents_a[0] == pytest.approx(2.0 * (1 - math.exp(-1)), rel=1e-3)
    m = sim.poll(10 * tau)
    assert m.current_a == pytest.approx(2.0, rel=1e-4)
    assert sim.read_field() == pytest.approx(2.0 * axis.field_constant_tesla_per_a, rel=1e-4)
    assert sim.read_voltages()[0] == pytest.approx(2.0 * axis.coil.resistance_at(sim.read_temperatures()[0]), rel=1e-3)


def test_sim_heats_and_reports_noise():
    sim = SimCoilBackend(CONFIG, {"seed": 2})
    sim.poll(0.0)
    sim.enable()
    sim.set_currents([4.0])
    readings = [sim.poll(t * 0.01).current_a for t in range(1, 201)]
    assert sim.read_temperatures()[0] > CONFIG.axes[0].thermal.ambient_c  # 2 s of ~80 W
    tail = readings[100:]
    spread = (sum((r - 4.0) ** 2 for r in tail) / len(tail)) ** 0.5
    assert 0.0005 < spread < 0.002  # the configured 1 mA noise


def test_sim_output_off_lets_the_current_decay():
    sim = SimCoilBackend(CONFIG, {"current_noise_a": 0.0})
    sim.poll(0.0)
    sim.enable()
    sim.set_currents([1.0])
    sim.poll(0.1)
    sim.disable()
    sim.poll(0.2)
    assert abs(sim.currents_a[0]) < 1e-3 and sim.read_voltages()[0] == pytest.approx(0.0, abs=0.05)


def test_fault_injection():
    sim = SimCoilBackend(CONFIG, {})
    sim.inject_fault("backend_error")
    with pytest.raises(BackendError, match="injected"):
        sim.poll(0.0)
    sim.poll(0.0)  # transient: the next call works
    sim.inject_fault("disconnect")
    for call in (lambda: sim.poll(0.1), sim.enable, lambda: sim.set_currents([1.0])):
        with pytest.raises(BackendDisconnected):
            call()
    sim.clear_fault()
    sim.enable()
    sim.inject_fault("supply_limit", compliance_voltage_v=2.0)
    sim.set_currents([3.0])
    m = sim.poll(0.5)
    assert m.voltage_limited[0]
    assert m.current_a == pytest.approx(2.0 / CONFIG.axes[0].coil.resistance_at(m.temperature_c), rel=0.02)
    with pytest.raises(ValueError, match="unknown fault kind"):
        sim.inject_fault("gremlins")
    with pytest.raises(BackendError, match="not finite"):
        sim.set_currents([float("nan")])
    with pytest.raises(BackendError, match="needs 1 currents"):
        sim.set_currents([1.0, 2.0])


def test_the_mean_square_current_over_a_step_is_exact():
    from tentacle_core.coil.backends.sim import mean_square_current

    tau, h = 0.01, 0.03
    t = [h * (i + 0.5) / 20000 for i in range(20000)]
    numeric = sum((1.0 + (3.0 - 1.0) * math.exp(-s / tau)) ** 2 for s in t) / len(t)
    assert mean_square_current(3.0, 1.0, tau, h) == pytest.approx(numeric, rel=1e-6)
    assert mean_square_current(2.0, 2.0, tau, 5.0) == pytest.approx(4.0)


def test_the_three_axis_sim_has_cross_axis_coupling_the_driver_does_not_know():
    import numpy as np

    from tentacle_core.coil.helmholtz import CONFIG_DIR

    config = load_coil_config(CONFIG_DIR / "coil_3axis.yaml")
    sim = SimCoilBackend(config, config.backends["sim"])
    a = config.calibration_matrix()
    c = sim.coupling_matrix
    assert c[1, 0] / a[0, 0] == pytest.approx(0.004, rel=0.01)  # the x pair, tilted 0.23 deg towards y
    assert c[0, 2] / a[2, 2] == pytest.approx(0.003, rel=0.01)
    assert np.all(np.abs(np.diag(c) / np.diag(a) - 1.0) < 2e-3)  # each pair a little weaker off its centre
    assert abs(c[1, 1] / a[1, 1] - 1.0) > 1e-4
    with pytest.raises(BackendError, match="direction_errors.x"):
        SimCoilBackend(config, {"direction_errors": {"x": [1.0, 2.0]}})
