"""The coil controller: rate-limited ramps through setpoints, settling, dwell, hold, faults (no rclpy).

:class:`CoilController` owns a backend and is driven by :meth:`CoilController.step` once per control
tick (the node calls it from a timer; tests and benchmarks call it with their own clock). Each step
polls the backend, runs the safety monitor, moves the commanded field vector towards its target in a
straight line at the goal's rate and commands the axis currents ``I = pinv(A) B``. A latched fault
aborts the goal, ramps to zero at the configured limit, switches the output off, and refuses goals
until :meth:`reset_fault`.

The hold: after a goal succeeds (or is cancelled with ``"hold"``, or stops at a setpoint it cannot
reach) the field stays where it is for at most ``limits.max_hold_s``; then the controller ramps it to
zero and says so in :attr:`CoilController.hold_message`. The thermal check of every goal covers the
hold after its success (``limits.py``); a hold after a cancel or an abort is not planned, so it also
ends (ramped to zero, announced the same way) if the coil reaches ``max_temperature_c -
thermal_margin_k`` first, before the over-temperature fault would.

Thread safety: every public method takes one lock, so a timer thread and action threads may call
them concurrently. Steps are driven by elapsed time, so an extra step never speeds anything up.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tentacle_core.coil.backends.base import BackendError, CoilBackend, CoilReading, largest_magnitude
from tentacle_core.coil.helmholtz import CoilConfig, field_uniformity
from tentacle_core.coil.limits import (
    FAULT_BACKEND,
    CoilLimits,
    GoalRejected,
    RampGoal,
    SafetyMonitor,
    admission_error,
    total_power_w,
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
    def setpoint_vector(self) -> np.ndarray:
        vectors = self.goal.setpoint_vectors_tesla
        return np.array(vectors[min(self.index, len(vectors) - 1)])

    @property
    def setpoint_tesla(self) -> float:
        """The setpoint's component along -y (docs/contract.md)."""
        return -float(self.setpoint_vector[1])

    @property
    def done(self) -> bool:
        return self.phase != RUNNING


def along_minus_y(vector: np.ndarray) -> float:
    """The signed scalar field of docs/contract.md: the component along -y."""
    return -float(vector[1])


@dataclass(frozen=True)
class CoilSnapshot:
    """What the coil is doing, for CoilState, the field topic and feedback (vectors in tentacle_base)."""

    time_s: float
    field_vector_tesla: np.ndarray  # measured (3,)
    field_covariance_t2: np.ndarray  # (3, 3)
    setpoint_vector_tesla: np.ndarray  # commanded, after rate limiting
    target_vector_tesla: np.ndarray
    currents_a: tuple[float, ...]
    voltages_v: tuple[float, ...]
    temperatures_c: tuple[float, ...]
    total_power_w: float
    enabled: bool
    fault_reason: str
    hold_remaining_s: float  # until a held field is ramped to zero; -1 when no hold runs
    hold_message: str  # the last hold that expired, in words ("" if none)

    @property
    def field_tesla(self) -> float:
        return along_minus_y(self.field_vector_tesla)

    @property
    def setpoint_tesla(self) -> float:
        return along_minus_y(self.setpoint_vector_tesla)

    @property
    def target_tesla(self) -> float:
        return along_minus_y(self.target_vector_tesla)

    @property
    def current_a(self) -> float:
        return largest_magnitude(self.currents_a)

    @property
    def voltage_v(self) -> float:
        return largest_magnitude(self.voltages_v)

    @property
    def temperature_c(self) -> float:
        return max(self.temperatures_c)


class CoilController:
    """Drives the coil's axes through a backend, inside :class:`CoilLimits`.

    Args:
        config: the coil description.
        backend: the supply (sim or hardware).
        limits: defaults to ``CoilLimits.from_config(config)``.
        settle_tolerance_rel: a setpoint is reached when |B - B_set| <= max(rel |B_set|, abs) (vector norms).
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
        self.monitor = SafetyMonitor(self.limits, config)
        self.calibration = config.calibration_matrix()
        self.currents_per_tesla = np.linalg.pinv(self.calibration)
        self.k_tesla_per_a = float(np.linalg.norm(self.calibration[:, 0]))  # the first axis's constant
        # the field covariance's constant parts, per axis (see field_covariance_t2)
        noise_a = float(backend.options.get("current_noise_a", 0.0))
        self._constants = np.array([a.field_constant_tesla_per_a for a in config.axes])
        self._noise_var = (self._constants * noise_a) ** 2
        self._calibration_rel = np.array([a.coil.field_constant_uncertainty_rel for a in config.axes])
        self._transverse_rel = np.array([u.region_max_transverse_rel for u in field_uniformity(config)])
        self._along = np.array([np.outer(a.direction, a.direction) for a in config.axes])
        self._across = np.eye(3)[None, :, :] - self._along
        self.settle_rel = settle_tolerance_rel
        self.settle_abs = settle_tolerance_abs_tesla
        self.settle_timeout_s = settle_timeout_s
        self.clock = clock
        self._lock = threading.RLock()
        self.active = False  # lifecycle: goals only when active
        self.fault_reason = ""
        self.commanded = np.zeros(3)  # the commanded field vector, after rate limiting
        self.hold_target = np.zeros(3)  # where the field goes with no goal running
        self.hold_started_s: float | None = None  # when the present hold of a non-zero field began
        self.hold_message = ""  # the last hold that expired, in words
        self.run: GoalRun | None = None
        self._reserved = False  # a goal was accepted and is about to start
        self._last_step_s: float | None = None
        self._last: CoilReading | None = None
        self._output_on = False

    @property
    def commanded_tesla(self) -> float:
        """The commanded field along -y (docs/contract.md)."""
        return along_minus_y(self.commanded)

    @property
    def commanded_currents_a(self) -> np.ndarray:
        return np.asarray(self.currents_per_tesla @ self.commanded)

    # -- helpers ----------------------------------------------------------------------------------
    def tolerance_tesla(self, setpoint_tesla: float) -> float:
        """Settling tolerance around ``setpoint_tesla``."""
        return max(self.settle_rel * abs(setpoint_tesla), self.settle_abs)

    def field_covariance_t2(self, currents_a: Sequence[float]) -> np.ndarray:
        """Covariance of the field reading (3 x 3, T^2).

        Each axis adds its read-back noise and field-constant calibration along its direction, and
        the same plus its largest transverse field over the tentacle (Biot–Savart, relative) across it.
        """
        fields = self._constants * np.asarray(currents_a, dtype=float)
        var = self._noise_var + (self._calibration_rel * fields) ** 2
        return np.asarray(
            np.einsum("k,kij->ij", var, self._along)
            + np.einsum("k,kij->ij", var + (self._transverse_rel * fields) ** 2, self._across)
        )

    def _latch(self, reason: str) -> None:
        if not self.fault_reason:
            self.fault_reason = reason
        self.hold_target = np.zeros(3)
        if self.run is not None and not self.run.done:
            self.run.phase, self.run.message = ABORTED, f"fault: {reason}"

    def _hold(self, target: np.ndarray, now: float) -> None:
        """No goal runs from now on: hold ``target`` (for at most max_hold_s when it is not zero)."""
        self.hold_target = np.array(target, dtype=float)
        self.hold_started_s = now if np.any(self.hold_target != 0.0) else None

    # -- lifecycle --------------------------------------------------------------------------------
    def activate(self) -> None:
        """Switch the output on at 0 T; goals are accepted from now on (unless faulted)."""
        with self._lock:
            now = self.clock()
            m = self.backend.poll(now)
            field = np.asarray(m.field_vector_tesla)
            self.commanded = field if np.linalg.norm(field) > self.settle_abs else np.zeros(3)
            self._hold(self.commanded, now)
            self.backend.set_currents(self.commanded_currents_a)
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
            self._hold(np.zeros(3), self.clock())
            if self.run is not None and not self.run.done:
                self.run.phase, self.run.message = ABORTED, reason or "ramped to zero"
        deadline = self.clock() + timeout_s
        reached, at_zero = False, 0
        while self.clock() < deadline:
            snap = self.step()
            near = not np.any(self.commanded) and np.linalg.norm(snap.field_vector_tesla) <= self.tolerance_tesla(0.0)
            at_zero = at_zero + 1 if near else 0
            if at_zero >= 5:  # five ticks in a row: settled, not a noisy crossing
                reached = True
                break
            time.sleep(period_s)
        with self._lock:
            try:
                self.backend.set_currents(np.zeros(len(self.config.axes)))
                self.backend.disable()
                self._output_on = False
            except BackendError as exc:
                self._latch(f"{FAULT_BACKEND}: {exc}")
        return reached

    # -- goals ------------------------------------------------------------------------------------
    def _busy(self) -> bool:
        return self._reserved or (self.run is not None and not self.run.done)

    def validate(
        self,
        setpoints: Sequence[float],
        dwell_s: float,
        max_rate_tesla_per_s: float,
        setpoint_vectors: Sequence[float] = (),
    ) -> RampGoal:
        """Check a goal for admission and against every limit (raises :class:`GoalRejected`).

        The thermal prediction starts from the present commanded field and each axis's measured
        temperature (see ``limits.validate_goal``).
        """
        with self._lock:
            why = admission_error(self.active, self.fault_reason, self._busy())
            if why:
                raise GoalRejected(why)
            temperatures = self._last.temperatures_c if self._last else None
            return validate_goal(
                setpoints,
                dwell_s,
                max_rate_tesla_per_s,
                self.limits,
                self.config,
                setpoint_vectors_tesla=setpoint_vectors,
                start_field_vector_tesla=self.commanded,
                temperatures_c=temperatures,
            )

    def reserve(
        self,
        setpoints: Sequence[float],
        dwell_s: float,
        max_rate_tesla_per_s: float,
        setpoint_vectors: Sequence[float] = (),
    ) -> RampGoal:
        """:meth:`validate`, then hold the driver for this goal until :meth:`start` (the goal callback)."""
        with self._lock:
            goal = self.validate(setpoints, dwell_s, max_rate_tesla_per_s, setpoint_vectors)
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
            self.hold_started_s = None  # a running goal is no hold
            return self.run

    def cancel(self, behaviour: str = "ramp_to_zero") -> None:
        """Cancel the running goal: ``"hold"`` keeps the field where it is, ``"ramp_to_zero"`` ramps down."""
        with self._lock:
            if self.run is None or self.run.done:
                return
            self.run.phase = CANCELLED
            if behaviour == "hold":
                self._hold(self.commanded, self.clock())
                self.run.message = (
                    f"cancelled; holding {self._describe(self.commanded)} for at most "
                    f"{self.limits.max_hold_s:.0f} s, then ramping to zero"
                )
            else:
                self._hold(np.zeros(3), self.clock())
                self.run.message = "cancelled; ramping to zero"

    def _describe(self, vector: np.ndarray) -> str:
        if len(self.config.axes) == 1:
            return f"{along_minus_y(vector) * 1e3:.3f} mT"
        return "(" + ", ".join(f"{x * 1e3:.3f}" for x in vector) + ") mT"

    def at_rest(self) -> bool:
        """The commanded field has reached its hold target and the field has settled there."""
        with self._lock:
            target = self.hold_target
            if self._last is None or np.any(self.commanded != target):
                return False
            error = float(np.linalg.norm(np.asarray(self._last.field_vector_tesla) - target))
            return error <= self.tolerance_tesla(float(np.linalg.norm(target)))

    def reset_fault(self) -> tuple[bool, str]:
        """Clear a latched fault if its cause is gone; returns (success, message)."""
        with self._lock:
            if not self.fault_reason:
                return True, "no fault latched"
            try:
                self.backend.reconnect()  # a lost link is re-opened and the supply re-initialised
                m = self.backend.poll(self.clock())
            except BackendError as exc:
                return False, f"cannot reset: backend still failing ({exc})"
            self._last = m
            why = self.monitor.reset_error(m)
            if why:
                return False, f"cannot reset: {why}"
            if np.linalg.norm(m.field_vector_tesla) > 10 * self.tolerance_tesla(0.0):
                return False, "cannot reset: still ramping down, try again in a moment"
            old, self.fault_reason = self.fault_reason, ""
            self.commanded = np.zeros(3)
            self._hold(np.zeros(3), self.clock())
            if self.active:
                self.backend.set_currents(np.zeros(len(self.config.axes)))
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
            reason = self.monitor.check(m, self.commanded_currents_a.tolist())
            if reason:
                self._latch(reason)
            self._expire_hold(now, m)
            self._advance(now, dt, m)
            try:
                self.backend.set_currents(self.commanded_currents_a)
                if (
                    self.fault_reason
                    and self._output_on
                    and not np.any(self.commanded)
                    and (np.linalg.norm(m.field_vector_tesla) <= self.tolerance_tesla(0.0))
                ):
                    self.backend.disable()  # faulted and at zero: output off until reset
                    self._output_on = False
            except BackendError as exc:
                self._latch(f"{FAULT_BACKEND}: {exc}")
            return self.snapshot()

    def _expire_hold(self, now: float, m: CoilReading) -> None:
        """Ramp a held field to zero after max_hold_s, or once the coil is as hot as a goal may make it."""
        if self.hold_started_s is None or self.fault_reason or self._busy():
            return
        held_s = now - self.hold_started_s
        if held_s >= self.limits.max_hold_s:
            why = f"for max_hold_s = {self.limits.max_hold_s:.0f} s"
        elif m.temperature_c >= self.limits.accept_below_c:
            why = (
                f"for {held_s:.0f} s, until the coil reached {m.temperature_c:.1f} degC "
                "(max_temperature_c - thermal_margin_k)"
            )
        else:
            return
        self.hold_message = f"held {self._describe(self.hold_target)} {why}: ramped to zero"
        self._hold(np.zeros(3), now)

    def _advance(self, now: float, dt: float, m: CoilReading) -> None:
        run = self.run if (self.run is not None and not self.run.done) else None
        if self.fault_reason or run is None:
            target, rate = self.hold_target, self.limits.max_rate_tesla_per_s
        else:
            target, rate = run.setpoint_vector, run.goal.rate_tesla_per_s
        delta = target - self.commanded
        distance = float(np.linalg.norm(delta))
        max_step = rate * dt
        self.commanded = target.copy() if distance <= max_step else self.commanded + delta * (max_step / distance)
        if run is None or self.fault_reason:
            return
        if np.any(self.commanded != target):
            run.settled, run.settled_at_s, run.reached_at_s = False, None, None
            return
        if run.reached_at_s is None:
            run.reached_at_s = now
        tolerance = self.tolerance_tesla(float(np.linalg.norm(target)))
        if not run.settled and np.linalg.norm(np.asarray(m.field_vector_tesla) - target) <= tolerance:
            run.settled, run.settled_at_s = True, now
        if not run.settled and now - run.reached_at_s > self.settle_timeout_s:
            run.phase = ABORTED
            run.message = (
                f"setpoint {self._describe(target)} not reached within {self.settle_timeout_s} s; "
                f"holding {self._describe(self.commanded)} for at most {self.limits.max_hold_s:.0f} s"
            )
            self._hold(self.commanded, now)
            return
        if run.settled and run.settled_at_s is not None and now - run.settled_at_s >= run.goal.dwell_s:
            if run.index + 1 < len(run.goal.setpoint_vectors_tesla):
                run.index += 1
                run.settled, run.settled_at_s, run.reached_at_s = False, None, None
            else:
                run.phase = SUCCEEDED
                run.message = "all setpoints reached"
                if np.any(target):
                    run.message += (
                        f"; holding {self._describe(target)} for at most "
                        f"{self.limits.max_hold_s:.0f} s, then ramping to zero"
                    )
                self._hold(target, now)

    def snapshot(self) -> CoilSnapshot:
        """The latest state (reading of the last step)."""
        with self._lock:
            m = self._last
            n = len(self.config.axes)
            field = np.asarray(m.field_vector_tesla) if m else np.zeros(3)
            currents = m.currents_a if m else (0.0,) * n
            run = self.run if (self.run is not None and not self.run.done) else None
            target = run.setpoint_vector if (run and not self.fault_reason) else self.hold_target
            remaining = -1.0
            if self.hold_started_s is not None and not self._busy() and not self.fault_reason:
                now = m.time_s if m else self.hold_started_s
                remaining = max(0.0, self.limits.max_hold_s - (now - self.hold_started_s))
            return CoilSnapshot(
                time_s=m.time_s if m else 0.0,
                field_vector_tesla=field,
                field_covariance_t2=self.field_covariance_t2(currents),
                setpoint_vector_tesla=self.commanded.copy(),
                target_vector_tesla=np.array(target, dtype=float),
                currents_a=currents,
                voltages_v=m.voltages_v if m else (0.0,) * n,
                temperatures_c=m.temperatures_c if m else tuple(a.thermal.ambient_c for a in self.config.axes),
                total_power_w=total_power_w(self.config, m) if m else 0.0,
                enabled=self._output_on,
                fault_reason=self.fault_reason,
                hold_remaining_s=remaining,
                hold_message=self.hold_message,
            )
