"""The interface a coil backend implements: the simulated supply, or a real one (serial/SCPI).

Semantics (the controller relies on exactly these):

* ``poll(now_s)`` is called once per control tick with a monotonic time in seconds. The simulated
  backend integrates its physics up to ``now_s``; a hardware backend queries the instrument. It
  returns a :class:`Measurement` and stores it; the ``read_*`` methods return the values of the last
  poll and never do I/O.
* ``set_current(current_a)`` commands the supply's output current (already rate limited and checked by
  the controller: a backend applies it as it comes, it does not slew by itself).
* ``enable()`` / ``disable()`` switch the output on and off. The controller ramps to zero first.
* Failures raise :class:`BackendError` (a transient error: the next call may work) or
  :class:`BackendDisconnected` (no link until reconnected). The controller latches either as a fault.
* ``faults`` lists the fault words the instrument itself reports (e.g. ``"disconnected"``,
  ``"supply_overtemperature"``); any word there is a fault for the controller.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

from tentacle_core.coil.helmholtz import CoilConfig, field_constant_tesla_per_a


class BackendError(RuntimeError):
    """The backend failed a command or a read; the message says what and what to check."""


class BackendDisconnected(BackendError):
    """The backend lost its link to the supply; reconnect it, then reset the fault."""


@dataclass(frozen=True)
class Measurement:
    """One read-back of the supply and coil (actual values, not commands)."""

    time_s: float
    current_a: float
    field_tesla: float  # signed field_tesla (SPEC §1), from a probe or k * current
    voltage_v: float
    temperature_c: float
    enabled: bool
    voltage_limited: bool  # the supply is at its compliance voltage (cannot drive the commanded current)
    faults: tuple[str, ...] = ()


class CoilBackend(abc.ABC):
    """A Helmholtz-pair supply the controller can drive.

    Args:
        config: the coil description (``config/coil.yaml``).
        options: this backend's section of ``backends:`` in ``config/coil.yaml``.
    """

    #: registry name, reported in CoilState.backend
    name: str = "abstract"

    def __init__(self, config: CoilConfig, options: dict[str, Any] | None = None) -> None:
        self.config = config
        self.options = dict(options or {})
        self.field_constant_tesla_per_a = field_constant_tesla_per_a(config.coil)
        self._last: Measurement | None = None

    # -- commands -----------------------------------------------------------------------------
    @abc.abstractmethod
    def enable(self) -> None:
        """Switch the output on (at the current setpoint, normally 0 A)."""

    @abc.abstractmethod
    def disable(self) -> None:
        """Switch the output off."""

    @abc.abstractmethod
    def set_current(self, current_a: float) -> None:
        """Command the output current (A, signed: positive gives a positive field_tesla)."""

    @abc.abstractmethod
    def poll(self, now_s: float) -> Measurement:
        """Advance to / read at monotonic time ``now_s`` and return (and store) the measurement."""

    def close(self) -> None:  # noqa: B027 - optional hook: most backends have nothing to release
        """Release the link (serial port, socket). The sim has nothing to release."""

    # -- read-back of the last poll -------------------------------------------------------------
    @property
    def last_measurement(self) -> Measurement:
        if self._last is None:
            raise BackendError(f"backend '{self.name}': no measurement yet; call poll() first")
        return self._last

    def read_current(self) -> float:
        """Coil current of the last poll (A)."""
        return self.last_measurement.current_a

    def read_field(self) -> float:
        """Signed field_tesla of the last poll (T)."""
        return self.last_measurement.field_tesla

    def read_temperature(self) -> float:
        """Coil temperature of the last poll (degC)."""
        return self.last_measurement.temperature_c

    def read_voltage(self) -> float:
        """Supply voltage of the last poll (V)."""
        return self.last_measurement.voltage_v

    @property
    def faults(self) -> tuple[str, ...]:
        """Fault words the instrument reported at the last poll."""
        return () if self._last is None else self._last.faults
