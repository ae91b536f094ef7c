"""Safety, in one place: what a goal may ask of the coil, and when the coil is in fault.

* :func:`validate_goal` decides, before a goal is accepted, whether it stays inside the field,
  current, rate, dwell and thermal limits (``limits:`` in ``config/coil.yaml``); it raises
  :class:`GoalRejected` with the reason and what to change.
* :func:`admission_error` says whether the driver can take a goal at all now (active, no fault, idle).
* :class:`SafetyMonitor` watches every measurement and returns a fault reason (over-temperature,
  over-current, supply limit, a backend fault word, a non-finite reading); the controller latches it,
  ramps to zero and refuses goals until :meth:`SafetyMonitor.reset_error` allows a reset.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from tentacle_core.coil.backends.base import Measurement
from tentacle_core.coil.helmholtz import CoilConfig, CoilConfigError, field_constant_tesla_per_a
from tentacle_core.coil.thermal import dissipation_w, predict_temperature_c
from tentacle_core.config import read_number

#: fault words (the start of every fault reason)
FAULT_OVER_TEMPERATURE = "over_temperature"
FAULT_OVER_CURRENT = "over_current"
FAULT_SUPPLY_LIMIT = "supply_limit"
FAULT_BACKEND = "backend_error"


class GoalRejected(ValueError):
    """A ramp goal breaks a limit or cannot be taken now; the message says which and what to do."""


@dataclass(frozen=True)
class CoilLimits:
    """The limits of ``config/coil.yaml`` (SI), checked against the coil and supply they protect."""

    max_field_tesla: float
    max_current_a: float
    max_rate_tesla_per_s: float
    max_temperature_c: float
    reset_temperature_c: float
    max_dwell_s: float
    max_setpoints: int
    current_tracking_error_a: float
    supply_limit_time_s: float
    overcurrent_margin_a: float

    @classmethod
    def from_config(cls, config: CoilConfig) -> CoilLimits:
        """Read and check ``config.limits``.

        Raises:
            CoilConfigError: a key is missing, not positive, or looser than the supply allows.
        """
        data, where = config.limits, f"{config.source}:limits"
        values = {}
        for key in cls.__dataclass_fields__:
            value = read_number(data, key, where, CoilConfigError)
            values[key] = int(value) if key == "max_setpoints" else value
        limits = cls(**values)
        if limits.max_current_a > config.supply.max_current_a:
            raise CoilConfigError(
                f"{where}.max_current_a ({limits.max_current_a} A) exceeds the supply's "
                f"{config.supply.max_current_a} A: lower it"
            )
        if limits.reset_temperature_c >= limits.max_temperature_c:
            raise CoilConfigError(f"{where}.reset_temperature_c must be below max_temperature_c")
        return limits


@dataclass(frozen=True)
class RampGoal:
    """A validated goal: setpoints in T, dwell in s, and the rate it will ramp at (T/s, > 0)."""

    setpoints_tesla: tuple[float, ...]
    dwell_s: float
    rate_tesla_per_s: float


def admission_error(active: bool, fault_reason: str, busy: bool) -> str | None:
    """Why the driver cannot take a goal now (None if it can).

    Policy for a second goal: it is REJECTED while one runs (a second client never takes the coil
    from a running trial); cancel the running goal first.
    """
    if not active:
        return "coil_driver is not active: configure and activate it first"
    if fault_reason:
        return f"fault latched ({fault_reason}); fix the cause and call /coil_driver/reset_fault"
    if busy:
        return "another ramp goal is running (one goal at a time): cancel it first"
    return None


def planned_duration_s(
    start_tesla: float, setpoints: Sequence[float], rate: float, dwell_s: float, settle_s: float
) -> float:
    """Time a goal takes: ramps at ``rate``, then ``settle_s`` and ``dwell_s`` at each setpoint."""
    path = sum(abs(b - a) for a, b in zip([start_tesla, *setpoints[:-1]], setpoints))
    return path / rate + len(setpoints) * (settle_s + dwell_s)


def validate_goal(
    setpoints_tesla: Sequence[float],
    dwell_s: float,
    max_rate_tesla_per_s: float,
    limits: CoilLimits,
    config: CoilConfig,
    *,
    start_field_tesla: float = 0.0,
    temperature_c: float | None = None,
) -> RampGoal:
    """Check a RampField goal against every limit; return it resolved, or raise why not.

    Args:
        setpoints_tesla: signed fields, visited in order.
        dwell_s: hold at each setpoint once settled.
        max_rate_tesla_per_s: slew limit for this goal; 0 means the configured limit.
        limits: the coil's limits.
        config: the coil (field constant, thermal model).
        start_field_tesla: the field the ramp starts from (for the thermal prediction).
        temperature_c: the coil's temperature now (default: ambient).

    Raises:
        GoalRejected: the reason, naming the value and the limit.
    """
    points = [float(x) for x in setpoints_tesla]
    if not points:
        raise GoalRejected("empty setpoint list: give at least one setpoint in setpoints_tesla")
    if len(points) > limits.max_setpoints:
        raise GoalRejected(f"{len(points)} setpoints exceed the limit of {limits.max_setpoints}: split the goal")
    for i, value in enumerate(points):
        if not math.isfinite(value):
            raise GoalRejected(f"setpoints_tesla[{i}] = {value} is not finite")
    for name, value in (("dwell_s", dwell_s), ("max_rate_tesla_per_s", max_rate_tesla_per_s)):
        if not math.isfinite(value):
            raise GoalRejected(f"{name} = {value} is not finite")
    if dwell_s < 0.0 or dwell_s > limits.max_dwell_s:
        raise GoalRejected(f"dwell_s = {dwell_s} s outside [0, {limits.max_dwell_s}] s")
    if max_rate_tesla_per_s < 0.0:
        raise GoalRejected(f"max_rate_tesla_per_s = {max_rate_tesla_per_s} must be >= 0 (0: the configured limit)")
    if max_rate_tesla_per_s > limits.max_rate_tesla_per_s:
        raise GoalRejected(
            f"max_rate_tesla_per_s = {max_rate_tesla_per_s} T/s exceeds the limit of "
            f"{limits.max_rate_tesla_per_s} T/s: ask for a slower ramp or 0 for the limit"
        )
    rate = max_rate_tesla_per_s if max_rate_tesla_per_s > 0.0 else limits.max_rate_tesla_per_s
    k = field_constant_tesla_per_a(config.coil)
    for i, value in enumerate(points):
        if abs(value) > limits.max_field_tesla:
            raise GoalRejected(
                f"setpoints_tesla[{i}] = {value * 1e3:.4g} mT exceeds the field limit of "
                f"±{limits.max_field_tesla * 1e3:.4g} mT"
            )
        if abs(value / k) > limits.max_current_a:
            raise GoalRejected(
                f"setpoints_tesla[{i}] = {value * 1e3:.4g} mT needs {abs(value / k):.3f} A, beyond the "
                f"current limit of {limits.max_current_a} A"
            )
    # thermal: the worst case holds the largest current for the whole goal, at the hot resistance
    start_c = config.thermal.ambient_c if temperature_c is None else float(temperature_c)
    settle_s = 10.0 * config.coil.time_constant_s
    duration = planned_duration_s(start_field_tesla, points, rate, dwell_s, settle_s)
    worst_a = max(abs(p) for p in points) / k
    power = dissipation_w(config.coil, worst_a, limits.max_temperature_c)
    end_c = predict_temperature_c(config.thermal, start_c, power, duration)
    if end_c >= limits.max_temperature_c:
        raise GoalRejected(
            f"the goal would heat the coil to {end_c:.1f} degC over its {duration:.0f} s "
            f"(limit {limits.max_temperature_c} degC): shorten the dwell, lower the field or let it cool"
        )
    return RampGoal(tuple(points), float(dwell_s), float(rate))


class SafetyMonitor:
    """Turns measurements into fault reasons (stateful only for the supply-limit timer)."""

    def __init__(self, limits: CoilLimits) -> None:
        self.limits = limits
        self._limited_since_s: float | None = None

    def check(self, m: Measurement, commanded_current_a: float) -> str | None:
        """A fault reason for this measurement, or None when all is well."""
        lim = self.limits
        values = (m.current_a, m.field_tesla, m.voltage_v, m.temperature_c)
        if not all(math.isfinite(v) for v in values):
            return f"{FAULT_BACKEND}: non-finite reading {values}"
        if m.faults:
            return f"{FAULT_BACKEND}: the supply reports {', '.join(m.faults)}"
        if m.temperature_c > lim.max_temperature_c:
            return (
                f"{FAULT_OVER_TEMPERATURE}: coil at {m.temperature_c:.1f} degC > "
                f"{lim.max_temperature_c} degC"
            )
        if abs(m.current_a) > lim.max_current_a + lim.overcurrent_margin_a:
            return f"{FAULT_OVER_CURRENT}: |I| = {abs(m.current_a):.3f} A > {lim.max_current_a} A"
        tracking = abs(m.current_a - commanded_current_a) > lim.current_tracking_error_a
        if m.voltage_limited and tracking:
            if self._limited_since_s is None:
                self._limited_since_s = m.time_s
            if m.time_s - self._limited_since_s >= lim.supply_limit_time_s:
                return (
                    f"{FAULT_SUPPLY_LIMIT}: the supply is at its voltage limit ({m.voltage_v:.1f} V) "
                    f"and cannot drive {commanded_current_a:.3f} A (at {m.current_a:.3f} A)"
                )
        else:
            self._limited_since_s = None
        return None

    def reset_error(self, m: Measurement) -> str | None:
        """Why a latched fault may not be reset now (None if it may)."""
        self._limited_since_s = None
        if m.faults:
            return f"the supply still reports {', '.join(m.faults)}"
        if m.temperature_c >= self.limits.reset_temperature_c:
            return (
                f"coil still at {m.temperature_c:.1f} degC: let it cool below "
                f"{self.limits.reset_temperature_c} degC"
            )
        return None
