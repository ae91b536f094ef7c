"""A trial's recorder ends with the trial, however the trial ends, and leaves a bag outside readers read."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

pytestmark = pytest.mark.ros

#: a stand-in for `tentacle trial`: starts its recorder exactly as the trial does, then waits to be killed
PARENT = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from tentacle_lab.trial import start_recorder
    recorder = start_recorder(Path(sys.argv[1]), "children", 1)
    print(recorder.pid, flush=True)
    time.sleep(600)
    """
)


def _events_on_disk(bag: Path) -> int:
    """/trial/events messages the recorder has flushed into its (still open) bag so far."""
    from tentacle_core.bags import BagError, read_messages

    try:
        contents = read_messages(bag, tolerant=True)
    except (BagError, OSError):
        return 0
    return sum(m.topic == "/trial/events" for m in contents.messages)


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"
    except OSError:
        return True


def test_a_sigkilled_trial_takes_its_recorder_along_and_the_bag_reads(private_ros, tmp_path):
    from tentacle_msgs.msg import TrialEvent
    from tentacle_ros.qos import RELIABLE

    bag = tmp_path / "bag"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(bag)], stdout=subprocess.PIPE, text=True)
    try:
        recorder_pid = int(parent.stdout.readline())
        node = private_ros.node("children_publisher")
        events = node.create_publisher(TrialEvent, "/trial/events", RELIABLE)
        # the recorder is up when it has matched our publisher (discovery, then a reliable match)
        assert private_ros.spin_until(lambda: events.get_subscription_count() >= 1, 60.0), (
            "the recorder never subscribed"
        )
        for k in range(5):
            events.publish(TrialEvent(trial_id="children", event="setpoint", setpoint_index=k))
        # the recorder flushes every 0.5 s: on disk is on disk, however starved the recorder is
        assert private_ros.spin_until(lambda: _events_on_disk(bag) == 5, 120.0), "the recorder did not write the events"
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        end = time.monotonic() + 15.0
        while time.monotonic() < end and not _gone(recorder_pid):
            time.sleep(0.05)
        assert _gone(recorder_pid), "the recorder outlived the trial that started it"
    finally:
        if parent.poll() is None:
            parent.kill()
        if not _gone(recorder_pid):
            os.kill(recorder_pid, signal.SIGKILL)

    assert (bag / "metadata.yaml").is_file(), "the recorder did not close its bag"
    with AnyReader([bag]) as reader:
        indexes = [
            reader.deserialize(raw, conn.msgtype).setpoint_index
            for conn, _t, raw in reader.messages()
            if conn.topic == "/trial/events"
        ]
    assert indexes == [0, 1, 2, 3, 4]
    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        topics = [channel.topic for _schema, channel, _message in make_reader(f).iter_messages()]
    assert topics.count("/trial/events") == 5
