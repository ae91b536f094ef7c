"""Benchmark: recording a trial's topics without loss, and the time to analyse the bag.

A publisher process sends 30 fps 1280x720 mono8 frames plus the other trial topics at their rates
(field 50 Hz, coil state 10 Hz, deflections 30 Hz, trial events) for 60 s (``--quick``: 10 s); the
recorder runs as its own process (``python -m tentacle_lab.recorder``) and is stopped with SIGINT.
Published and recorded counts are compared per topic; then ``tentacle_lab.analysis.analyze`` on the
bag is timed (target <= 5 s for a 60 s bag).

``--viewer`` runs the viewer bridge (``tentacle view``) with a Foxglove client subscribed to every
channel during the recording (``bench.viewer`` reports that run).

Writes bench/results/bags.json and bench/results/bags.png.
``.venv/bin/python -m bench.bags [--quick] [--camera-qos sensor|reliable] [--viewer]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
REQUESTED_DX_M = [0.002, 0.006, 0.005]
MEASURED_SCALE = 1.05  # the publisher's "measured" deflections are 5 % above the request


def publish(counts_file: Path, duration_s: float, width: int, height: int, fps: float, camera_qos: str) -> int:
    """The publisher process: sends the topics on schedule, then writes its counts."""
    from tentacle_ros.dds import configure_environment

    configure_environment()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3
    from sensor_msgs.msg import Image, MagneticField

    from tentacle_msgs.msg import CoilState, SegmentDeflections, TrialEvent
    from tentacle_ros.qos import qos_of_kind

    rclpy.init()
    node = rclpy.create_node("bench_bag_publisher")
    spec = {  # topic: (type, qos kind, rate Hz)
        "/camera/image_raw": (Image, camera_qos, fps),
        "/coil_driver/field": (MagneticField, "reliable", 50.0),
        "/coil_driver/state": (CoilState, "reliable", 10.0),
        "/vision/deflections": (SegmentDeflections, "reliable", fps),
        "/diagnostics": (DiagnosticArray, "reliable", 1.0),
        "/trial/events": (TrialEvent, "reliable", 0.0),
    }
    pubs = {t: node.create_publisher(cls, t, qos_of_kind(kind)) for t, (cls, kind, _) in spec.items()}
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.05)
    time.sleep(0.5)
    frames = []
    for k in range(4):
        img = Image(height=height, width=width, encoding="mono8", step=width)
        img.data = bytes([40 + k]) * (width * height)
        frames.append(img)
    counts = dict.fromkeys(pubs, 0)
    clock = node.get_clock()

    def send(topic: str, msg) -> None:
        if hasattr(msg, "header"):
            msg.header.stamp = clock.now().to_msg()
        pubs[topic].publish(msg)
        counts[topic] += 1

    period_s = 5.0  # a setpoint every 5 s: settled after 1 s
    send(
        "/trial/events",
        TrialEvent(
            trial_id="bench",
            event="start",
            scenario="A",
            detail_json=json.dumps({"scenario": "A", "requested_dx_m": REQUESTED_DX_M, "field_tesla": 0.005}),
        ),
    )
    start = time.monotonic()
    next_t = dict.fromkeys(spec, start)
    setpoint, settled = -1, False
    while (now := time.monotonic()) < start + duration_s:
        index = int((now - start) // period_s)
        field = 0.005 if index % 2 else 0.0
        if index != setpoint:
            setpoint, settled = index, False
            send(
                "/trial/events",
                TrialEvent(trial_id="bench", event="setpoint", scenario="A", setpoint_index=index, field_tesla=field),
            )
        if not settled and now - start - index * period_s >= 1.0:
            settled = True
            send(
                "/trial/events",
                TrialEvent(trial_id="bench", event="settled", scenario="A", setpoint_index=index, field_tesla=field),
            )
        for topic, (_, _, rate) in spec.items():
            if rate <= 0 or now < next_t[topic]:
                continue
            next_t[topic] += 1.0 / rate
            if topic == "/camera/image_raw":
                send(topic, frames[counts[topic] % len(frames)])
            elif topic == "/coil_driver/field":
                send(topic, MagneticField(magnetic_field=Vector3(y=-field)))
            elif topic == "/coil_driver/state":
                send(topic, CoilState(field_tesla=field, setpoint_tesla=field, backend="bench"))
            elif topic == "/vision/deflections":
                dx = [MEASURED_SCALE * v * field / 0.005 for v in REQUESTED_DX_M]
                send(
                    topic,
                    SegmentDeflections(
                        dx=dx,
                        dy=[0.0] * 3,
                        y=[-0.007, -0.021, -0.035],
                        tip_dx=dx[-1],
                        valid=True,
                        status="ok",
                        source="vision",
                    ),
                )
            else:
                send(topic, DiagnosticArray())
        time.sleep(max(0.0, min(next_t.values()) - time.monotonic()))
    send("/trial/events", TrialEvent(trial_id="bench", event="end", scenario="A"))
    counts_file.write_text(json.dumps(counts))
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _start_viewer(duration_s: float, env: dict, work: Path) -> tuple[list[subprocess.Popen], Path]:
    """The viewer bridge and a client on every channel, for ``duration_s`` plus start-up."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bridge = subprocess.Popen(
        [str(Path(sys.executable).parent / "tentacle"), "view", "--port", str(port)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    out = work / "viewer_client.json"
    client = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench.viewer",
            "--client",
            f"ws://127.0.0.1:{port}",
            "--every-channel",
            "--duration",
            str(duration_s + 8.0),
            "--out",
            str(out),
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    return [bridge, client], out


def run(
    duration_s: float, width: int, height: int, fps: float, camera_qos: str, work: Path, viewer: bool = False
) -> dict:
    """Record one run (with a viewer attached when ``viewer``); return the numbers."""
    from tentacle_core import bags as bagio
    from tentacle_core.analysis import compute as analysis

    bag = work / "bag"
    counts_file = work / "published.json"
    env = os.environ.copy()
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    py = sys.executable
    qos = ["reliable", "latched", "reliable", "reliable", camera_qos, "sensor"] + ["reliable"] * 4
    rec_cmd = [
        py,
        "-m",
        "tentacle_lab.recorder",
        "-o",
        str(bag),
        "--ros-args",
        "-p",
        "topic_qos:=[" + ",".join(qos) + "]",
    ]
    viewer_procs, viewer_out = _start_viewer(duration_s, env, work) if viewer else ([], None)
    recorder = subprocess.Popen(rec_cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    t0 = time.monotonic()
    pub = subprocess.run(
        [
            py,
            "-m",
            "bench.bags",
            "--publish",
            str(counts_file),
            "--duration",
            str(duration_s),
            "--width",
            str(width),
            "--height",
            str(height),
            "--fps",
            str(fps),
            "--camera-qos",
            camera_qos,
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=duration_s + 120,
    )
    wall_s = time.monotonic() - t0
    time.sleep(1.0)
    recorder.send_signal(signal.SIGINT)
    out, _ = recorder.communicate(timeout=60)
    viewer_received = {}
    if viewer:
        viewer_procs[1].wait(timeout=60)
        viewer_procs[0].send_signal(signal.SIGINT)
        viewer_procs[0].wait(timeout=30)
        arrivals = json.loads(viewer_out.read_text())["arrivals"] if viewer_out.is_file() else {}
        viewer_received = {t: len(v) for t, v in arrivals.items()}
    if pub.returncode != 0:
        raise RuntimeError(f"publisher failed: {pub.stderr[-2000:]}")
    published = json.loads(counts_file.read_text())
    topics = bagio.bag_topics(bag)
    recorded = {t: topics[t].count if t in topics else 0 for t in published}
    bag_bytes = sum(f.stat().st_size for f in bag.iterdir())
    t1 = time.perf_counter()
    report = analysis.analyze([bag])
    analysis_s = time.perf_counter() - t1
    total = sum(recorded.values())
    return {
        "duration_s": duration_s,
        "width": width,
        "height": height,
        "fps": fps,
        "camera_qos": camera_qos,
        "published": published,
        "recorded": recorded,
        "lost": {t: published[t] - recorded[t] for t in published},
        "zero_loss": all(published[t] == recorded[t] for t in published),
        "messages_per_s": total / duration_s,
        "megabytes_per_s": bag_bytes / duration_s / 1e6,
        "bag_bytes": bag_bytes,
        "publisher_wall_s": wall_s,
        "analysis_time_s": analysis_s,
        "analysis_target_s": 5.0,
        "analysis_mape_raw": report.mape_raw,
        "expected_mape_raw": MEASURED_SCALE - 1.0,
        "recorder_log_tail": out.decode(errors="replace")[-400:],
        "viewer": viewer,
        "viewer_received": viewer_received,
    }


def chart(result: dict, path: Path) -> None:
    """Published against recorded messages per topic, and the analysis time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    topics = list(result["published"])
    x = np.arange(len(topics))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [4, 1]})
    ax.bar(x - 0.2, [result["published"][t] for t in topics], 0.4, label="published")
    ax.bar(x + 0.2, [result["recorded"][t] for t in topics], 0.4, label="recorded")
    ax.set_xticks(x, [t.split("/")[-1] for t in topics], rotation=20)
    ax.set_yscale("log")
    ax.set_ylabel("messages")
    ax.set_title(
        f"{result['duration_s']:.0f} s, {result['width']}x{result['height']} mono8 at "
        f"{result['fps']:.0f} fps ({result['camera_qos']}): lost {sum(result['lost'].values())}"
    )
    ax.legend()
    bx.bar([0], [result["analysis_time_s"]], color="tab:green")
    bx.axhline(result["analysis_target_s"], color="r", ls="--", label="target")
    bx.set_xticks([0], ["analyse bag"])
    bx.set_ylabel("s")
    bx.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s instead of 60 s")
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--camera-qos", choices=["sensor", "reliable"], default="sensor")
    parser.add_argument("--viewer", action="store_true", help="a viewer attached to every channel meanwhile")
    parser.add_argument("--publish", type=Path, default=None, help=argparse.SUPPRESS)
    opts = parser.parse_args(argv)
    duration = opts.duration or (10.0 if opts.quick else 60.0)
    if opts.publish is not None:
        return publish(opts.publish, duration, opts.width, opts.height, opts.fps, opts.camera_qos)
    work = Path(tempfile.mkdtemp(prefix="bench_bags_"))
    try:
        result = run(duration, opts.width, opts.height, opts.fps, opts.camera_qos, work, viewer=opts.viewer)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result["quick"] = opts.quick
    result["note"] = "2 shared CPU cores; timings are noisy"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "bags.json").write_text(json.dumps(result, indent=2) + "\n")
    chart(result, RESULTS / "bags.png")
    print(json.dumps({k: v for k, v in result.items() if k != "recorder_log_tail"}, indent=2))
    return 0 if result["zero_loss"] else 1


if __name__ == "__main__":
    sys.exit(main())
