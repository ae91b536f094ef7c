"""Lumped thermal model of the coil: ``C dT/dt = P - (T - T_ambient) / R_th`` with ``P = I^2 R(T)``.

One heat capacity (copper and former) is coupled to ambient through one thermal resistance; the time
constant is ``R_th C``. For a constant power the solution is exact, which :meth:`ThermalModel.step`
and :func:`predict_temperature_c` use (no step-size limit).

At a constant current the power itself rises with temperature, ``R(T) = R0 (1 + a (T - T_ref))``,
and the equation stays linear in T: ``C dT/dt = q - g T`` with ``g = 1/R_th - I^2 R0 a`` and
``q = T_amb/R_th + I^2 R0 (1 - a T_ref)``. :func:`predict_winding_temperature_c` solves it exactly;
its steady state ``q/g`` (:func:`steady_winding_temperature_c`) lies above the constant-power one,
and for ``g <= 0`` there is none (thermal runaway).
"""

from __future__ import annotations

import math

from tentacle_core.coil.helmholtz import CoilParameters, ThermalParameters


def steady_temperature_c(thermal: ThermalParameters, power_w: float) -> float:
    """Temperature the coil settles at under a constant dissipation ``power_w``."""
    return thermal.ambient_c + power_w * thermal.thermal_resistance_k_per_w


def predict_temperature_c(thermal: ThermalParameters, start_c: float, power_w: float, duration_s: float) -> float:
    """Exact temperature after ``duration_s`` at constant ``power_w``, starting from ``start_c``."""
    target = steady_temperature_c(thermal, power_w)
    decay = math.exp(-max(duration_s, 0.0) / thermal.time_constant_s)
    return target + (start_c - target) * decay


def dissipation_w(coil: CoilParameters, current_a: float, temperature_c: float) -> float:
    """Ohmic loss ``I^2 R(T)`` of the winding."""
    return current_a * current_a * coil.resistance_at(temperature_c)


def _rates(coil: CoilParameters, thermal: ThermalParameters, current_a: float) -> tuple[float, float]:
    """(q, g) of ``C dT/dt = q - g T`` at a constant ``current_a``."""
    r0, alpha = coil.resistance_ohm, coil.resistance_tempco_per_k
    i2r0 = current_a * current_a * r0
    g = 1.0 / thermal.thermal_resistance_k_per_w - i2r0 * alpha
    q = thermal.ambient_c / thermal.thermal_resistance_k_per_w + i2r0 * (1.0 - alpha * coil.reference_temperature_c)
    return q, g


def steady_winding_temperature_c(coil: CoilParameters, thermal: ThermalParameters, current_a: float) -> float:
    """Where the winding settles at a constant ``current_a`` (R rising with T); inf for runaway."""
    q, g = _rates(coil, thermal, current_a)
    return q / g if g > 0.0 else math.inf


def predict_winding_temperature_c(
    coil: CoilParameters, thermal: ThermalParameters, start_c: float, current_a: float, duration_s: float
) -> float:
    """Exact temperature after ``duration_s`` at a constant ``current_a``, with ``R(T)`` (see the module doc).

    ``T(t) = T0 + (q - g T0) t_eff / C`` with ``t_eff = C/g (1 - exp(-g t / C))``, which tends to
    ``t`` as ``g -> 0`` and grows exponentially for ``g < 0`` (runaway).
    """
    q, g = _rates(coil, thermal, current_a)
    c = thermal.heat_capacity_j_per_k
    t = max(float(duration_s), 0.0)
    x = g * t / c
    if abs(x) < 1e-9:
        t_eff = t * (1.0 - 0.5 * x)
    elif x < -700.0:  # runaway far past any limit: exp would overflow
        return math.inf
    else:
        t_eff = -math.expm1(-x) * c / g
    return start_c + (q - g * start_c) * t_eff / c


class ThermalModel:
    """The coil's temperature, advanced in time by the power it dissipates."""

    def __init__(self, thermal: ThermalParameters, temperature_c: float | None = None) -> None:
        self.params = thermal
        self.temperature_c = thermal.ambient_c if temperature_c is None else float(temperature_c)

    def step(self, power_w: float, dt_s: float) -> float:
        """Advance by ``dt_s`` at constant ``power_w``; returns the new temperature (degC)."""
        self.temperature_c = predict_temperature_c(self.params, self.temperature_c, power_w, dt_s)
        return self.temperature_c
