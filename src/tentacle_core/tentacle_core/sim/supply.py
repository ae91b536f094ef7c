"""A simulated programmable coil supply that speaks SCPI over TCP (``tentacle-sim-supply``).

One instrument per coil axis, each on its own TCP port (``TCPIP0::host::port::SOCKET`` to VISA).
Lines end in ``\\n``; several commands may share a line separated by ``;`` and the replies of the
queries on a line come back on one line, separated by ``;`` (IEEE 488.2). Long and short forms are
both understood (``SOURce:CURRent:LEVel:IMMediate`` = ``CURR``).

The model of each instrument, in its own terms (it reads the coil file itself and shares no code
with the driver that talks to it):

* a current-mode supply regulates the coil current ``I`` towards its setpoint with a loop time
  constant ``loop_time_constant_s``: it applies ``V = R I + L (I_set - I) / tau_loop``, clipped to
  the compliance voltage set by ``VOLT`` (and to [0, V] for a unipolar supply); the coil obeys
  ``L dI/dt = V - R I`` (exact exponential updates in sub-steps of at most 0.1 ms). Voltage-limited,
  the current slews at the coil's own L/R rate.
* output off: the supply drives the current to zero the same way (it discharges the coil), then
  holds 0 V.
* ``MEAS:CURR?`` / ``MEAS:VOLT?`` are the true values plus Gaussian noise. A unipolar supply behind
  a polarity relay measures its own (positive) output; ``OUTP:REL:POL NORM|REV`` turns the relay,
  refused with the output on, and a flip with more than ``relay_hot_switch_a`` flowing is counted
  in :attr:`SimulatedSupply.relay_hot_switches` (it would weld the contacts).
* ``SYST:ERR?`` pops the error queue (``0,"No error"`` when empty).

Faults (``--fault KIND``, optionally ``--fault-after S`` and ``--fault-for S``; or
:meth:`SupplySimulator.inject` in a test): ``hang`` reads commands and never answers, ``drop``
closes every connection and refuses new ones, ``garbage`` answers queries with garbled bytes,
``error-queue`` keeps a device error (over-temperature of the output stage) in the error queue.
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import socketserver
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.config import CONFIG_DIR, read_yaml_file

FAULTS = ("hang", "drop", "garbage", "error-queue")
MODELS = ("kepco_bop", "keysight_n6700")
NO_ERROR = '0,"No error"'
#: SCPI long-form mnemonics -> short forms (the parser accepts either, any case)
_SHORT = {
    "SOURCE": "SOUR",
    "CURRENT": "CURR",
    "VOLTAGE": "VOLT",
    "LEVEL": "LEV",
    "IMMEDIATE": "IMM",
    "MEASURE": "MEAS",
    "OUTPUT": "OUTP",
    "SYSTEM": "SYST",
    "ERROR": "ERR",
    "FUNCTION": "FUNC",
    "STATE": "STAT",
    "RELAY": "REL",
    "POLARITY": "POL",
    "SCALAR": "SCAL",
}
#: nodes that may be left out (SCPI's [optional] mnemonics)
_OPTIONAL = {"LEV", "IMM", "STAT", "NEXT", "SCAL"}


class SupplyConfigError(ValueError):
    """The coil file lacks what the simulator needs; the message names the key."""


@dataclass(frozen=True)
class SupplyModel:
    """One instrument's electrical model (SI units)."""

    axis: str
    resistance_ohm: float
    inductance_h: float
    max_voltage_v: float
    max_current_a: float
    bipolar: bool = True
    idn: str = "KEPCO,BOP 36-6M,SIM0001,4.0-sim"
    loop_time_constant_s: float = 0.002
    current_noise_a: float = 0.0005
    voltage_noise_v: float = 0.005
    relay_hot_switch_a: float = 0.05


def models_from_coil_file(
    path: Path | None = None, model: str = "kepco_bop", current_noise_a: float = 0.0005
) -> list[SupplyModel]:
    """One :class:`SupplyModel` per axis of the coil file (its winding's R and L, its supply's limits).

    Raises:
        SupplyConfigError: a key is missing or not a positive number, or ``model`` is unknown.
    """
    if model not in MODELS:
        raise SupplyConfigError(f"unknown supply model {model!r}: expected one of {', '.join(MODELS)}")
    file = path or CONFIG_DIR / "coil.yaml"
    data = read_yaml_file(file, "coil file", SupplyConfigError)
    axes = data.get("axes") if isinstance(data, dict) else None
    if not isinstance(axes, list) or not axes:
        raise SupplyConfigError(f"{file}: 'axes' must be a non-empty list")
    out = []
    for i, axis in enumerate(axes):

        def number(section: str, key: str, axis: Any = axis, i: int = i) -> float:
            value = (axis.get(section) or {}).get(key) if isinstance(axis, dict) else None
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise SupplyConfigError(f"{file}: axes[{i}].{section}.{key} must be a positive number, got {value!r}")
            return float(value)

        name = str(axis.get("name", f"axis{i}")) if isinstance(axis, dict) else f"axis{i}"
        serial = f"SIM{i + 1:04d}"
        idn = (
            f"KEPCO,BOP 36-6M,{serial},4.0-sim"
            if model == "kepco_bop"
            else f"Keysight Technologies,N6762A,{serial},sim"
        )
        out.append(
            SupplyModel(
                axis=name,
                resistance_ohm=number("coil", "resistance_ohm"),
                inductance_h=number("coil", "inductance_h"),
                max_voltage_v=number("supply", "max_voltage_v"),
                max_current_a=number("supply", "max_current_a"),
                bipolar=model == "kepco_bop",
                idn=idn,
                current_noise_a=current_noise_a,
            )
        )
    return out


@dataclass
class _Reply:
    text: str | None  # None: the command has no reply


class SimulatedSupply:
    """One instrument: its state, its physics and its command interpreter (thread-safe)."""

    def __init__(self, model: SupplyModel, seed: int = 0, clock: Callable[[], float] = time.monotonic) -> None:
        self.model = model
        self.clock = clock
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self.relay_hot_switches = 0
        self.relay_flips: list[tuple[float, float]] = []  # (time_s, |I| at the flip)
        self.commands_seen = 0
        self._reset_state()
        self.current_a = 0.0  # true coil current (the coil keeps it across *RST)
        self.voltage_v = 0.0
        self._time_s = clock()
        self.device_error: str | None = None  # a standing device error (the error-queue fault)

    def _reset_state(self) -> None:
        self.output_on = False
        self.setpoint_a = 0.0
        self.compliance_v = self.model.max_voltage_v
        self.mode = "CURR"
        self.relay_sign = 1
        self.errors: deque[str] = deque(maxlen=16)

    # -- physics -------------------------------------------------------------------------------
    def advance(self) -> None:
        """Integrate the coil and the supply's current loop up to now."""
        now = self.clock()
        dt, self._time_s = now - self._time_s, now
        if dt <= 0.0:
            return
        m = self.model
        n = min(max(1, math.ceil(dt / 1e-4)), 20_000)
        h = dt / n
        target = (self.setpoint_a if self.output_on else 0.0) * (1 if m.bipolar else self.relay_sign)
        for _ in range(n):
            demand = (
                m.resistance_ohm * self.current_a + m.inductance_h * (target - self.current_a) / m.loop_time_constant_s
            )
            if m.bipolar:
                v = min(max(demand, -self.compliance_v), self.compliance_v)
            else:  # the supply's own terminals are unipolar; the relay turns them round
                v = self.relay_sign * min(max(self.relay_sign * demand, 0.0), self.compliance_v)
            if v == demand:  # regulating: first order towards the target with the loop's time constant
                self.current_a = target + (self.current_a - target) * math.exp(-h / m.loop_time_constant_s)
            else:  # at compliance: the coil's own L/R response
                final, tau = v / m.resistance_ohm, m.inductance_h / m.resistance_ohm
                self.current_a = final + (self.current_a - final) * math.exp(-h / tau)
            self.voltage_v = v
        if not self.output_on and abs(self.current_a) < 1e-6:
            self.voltage_v = 0.0

    # -- the interpreter ------------------------------------------------------------------------
    def handle_line(self, line: str) -> str | None:
        """Execute one line (commands separated by ';'); the joined replies of its queries, or None."""
        replies = []
        with self._lock:
            self.advance()
            for command in line.split(";"):
                command = command.strip()
                if not command:
                    continue
                self.commands_seen += 1
                reply = self._execute(command)
                if reply.text is not None:
                    replies.append(reply.text)
        return ";".join(replies) if replies else None

    def _error(self, code: int, text: str) -> _Reply:
        self.errors.append(f'{code},"{text}"')
        return _Reply(None)

    @staticmethod
    def _canonical(header: str) -> str:
        query = header.endswith("?")
        nodes = [n for n in header.rstrip("?").lstrip(":").upper().split(":") if n]
        nodes = [_SHORT.get(n, n) for n in nodes]
        nodes = [n for n in nodes if n not in _OPTIONAL]
        if nodes and nodes[0] == "SOUR":
            nodes = nodes[1:]
        return ":".join(nodes) + ("?" if query else "")

    def _number(self, argument: str, low: float, high: float) -> float | None:
        try:
            value = float(argument)
        except ValueError:
            self._error(-104, "Data type error")
            return None
        if not math.isfinite(value) or not low <= value <= high:
            self._error(-222, "Data out of range")
            return None
        return value

    def _execute(self, command: str) -> _Reply:
        header, _, argument = command.partition(" ")
        key, argument, m = self._canonical(header), argument.strip(), self.model
        if key == "*IDN?":
            return _Reply(m.idn)
        if key == "*RST":
            self._reset_state()
            return _Reply(None)
        if key == "*CLS":
            self.errors.clear()
            return _Reply(None)
        if key == "*OPC?":
            return _Reply("1")
        if key == "FUNC:MODE":
            if argument.upper() not in ("CURR", "CURRENT", "VOLT", "VOLTAGE"):
                return self._error(-224, "Illegal parameter value")
            self.mode = argument.upper()[:4]
            return _Reply(None)
        if key == "VOLT":
            value = self._number(argument, 0.0 if not m.bipolar else -m.max_voltage_v, m.max_voltage_v)
            if value is not None:
                self.compliance_v = abs(value)
            return _Reply(None)
        if key == "CURR":
            low = -m.max_current_a if m.bipolar else 0.0
            value = self._number(argument, low, m.max_current_a)
            if value is not None:
                self.setpoint_a = value
            return _Reply(None)
        if key == "CURR?":
            return _Reply(f"{self.setpoint_a:.6g}")
        if key == "VOLT?":
            return _Reply(f"{self.compliance_v:.6g}")
        if key == "OUTP":
            state = argument.upper()
            if state not in ("ON", "OFF", "1", "0"):
                return self._error(-224, "Illegal parameter value")
            self.output_on = state in ("ON", "1")
            return _Reply(None)
        if key == "OUTP?":
            return _Reply("1" if self.output_on else "0")
        if key == "MEAS:CURR?":
            measured = self.current_a if m.bipolar else self.relay_sign * self.current_a
            return _Reply(f"{measured + m.current_noise_a * self._rng.standard_normal():.6e}")
        if key == "MEAS:VOLT?":
            measured = self.voltage_v if m.bipolar else self.relay_sign * self.voltage_v
            return _Reply(f"{measured + m.voltage_noise_v * self._rng.standard_normal():.6e}")
        if key == "OUTP:REL:POL" and not m.bipolar:
            return self._polarity(argument.upper())
        if key == "OUTP:REL:POL?" and not m.bipolar:
            return _Reply("NORM" if self.relay_sign > 0 else "REV")
        if key == "SYST:ERR?":
            if self.errors:
                return _Reply(self.errors.popleft())
            return _Reply(self.device_error or NO_ERROR)
        return self._error(-113, "Undefined header")

    def _polarity(self, state: str) -> _Reply:
        if state not in ("NORM", "NORMAL", "REV", "REVERSE"):
            return self._error(-224, "Illegal parameter value")
        sign = 1 if state.startswith("NORM") else -1
        if sign == self.relay_sign:
            return _Reply(None)
        if self.output_on:
            return self._error(-221, "Settings conflict; output must be off to change the relay")
        self.relay_flips.append((self.clock(), abs(self.current_a)))
        if abs(self.current_a) > self.model.relay_hot_switch_a:
            self.relay_hot_switches += 1
            self._error(310, "Relay switched under load")
        self.relay_sign = sign
        return _Reply(None)

    # -- for tests and the benchmark -------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """The true state now (what a clamp meter on the coil would read)."""
        with self._lock:
            self.advance()
            return {
                "current_a": self.current_a,
                "voltage_v": self.voltage_v,
                "output_on": self.output_on,
                "setpoint_a": self.setpoint_a,
                "relay_sign": self.relay_sign,
                "relay_hot_switches": self.relay_hot_switches,
            }


@dataclass
class _FaultState:
    kind: str = ""
    connections: list[socket.socket] = field(default_factory=list)


class _Handler(socketserver.StreamRequestHandler):
    server: _InstrumentServer

    def handle(self) -> None:
        server = self.server
        if server.fault.kind == "drop":
            return
        server.fault.connections.append(self.connection)
        try:
            for raw in self.rfile:
                if server.fault.kind == "drop":
                    return
                reply = server.supply.handle_line(raw.decode("ascii", errors="replace"))
                kind = server.fault.kind
                if reply is None or kind == "hang":
                    continue
                if kind == "garbage":
                    self.wfile.write(b"\xff\x13#" + bytes(reversed(reply.encode()))[:5] + b"%\xfe\n")
                else:
                    self.wfile.write(reply.encode("ascii") + b"\n")
        except OSError:
            return
        finally:
            if self.connection in server.fault.connections:
                server.fault.connections.remove(self.connection)


class _InstrumentServer(socketserver.ThreadingTCPServer):
    allow_reuse_address = True
    daemon_threads = True

    def __init__(self, address: tuple[str, int], supply: SimulatedSupply, fault: _FaultState) -> None:
        super().__init__(address, _Handler)
        self.supply, self.fault = supply, fault


class SupplySimulator:
    """Every axis's simulated instrument, each served on its own TCP port (port 0: any free one).

    Args:
        models: one per axis (see :func:`models_from_coil_file`).
        host: the address to listen on.
        ports: one per axis; or a single first port, the others following it.
    """

    def __init__(self, models: Sequence[SupplyModel], host: str = "127.0.0.1", ports: Sequence[int] = (0,)) -> None:
        if not models:
            raise SupplyConfigError("the simulator needs at least one axis")
        self.supplies = [SimulatedSupply(m, seed=i) for i, m in enumerate(models)]
        self._faults = [_FaultState() for _ in models]
        first = ports[0] if ports else 0
        wanted = list(ports) if len(ports) == len(models) else [first + i if first else 0 for i in range(len(models))]
        self._servers = [_InstrumentServer((host, p), s, f) for p, s, f in zip(wanted, self.supplies, self._faults)]
        self.host = host
        self._threads: list[threading.Thread] = []

    @property
    def ports(self) -> list[int]:
        return [int(s.server_address[1]) for s in self._servers]

    @property
    def resources(self) -> list[str]:
        """The VISA resource strings of the instruments, in axis order."""
        return [f"TCPIP0::{self.host}::{p}::SOCKET" for p in self.ports]

    def start(self) -> SupplySimulator:
        """Serve in background threads; returns self."""
        for server in self._servers:
            thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        """Stop serving and close every connection."""
        for server, fault in zip(self._servers, self._faults):
            server.shutdown()
            server.server_close()
            self._close_connections(fault)

    @staticmethod
    def _close_connections(fault: _FaultState) -> None:
        for conn in list(fault.connections):
            try:
                conn.shutdown(socket.SHUT_RDWR)
                conn.close()
            except OSError:
                pass
        fault.connections.clear()

    def inject(self, kind: str, axis: int | None = None) -> None:
        """Make the instruments (all, or one axis) misbehave until :meth:`clear`.

        Raises:
            ValueError: unknown kind.
        """
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}: expected one of {', '.join(FAULTS)}")
        for i, (fault, supply) in enumerate(zip(self._faults, self.supplies)):
            if axis is not None and i != axis:
                continue
            fault.kind = kind
            if kind == "drop":
                self._close_connections(fault)
            if kind == "error-queue":
                supply.device_error = '301,"Output stage over temperature"'

    def clear(self) -> None:
        """End every fault: the instruments answer again (a dropped link must be reopened)."""
        for fault, supply in zip(self._faults, self.supplies):
            fault.kind = ""
            supply.device_error = None


def _serve_child(coil_file: str | None, model: str, conn: Any) -> None:
    """The child of :class:`SimulatorProcess`: serve, and obey the parent's pipe."""
    sim = SupplySimulator(models_from_coil_file(Path(coil_file) if coil_file else None, model)).start()
    conn.send(sim.resources)
    while True:
        command, argument = conn.recv()
        if command == "stop":
            break
        if command == "inject":
            sim.inject(argument)
            conn.send(None)
        elif command == "clear":
            sim.clear()
            conn.send(None)
        elif command == "snapshot":
            conn.send([s.snapshot() for s in sim.supplies])
    sim.stop()


class SimulatorProcess:
    """A :class:`SupplySimulator` in a process of its own, steered through a pipe.

    In the same process as the driver under test, the simulator's socket threads share one GIL with
    the driver's executor threads; on a loaded machine a reply can then wait longer than the
    driver's timeout. A process of its own answers like an instrument would.
    """

    def __init__(self, coil_file: Path | None = None, model: str = "kepco_bop") -> None:
        import multiprocessing

        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=_serve_child, args=(str(coil_file) if coil_file else None, model, child), daemon=True
        )
        self._process.start()
        if not self._conn.poll(60.0):
            self._process.kill()
            raise SupplyConfigError("the simulator process did not start within 60 s")
        self.resources: list[str] = self._conn.recv()

    def _call(self, command: str, argument: str = "") -> Any:
        self._conn.send((command, argument))
        if not self._conn.poll(30.0):
            raise TimeoutError(f"the simulator process did not answer {command!r}")
        return self._conn.recv()

    def inject(self, kind: str) -> None:
        """See :meth:`SupplySimulator.inject` (all axes)."""
        self._call("inject", kind)

    def clear(self) -> None:
        self._call("clear")

    def snapshots(self) -> list[dict[str, Any]]:
        """Each instrument's true state (:meth:`SimulatedSupply.snapshot`)."""
        return list(self._call("snapshot"))

    def stop(self) -> None:
        if self._process.is_alive():
            self._conn.send(("stop", ""))
            self._process.join(timeout=10.0)
        if self._process.is_alive():
            self._process.kill()


def main(argv: list[str] | None = None) -> int:
    """Console script ``tentacle-sim-supply``: serve until SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(prog="tentacle-sim-supply", description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=5025, help="TCP port of the first axis (the next axes follow)")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--coil-config", type=Path, default=None, help="coil file (default config/coil.yaml)")
    parser.add_argument("--model", choices=MODELS, default="kepco_bop", help="which supply to be")
    parser.add_argument("--current-noise-a", type=float, default=0.0005, help="1-sigma read-back noise, A")
    parser.add_argument("--fault", choices=FAULTS, default=None, help="misbehave (see the module docstring)")
    parser.add_argument("--fault-after", type=float, default=0.0, help="start the fault this long after start, s")
    parser.add_argument("--fault-for", type=float, default=0.0, help="end the fault after this long (0: never), s")
    args = parser.parse_args(argv)
    try:
        models = models_from_coil_file(args.coil_config, args.model, args.current_noise_a)
        sim = SupplySimulator(models, args.host, [args.port]).start()
    except (SupplyConfigError, OSError) as exc:
        print(f"tentacle-sim-supply: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    for model, resource in zip(models, sim.resources):
        print(f"tentacle-sim-supply: axis {model.axis} ({args.model}) on {resource}", flush=True)
    if args.fault:
        if not stop.wait(args.fault_after):
            sim.inject(args.fault)
            print(f"tentacle-sim-supply: fault {args.fault} on", flush=True)
            if args.fault_for > 0 and not stop.wait(args.fault_for):
                sim.clear()
                print(f"tentacle-sim-supply: fault {args.fault} off", flush=True)
    stop.wait()
    sim.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
