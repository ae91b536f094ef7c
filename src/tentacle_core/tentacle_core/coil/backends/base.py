"""The interface a coil backend implements: the simulated supply, or a real one (serial/SCPI).

Semantics (the controller relies on exactly these):

* A backend drives every axis of ``config/coil.yaml`` (``config.axes``, in that order); one-axis
  hardware has one.
* ``poll(now_s)`` is called once per control tick with a monotonic time in seconds. The simulated
  backend integrates its physics up to ``now_s``; a hardware backend queries the instrument. It
  returns a :class:`CoilReading` and stores it; the ``read_*`` methods return the values of the last
  poll and never do I/O.
* ``set_currents(currents_a)`` commands each axis's output current (already rate limited and checked
  by the controller: a backend applies them as they come, it does not slew by itself).
* ``enable()`` / ``disable()`` switch the outputs on and off. The controller ramps to zero first.
* Failures raise :class:`BackendError` (a transient error: the next call may work) or
  :class:`BackendDisconnected` (no link until reconnected). The controller latches either as a fault.
* ``faults`` lists the fault words the instrument itself reports (e.g. ``"disconnected"``,
  ``"supply_overtemperature"``); any word there is a fault for the controller.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tentacle_core.coil.helmholtz import CoilConfig


class BackendError(RuntimeError):
    """The backend failed a command or a read; the message says what and what to check."""


class BackendDisconnected(BackendError):
    """The backend lost its link to the supply; reconnect it, then reset the fault."""


def largest_magnitude(values: tuple[float, ...]) -> float:
    """The value of largest magnitude, with its sign (the one-axis value for one axis)."""
    return max(values, key=abs) if values else 0.0


@dataclass(frozen=True)
class CoilReading:
    """One read-back of the supplies and coil (actual values, not commands), per axis in config order."""

    time_s: float
    currents_a: tuple[float, ...]
    field_vector_tesla: tuple[float, float, float]  # (Bx, By, Bz) in tentacle_base, from a probe or A @ I
    voltages_v: tuple[float, ...]
    temperatures_c: tuple[float, ...]
    enabled: bool
    voltage_limited: tuple[bool, ...]  # per axis: at the compliance voltage (cannot drive the commanded current)
    faults: tuple[str, ...] = ()

    @property
    def field_tesla(self) -> float:
        """The signed field along -y (docs/contract.md)."""
        return -self.field_vector_tesla[1]

    @property
    def current_a(self) -> float:
        """The current of largest magnitude (the coil's current for one axis)."""
        return largest_magnitude(self.currents_a)

    @property
    def voltage_v(self) -> float:
        """The voltage of largest magnitude."""
        return largest_magnitude(self.voltages_v)

    @property
    def temperature_c(self) -> float:
        """The hottest axis."""
        return max(self.temperatures_c)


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
        self.calibration_matrix = config.calibration_matrix()  # B = A @ I, T/A (3 x n_axes)
        self._last: CoilReading | None = None

    # -- commands -----------------------------------------------------------------------------
    @abc.abstractmethod
    def enable(self) -> None:
        """Switch the output on (at the current setpoint, normally 0 A)."""

    @abc.abstractmethod
    def disable(self) -> None:
        """Switch the output off."""

    @abc.abstractmethod
    def set_currents(self, currents_a: Sequence[float] | np.ndarray) -> None:
        """Command each axis's output current (A, signed: positive makes a field along the axis's direction)."""

    @abc.abstractmethod
    def poll(self, now_s: float) -> CoilReading:
        """Advance to / read at monotonic time ``now_s`` and return (and store) the measurement."""

    def close(self) -> None:  # noqa: B027 - optional hook: most backends have nothing to release
        """Release the link (serial port, socket). The sim has nothing to release."""

    def reconnect(self) -> None:  # noqa: B027 - optional hook: the sim has no link to re-open
        """Re-open a lost link and re-initialise the supply (called by the controller's reset_fault).

        Raises:
            BackendError: the supply still cannot be reached or initialised.
        """

    @property
    def axis_fault_reasons(self) -> tuple[str, ...]:
        """Per axis, why it is faulted in the backend's own words ("" when healthy)."""
        return ("",) * self.n_axes

    # -- read-back of the last poll -------------------------------------------------------------
    @property
    def n_axes(self) -> int:
        return len(self.config.axes)

    @property
    def last_reading(self) -> CoilReading:
        if self._last is None:
            raise BackendError(f"backend '{self.name}': no reading yet; call poll() first")
        return self._last

    def read_currents(self) -> tuple[float, ...]:
        """Each axis's current at the last poll (A)."""
        return self.last_reading.currents_a

    def read_field_vector(self) -> np.ndarray:
        """The field (Bx, By, Bz) in tentacle_base at the last poll (T)."""
        return np.asarray(self.last_reading.field_vector_tesla)

    def read_field(self) -> float:
        """Signed field_tesla (along -y) of the last poll (T)."""
        return self.last_reading.field_tesla

    def read_temperatures(self) -> tuple[float, ...]:
        """Each axis's temperature at the last poll (degC)."""
        return self.last_reading.temperatures_c

    def read_voltages(self) -> tuple[float, ...]:
        """Each axis's supply voltage at the last poll (V)."""
        return self.last_reading.voltages_v

    @property
    def faults(self) -> tuple[str, ...]:
        """Fault words the instrument reported at the last poll."""
        return () if self._last is None else self._last.faults
