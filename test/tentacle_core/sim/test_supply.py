"""The supply simulator: its SCPI dialect, its coil physics against the analytic L/R response, its
faults, and the ``tentacle-sim-supply`` command as a process over a real socket."""

import math
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from tentacle_core.sim.supply import SimulatedSupply, SupplySimulator, models_from_coil_file


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def supply():
    clock = FakeClock()
    model = replace(models_from_coil_file()[0], current_noise_a=0.0, voltage_noise_v=0.0)
    return SimulatedSupply(model, clock=clock), clock


def test_dialect_long_forms_several_commands_a_line_and_the_error_queue(supply):
    s, _ = supply
    assert s.handle_line("*IDN?").startswith("KEPCO,BOP")
    assert s.handle_line("SOURce:CURRent:LEVel:IMMediate 1.5;:OUTPut:STATe ON") is None
    assert s.handle_line("CURR?;:OUTP?") == "1.5;1"
    assert s.handle_line("SYST:ERR?") == '0,"No error"'
    s.handle_line("CURR 99")  # beyond the supply's 5 A
    s.handle_line("FROB 1")
    assert s.handle_line("SYST:ERR?") == '-222,"Data out of range"'
    assert s.handle_line("SYSTem:ERRor:NEXT?") == '-113,"Undefined header"'
    assert s.handle_line("CURR?") == "1.5"  # the refused setpoint left the old one
    s.handle_line("*RST")
    assert s.handle_line("CURR?;:OUTP?") == "0;0"


def test_current_mode_follows_the_loop_and_compliance_gives_the_coils_l_over_r(supply):
    s, clock = supply
    m = s.model
    s.handle_line("OUTP ON;:CURR 2.0")
    clock.t = 5 * m.loop_time_constant_s  # regulating: first order with the loop's time constant
    s.advance()
    assert s.current_a == pytest.approx(2.0 * (1 - math.exp(-5)), rel=1e-3)
    # 5 V of compliance cannot drive 5 A through 4.8 ohm: the coil's own L/R rise towards 5 V / R
    s.handle_line("*RST;:VOLT 5;:OUTP ON")
    clock.t += 1.0
    s.advance()
    s.current_a = 0.0
    s.handle_line("CURR 5")
    tau = m.inductance_h / m.resistance_ohm
    clock.t += tau
    s.advance()
    assert s.current_a == pytest.approx(5.0 / m.resistance_ohm * (1 - math.exp(-1)), rel=1e-3)
    assert float(s.handle_line("MEAS:VOLT?")) == pytest.approx(5.0)


def test_output_off_discharges_the_coil(supply):
    s, clock = supply
    s.handle_line("OUTP ON;:CURR 3")
    clock.t = 1.0
    s.advance()
    s.handle_line("OUTP OFF")
    clock.t = 1.1
    assert abs(float(s.handle_line("MEAS:CURR?"))) < 1e-6
    assert s.handle_line("OUTP?") == "0"


def test_unipolar_supply_refuses_negative_and_its_relay_refuses_a_live_output():
    clock = FakeClock()
    s = SimulatedSupply(replace(models_from_coil_file(model="keysight_n6700")[0], current_noise_a=0.0), clock=clock)
    s.handle_line("CURR -1")
    assert s.handle_line("SYST:ERR?") == '-222,"Data out of range"'
    s.handle_line("OUTP ON;:OUTP:REL:POL REV")
    assert "-221" in s.handle_line("SYST:ERR?")
    s.handle_line("OUTP OFF;:OUTP:REL:POL REV;:OUTP ON;:CURR 1")
    clock.t = 0.1
    s.advance()
    assert s.current_a == pytest.approx(-1.0, rel=1e-3)  # the relay turned the coil's current round
    assert float(s.handle_line("MEAS:CURR?")) == pytest.approx(1.0, rel=1e-3)  # the supply's own output


def _query(sock_file, line: str) -> str:
    sock_file.write(line + "\n")
    sock_file.flush()
    return sock_file.readline().strip()


def test_every_fault_over_a_socket():
    sim = SupplySimulator(models_from_coil_file()).start()
    try:
        with socket.create_connection(("127.0.0.1", sim.ports[0]), timeout=0.5) as conn:
            f = conn.makefile("rw", newline="\n")
            assert _query(f, "*IDN?").startswith("KEPCO")
            sim.inject("garbage")
            conn.sendall(b"MEAS:CURR?\n")
            garbled = conn.recv(64)
            assert garbled.startswith(b"\xff")
            sim.inject("error-queue")
            assert _query(f, "SYST:ERR?").startswith("301,")
            sim.inject("hang")
            conn.sendall(b"*IDN?\n")
            with pytest.raises(TimeoutError):
                conn.recv(64)
            sim.clear()
            assert _query(f, "*IDN?").startswith("KEPCO")  # the hung question is gone, the next one answered
            sim.inject("drop")
            assert conn.recv(64) == b""  # closed by the supply
        sim.clear()
        with socket.create_connection(("127.0.0.1", sim.ports[0]), timeout=0.5) as conn:
            assert _query(conn.makefile("rw", newline="\n"), "OUTP?") == "0"
    finally:
        sim.stop()


def test_the_command_line_supply_with_a_timed_hang():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    exe = Path(sys.executable).parent / "tentacle-sim-supply"
    proc = subprocess.Popen(
        [str(exe), "--port", str(port), "--fault", "hang", "--fault-after", "1.0", "--fault-for", "1.5"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert f"TCPIP0::127.0.0.1::{port}::SOCKET" in proc.stdout.readline()
        with socket.create_connection(("127.0.0.1", port), timeout=0.5) as conn:
            f = conn.makefile("rw", newline="\n")
            assert _query(f, "*IDN?").startswith("KEPCO")
            assert "fault hang on" in proc.stdout.readline()
            conn.sendall(b"*IDN?\n")
            with pytest.raises(TimeoutError):
                conn.recv(64)
            assert "fault hang off" in proc.stdout.readline()
            deadline = time.monotonic() + 5.0
            answer = ""
            while not answer and time.monotonic() < deadline:
                answer = _query(f, "OUTP?")
            assert answer == "0"
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0


def test_coil_file_errors_name_the_key(tmp_path):
    from tentacle_core.sim.supply import SupplyConfigError

    bad = tmp_path / "coil.yaml"
    bad.write_text("axes:\n  - name: y\n    coil: {resistance_ohm: -1, inductance_h: 0.04}\n")
    with pytest.raises(SupplyConfigError, match=r"axes\[0\].coil.resistance_ohm"):
        models_from_coil_file(bad)
    with pytest.raises(SupplyConfigError, match="unknown supply model"):
        models_from_coil_file(model="nope")
