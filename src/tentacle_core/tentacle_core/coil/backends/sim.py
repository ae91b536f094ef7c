"""A simulated supply and coil that behave like the real pairs, in real (caller-given) time.

Physics per axis and sub-step h (at most ``max_substep_s``):

* the supply drives ``V = clip(R(T) I_cmd, ±V_max)`` (it regulates the current in steady state; the
  transient is the coil's own L/R response); with the output off, V = 0 and the current freewheels;
* the current follows ``L dI/dt = V - R(T) I`` (exact exponential update over h);
* the temperature follows the axis's lumped thermal model with the exact mean of ``I^2`` over h times
  ``R(T)`` (copper resistance rises with temperature, so a hot coil needs more voltage); the
  electrical part is exact for any h, so long sub-steps suit long simulated dwells;
* the read-back field is ``A @ I_measured`` (the driver's calibration, as a current-derived reading
  would be) with Gaussian noise on every reading;
* :attr:`SimCoilBackend.true_field_vector_tesla` is what the tentacle feels: the Biot–Savart field of
  every pair averaged over the hanging tentacle (``helmholtz.tentacle_coupling_matrix``), so each
  pair's field falls off a little away from the centre and makes cross-axis components off its axis;
  option ``direction_errors`` (axis name -> small [ex, ey, ez] added to its direction, then
  normalised) tilts the pairs as built away from the directions the driver is calibrated for.

Fault injection for tests (:meth:`SimCoilBackend.inject_fault`): ``"over_temperature"`` heats the
coil above the limit, ``"supply_limit"`` drops the compliance voltage so the commanded current cannot
be reached, ``"backend_error"`` makes the next call raise :class:`BackendError`, ``"disconnect"``
makes every call raise :class:`BackendDisconnected` until :meth:`clear_fault`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from tentacle_core.coil.backends.base import BackendDisconnected, BackendError, CoilBackend, CoilReading
from tentacle_core.coil.helmholtz import CoilAxis, CoilConfig, tentacle_coupling_matrix
from tentacle_core.coil.thermal import ThermalModel

FAULT_KINDS = ("over_temperature", "supply_limit", "backend_error", "disconnect")


def mean_square_current(start_a: float, final_a: float, tau_s: float, h_s: float) -> float:
    """Exact mean of I(t)^2 over h for I = final + (start - final) exp(-t / tau)."""
    if h_s <= 0.0:
        return start_a * start_a
    d = start_a - final_a
    e1 = -math.expm1(-h_s / tau_s)
    e2 = -math.expm1(-2.0 * h_s / tau_s)
    return final_a * final_a + (2.0 * final_a * d * tau_s * e1 + d * d * 0.5 * tau_s * e2) / h_s


class SimCoilBackend(CoilBackend):
    """The simulated supplies and pairs (registry name ``"sim"``), one per axis of the config."""

    name = "sim"

    def __init__(self, config: CoilConfig, options: dict[str, Any] | None = None) -> None:
        super().__init__(config, options)
        opt = self.options
        self.current_noise_a = float(opt.get("current_noise_a", 0.001))
        self.voltage_noise_v = float(opt.get("voltage_noise_v", 0.01))
        self.temperature_noise_c = float(opt.get("temperature_noise_c", 0.05))
        self.max_substep_s = float(opt.get("max_substep_s", 0.001))
        if self.max_substep_s <= 0.0:
            raise BackendError("sim backend: max_substep_s must be > 0 (see backends.sim in coil.yaml)")
        self._rng = np.random.default_rng(opt.get("seed", None))
        self._lock = threading.Lock()
        n = len(config.axes)
        self.thermals = [ThermalModel(axis.thermal) for axis in config.axes]
        self.currents_a = np.zeros(n)  # true coil currents
        self.voltages_v = np.zeros(n)  # true applied voltages
        self.commanded_currents_a = np.zeros(n)
        self.enabled = False
        self.compliance_voltages_v = np.array([axis.supply.max_voltage_v for axis in config.axes])
        built = replace(config, axes=tuple(self._as_built(axis) for axis in config.axes))
        self.coupling_matrix = tentacle_coupling_matrix(built)  # T/A, the tentacle's field per ampere
        self._voltage_limited = (False,) * n
        self._time_s: float | None = None
        self._pending_error = False
        self._disconnected = False

    def _as_built(self, axis: CoilAxis) -> CoilAxis:
        errors = self.options.get("direction_errors") or {}
        if axis.name not in errors:
            return axis
        try:
            d = np.asarray(axis.direction, dtype=float) + np.asarray(errors[axis.name], dtype=float).reshape(3)
        except (TypeError, ValueError) as exc:
            raise BackendError(f"sim backend: direction_errors.{axis.name} must be three numbers") from exc
        d /= np.linalg.norm(d)
        return replace(axis, direction=(float(d[0]), float(d[1]), float(d[2])))

    # -- fault injection ------------------------------------------------------------------------
    def inject_fault(self, kind: str, **kwargs: float) -> None:
        """Make the simulated hardware misbehave (on every axis).

        Args:
            kind: one of ``FAULT_KINDS``.
            kwargs: ``temperature_c`` for ``"over_temperature"`` (default: the limit + 5 K);
                ``compliance_voltage_v`` for ``"supply_limit"`` (default: 10 % of each supply's).

        Raises:
            ValueError: unknown kind.
        """
        with self._lock:
            if kind == "over_temperature":
                limit = float(self.config.limits.get("max_temperature_c", 80.0))
                for model in self.thermals:
                    model.temperature_c = float(kwargs.get("temperature_c", limit + 5.0))
            elif kind == "supply_limit":
                for i, axis in enumerate(self.config.axes):
                    default = 0.1 * axis.supply.max_voltage_v
                    self.compliance_voltages_v[i] = float(kwargs.get("compliance_voltage_v", default))
            elif kind == "backend_error":
                self._pending_error = True
            elif kind == "disconnect":
                self._disconnected = True
            else:
                raise ValueError(f"unknown fault kind {kind!r}: expected one of {FAULT_KINDS}")

    def clear_fault(self, kind: str | None = None) -> None:
        """Undo an injected fault (all of them when ``kind`` is None); the coil cools at once."""
        with self._lock:
            if kind in (None, "over_temperature"):
                for model, axis in zip(self.thermals, self.config.axes):
                    model.temperature_c = axis.thermal.ambient_c
            if kind in (None, "supply_limit"):
                self.compliance_voltages_v = np.array([axis.supply.max_voltage_v for axis in self.config.axes])
            if kind in (None, "backend_error"):
                self._pending_error = False
            if kind in (None, "disconnect"):
                self._disconnected = False

    def _check_link(self, what: str) -> None:
        if self._disconnected:
            raise BackendDisconnected(f"sim backend: {what} failed, supply disconnected")
        if self._pending_error:
            self._pending_error = False
            raise BackendError(f"sim backend: {what} failed (injected error)")

    # -- commands -------------------------------------------------------------------------------
    def enable(self) -> None:
        with self._lock:
            self._check_link("enable")
            self.enabled = True

    def disable(self) -> None:
        with self._lock:
            self._check_link("disable")
            self.enabled = False

    def set_currents(self, currents_a: Sequence[float] | np.ndarray) -> None:
        with self._lock:
            self._check_link("set_currents")
            values = np.asarray(currents_a, dtype=float).reshape(-1)
            if values.shape != (self.n_axes,):
                raise BackendError(f"sim backend: set_currents needs {self.n_axes} currents, got {values.size}")
            if not np.all(np.isfinite(values)):
                raise BackendError(f"sim backend: set_currents({values.tolist()}) is not finite")
            limits = np.array([axis.supply.max_current_a for axis in self.config.axes])
            self.commanded_currents_a = np.clip(values, -limits, limits)

    # -- physics ----------------------------------------------------------------------------------
    def _advance(self, dt_s: float) -> None:
        # exact per sub-step for constant V; long gaps take longer sub-steps (at most 10^4 of them)
        n = min(max(1, math.ceil(dt_s / self.max_substep_s)), 10_000)
        h = dt_s / n
        limited = [False] * self.n_axes
        for i, axis in enumerate(self.config.axes):
            coil, thermal, compliance = axis.coil, self.thermals[i], float(self.compliance_voltages_v[i])
            commanded, current, applied_v = float(self.commanded_currents_a[i]), float(self.currents_a[i]), 0.0
            for _ in range(n):
                resistance = coil.resistance_at(thermal.temperature_c)
                demand_v = resistance * commanded if self.enabled else 0.0
                applied_v = min(max(demand_v, -compliance), compliance)
                limited[i] = limited[i] or abs(demand_v) > compliance
                final_a = applied_v / resistance
                tau = coil.inductance_h / resistance
                mean_sq = mean_square_current(current, final_a, tau, h)
                current = final_a + (current - final_a) * math.exp(-h / tau)
                thermal.step(mean_sq * resistance, h)
            self.currents_a[i], self.voltages_v[i] = current, applied_v
        self._voltage_limited = tuple(limited)

    def poll(self, now_s: float) -> CoilReading:
        with self._lock:
            self._check_link("poll")
            if self._time_s is not None and now_s > self._time_s:
                self._advance(now_s - self._time_s)
            self._time_s = now_s if self._time_s is None else max(self._time_s, now_s)
            noise = self._rng.standard_normal((3, self.n_axes))
            currents = self.currents_a + self.current_noise_a * noise[0]
            field = self.calibration_matrix @ currents
            self._last = CoilReading(
                time_s=now_s,
                currents_a=tuple(float(c) for c in currents),
                field_vector_tesla=(float(field[0]), float(field[1]), float(field[2])),
                voltages_v=tuple(float(v) for v in self.voltages_v + self.voltage_noise_v * noise[1]),
                temperatures_c=tuple(
                    m.temperature_c + self.temperature_noise_c * float(e) for m, e in zip(self.thermals, noise[2])
                ),
                enabled=self.enabled,
                voltage_limited=self._voltage_limited,
                faults=(),
            )
            return self._last

    @property
    def true_field_vector_tesla(self) -> np.ndarray:
        """The noise-free field the tentacle feels (for tests and benchmarks; hardware has no such thing)."""
        return np.asarray(self.coupling_matrix @ self.currents_a)

    @property
    def true_field_tesla(self) -> float:
        """The noise-free field along -y the tentacle feels (signed field_tesla)."""
        return -float(self.true_field_vector_tesla[1])

    @property
    def true_temperatures_c(self) -> tuple[float, ...]:
        """Each axis's noise-free temperature."""
        return tuple(m.temperature_c for m in self.thermals)
