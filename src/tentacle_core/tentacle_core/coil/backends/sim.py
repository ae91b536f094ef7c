"""A simulated supply and coil that behave like the real pair, in real (caller-given) time.

Physics per sub-step h (at most ``max_substep_s``):

* the supply drives ``V = clip(R(T) I_cmd, ±V_max)`` (it regulates the current in steady state; the
  transient is the coil's own L/R response); with the output off, V = 0 and the current freewheels;
* the current follows ``L dI/dt = V - R(T) I`` (exact exponential update over h);
* the temperature follows the lumped thermal model with ``P = I^2 R(T)`` (copper resistance rises
  with temperature, so a hot coil needs more voltage);
* read-backs carry Gaussian noise; the field is ``k * I_measured``.

Fault injection for tests (:meth:`SimCoilBackend.inject_fault`): ``"over_temperature"`` heats the
coil above the limit, ``"supply_limit"`` drops the compliance voltage so the commanded current cannot
be reached, ``"backend_error"`` makes the next call raise :class:`BackendError`, ``"disconnect"``
makes every call raise :class:`BackendDisconnected` until :meth:`clear_fault`.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from tentacle_core.coil.backends.base import BackendDisconnected, BackendError, CoilBackend, Measurement
from tentacle_core.coil.helmholtz import CoilConfig
from tentacle_core.coil.thermal import ThermalModel

FAULT_KINDS = ("over_temperature", "supply_limit", "backend_error", "disconnect")


class SimCoilBackend(CoilBackend):
    """The simulated Helmholtz supply (registry name ``"sim"``)."""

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
        self.thermal = ThermalModel(config.thermal)
        self.current_a = 0.0  # true coil current
        self.voltage_v = 0.0  # true applied voltage
        self.commanded_current_a = 0.0
        self.enabled = False
        self.compliance_voltage_v = config.supply.max_voltage_v
        self._voltage_limited = False
        self._time_s: float | None = None
        self._pending_error = False
        self._disconnected = False

    # -- fault injection ------------------------------------------------------------------------
    def inject_fault(self, kind: str, **kwargs: float) -> None:
        """Make the simulated hardware misbehave.

        Args:
            kind: one of ``FAULT_KINDS``.
            kwargs: ``temperature_c`` for ``"over_temperature"`` (default: the limit + 5 K);
                ``compliance_voltage_v`` for ``"supply_limit"`` (default: 10 % of the supply's).

        Raises:
            ValueError: unknown kind.
        """
        with self._lock:
            if kind == "over_temperature":
                limit = float(self.config.limits.get("max_temperature_c", 80.0))
                self.thermal.temperature_c = float(kwargs.get("temperature_c", limit + 5.0))
            elif kind == "supply_limit":
                default = 0.1 * self.config.supply.max_voltage_v
                self.compliance_voltage_v = float(kwargs.get("compliance_voltage_v", default))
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
                self.thermal.temperature_c = self.config.thermal.ambient_c
            if kind in (None, "supply_limit"):
                self.compliance_voltage_v = self.config.supply.max_voltage_v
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

    def set_current(self, current_a: float) -> None:
        with self._lock:
            self._check_link("set_current")
            if not math.isfinite(current_a):
                raise BackendError(f"sim backend: set_current({current_a}) is not finite")
            limit = self.config.supply.max_current_a
            self.commanded_current_a = float(np.clip(current_a, -limit, limit))

    # -- physics ----------------------------------------------------------------------------------
    def _advance(self, dt_s: float) -> None:
        coil = self.config.coil
        # exact per sub-step for constant V; long gaps take longer sub-steps (at most 10^4 of them)
        n = min(max(1, math.ceil(dt_s / self.max_substep_s)), 10_000)
        h = dt_s / n
        limited = False
        for _ in range(n):
            resistance = coil.resistance_at(self.thermal.temperature_c)
            demand_v = resistance * self.commanded_current_a if self.enabled else 0.0
            applied_v = float(np.clip(demand_v, -self.compliance_voltage_v, self.compliance_voltage_v))
            limited = limited or abs(demand_v) > self.compliance_voltage_v
            final_a = applied_v / resistance
            decay = math.exp(-h * resistance / coil.inductance_h)
            start_a = self.current_a
            self.current_a = final_a + (start_a - final_a) * decay
            mean_sq = 0.5 * (start_a**2 + self.current_a**2)
            self.thermal.step(mean_sq * resistance, h)
            self.voltage_v = applied_v
        self._voltage_limited = limited

    def poll(self, now_s: float) -> Measurement:
        with self._lock:
            self._check_link("poll")
            if self._time_s is not None and now_s > self._time_s:
                self._advance(now_s - self._time_s)
            self._time_s = now_s if self._time_s is None else max(self._time_s, now_s)
            noise = self._rng.standard_normal(3)
            current = self.current_a + self.current_noise_a * noise[0]
            self._last = Measurement(
                time_s=now_s,
                current_a=current,
                field_tesla=self.field_constant_tesla_per_a * current,
                voltage_v=self.voltage_v + self.voltage_noise_v * noise[1],
                temperature_c=self.thermal.temperature_c + self.temperature_noise_c * noise[2],
                enabled=self.enabled,
                voltage_limited=self._voltage_limited,
                faults=(),
            )
            return self._last

    @property
    def true_field_tesla(self) -> float:
        """The noise-free field (for tests and benchmarks; hardware has no such thing)."""
        return self.field_constant_tesla_per_a * self.current_a
