"""`tentacle up`: config validation, clean shutdown, crash reporting — with the real node processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from tentacle_lab.launcher import LabConfigError, load_lab_config

REPO = Path(__file__).resolve().parents[2]
TENTACLE = str(Path(sys.executable).parent / "tentacle")


def write_lab(tmp_path: Path, body: str) -> Path:
    (tmp_path / "config").mkdir(exist_ok=True)
    lab = tmp_path / "config" / "lab.yaml"
    lab.write_text(textwrap.dedent(body))
    return lab


def test_shipped_lab_file_is_valid():
    config = load_lab_config()
    assert {n.name for n in config.nodes} >= {"coil_driver", "tentacle_design", "vision", "sim_camera"}
    assert all(n.params_file is not None and n.params_file.is_file() for n in config.nodes)


@pytest.mark.parametrize(
    "body, expected",
    [
        ("lab: {nodes: {ghost: {executable: ghost_node}}}", "lab.nodes.ghost.executable: unknown node executable"),
        (
            "lab: {nodes: {vision: {executable: vision_node, params_file: config/missing.yaml}}}",
            "lab.nodes.vision.params_file: no such file",
        ),
        ("lab: {nodes: {vision: {executable: vision_node, colour: red}}}", "lab.nodes.vision.colour: unknown key"),
        ("lab: {nodes: [vision\n", "malformed YAML"),
        ("other: 1\n", "missing mapping 'lab'"),
    ],
)
def test_bad_config_names_file_and_key(tmp_path, body, expected):
    lab = write_lab(tmp_path, body)
    with pytest.raises(LabConfigError, match=expected.replace("[", r"\[").replace(".", r"\.")) as info:
        load_lab_config(lab)
    assert str(lab) in str(info.value)


def test_bad_config_exits_nonzero_with_one_line(tmp_path):
    lab = write_lab(tmp_path, "lab: {nodes: {ghost: {executable: ghost_node}}}")
    proc = subprocess.run([TENTACLE, "up", "--config", str(lab)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(lab) in lines[0] and "lab.nodes.ghost.executable" in lines[0]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


class LabProcess:
    """`tentacle up` as a subprocess, with its output collected line by line by a reader thread."""

    def __init__(self, lab: Path):
        self.proc = subprocess.Popen(
            [TENTACLE, "up", "--config", str(lab)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read_all, daemon=True)
        self._reader.start()

    def _read_all(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def read(self) -> None:
        """Wait for the reader to reach the end of the output (after the process exited)."""
        if self.proc.poll() is not None:
            self._reader.join(timeout=5)

    def wait_for(self, needle: str, timeout_s: float) -> float:
        return self.wait_for_count(needle, 1, timeout_s)

    def wait_for_count(self, needle: str, count: int, timeout_s: float) -> float:
        start = time.monotonic()
        while time.monotonic() - start < timeout_s:
            if sum(needle in line for line in list(self.lines)) >= count:
                return time.monotonic() - start
            time.sleep(0.02)
        raise AssertionError(f"'{needle}' not seen within {timeout_s} s; output:\n" + "\n".join(self.lines[-40:]))


@pytest.mark.ros
def test_sigterm_stops_every_node_and_crash_is_reported(tmp_path):
    lab = write_lab(
        tmp_path,
        f"""
        lab:
          shutdown_timeout_s: 8.0
          nodes:
            vision:
              executable: vision_node
              params_file: {REPO / "config" / "vision.yaml"}
              restart: true
            coil_driver:
              executable: coil_driver_node
              params_file: {REPO / "config" / "coil_driver.yaml"}
    """,
    )
    up = LabProcess(lab)
    try:
        up.wait_for("all 2 nodes up", timeout_s=60)
        node_pids = _children(up.proc.pid)
        assert len(node_pids) == 2, up.lines

        # a crash is reported within 2 s, and the node is restarted as configured
        vision_pid = next(int(line.split("pid ")[1].split(")")[0]) for line in up.lines if "started vision" in line)
        t_kill = time.monotonic()
        os.kill(vision_pid, signal.SIGKILL)
        up.wait_for("node vision DIED (signal 9)", timeout_s=5)
        assert time.monotonic() - t_kill < 2.0
        up.wait_for("restarting vision", timeout_s=2)
        up.wait_for_count("up: vision", 2, timeout_s=60)
        node_pids = _children(up.proc.pid)

        up.proc.send_signal(signal.SIGTERM)
        assert up.proc.wait(timeout=30) == 0
        up.read()
        assert not any("Traceback" in line for line in up.lines), "\n".join(up.lines)
        assert "[tentacle up] all nodes stopped" in up.lines
        assert not [pid for pid in node_pids if _alive(pid)], "a node outlived the launcher"
    finally:
        if up.proc.poll() is None:
            up.proc.kill()


# -- one lab, one domain ------------------------------------------------------------------------


def test_the_environment_domain_wins_then_the_option_then_the_lab_file(tmp_path):
    from tentacle_lab.launcher import lab_domain

    lab = write_lab(tmp_path, "lab:\n  domain: 7\n  nodes:\n    coil_driver: {executable: coil_driver_node}\n")
    config = load_lab_config(lab)
    assert config.domain == 7
    assert lab_domain(config, None, {})[0] == 7
    assert lab_domain(config, 9, {})[0] == 9
    domain, source = lab_domain(config, 9, {"ROS_DOMAIN_ID": "12"})
    assert domain == 12 and "wins over domain 9" in source
    with pytest.raises(LabConfigError, match="ROS_DOMAIN_ID"):
        lab_domain(config, None, {"ROS_DOMAIN_ID": "lab"})
    bad = write_lab(tmp_path, "lab:\n  domain: 999\n  nodes:\n    coil_driver: {executable: coil_driver_node}\n")
    with pytest.raises(LabConfigError, match=r"lab.domain.*0\.\.232"):
        load_lab_config(bad)


def test_the_lab_record_names_the_running_lab_only_while_it_holds_the_domain(tmp_path):
    from tentacle_ros.dds import DomainInUse, claim_domain, running_lab

    record = tmp_path / "lab.json"
    domain = 200 + os.getpid() % 30
    with claim_domain(domain, tmp_path / "lab.yaml", record):
        found = running_lab(record)
        assert found is not None and found.domain == domain and found.pid == os.getpid()
        with pytest.raises(DomainInUse, match=rf"ROS domain {domain} is already used.*tentacle up --domain \d+"):
            claim_domain(domain, tmp_path / "lab.yaml", tmp_path / "other.json")
    assert running_lab(record) is None and not record.exists()


def test_a_second_lab_on_a_domain_in_use_is_refused_with_the_way_out(tmp_path):
    from tentacle_ros.dds import claim_domain

    lab = write_lab(
        tmp_path,
        f"""
        lab:
          nodes:
            coil_driver:
              executable: coil_driver_node
              params_file: {REPO / "config" / "coil_driver.yaml"}
    """,
    )
    domain = os.environ["ROS_DOMAIN_ID"]
    with claim_domain(int(domain), lab, tmp_path / "first.json"):
        proc = subprocess.run(
            [TENTACLE, "up", "--config", str(lab)],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "TENTACLE_LAB_RECORD": str(tmp_path / "second.json")},
        )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert f"ROS domain {domain} is already used by another lab on this machine" in proc.stderr
    assert "tentacle up --domain" in proc.stderr and "started" not in proc.stdout  # no node was started


def test_a_taken_viewer_port_leaves_the_viewer_out_and_says_how_to_move_it():
    import socket

    from tentacle_lab.launcher import VIEWER, _without_untakeable_viewer, viewer_address

    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        config = load_lab_config(view=True, view_port=port)
        assert viewer_address(next(n for n in config.nodes if n.name == VIEWER)) == ("127.0.0.1", port)
        without, note = _without_untakeable_viewer(config)
    assert VIEWER not in [n.name for n in without.nodes] and len(without.nodes) == len(config.nodes) - 1
    assert f"127.0.0.1:{port} is taken" in note and f"--view-port {port + 1}" in note
    kept, no_note = _without_untakeable_viewer(load_lab_config(view=True, view_port=0))
    assert VIEWER in [n.name for n in kept.nodes] and no_note == ""
