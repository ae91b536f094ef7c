"""Chaos: the real lab (`tentacle up`), a real trial (`tentacle trial --scenario single-ramp`), and a node
killed or stopped a few setpoints in. Each case ends with the trial non-zero and naming the node, the
coil at zero, a bag that outside readers (rosbags, the ``mcap`` library) read, and a lab that runs
the next trial to the end without being restarted.

Slow: one trial takes 30 s on a quiet 2-core machine and several minutes on a loaded one.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

pytestmark = [pytest.mark.slow, pytest.mark.ros]

TENTACLE = str(Path(sys.executable).parent / "tentacle")
#: the trial is killed into once it reports this setpoint (of 11)
KILL_AT = "setpoint 3/11"
#: the issue's target for a lost vision node: the trial has ended, naming it, this long after the kill
VISION_TARGET_S = 5.0


class Output:
    """A process's output, collected line by line by a reader thread."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc, self.lines = proc, []
        self.times: list[float] = []  # when each line arrived (time.monotonic)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.times.append(time.monotonic())
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, needle: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in list(self.lines):
                if needle in line:
                    return line
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"'{needle}' not seen within {timeout_s} s:\n" + "\n".join(self.lines[-40:]))

    def timeline(self, since: float) -> str:
        """The lines from ``since`` on, each with its time after ``since`` (where a slow ending spent its time)."""
        return "\n".join(f"{t - since:+6.2f} s  {ln}" for t, ln in zip(self.times, self.lines) if t >= since - 0.5)

    def count(self, needle: str) -> int:
        return sum(needle in line for line in list(self.lines))

    def finish(self) -> None:
        self._reader.join(timeout=10)


def _popen(args: list[str], env: dict[str, str]) -> Output:
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**env, "PYTHONUNBUFFERED": "1"}
    )
    return Output(proc)


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Output, dict[str, str]]]:
    folder = tmp_path_factory.mktemp("chaos")
    env = dict(os.environ)  # the test's ROS domain (conftest) and its own runs/lab.json
    env["TENTACLE_LAB_RECORD"] = str(folder / "lab.json")
    up = _popen([TENTACLE, "up", "--no-view", "--config", str(_light_lab(folder))], env)
    try:
        up.wait_for("nodes up; Ctrl-C stops the lab", 240.0)
        yield up, env
    finally:
        up.proc.send_signal(signal.SIGINT)
        try:
            up.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            up.proc.kill()
        up.finish()


def _light_lab(folder: Path) -> Path:
    """The shipped lab with a 640x480 camera: the test is about failing safely, and a loaded machine
    keeps up with a small frame (the vision node measures every frame)."""
    import yaml

    repo = Path(__file__).resolve().parents[2]
    camera = yaml.safe_load((repo / "config" / "sim_camera.yaml").read_text())
    camera["sim_camera"]["ros__parameters"].update(width_px=640, height_px=480, px_per_m=10000.0)
    (folder / "config").mkdir()
    (folder / "config" / "sim_camera.yaml").write_text(yaml.safe_dump(camera))
    lab = yaml.safe_load((repo / "config" / "lab.yaml").read_text())
    for name, node in lab["lab"]["nodes"].items():
        node["params_file"] = (
            str(folder / "config" / "sim_camera.yaml") if name == "sim_camera" else str(repo / node["params_file"])
        )
    lab["lab"]["view"] = False
    lab["lab"].pop("view_params_file", None)
    (folder / "config" / "lab.yaml").write_text(yaml.safe_dump(lab))
    return folder / "config" / "lab.yaml"


def _pid_of(up: Output, node: str) -> int:
    line = [ln for ln in up.lines if f"started {node} (pid" in ln][-1]
    return int(re.search(r"pid (\d+)", line).group(1))  # type: ignore[union-attr]


def _trial(env: dict[str, str], runs: Path) -> Output:
    return _popen([TENTACLE, "trial", "--scenario", "single-ramp", "--runs-dir", str(runs)], env)


def _bag_reads(runs: Path) -> tuple[list[str], int]:
    """The trial's events as read by rosbags, and the message count the ``mcap`` library reads."""
    (bag,) = runs.iterdir()
    with AnyReader([bag]) as reader:
        events = [
            reader.deserialize(raw, conn.msgtype).event
            for conn, _t, raw in reader.messages()
            if conn.topic == "/trial/events"
        ]
    (storage,) = bag.glob("*.mcap")
    with open(storage, "rb") as f:
        count = sum(1 for _ in make_reader(f).iter_messages())
    return events, count


CASES = {
    # node: (how it is hit, what the reason must say)
    "vision": (signal.SIGKILL, r"^tentacle trial: vision lost at setpoint \d+/11 \(the lab saw it die: signal 9"),
    "sim_camera": (signal.SIGSTOP, r"^tentacle trial: sim_camera stalled at setpoint \d+/11 \(no /camera/camera_info"),
    "coil_driver": (signal.SIGKILL, r"^tentacle trial: coil_driver lost at setpoint \d+/11"),
    "recorder": (signal.SIGKILL, r"^tentacle trial: recorder stopped at setpoint \d+/11 \(killed by signal 9\)"),
}


@pytest.mark.parametrize("node", list(CASES))
def test_a_node_lost_mid_trial_ends_it_safely_and_the_next_trial_succeeds(lab, node, tmp_path):
    up, env = lab
    how, reason = CASES[node]
    if node != "recorder":  # a node the lab restarted in the previous case must be up again
        up.wait_for(f"up: {node}", 120.0)
    ups_before = up.count(f"up: {node} ")
    trial = _trial(env, tmp_path / "hit")
    try:
        trial.wait_for(KILL_AT, 600.0)
    except AssertionError as exc:  # the lab's side of the story too
        raise AssertionError(f"{exc}\n-- the lab:\n" + "\n".join(up.lines[-40:])) from None
    pid = (
        int(subprocess.run(["pgrep", "-f", f"record -o {tmp_path / 'hit'}"], capture_output=True, text=True).stdout)
        if node == "recorder"
        else _pid_of(up, node)
    )
    t_hit = time.monotonic()
    os.kill(pid, how)
    try:
        code = trial.proc.wait(timeout=60)
        ended_s = time.monotonic() - t_hit
    finally:
        if how == signal.SIGSTOP:
            os.kill(pid, signal.SIGCONT)
    trial.finish()
    last = [ln for ln in trial.lines if ln.startswith("tentacle trial:")][-1]
    assert code == 1 and re.match(reason, last), "\n".join(trial.lines[-30:])
    if node == "vision":
        timeline = f"-- the trial after the kill:\n{trial.timeline(t_hit)}\n-- the lab:\n{up.timeline(t_hit)}"
        print(f"vision killed: the trial ended {ended_s:.2f} s later\n{timeline}")
        assert ended_s < VISION_TARGET_S, f"the trial ended {ended_s:.1f} s after the kill\n{timeline}"
    if node != "coil_driver":  # a killed driver cannot be asked; its successor starts at zero
        zero_s = float(re.search(r"field at zero (\d+\.\d) s after the trial noticed", last).group(1))  # type: ignore[union-attr]
        assert zero_s <= 2.0, last
    if node != "recorder":  # a SIGKILLed recorder leaves a cut bag (`tentacle bag repair` mends it)
        events, count = _bag_reads(tmp_path / "hit")
        assert events[0] == "start" and events[-1] == "error" and count > 0, events
    else:
        from tentacle_core.bags import read_messages

        contents = read_messages(next((tmp_path / "hit").iterdir()), tolerant=True)
        assert contents.topics, "nothing recovered from the recorder's cut bag"

    # the lab comes back (the launcher restarts the node) and the next trial runs to its end
    if node not in ("recorder", "sim_camera"):
        up.wait_for(f"restarting {node}", 10.0)
        end = time.monotonic() + 180.0
        while up.count(f"up: {node} ") < ups_before + 1 and time.monotonic() < end:
            time.sleep(0.2)
        assert up.count(f"up: {node} ") > ups_before, f"{node} did not come back:\n" + "\n".join(up.lines[-30:])
    nxt = _trial(env, tmp_path / "next")
    assert nxt.proc.wait(timeout=900) == 0, "\n".join(nxt.lines[-30:])
    nxt.finish()
    events, _count = _bag_reads(tmp_path / "next")
    assert events.count("settled") == 11 and "error" not in events
