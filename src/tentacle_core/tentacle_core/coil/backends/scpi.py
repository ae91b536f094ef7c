"""The ``scpi`` coil backend: one programmable supply per axis, over VISA (``pyvisa`` + ``pyvisa-py``).

Options (``backends: scpi:`` in the coil config):

* ``resources``: one VISA resource string per axis, in the order of ``axes``
  (``TCPIP0::192.168.1.20::5025::SOCKET``, ``ASRL/dev/ttyUSB0::INSTR``, ``USB0::0x...::INSTR``);
* ``model``: a command table (``scpi_models.py``: ``kepco_bop`` (default), ``keysight_n6700``,
  ``tdk_genesys``, or one of your own under ``models:``);
* ``timeout_s`` (0.5): a reply later than this is a fault; ``visa_library`` (``@py``: pyvisa-py);
  ``read_termination`` / ``write_termination`` (``\\n``); ``baud_rate`` (serial links, 9600);
* ``error_poll_period_s`` (0.2): how often ``SYST:ERR?`` is read; ``voltage_limited_fraction``
  (0.98): a measured |V| this close to the compliance counts as voltage-limited.

What happens when:

* construction (the node's configure): every link is opened, ``*IDN?`` is checked against the
  model's ``idn_contains``, the model's ``init`` (``*RST``, ``*CLS``, current mode) is sent, then
  the voltage compliance (the coil file's ``supply.max_voltage_v``), 0 A, output off, and the
  error queue must be empty.
* ``poll``: each axis's current and voltage are read back (``MEAS:CURR?``, ``MEAS:VOLT?``); the
  field is ``A @ I_measured`` and each axis's temperature is a lumped thermal model driven by the
  *measured* current (``I^2 R(T)``), so a supply that does not deliver what it was told shows up
  in the field, the temperature and the controller's tracking check. ``SYST:ERR?`` is read every
  ``error_poll_period_s``; an error there is a fault word of the reading.
* a timeout, a lost link or a garbled reply raises :class:`BackendDisconnected` at once, naming the
  axis, the resource and the command; the link is closed and every later call fails fast with the
  same reason (see :attr:`ScpiCoilBackend.axis_fault_reasons`) until :meth:`reconnect`.
* ``close``: 0 A and output off on every live link, then the links are closed.
"""

from __future__ import annotations

import math
import socket
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from tentacle_core.coil.backends.base import BackendDisconnected, BackendError, CoilBackend, CoilReading
from tentacle_core.coil.backends.scpi_models import ScpiModel, ScpiModelError, model_from_options
from tentacle_core.coil.helmholtz import CoilConfig
from tentacle_core.coil.thermal import ThermalModel

#: the most SYST:ERR? reads per poll (a supply that keeps reporting the same error must not stall us)
MAX_ERRORS_PER_POLL = 8
#: a commanded current this small keeps the relay where it is (no flip for a ramp that only touches zero)
RELAY_DEADBAND_A = 1e-4


def parse_number(reply: str, what: str) -> float:
    """One finite number out of a reply (``'+1.234E-03'``).

    Raises:
        ValueError: the reply is not one finite number.
    """
    value = float(reply.strip())
    if not math.isfinite(value):
        raise ValueError(f"{what}: {reply!r} is not finite")
    return value


def parse_error(reply: str) -> tuple[int, str]:
    """``'-222,"Data out of range"'`` -> (-222, 'Data out of range').

    Raises:
        ValueError: the reply does not start with an integer code.
    """
    code, _, text = reply.strip().partition(",")
    return int(code), text.strip().strip('"')


class ScpiLink:
    """One instrument over VISA: writes, queries, and every failure as a :class:`BackendError`."""

    def __init__(self, axis: str, resource: str, options: dict[str, Any]) -> None:
        self.axis, self.resource = axis, resource
        self.timeout_s = float(options.get("timeout_s", 0.5))
        if not (math.isfinite(self.timeout_s) and 0.0 < self.timeout_s <= 60.0):
            raise BackendError(f"scpi backend: timeout_s must be in (0, 60] s, got {self.timeout_s!r}")
        self.visa_library = str(options.get("visa_library", "@py"))
        self.read_termination = str(options.get("read_termination", "\n"))
        self.write_termination = str(options.get("write_termination", "\n"))
        self.baud_rate = int(options.get("baud_rate", 9600))
        self._manager: Any = None
        self._instrument: Any = None
        self.failure = ""  # why the link is down ("" while it works)

    @property
    def alive(self) -> bool:
        return self._instrument is not None and not self.failure

    def _where(self) -> str:
        return f"axis {self.axis} ({self.resource})"

    def open(self) -> None:
        """Open the VISA resource.

        Raises:
            BackendDisconnected: pyvisa is missing, or the resource cannot be opened.
        """
        self.close()
        try:
            import pyvisa
        except ImportError as exc:  # an optional dependency of the core
            raise BackendDisconnected(
                f"scpi backend needs pyvisa and pyvisa-py: pip install pyvisa pyvisa-py ({exc})"
            ) from exc
        try:
            self._manager = pyvisa.ResourceManager(self.visa_library)
            kwargs: dict[str, Any] = {
                "read_termination": self.read_termination,
                "write_termination": self.write_termination,
                "timeout": int(round(self.timeout_s * 1000)),
            }
            if self.resource.upper().startswith("ASRL"):
                kwargs["baud_rate"] = self.baud_rate
            self._instrument = self._manager.open_resource(self.resource, **kwargs)
        except Exception as exc:  # pyvisa raises VisaIOError, OSError, ValueError ... for a bad resource
            self._instrument = None
            self.failure = f"{self._where()}: cannot open the link ({type(exc).__name__}: {exc})"
            raise BackendDisconnected(self.failure) from exc
        self.failure = ""

    def close(self) -> None:
        """Close the resource (quietly: it may be gone already)."""
        instrument, self._instrument = self._instrument, None
        if instrument is not None:
            try:
                instrument.close()
            except Exception:  # a dead link may fail to close; it is dropped either way
                pass

    def _fail(self, why: str, exc: BaseException | None = None) -> BackendDisconnected:
        self.failure = f"{self._where()}: {why}"
        self.close()
        error = BackendDisconnected(self.failure)
        error.__cause__ = exc
        return error

    def _check(self) -> Any:
        if self.failure:
            raise BackendDisconnected(f"{self.failure} (reset the fault to reconnect)")
        if self._instrument is None:
            raise BackendDisconnected(f"{self._where()}: not connected")
        return self._instrument

    def _peer_closed(self) -> bool:
        """True when the link is a TCP socket that the other end has closed (EOF waiting)."""
        try:
            instrument = self._instrument
            sock = instrument.visalib.sessions[instrument.session].interface
            return bool(sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b"")
        except BlockingIOError:
            return False  # open, nothing to read: the supply is there but silent
        except Exception:  # not a socket session (serial, USB), or already reset
            return isinstance(sys.exc_info()[1], ConnectionError)

    def _io_error(self, command: str, exc: Exception) -> BackendDisconnected:
        from pyvisa import constants, errors

        if isinstance(exc, errors.VisaIOError) and exc.error_code == constants.StatusCode.error_timeout:
            if self._peer_closed():  # pyvisa-py reports a closed TCP socket as a timeout
                return self._fail(f"link lost during {command!r} (the supply closed the connection)", exc)
            return self._fail(f"no reply to {command!r} within {self.timeout_s:g} s (supply hung or off?)", exc)
        if isinstance(exc, UnicodeDecodeError):
            return self._fail(f"garbled reply to {command!r} (not text: {exc.object[:16]!r})", exc)
        return self._fail(f"link lost during {command!r} ({type(exc).__name__}: {exc})", exc)

    def write(self, command: str) -> None:
        """Send one line.

        Raises:
            BackendDisconnected: the link is down or the write failed.
        """
        instrument = self._check()
        try:
            instrument.write(command)
        except Exception as exc:  # every transport error is a lost link
            raise self._io_error(command, exc) from exc

    def query(self, command: str) -> str:
        """Send one line and read one reply line.

        Raises:
            BackendDisconnected: no reply in time, the link is down, or the reply is not text.
        """
        instrument = self._check()
        try:
            return str(instrument.query(command))
        except Exception as exc:  # every transport error is a lost link
            raise self._io_error(command, exc) from exc

    def query_number(self, command: str) -> float:
        """A query whose reply is one number.

        Raises:
            BackendDisconnected: as :meth:`query`, or the reply is not one finite number (garbled).
        """
        reply = self.query(command)
        try:
            return parse_number(reply, command)
        except ValueError as exc:
            raise self._fail(f"garbled reply to {command!r}: {reply[:40]!r} is not a number", exc) from exc


class ScpiCoilBackend(CoilBackend):
    """Programmable supplies over SCPI, one per axis (registry name ``"scpi"``).

    Raises (at construction):
        BackendError: bad options, a link that does not open, an instrument that is not the
            configured model, or errors in its queue after initialisation.
    """

    name = "scpi"

    def __init__(self, config: CoilConfig, options: dict[str, Any] | None = None) -> None:
        super().__init__(config, options)
        opt = self.options
        try:
            self.model: ScpiModel = model_from_options(opt)
        except ScpiModelError as exc:
            raise BackendError(str(exc)) from exc
        resources = opt.get("resources")
        if (
            not isinstance(resources, list)
            or len(resources) != self.n_axes
            or not all(isinstance(r, str) and r for r in resources)
        ):
            raise BackendError(
                f"scpi backend: backends.scpi.resources must list {self.n_axes} VISA resource string(s), one per axis "
                f"({', '.join(config.axis_names)}), e.g. TCPIP0::192.168.1.20::5025::SOCKET; got {resources!r}"
            )
        self.error_poll_period_s = float(opt.get("error_poll_period_s", 0.2))
        self.voltage_limited_fraction = float(opt.get("voltage_limited_fraction", 0.98))
        self.links = [ScpiLink(axis.name, res, opt) for axis, res in zip(config.axes, resources)]
        self.thermals = [ThermalModel(axis.thermal) for axis in config.axes]
        self.identities: list[str] = [""] * self.n_axes
        self.enabled = False
        self._targets_a = np.zeros(self.n_axes)  # what the controller asked for (signed)
        self._written_a: list[float | None] = [None] * self.n_axes  # the last setpoint sent (supply frame)
        self._relay_sign = [1] * self.n_axes
        self._relay_busy_until = [0.0] * self.n_axes  # no current is driven before this (relay settling)
        self._time_s: float | None = None
        self._last_error_poll_s = -math.inf
        self._supply_errors: list[list[str]] = [[] for _ in range(self.n_axes)]
        try:
            for i in range(self.n_axes):
                self._connect(i)
        except BackendError:
            self.close()
            raise

    # -- connection ------------------------------------------------------------------------------
    def _connect(self, i: int) -> None:
        """Open, identify and initialise axis ``i``'s instrument (output off, 0 A, relay normal)."""
        link, model, axis = self.links[i], self.model, self.config.axes[i]
        link.open()
        idn = link.query(model.identify).strip()
        missing = [word for word in model.idn_contains if word.upper() not in idn.upper()]
        if missing:
            link.close()
            raise BackendError(
                f"axis {axis.name} ({link.resource}): *IDN? says {idn!r}, which is not a {model.name} "
                f"(expected {' and '.join(model.idn_contains)} in it); check the resource or backends.scpi.model"
            )
        self.identities[i] = idn
        for command in model.init:
            link.write(command)
        link.write(model.voltage_limit.format(value=axis.supply.max_voltage_v))
        link.write(model.current_setpoint.format(value=0.0))
        link.write(model.output_off)
        if model.has_relay:
            link.write(model.polarity(+1))
        link.query(model.operation_complete)  # everything above was executed
        errors = self._drain_errors(i)
        if errors:
            raise BackendError(
                f"axis {axis.name} ({link.resource}): the supply refused its initialisation: {'; '.join(errors)} "
                "(a command of the model table it does not know?)"
            )
        self._written_a[i], self._relay_sign[i], self._relay_busy_until[i] = 0.0, 1, 0.0

    def reconnect(self) -> None:
        """Re-open every failed link: identify and initialise it again (the others are left alone).

        Raises:
            BackendError: a link still does not open, identify or initialise.
        """
        for i, link in enumerate(self.links):
            if not link.alive:
                self._connect(i)
        self.enabled = self.enabled and all(link.alive for link in self.links)

    @property
    def axis_fault_reasons(self) -> tuple[str, ...]:
        """Per axis, why its link is down or what its supply reported last ("" when healthy)."""
        return tuple(link.failure or "; ".join(errors) for link, errors in zip(self.links, self._supply_errors))

    def close(self) -> None:
        """0 A and output off on every live link, then close them all."""
        for link in self.links:
            if link.alive:
                try:
                    link.write(self.model.current_setpoint.format(value=0.0))
                    link.write(self.model.output_off)
                    link.query(self.model.operation_complete)
                except BackendError:
                    pass
            link.close()
        self.enabled = False

    # -- commands --------------------------------------------------------------------------------
    def enable(self) -> None:
        for link in self.links:
            link.write(self.model.output_on)
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False
        for link in self.links:
            link.write(self.model.output_off)

    def set_currents(self, currents_a: Sequence[float] | np.ndarray) -> None:
        values = np.asarray(currents_a, dtype=float).reshape(-1)
        if values.shape != (self.n_axes,) or not np.all(np.isfinite(values)):
            raise BackendError(f"scpi backend: set_currents needs {self.n_axes} finite currents, got {values.tolist()}")
        for i, axis in enumerate(self.config.axes):
            if not self.model.bipolar and not self.model.has_relay and values[i] < -RELAY_DEADBAND_A:
                raise BackendError(
                    f"axis {axis.name}: the {self.model.name} supply is unipolar and its table has no polarity_command, "
                    f"so it cannot make {values[i]:.3f} A; wire a polarity relay and give its command in backends.scpi.models"
                )
        self._targets_a = np.clip(values, [-a.supply.max_current_a for a in self.config.axes], None)
        for i in range(self.n_axes):
            self._drive(i)

    def _drive(self, i: int) -> None:
        """Send axis ``i`` its setpoint, or 0 A while its relay must (or did just) turn round."""
        model, target, now = self.model, float(self._targets_a[i]), self._now()
        if model.has_relay:
            wanted_sign = self._relay_sign[i] if abs(target) < RELAY_DEADBAND_A else (1 if target > 0 else -1)
            if wanted_sign != self._relay_sign[i] or now < self._relay_busy_until[i]:
                target = 0.0  # ramp to zero first; poll() flips the relay once the coil is at zero
            else:
                target = abs(target) if target * wanted_sign > 0 else 0.0
        # written every tick, changed or not: a supply that lost its setpoint (a brown-out) gets it again
        self.links[i].write(model.current_setpoint.format(value=target))
        self._written_a[i] = target

    def _flip_relay_if_due(self, i: int, measured_a: float) -> None:
        model, target = self.model, float(self._targets_a[i])
        if not model.has_relay or abs(target) < RELAY_DEADBAND_A:
            return
        wanted_sign = 1 if target > 0 else -1
        if wanted_sign == self._relay_sign[i] or abs(measured_a) >= model.relay_switch_below_a:
            return
        link = self.links[i]
        link.write(model.output_off)  # never switch the relay with the output live
        link.write(model.polarity(wanted_sign))
        if self.enabled:
            link.write(model.output_on)
        self._relay_sign[i] = wanted_sign
        self._relay_busy_until[i] = self._now() + model.relay_settle_s

    def _now(self) -> float:
        return self._time_s if self._time_s is not None else time.monotonic()

    # -- read-back --------------------------------------------------------------------------------
    def _drain_errors(self, i: int) -> list[str]:
        found = []
        for _ in range(MAX_ERRORS_PER_POLL):
            reply = self.links[i].query(self.model.error_query)
            try:
                code, text = parse_error(reply)
            except ValueError as exc:
                raise self.links[i]._fail(f"garbled reply to {self.model.error_query!r}: {reply[:40]!r}", exc) from exc
            if code == self.model.no_error_code:
                break
            word = f"error {code} {text!r}"
            if word in found:  # a standing error the supply repeats: once is enough
                break
            found.append(word)
        return found

    def poll(self, now_s: float) -> CoilReading:
        dt = 0.0 if self._time_s is None else max(0.0, now_s - self._time_s)
        self._time_s = now_s
        currents, voltages, temperatures, limited, faults = [], [], [], [], []
        read_errors = now_s - self._last_error_poll_s >= self.error_poll_period_s
        for i, (axis, link) in enumerate(zip(self.config.axes, self.links)):
            current = link.query_number(self.model.measure_current)
            voltage = link.query_number(self.model.measure_voltage)
            if self.model.has_relay:  # the supply measures its own (positive) output; the relay sets the sign
                sign = self._relay_sign[i]
                current, voltage = abs(current) * sign, abs(voltage) * sign
            if read_errors:
                self._supply_errors[i] = self._drain_errors(i)
            faults += [f"axis {axis.name}: {e}" for e in self._supply_errors[i]]
            thermal = self.thermals[i]
            thermal.step(current * current * axis.coil.resistance_at(thermal.temperature_c), dt)
            currents.append(current)
            voltages.append(voltage)
            temperatures.append(thermal.temperature_c)
            limited.append(abs(voltage) >= self.voltage_limited_fraction * axis.supply.max_voltage_v)
            if self.model.has_relay:
                self._flip_relay_if_due(i, current)
                self._drive(i)  # a relay that finished settling gets its current now
        if read_errors:
            self._last_error_poll_s = now_s
        field = self.calibration_matrix @ np.asarray(currents)
        self._last = CoilReading(
            time_s=now_s,
            currents_a=tuple(currents),
            field_vector_tesla=(float(field[0]), float(field[1]), float(field[2])),
            voltages_v=tuple(voltages),
            temperatures_c=tuple(temperatures),
            enabled=self.enabled,
            voltage_limited=tuple(limited),
            faults=tuple(faults),
        )
        return self._last
