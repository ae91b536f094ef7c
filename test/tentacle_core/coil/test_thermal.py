"""The lumped thermal model of the coil."""

import pytest

from tentacle_core.coil.helmholtz import load_coil_config
from tentacle_core.coil.thermal import ThermalModel, dissipation_w, predict_temperature_c, steady_temperature_c


@pytest.fixture(scope="module")
def thermal():
    return load_coil_config().axes[0].thermal


def test_steps_match_the_exact_solution(thermal):
    model = ThermalModel(thermal)
    for _ in range(1000):
        model.step(100.0, 1.0)
    assert model.temperature_c == pytest.approx(predict_temperature_c(thermal, thermal.ambient_c, 100.0, 1000.0))


def test_one_time_constant_reaches_63_percent(thermal):
    tau = thermal.time_constant_s
    rise = predict_temperature_c(thermal, thermal.ambient_c, 50.0, tau) - thermal.ambient_c
    assert rise == pytest.approx((1 - 0.36788) * 50.0 * thermal.thermal_resistance_k_per_w, rel=1e-4)
    assert steady_temperature_c(thermal, 50.0) == pytest.approx(thermal.ambient_c + 25.0)


def test_cools_without_power(thermal):
    assert predict_temperature_c(thermal, 90.0, 0.0, 10 * thermal.time_constant_s) == pytest.approx(
        thermal.ambient_c, abs=0.01
    )


def test_hot_copper_dissipates_more():
    coil = load_coil_config().axes[0].coil
    assert dissipation_w(coil, 4.0, 80.0) > dissipation_w(coil, 4.0, 20.0) == pytest.approx(16 * 4.8)


def test_the_winding_temperature_with_its_coefficient_matches_a_fine_integration():
    from tentacle_core.coil.thermal import predict_winding_temperature_c, steady_winding_temperature_c

    config = load_coil_config()
    coil, thermal = config.axes[0].coil, config.axes[0].thermal
    current = 0.0105 / config.axes[0].field_constant_tesla_per_a
    t, h = 30.0, 0.05
    for _ in range(int(600 / h)):  # explicit Euler of C dT/dt = I^2 R(T) - (T - T_amb) / R_th
        t += (
            h
            * (current**2 * coil.resistance_at(t) - (t - thermal.ambient_c) / thermal.thermal_resistance_k_per_w)
            / (thermal.heat_capacity_j_per_k)
        )
    assert predict_winding_temperature_c(coil, thermal, 30.0, current, 600.0) == pytest.approx(t, abs=0.01)
    # steady state above the constant-power one, and none at all past runaway (I^2 R0 a R_th >= 1)
    hot = steady_winding_temperature_c(coil, thermal, current)
    assert hot > steady_temperature_c(thermal, current**2 * coil.resistance_ohm)
    assert steady_winding_temperature_c(coil, thermal, 20.0) == float("inf")
    assert predict_winding_temperature_c(coil, thermal, 30.0, 20.0, 1e6) == float("inf")
