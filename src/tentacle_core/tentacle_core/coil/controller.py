"""The coil controller: rate-limited ramps through setpoints, settling, dwell, faults (no rclpy).

:class:`CoilController` owns a backend and is driven by :meth:`CoilController.step` once per control
tick (the node calls it from a timer; tests and benchmarks call it with their own clock). Each step
polls the backend, runs the safety monitor, moves the commanded field towards its target at the
goal's rate and commands ``I = B / k``. A latched fault aborts the goal, ramps to zero at the
configured limit, switches the output off, and refuses goals until :meth:`reset_fault`.

Thread safety: every public method takes one lock, so a timer thread and action threads may call
them concurrently. Steps are driven by elapsed time, so an extra step never speeds anything up.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from tentacle_core.coil.backends.base import BackendError, CoilBackend, Measurement
from tentacle_core.coil.helmholtz import CoilConfig, field_constant_tesla_per_a
from tentacle_core.coil.limits import (
    FAULT_BACKEND,
    CoilLimits,
    GoalRejected,
    RampGoal,
    SafetyMonitor,
    admission_error,
    validate_goal,
)

#: phases of a goal run
RUNNING, SUCCEEDED, ABORTED, CANCELLED = "running", "succeeded", "aborted", "cancelled"


@dataclass
class GoalRun:
    """Progress of one accepted goal (read by the action's execute loop)."""

    goal: RampGoal
    index: int = 0
    settled: bool = False
    settled_at_s: float | None = None
    reached_at_s: float | None = None  # when the commanded field reached the setpoint
    phase: str = RUNNING
    message: str = ""

    @property
    def setpoint_tesla(self) -> float:
        return self.goal.setpoints_tesla[min(self.index, len(self.goal.setpoints_tesla) - 1)]

    @property
    def done(self) -> bool:
        return self.phase != RUNNING


@dataclass(frozen=True)
class CoilSnapshot:
    """What the coil is doing, for CoilState, the field topic and feedback."""

    time_s: float
    field_tesla: float  # measured
    field_variance_t2: float
    setpoint_tesla: float  # commanded, after rate limiting
    target_tesla: float
    current_a: float
    voltage_v: float
    temperature_c: float
    enabled: bool
    fault_reason: str


class CoilController:
    """Drives one Helmholtz pair through a backend, inside :class:`CoilLimits`.

    Args:
        config: the coil description.
        backend: the supply (sim or hardware).
        limits: defaults to ``CoilLimits.from_config(config)``.
        settle_tolerance_rel: a setpoint is reached when |B - B_set| <= max(rel |B_set|, abs).
        settle_tolerance_abs_tesla: see above.
        settle_timeout_s: abort the goal if a setpoint is not reached this long after the ramp got there.
        clock: monotonic time source (s).
    """

    def __init__(
        self,
        config: CoilConfig,
        backend: CoilBackend,
        limits: CoilLimits | None = None,
        settle_tolerance_rel: float = 0.005,
        settle_tolerance_abs_tesla: float = 1e-5,
        settle_timeout_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.backend = backend
        self.limits = limits or CoilLimits.from_config(config)
        self.monitor = SafetyMonitor(self.limits)
        self.k_tesla_per_a = field_constant_tesla_per_a(config.coil)
        self.settle_rel = settle_tolerance_rel
        self.settle_abs = settle_tolerance_abs_tesla
        self.settle_timeout_s = settle_timeout_s
        self.clock = clock
        self._lock = threading.RLock()
        self.active = False  # lifecycle: goals only when active
        self.fault_reason = ""
        self.commanded_tesla = 0.0
        self.hold_target_tesla = 0.0  # where the field goes with no goal running
        self.run: GoalRun | None = None
        self._reserved = False  # a goal was accepted and is about to start
        self._last_step_s: float | None = None
        self._last: Measurement | None = None
        self._output_on = False

    # -- helpers ----------------------------------------------------------------------------------
    def tolerance_tesla(self, setpoint_tesla: float) -> float:
        """Settling tolerance around ``setpoint_tesla``."""
        return max(self.settle_rel * abs(setpoint_tesla), self.settle_abs)

    def field_variance_t2(self, field_tesla: float) -> float:
        """Variance of the field reading: read-back noise plus the field constant's calibration."""
        noise_a = float(self.backend.options.get("current_noise_a", 0.0))
        rel = self.config.coil.field_constant_uncertainty_rel
        return (self.k_tesla_per_a * noise_a) ** 2 + (rel * field_tesla) ** 2

    def _latch(self, reason: str) -> None:
        if not self.fault_reason:
            self.fault_reason = reason
        self.hold_target_tesla = 0.0
        if self.run is not None and not self.run.done:
            self.run.phase, self.run.message = ABORTED, f"fault: {reason}"

    # -- lifecycle --------------------------------------------------------------------------------
    def activate(self) -> None:
        """Switch the output on at 0 T; goals are accepted from now on (unless faulted)."""
        with self._lock:
            now = self.clock()
            m = self.backend.poll(now)
            self.commanded_tesla = m.field_tesla if abs(m.field_tesla) > self.settle_abs else 0.0
            self.hold_target_tesla = self.commanded_tesla
            self.backend.set_current(self.commanded_tesla / self.k_tesla_per_a)
            if not self.fault_reason:
                self.backend.enable()
                self._output_on = True
            self._last_step_s = now
            self.active = True

    def ramp_to_zero(self, timeout_s: float = 5.0, period_s: float = 0.01, reason: str = "") -> bool:
        """Abort any goal, ramp to 0 T at the configured limit, switch the output off (blocking).

        Returns True when the field reached zero within ``timeout_s``.
        """
        with self._lock:
            self.active = False
            self._reserved = False
            self.hold_target_tesla = 0.0
            if self.run is not None and not self.run.done:
                self.run.phase, self.run.message = ABORTED, reason or "ramped to zero"
        deadline = self.clock() + timeout_s
        reached, at_zero = False, 0
        while self.clock() < deadline:
            snap = self.step()
            near = self.commanded_tesla == 0.0 and abs(snap.field_tesla) <= self.tolerance_tesla(0.0)
            at_zero = at_zero + 1 if near else 0
            if at_zero >= 5:  # five ticks in a row: settled, not a noisy crossing
                reached = True
                break
            time.sleep(period_s)
        with self._lock:
            try:
                self.backend.set_current(0.0)
                self.backend.disable()
                self._output_on = False
            except BackendError as exc:
                self._latch(f"{FAULT_BACKEND}: {exc}")
        return reached

    # -- goals ------------------------------------------------------------------------------------
    def _busy(self) -> bool:
        return self._reserved or (self.run is not None and not self.run.done)

    def validate(self, setpoints: Sequence[float], dwell_s: float, max_rate_tesla_per_s: float) -> RampGoal:
        """Check a goal for admission and against every limit (raises :class:`GoalRejected`)."""
        with self._lock:
            why = admission_error(self.active, self.fault_reason, self._busy())
            if why:
                raise GoalRejected(why)
            temperature = self._last.temperature_c if self._last else None
            return validate_goal(
                setpoints, dwell_s, max_rate_tesla_per_s, self.limits, self.config,
                start_field_tesla=self.commanded_tesla, temperature_c=temperature,
            )

    def reserve(self, setpoints: Sequence[float], dwell_s: float, max_rate_tesla_per_s: float) -> RampGoal:
        """:meth:`validate`, then hold the driver for this goal until :meth:`start` (the goal callback)."""
        with self._lock:
            goal = self.validate(setpoints, dwell_s, max_rate_tesla_per_s)
            self._reserved = True
            return goal

    def start(self, goal: RampGoal) -> GoalRun:
        """Start a validated goal (re-checks admission: the state may have changed since)."""
        with self._lock:
            self._reserved = False
            why = admission_error(self.active, self.fault_reason, self._busy())
            if why:
                raise GoalRejected(why)
            self.run = GoalRun(goal)
            return self.run

    def cancel(self, behaviour: str = "ramp_to_zero") -> None:
        """Cancel the running goal: ``"hold"`` keeps the field where it is, ``"ramp_to_zero"`` ramps down."""
        with self._lock:
            if self.run is None or self.run.done:
                return
            self.run.phase = CANCELLED
            if behaviour == "hold":
                self.hold_target_tesla = self.commanded_tesla
                self.run.message = f"cancelled; holding {self.commanded_tesla * 1e3:.3f} mT"
            else:
                self.hold_target_tesla = 0.0
                self.run.message = "cancelled; ramping to zero"

    def at_rest(self) -> bool:
        """The commanded field has reached its hold target and the field has settled there."""
        with self._lock:
            target = self.hold_target_tesla
            if self._last is None or self.commanded_tesla != target:
                return False
            return abs(self._last.field_tesla - target) <= self.tolerance_tesla(target)

    def reset_fault(self) -> tuple[bool, str]:
        """Clear a latched fault if its cause is gone; returns (success, message)."""
        with self._lock:
            if not self.fault_reason:
                return True, "no fault latched"
            try:
                m = self.backend.poll(self.clock())
            except BackendError as exc:
                return False, f"cannot reset: backend still failing ({exc})"
            self._last = m
            why = self.monitor.reset_error(m)
            if why:
                return False, f"cannot reset: {why}"
            if abs(m.field_tesla) > 10 * self.tolerance_tesla(0.0):
                return False, "cannot reset: still ramping down, try again in a moment"
            old, self.fault_reason = self.fault_reason, ""
            self.commanded_tesla = self.hold_target_tesla = 0.0
            if self.active:
                self.backend.set_current(0.0)
                self.backend.enable()
                self._output_on = True
            return True, f"fault cleared (was: {old})"

    # -- the control step -------------------------------------------------------------------------
    def step(self, now_s: float | None = None) -> CoilSnapshot:
        """One control tick: read back, check safety, advance the ramp and goal, command the supply."""
        with self._lock:
            now = self.clock() if now_s is None else now_s
            dt = 0.0 if self._last_step_s is None else max(0.0, now - self._last_step_s)
            self._last_step_s = now
            try:
                m = self.backend.poll(now)
                self._last = m
            except BackendError as exc:
                self._latch(f"{FAULT_BACKEND}: {exc}")
                return self.snapshot()
            reason = self.monitor.check(m, self.commanded_tesla / self.k_tesla_per_a)
            if reason:
                self._latch(reason)
            self._advance(now, dt, m)
            try:
                self.backend.set_current(self.commanded_tesla / self.k_tesla_per_a)
                if self.fault_reason and self._output_on and self.commanded_tesla == 0.0 and (
                    abs(m.field_tesla) <= self.tolerance_tesla(0.0)
                ):
                    self.backend.disable()  # faulted and at zero: output off until reset
                    self._output_on = False
            except BackendError as exc:
                self._latch(f"{FAULT_BACKEND}: {exc}")
            return self.snapshot()

    def _advance(self, now: float, dt: float, m: Measurement) -> None:
        run = self.run if (self.run is not None and not self.run.done) else None
        if self.fault_reason or run is None:
            target, rate = self.hold_target_tesla, self.limits.max_rate_tesla_per_s
        else:
            target, rate = run.setpoint_tesla, run.goal.rate_tesla_per_s
        delta = target - self.commanded_tesla
        max_step = rate * dt
        self.commanded_tesla = target if abs(delta) <= max_step else self.commanded_tesla + math.copysign(max_step, delta)
        if run is None or self.fault_reason:
            return
        if self.commanded_tesla != target:
            run.settled, run.settled_at_s, run.reached_at_s = False, None, None
            return
        if run.reached_at_s is None:
            run.reached_at_s = now
        if not run.settled and abs(m.field_tesla - target) <= self.tolerance_tesla(target):
            run.settled, run.settled_at_s = True, now
        if not run.settled and now - run.reached_at_s > self.settle_timeout_s:
            run.phase = ABORTED
            run.message = f"setpoint {target * 1e3:.4g} mT not reached within {self.settle_timeout_s} s"
            self.hold_target_tesla = self.commanded_tesla
            return
        if run.settled and now - run.settled_at_s >= run.goal.dwell_s:
            if run.index + 1 < len(run.goal.setpoints_tesla):
                run.index += 1
                run.settled, run.settled_at_s, run.reached_at_s = False, None, None
            else:
                run.phase, run.message = SUCCEEDED, "all setpoints reached"
                self.hold_target_tesla = target

    def snapshot(self) -> CoilSnapshot:
        """The latest state (measurement of the last step)."""
        with self._lock:
            m = self._last
            field = m.field_tesla if m else 0.0
            run = self.run if (self.run is not None and not self.run.done) else None
            target = run.setpoint_tesla if (run and not self.fault_reason) else self.hold_target_tesla
            return CoilSnapshot(
                time_s=m.time_s if m else 0.0,
                field_tesla=field,
                field_variance_t2=self.field_variance_t2(field),
                setpoint_tesla=self.commanded_tesla,
                target_tesla=target,
                current_a=m.current_a if m else 0.0,
                voltage_v=m.voltage_v if m else 0.0,
                temperature_c=m.temperature_c if m else self.config.thermal.ambient_c,
                enabled=self._output_on,
                fault_reason=self.fault_reason,
            )
