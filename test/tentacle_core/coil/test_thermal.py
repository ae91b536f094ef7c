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
