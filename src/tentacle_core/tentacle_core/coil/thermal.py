"""Lumped thermal model of the coil: ``C dT/dt = P - (T - T_ambient) / R_th`` with ``P = I^2 R(T)``.

One heat capacity (copper and former) is coupled to ambient through one thermal resistance; the time
constant is ``R_th C``. For a constant power the solution is exact, which :meth:`ThermalModel.step`
and :func:`predict_temperature_c` use (no step-size limit).
"""

from __future__ import annotations

import math

from tentacle_core.coil.helmholtz import CoilParameters, ThermalParameters


def steady_temperature_c(thermal: ThermalParameters, power_w: float) -> float:
    """Temperature the coil settles at under a constant dissipation ``power_w``."""
    return thermal.ambient_c + power_w * thermal.thermal_resistance_k_per_w


def predict_temperature_c(
    thermal: ThermalParameters, start_c: float, power_w: float, duration_s: float
) -> float:
    """Exact temperature after ``duration_s`` at constant ``power_w``, starting from ``start_c``."""
    target = steady_temperature_c(thermal, power_w)
    decay = math.exp(-max(duration_s, 0.0) / thermal.time_constant_s)
    return target + (start_c - target) * decay


def dissipation_w(coil: CoilParameters, current_a: float, temperature_c: float) -> float:
    """Ohmic loss ``I^2 R(T)`` of the winding."""
    return current_a * current_a * coil.resistance_at(temperature_c)


class ThermalModel:
    """The coil's temperature, advanced in time by the power it dissipates."""

    def __init__(self, thermal: ThermalParameters, temperature_c: float | None = None) -> None:
        self.params = thermal
        self.temperature_c = thermal.ambient_c if temperature_c is None else float(temperature_c)

    def step(self, power_w: float, dt_s: float) -> float:
        """Advance by ``dt_s`` at constant ``power_w``; returns the new temperature (degC)."""
        self.temperature_c = predict_temperature_c(self.params, self.temperature_c, power_w, dt_s)
        return self.temperature_c
