"""Safety, in one place: what a goal may ask of the coil, and when the coil is in fault.

* :class:`CoilLimits` reads every limit of ``config/coil.yaml``: each axis's ``limits:`` (field and
  current) and the coil-wide ``limits:`` (field magnitude, total power, temperature, rates and times),
  and checks them against the supplies they protect.
* :func:`validate_goal` decides, before a goal is accepted, whether it stays inside all of them; it
  raises :class:`GoalRejected` with the reason and what to change. The thermal check predicts every
  axis's temperature over the WHOLE goal (:func:`thermal_plan`): the ramp from the present field,
  each settle and dwell, the ramps between, and the hold after success (``max_hold_s``, after which
  the controller ramps to zero), with the exact temperature coefficient of copper. A goal whose peak
  would pass ``max_temperature_c - thermal_margin_k`` is rejected. (A field held after a cancel or an
  unreachable setpoint is not part of a goal: the controller ends such a hold at ``max_hold_s`` or
  when the coil reaches ``max_temperature_c - thermal_margin_k``, whichever comes first.)
* :func:`admission_error` says whether the driver can take a goal at all now (active, no fault, idle).
* :class:`SafetyMonitor` watches every reading and returns a fault reason (over-temperature,
  over-current, over-power, supply limit, a backend fault word, a non-finite reading); the controller
  latches it, ramps to zero and refuses goals until :meth:`SafetyMonitor.reset_error` allows a reset.

Setpoints are field vectors (Bx, By, Bz) in ``tentacle_base``; a scalar setpoint b is (0, -b, 0)
(docs/contract.md). Axis currents are ``I = pinv(A) B`` with the calibration matrix ``A``; a vector the axes
cannot make (a component outside their span) is rejected.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tentacle_core.coil.backends.base import CoilReading
from tentacle_core.coil.helmholtz import CoilAxis, CoilConfig, CoilConfigError
from tentacle_core.coil.thermal import predict_winding_temperature_c
from tentacle_core.config import read_number

#: fault words (the start of every fault reason)
FAULT_OVER_TEMPERATURE = "over_temperature"
FAULT_OVER_CURRENT = "over_current"
FAULT_OVER_POWER = "over_power"
FAULT_SUPPLY_LIMIT = "supply_limit"
FAULT_BACKEND = "backend_error"

#: settling allowance per setpoint in the time and thermal plan, in the slowest axis's L/R constants
SETTLE_TIME_CONSTANTS = 10.0
#: a ramp is split into pieces this long (at most) for the thermal plan; each piece is charged its
#: largest current, so the prediction is an upper bound
PLAN_PIECE_S = 30.0
#: a vector setpoint may miss the span of the axes by this much (T) before it is refused
SPAN_TOLERANCE_TESLA = 1e-9


class GoalRejected(ValueError):
    """A ramp goal breaks a limit or cannot be taken now; the message says which and what to do."""


@dataclass(frozen=True)
class AxisLimits:
    """One axis's own limits (``axes[i].limits`` in ``config/coil.yaml``)."""

    name: str
    max_field_tesla: float
    max_current_a: float


@dataclass(frozen=True)
class CoilLimits:
    """The limits of ``config/coil.yaml`` (SI), checked against the coil and supplies they protect."""

    axes: tuple[AxisLimits, ...]
    max_field_tesla: float  # |B| of any setpoint
    max_total_power_w: float
    overpower_margin_w: float
    max_rate_tesla_per_s: float
    min_rate_tesla_per_s: float
    max_temperature_c: float
    thermal_margin_k: float
    reset_temperature_c: float
    max_dwell_s: float
    max_hold_s: float
    max_goal_duration_s: float
    max_setpoints: int
    current_tracking_error_a: float
    supply_limit_time_s: float
    overcurrent_margin_a: float

    @property
    def max_current_a(self) -> float:
        """The largest per-axis current limit (the one-axis coil's limit)."""
        return max(a.max_current_a for a in self.axes)

    @property
    def accept_below_c(self) -> float:
        """A goal's predicted peak temperature must stay below this."""
        return self.max_temperature_c - self.thermal_margin_k

    @classmethod
    def from_config(cls, config: CoilConfig) -> CoilLimits:
        """Read and check every limit of ``config``.

        Raises:
            CoilConfigError: a key is missing, not positive, or looser than the supply allows.
        """
        where = f"{config.source}:limits"
        axes = tuple(_axis_limits(axis, i, config.source) for i, axis in enumerate(config.axes))
        values: dict[str, float | int] = {}
        for key in cls.__dataclass_fields__:
            if key == "axes":
                continue
            value = read_number(config.limits, key, where, CoilConfigError)
            values[key] = int(value) if key == "max_setpoints" else value
        limits = cls(axes=axes, **values)  # type: ignore[arg-type]
        if limits.reset_temperature_c >= limits.max_temperature_c:
            raise CoilConfigError(f"{where}.reset_temperature_c must be below max_temperature_c")
        if limits.min_rate_tesla_per_s > limits.max_rate_tesla_per_s:
            raise CoilConfigError(f"{where}.min_rate_tesla_per_s must not exceed max_rate_tesla_per_s")
        for axis, lim in zip(config.axes, axes):
            hot_v = axis.coil.resistance_at(limits.max_temperature_c) * lim.max_current_a
            if hot_v > axis.supply.max_voltage_v:
                raise CoilConfigError(
                    f"{config.source}:axes[{axis.name}]: {lim.max_current_a} A through the hot winding "
                    f"({limits.max_temperature_c} degC) needs {hot_v:.1f} V, beyond the supply's "
                    f"{axis.supply.max_voltage_v} V: lower max_current_a"
                )
        return limits


def _axis_limits(axis: CoilAxis, index: int, source: str) -> AxisLimits:
    where = f"{source}:axes[{index}].limits"
    lim = AxisLimits(
        name=axis.name,
        max_field_tesla=read_number(axis.limits, "max_field_tesla", where, CoilConfigError),
        max_current_a=read_number(axis.limits, "max_current_a", where, CoilConfigError),
    )
    if lim.max_current_a > axis.supply.max_current_a:
        raise CoilConfigError(
            f"{where}.max_current_a ({lim.max_current_a} A) exceeds the supply's "
            f"{axis.supply.max_current_a} A: lower it"
        )
    return lim


@dataclass(frozen=True)
class ThermalPlan:
    """The predicted temperatures of a goal (upper bounds), per axis in config order."""

    duration_s: float  # ramps + settling + dwells (the goal itself, without the hold)
    peak_c: tuple[float, ...]  # over the goal and its hold after success
    peak_phase: str  # where the hottest axis peaks, in words


@dataclass(frozen=True)
class RampGoal:
    """A validated goal: setpoint vectors in T, dwell in s, and the rate it will ramp at (T/s, > 0)."""

    setpoint_vectors_tesla: tuple[tuple[float, float, float], ...]
    dwell_s: float
    rate_tesla_per_s: float
    hold_limit_s: float = math.inf
    plan: ThermalPlan | None = None

    @property
    def setpoints_tesla(self) -> tuple[float, ...]:
        """Each setpoint's signed component along -y (docs/contract.md)."""
        return tuple(-v[1] for v in self.setpoint_vectors_tesla)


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


def currents_for(config: CoilConfig, field_vector_tesla: np.ndarray) -> tuple[np.ndarray, float]:
    """Axis currents (A) for a field vector, and how far (T) the vector lies outside the axes' span."""
    matrix = config.calibration_matrix()
    currents = np.linalg.pinv(matrix) @ np.asarray(field_vector_tesla, dtype=float)
    miss = float(np.linalg.norm(matrix @ currents - field_vector_tesla))
    return currents, miss


def settle_time_s(config: CoilConfig) -> float:
    """Settling allowance per setpoint: ``SETTLE_TIME_CONSTANTS`` L/R constants of the slowest axis."""
    return SETTLE_TIME_CONSTANTS * max(a.coil.time_constant_s for a in config.axes)


def planned_duration_s(
    start: np.ndarray, vectors: Sequence[np.ndarray], rate: float, dwell_s: float, settle_s: float
) -> float:
    """Time a goal takes: straight ramps at ``rate``, then ``settle_s`` and ``dwell_s`` at each setpoint."""
    points = [np.asarray(start, dtype=float), *(np.asarray(v, dtype=float) for v in vectors)]
    path = sum(float(np.linalg.norm(b - a)) for a, b in zip(points[:-1], points[1:]))
    return path / rate + len(vectors) * (settle_s + dwell_s)


def _setpoint_vectors(setpoints_tesla: Sequence[float], setpoint_vectors_tesla: Sequence[float]) -> list[np.ndarray]:
    scalars = list(setpoints_tesla)
    flat = list(setpoint_vectors_tesla)
    if scalars and flat:
        raise GoalRejected("give setpoints_tesla OR setpoint_vectors_tesla, not both")
    if flat:
        if len(flat) % 3:
            raise GoalRejected(f"setpoint_vectors_tesla has {len(flat)} numbers: it needs 3 per setpoint (Bx, By, Bz)")
        values = [float(x) for x in flat]
        for i, value in enumerate(values):
            if not math.isfinite(value):
                raise GoalRejected(f"setpoint_vectors_tesla[{i}] = {value} is not finite")
        return [np.array(values[i : i + 3]) for i in range(0, len(values), 3)]
    values = [float(x) for x in scalars]
    for i, value in enumerate(values):
        if not math.isfinite(value):
            raise GoalRejected(f"setpoints_tesla[{i}] = {value} is not finite")
    return [np.array([0.0, -value, 0.0]) for value in values]


def _mt(vector: np.ndarray) -> str:
    return "(" + ", ".join(f"{x * 1e3:.4g}" for x in vector) + ") mT"


def _check_setpoint(i: int, b: np.ndarray, limits: CoilLimits, config: CoilConfig) -> np.ndarray:
    """The axis currents of setpoint ``i``, or GoalRejected naming the limit it breaks."""
    name = f"setpoint {i} {_mt(b)}"
    magnitude = float(np.linalg.norm(b))
    if magnitude > limits.max_field_tesla:
        raise GoalRejected(
            f"{name}: |B| = {magnitude * 1e3:.4g} mT exceeds the field limit of ±{limits.max_field_tesla * 1e3:.4g} mT"
        )
    currents, miss = currents_for(config, b)
    if miss > SPAN_TOLERANCE_TESLA + 1e-6 * magnitude:
        raise GoalRejected(
            f"{name}: the coil's axes ({', '.join(config.axis_names)}) cannot make this field "
            f"({miss * 1e3:.3g} mT of it lies outside their directions)"
        )
    power = 0.0
    for axis, lim, current in zip(config.axes, limits.axes, currents):
        field = abs(current) * axis.field_constant_tesla_per_a
        if field > lim.max_field_tesla * (1 + 1e-12):
            raise GoalRejected(
                f"{name}: axis {axis.name} would make {field * 1e3:.4g} mT, beyond its field limit of "
                f"±{lim.max_field_tesla * 1e3:.4g} mT"
            )
        if abs(current) > lim.max_current_a:
            raise GoalRejected(
                f"{name} needs {abs(current):.3f} A on axis {axis.name}, beyond its current limit of "
                f"{lim.max_current_a} A"
            )
        power += current * current * axis.coil.resistance_at(limits.max_temperature_c)
    if power > limits.max_total_power_w:
        raise GoalRejected(
            f"{name} needs {power:.0f} W in the hot windings, beyond the total power limit of "
            f"{limits.max_total_power_w:.0f} W"
        )
    return currents


class _PlanWalker:
    """Steps every axis's temperature through constant-current pieces (upper bounds, exact in R(T))."""

    def __init__(self, config: CoilConfig, limits: CoilLimits, start_c: np.ndarray) -> None:
        self.config, self.limits = config, limits
        self.temps = np.array(start_c, dtype=float)
        self.peak = self.temps.copy()
        self.peak_phase = ["the start"] * len(config.axes)

    def _advance(self, temps: np.ndarray, currents: np.ndarray, duration_s: float) -> np.ndarray:
        return np.array(
            [
                predict_winding_temperature_c(axis.coil, axis.thermal, float(t), float(i), duration_s)
                for axis, t, i in zip(self.config.axes, temps, currents)
            ]
        )

    def piece(self, currents: np.ndarray, duration_s: float, phase: str) -> None:
        """Hold ``|currents|`` for ``duration_s`` (at constant current the temperature is monotone)."""
        end = self._advance(self.temps, currents, duration_s)
        for k in range(len(end)):
            if end[k] > self.peak[k]:
                self.peak[k], self.peak_phase[k] = end[k], phase
        self.temps = end


def thermal_plan(
    start_vector: np.ndarray,
    vectors: Sequence[np.ndarray],
    rate: float,
    dwell_s: float,
    limits: CoilLimits,
    config: CoilConfig,
    start_c: np.ndarray,
) -> ThermalPlan:
    """Predicted peak temperatures of a goal, its hold of ``max_hold_s`` and the ramp to zero after it.

    Each straight ramp is cut into pieces of at most ``PLAN_PIECE_S`` and each piece charged the
    largest |current| of every axis on it; settling and dwell hold the setpoint's currents. The
    prediction therefore bounds the real temperature from above (the L/R lag only lowers the current).
    """
    walker = _PlanWalker(config, limits, start_c)
    pinv = np.linalg.pinv(config.calibration_matrix())
    settle = settle_time_s(config)
    previous = np.asarray(start_vector, dtype=float)
    for i, target in enumerate([*vectors, None]):
        final = target is None
        goal_end = np.zeros(3) if final else np.asarray(target, dtype=float)
        if final:  # the hold after success, then the ramp to zero
            walker.piece(
                np.abs(pinv @ previous), limits.max_hold_s, "the hold after the last setpoint and the ramp to zero"
            )
        length = float(np.linalg.norm(goal_end - previous))
        ramp_s = length / (limits.max_rate_tesla_per_s if final else rate)
        pieces = max(1, math.ceil(ramp_s / PLAN_PIECE_S))
        label = "the hold after the last setpoint and the ramp to zero" if final else f"the ramp to setpoint {i}"
        for p in range(pieces):
            a = previous + (goal_end - previous) * (p / pieces)
            b = previous + (goal_end - previous) * ((p + 1) / pieces)
            walker.piece(np.maximum(np.abs(pinv @ a), np.abs(pinv @ b)), ramp_s / pieces, label)
        if final:
            break
        walker.piece(np.abs(pinv @ goal_end), settle + dwell_s, f"the dwell at setpoint {i}")
        previous = goal_end
    hottest = int(np.argmax(walker.peak))
    duration = planned_duration_s(np.asarray(start_vector), vectors, rate, dwell_s, settle)
    return ThermalPlan(
        duration_s=duration,
        peak_c=tuple(float(t) for t in walker.peak),
        peak_phase=walker.peak_phase[hottest],
    )


def validate_goal(
    setpoints_tesla: Sequence[float],
    dwell_s: float,
    max_rate_tesla_per_s: float,
    limits: CoilLimits,
    config: CoilConfig,
    *,
    setpoint_vectors_tesla: Sequence[float] = (),
    start_field_vector_tesla: Sequence[float] | np.ndarray | None = None,
    temperatures_c: Sequence[float] | None = None,
) -> RampGoal:
    """Check a RampField goal against every limit; return it resolved, or raise why not.

    Args:
        setpoints_tesla: signed fields along -y, visited in order (or empty, see below).
        dwell_s: hold at each setpoint once settled.
        max_rate_tesla_per_s: slew limit of |dB/dt| for this goal; 0 means the configured limit.
        limits: the coil's limits.
        config: the coil (axes, thermal models).
        setpoint_vectors_tesla: instead of ``setpoints_tesla``: flat (Bx, By, Bz) triplets.
        start_field_vector_tesla: the field the ramp starts from, (Bx, By, Bz) (default 0).
        temperatures_c: each axis's temperature now (default: its ambient).

    Raises:
        GoalRejected: the reason, naming the value and the limit.
    """
    vectors = _setpoint_vectors(setpoints_tesla, setpoint_vectors_tesla)
    if not vectors:
        raise GoalRejected(
            "empty setpoint list: give at least one setpoint in setpoints_tesla or setpoint_vectors_tesla"
        )
    if len(vectors) > limits.max_setpoints:
        raise GoalRejected(f"{len(vectors)} setpoints exceed the limit of {limits.max_setpoints}: split the goal")
    for name, value in (("dwell_s", dwell_s), ("max_rate_tesla_per_s", max_rate_tesla_per_s)):
        if not isinstance(value, (int, float)):
            raise GoalRejected(f"{name} = {value!r} is not a number")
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
    if 0.0 < max_rate_tesla_per_s < limits.min_rate_tesla_per_s:
        raise GoalRejected(
            f"max_rate_tesla_per_s = {max_rate_tesla_per_s:.3g} T/s is below the minimum of "
            f"{limits.min_rate_tesla_per_s:.3g} T/s (such a ramp would hardly move): ask for a faster one"
        )
    rate = max_rate_tesla_per_s if max_rate_tesla_per_s > 0.0 else limits.max_rate_tesla_per_s
    for i, b in enumerate(vectors):
        _check_setpoint(i, b, limits, config)
    start = np.zeros(3) if start_field_vector_tesla is None else np.asarray(start_field_vector_tesla, dtype=float)
    if temperatures_c is None:
        start_c = np.array([axis.thermal.ambient_c for axis in config.axes])
    else:
        start_c = np.asarray(temperatures_c, dtype=float).reshape(len(config.axes))
    duration = planned_duration_s(start, vectors, rate, dwell_s, settle_time_s(config))
    if duration > limits.max_goal_duration_s:
        raise GoalRejected(
            f"the goal would take {duration:.0f} s, beyond the limit of {limits.max_goal_duration_s:.0f} s: "
            "fewer setpoints, a shorter dwell or a faster ramp"
        )
    plan = thermal_plan(start, vectors, rate, dwell_s, limits, config, start_c)
    ceiling = limits.accept_below_c
    hottest = int(np.argmax(plan.peak_c))
    if plan.peak_c[hottest] >= ceiling:
        raise GoalRejected(
            f"the goal would heat axis {config.axes[hottest].name} to {plan.peak_c[hottest]:.1f} degC during "
            f"{plan.peak_phase} (the driver holds the final field for {limits.max_hold_s:.0f} s; accepted "
            f"below {ceiling:.1f} degC = max_temperature_c - thermal_margin_k): shorten the dwell, "
            "lower the field or let the coil cool"
        )
    return RampGoal(
        tuple((float(b[0]), float(b[1]), float(b[2])) for b in vectors),
        float(dwell_s),
        float(rate),
        hold_limit_s=limits.max_hold_s,
        plan=plan,
    )


def total_power_w(config: CoilConfig, reading: CoilReading) -> float:
    """``sum I^2 R(T)`` over the axes of a reading (W)."""
    return float(
        sum(
            i * i * axis.coil.resistance_at(t)
            for axis, i, t in zip(config.axes, reading.currents_a, reading.temperatures_c)
        )
    )


class SafetyMonitor:
    """Turns readings into fault reasons (stateful only for the supply-limit timer)."""

    def __init__(self, limits: CoilLimits, config: CoilConfig) -> None:
        self.limits = limits
        self.config = config
        self._limited_since_s: float | None = None

    def check(self, m: CoilReading, commanded_currents_a: Sequence[float]) -> str | None:
        """A fault reason for this reading, or None when all is well."""
        lim = self.limits
        values = (*m.currents_a, *m.field_vector_tesla, *m.voltages_v, *m.temperatures_c)
        if not all(math.isfinite(v) for v in values):
            return f"{FAULT_BACKEND}: non-finite reading {values}"
        if m.faults:
            return f"{FAULT_BACKEND}: the supply reports {', '.join(m.faults)}"
        names = self.config.axis_names
        for name, temperature in zip(names, m.temperatures_c):
            if temperature > lim.max_temperature_c:
                return f"{FAULT_OVER_TEMPERATURE}: axis {name} at {temperature:.1f} degC > {lim.max_temperature_c} degC"
        for axis, current in zip(lim.axes, m.currents_a):
            if abs(current) > axis.max_current_a + lim.overcurrent_margin_a:
                return f"{FAULT_OVER_CURRENT}: axis {axis.name} |I| = {abs(current):.3f} A > {axis.max_current_a} A"
        power = total_power_w(self.config, m)
        if power > lim.max_total_power_w + lim.overpower_margin_w:
            return f"{FAULT_OVER_POWER}: {power:.0f} W > {lim.max_total_power_w:.0f} W in the windings"
        limited = [
            name
            for name, at_limit, current, commanded in zip(names, m.voltage_limited, m.currents_a, commanded_currents_a)
            if at_limit and abs(current - commanded) > lim.current_tracking_error_a
        ]
        if limited:
            if self._limited_since_s is None:
                self._limited_since_s = m.time_s
            if m.time_s - self._limited_since_s >= lim.supply_limit_time_s:
                i = names.index(limited[0])
                return (
                    f"{FAULT_SUPPLY_LIMIT}: the supply of axis {limited[0]} is at its voltage limit "
                    f"({m.voltages_v[i]:.1f} V) and cannot drive {commanded_currents_a[i]:.3f} A "
                    f"(at {m.currents_a[i]:.3f} A)"
                )
        else:
            self._limited_since_s = None
        return None

    def reset_error(self, m: CoilReading) -> str | None:
        """Why a latched fault may not be reset now (None if it may)."""
        self._limited_since_s = None
        if m.faults:
            return f"the supply still reports {', '.join(m.faults)}"
        if m.temperature_c >= self.limits.reset_temperature_c:
            return f"coil still at {m.temperature_c:.1f} degC: let it cool below {self.limits.reset_temperature_c} degC"
        return None
