"""Benchmark: bags a lab can keep — bytes per trial (paper scenario, single ramp), recording without loss.

Two runs, each a publisher process and the recorder as its own process (``python -m
tentacle_lab.recorder``, stopped with SIGINT), with the lab camera's frames: 1280x1024 bgr8 at 15 fps,
rendered by the simulated camera's renderer with fresh sensor noise (noise is what a lossless
compressor cannot remove, so the sizes are those of a real camera, not of flat test frames).

* ``paper_trial``: the event timeline of a measured ``tentacle trial --scenario A`` (45 s: the design,
  the reference, one setpoint, its settled window, the end) with the other trial topics at their
  rates, recorded with the shipped ``config/recorder.yaml`` (zstd chunks, every measured frame kept,
  the rest thinned). Reports the bag's bytes against what the recorder stored before (every frame,
  uncompressed: the payload bytes published) and checks that every frame stamped in the window, and a
  reference candidate, is in the bag. Target: <= 20 MB.
* ``single_ramp``: the event timeline of a measured ``tentacle trial --scenario single-ramp`` (21 s:
  the reference, 11 setpoints from -10 to +10 mT, each with its settled window, the end), recorded
  with the shipped config, twice: with the lab camera's warm colour frames (stored as bgr8) and with
  a grey camera's bgr8 frames (three equal channels, stored as mono8 by the recorder). Reports bytes
  per trial, frames kept against the frames in the windows, and the recording's write rate.
* ``writer``: the writer alone, in this process (no DDS): 60 such frames and 50 small messages per
  frame written with zstd and without compression, and the grey frames as mono8 with zstd; messages/s
  and MB/s of payload (what one core sustains, the ceiling of any recording).
* ``throughput``: every frame recorded (``camera_outside_period_s:=0``), 15 s (``--quick``: 10 s; ``--duration``):
  published against recorded per topic (zero loss), messages/s and MB/s, and the time to analyse the
  bag (target <= 5 s).

``--viewer`` runs the viewer bridge (``tentacle view``) with a Foxglove client subscribed to every
channel during the throughput run (``bench.viewer`` reports that run).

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
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
REQUESTED_DX_M = [0.002, 0.006, 0.005]
MEASURED_SCALE = 1.05  # the publisher's "measured" deflections are 5 % above the request
TARGET_TRIAL_BYTES = 20e6
#: a measured scenario-A trial (fractions of its 45 s): the design service answers at 38.1 s, the
#: reference at 39.4 s, the setpoint at 39.5 s, settled at 41.1 s, the end at 41.6 s, bag closed at 45 s
PAPER_TIMELINE = (
    (0.0, "start", 0.0),
    (0.846, "design", 0.0),
    (0.876, "reference", 0.0),
    (0.877, "setpoint", 0.005),
    (0.913, "settled", 0.005),
    (0.925, "end", 0.0),
)
PAPER_TRIAL_S = 45.0
#: a measured single-ramp trial (s from its start): the reference, then -10..+10 mT in 2 mT steps,
#: each setpoint settled 0.7-1.8 s later and its window closed by the next setpoint (about 0.55 s)
SINGLE_RAMP_TIMELINE = (
    (0.0, "start", 0.0),
    (1.57, "reference", 0.0),
    *(
        event
        for k, (t_set, t_settled) in enumerate(
            zip(
                (1.62, 3.11, 4.83, 6.12, 7.43, 8.76, 11.62, 13.25, 14.57, 16.62, 17.91),
                (2.56, 4.28, 5.56, 6.88, 8.21, 10.54, 12.70, 14.02, 15.45, 17.35, 18.64),
            )
        )
        for event in ((t_set, "setpoint", (2 * k - 10) * 1e-3), (t_settled, "settled", (2 * k - 10) * 1e-3))
    ),
    (19.2, "end", 0.0),
)
SINGLE_RAMP_S = 21.0


def _unused_domain() -> int:
    """A ROS domain (101..230) with no Fast DDS shared-memory ports on this host and no lab on it:
    another benchmark, test or lab on this machine must not add its messages to the counts."""
    from tentacle_ros.dds import domain_claimed

    taken = set()
    for f in Path("/dev/shm").glob("fastdds_port*"):
        digits = f.name[len("fastdds_port") :].split("_")[0]
        if digits.isdigit():
            taken.add((int(digits) - 7400) // 250)
    start = os.getpid() % 130
    for k in range(130):
        domain = 101 + (start + k) % 130
        if domain not in taken and not domain_claimed(domain):
            return domain
    return 101 + start


def _frames(width: int, height: int, n: int, grey: bool = False) -> list[Any]:
    """n camera frames of the straight tentacle, each with its own sensor noise: bgr8 with the lab
    light's warm tint, or (``grey``) bgr8 with three equal channels, as a grey camera delivers them."""
    import numpy as np

    from tentacle_core.scene import load_scene
    from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, expose, render_clean

    scene = load_scene()
    rng = np.random.default_rng(0)
    look = Appearance(tint_bgr=(1.0, 1.0, 1.0)) if grey else Appearance()
    clean, _ = render_clean(
        scene, *arc_centreline(scene.length_m, 0.0), CameraConfig(width_px=width, height_px=height), look, rng
    )
    return [expose(clean, look, rng) for _ in range(n)]


def _timeline(profile: str, duration_s: float) -> list[tuple[float, str, float]]:
    """(time s, event, field T) of the run: the paper trial's, or a setpoint every 5 s."""
    if profile == "paper_trial":
        return [(f * duration_s, name, field) for f, name, field in PAPER_TIMELINE]
    if profile == "single_ramp":
        return list(SINGLE_RAMP_TIMELINE)
    out = [(0.0, "start", 0.0)]
    for k in range(int(duration_s // 5.0)):
        field = 0.005 if k % 2 else 0.0
        out += [(5.0 * k + 0.01, "setpoint", field), (5.0 * k + 1.0, "settled", field)]
    return out + [(duration_s - 0.01, "end", 0.0)]


def publish(
    counts_file: Path,
    duration_s: float,
    width: int,
    height: int,
    fps: float,
    camera_qos: str,
    profile: str,
    grey: bool = False,
) -> int:
    """The publisher process: sends the topics on schedule, then writes its counts and bytes."""
    from tentacle_ros.dds import configure_environment

    configure_environment()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3
    from rclpy.duration import Duration
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import MagneticField

    from tentacle_msgs.msg import CoilState, SegmentDeflections, TrialEvent
    from tentacle_ros.conversions import image_to_msg
    from tentacle_ros.qos import qos_of_kind

    frames = [image_to_msg(f, "bgr8", "camera") for f in _frames(width, height, 6, grey)]
    rclpy.init()
    node = rclpy.create_node("bench_bag_publisher")
    spec = {  # topic: (type, qos kind, rate Hz)
        "/camera/image_raw": (type(frames[0]), camera_qos, fps),
        "/coil_driver/field": (MagneticField, "reliable", 50.0),
        "/coil_driver/state": (CoilState, "reliable", 10.0),
        "/vision/deflections": (SegmentDeflections, "reliable", 0.0),  # one per frame, its stamp
        "/diagnostics": (DiagnosticArray, "reliable", 1.0),
        "/trial/events": (TrialEvent, "reliable", 0.0),
    }
    pubs = {t: node.create_publisher(cls, t, qos_of_kind(kind)) for t, (cls, kind, _) in spec.items()}
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
        time.sleep(0.05)
    time.sleep(0.5)
    counts = dict.fromkeys(pubs, 0)
    sizes = dict.fromkeys(pubs, 0)
    frame_stamps: list[int] = []
    event_stamps: dict[str, int] = {}
    event_list: list[tuple[str, int]] = []
    clock = node.get_clock()

    def send(topic: str, msg: Any, stamp: Any = None) -> None:
        if hasattr(msg, "header"):
            msg.header.stamp = stamp if stamp is not None else clock.now().to_msg()
        pubs[topic].publish(msg)
        counts[topic] += 1
        sizes[topic] += len(serialize_message(msg)) if topic != "/camera/image_raw" else frame_bytes

    frame_bytes = len(serialize_message(frames[0]))
    events = _timeline(profile, duration_s)
    start = time.monotonic()
    next_t = dict.fromkeys(spec, start)
    field = 0.0
    while (now := time.monotonic()) < start + duration_s:
        while events and now - start >= events[0][0]:
            _, name, field = events.pop(0)
            detail = json.dumps({"scenario": "A", "requested_dx_m": REQUESTED_DX_M, "field_tesla": 0.005})
            msg = TrialEvent(trial_id="bench", event=name, scenario="A", field_tesla=field, detail_json=detail)
            send("/trial/events", msg)
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            event_stamps.setdefault(name, stamp_ns)
            event_list.append((name, stamp_ns))
        for topic, (_, _, rate) in spec.items():
            if rate <= 0 or now < next_t[topic]:
                continue
            next_t[topic] += 1.0 / rate
            if topic == "/camera/image_raw":
                stamp = clock.now().to_msg()
                send(topic, frames[counts[topic] % len(frames)], stamp)
                frame_stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
                dx = [MEASURED_SCALE * v * field / 0.005 for v in REQUESTED_DX_M]
                measured = SegmentDeflections(
                    dx=dx, dy=[0.0] * 3, y=[-0.007, -0.021, -0.035], tip_dx=dx[-1], valid=True, status="ok"
                )
                measured.source = "vision"
                send("/vision/deflections", measured, stamp)
            elif topic == "/coil_driver/field":
                send(topic, MagneticField(magnetic_field=Vector3(y=-field)))
            elif topic == "/coil_driver/state":
                send(topic, CoilState(field_tesla=field, setpoint_tesla=field, backend="bench"))
            else:
                send(topic, DiagnosticArray())
        time.sleep(max(0.0, min(next_t.values()) - time.monotonic()))
    for _, name, _ in events:  # a timeline longer than the run: close it anyway
        send("/trial/events", TrialEvent(trial_id="bench", event=name, scenario="A"))
    out = {
        "counts": counts,
        "bytes": sizes,
        "frame_stamps": frame_stamps,
        "event_stamps": event_stamps,
        "events": event_list,
    }
    counts_file.write_text(json.dumps(out))
    for topic, (_, kind, _) in spec.items():  # a reliable sample still in flight is not lost: wait for it
        if kind == "reliable":
            pubs[topic].wait_for_all_acked(Duration(seconds=30))
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _start_viewer(duration_s: float, env: dict[str, str], work: Path) -> tuple[list[subprocess.Popen[bytes]], Path]:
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
    duration_s: float,
    width: int,
    height: int,
    fps: float,
    camera_qos: str,
    work: Path,
    viewer: bool = False,
    profile: str = "throughput",
    grey: bool = False,
) -> dict[str, Any]:
    """Record one run (with a viewer attached when ``viewer``); return the numbers.

    ``throughput`` records every frame; ``paper_trial`` and ``single_ramp`` use the shipped recorder
    config as it is. ``grey``: the camera's bgr8 frames have three equal channels.
    """
    from tentacle_core import bags as bagio
    from tentacle_core.analysis import compute as analysis

    tag = profile + ("_grey" if grey else "")
    bag = work / f"bag_{tag}"
    counts_file = work / f"published_{tag}.json"
    env = os.environ.copy()
    env["ROS_DOMAIN_ID"] = str(_unused_domain())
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
    if profile == "throughput":
        rec_cmd += ["-p", "camera_outside_period_s:=0.0", "-p", "camera_decimation:=1"]
    viewer_procs, viewer_out = _start_viewer(duration_s, env, work) if viewer else ([], None)
    recorder = subprocess.Popen(rec_cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    t0 = time.monotonic()
    pub_cmd = [py, "-m", "bench.bags", "--publish", str(counts_file), "--duration", str(duration_s)]
    pub_cmd += ["--width", str(width), "--height", str(height), "--fps", str(fps), "--camera-qos", camera_qos]
    pub_cmd += ["--profile", profile] + (["--grey"] if grey else [])
    pub = subprocess.run(pub_cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=duration_s + 180)
    wall_s = time.monotonic() - t0
    time.sleep(1.0)
    recorder.send_signal(signal.SIGINT)
    out, _ = recorder.communicate(timeout=60)
    viewer_received = {}
    if viewer and viewer_out is not None:
        viewer_procs[1].wait(timeout=60)
        viewer_procs[0].send_signal(signal.SIGINT)
        viewer_procs[0].wait(timeout=30)
        arrivals = json.loads(viewer_out.read_text())["arrivals"] if viewer_out.is_file() else {}
        viewer_received = {t: len(v) for t, v in arrivals.items()}
    if pub.returncode != 0:
        raise RuntimeError(f"publisher failed: {pub.stderr[-2000:]}")
    sent = json.loads(counts_file.read_text())
    published = sent["counts"]
    topics = bagio.bag_topics(bag)
    recorded = {t: topics[t].count if t in topics else 0 for t in published}
    bag_bytes = sum(f.stat().st_size for f in bag.iterdir())
    t1 = time.perf_counter()
    report = analysis.analyze([bag])
    analysis_s = time.perf_counter() - t1
    total = sum(recorded.values())
    payload = sum(sent["bytes"].values())
    result: dict[str, Any] = {
        "profile": profile,
        "camera_frames": "grey bgr8 (three equal channels)" if grey else "colour bgr8 (warm tint)",
        "duration_s": duration_s,
        "width": width,
        "height": height,
        "fps": fps,
        "camera_qos": camera_qos,
        "published": published,
        "recorded": recorded,
        "bag_bytes": bag_bytes,
        "published_payload_bytes": payload,
        "compression_ratio": payload / bag_bytes if bag_bytes else None,
        "publisher_wall_s": wall_s,
        "analysis_time_s": analysis_s,
        "analysis_target_s": 5.0,
        "analysis_mape_raw": report.mape_raw,
        "expected_mape_raw": MEASURED_SCALE - 1.0,
        "recorder_log_tail": out.decode(errors="replace")[-400:],
        "bag_megabytes_per_s": bag_bytes / wall_s / 1e6,
        "stored_messages_per_s": total / wall_s,
    }
    if profile == "throughput":
        result.update(
            {
                "lost": {t: published[t] - recorded[t] for t in published},
                "zero_loss": all(published[t] == recorded[t] for t in published),
                "messages_per_s": total / duration_s,
                "megabytes_per_s": payload / duration_s / 1e6,
                "file_megabytes_per_s": bag_bytes / duration_s / 1e6,
                "viewer": viewer,
                "viewer_received": viewer_received,
            }
        )
    else:
        result.update(_trial_frames(bag, sent, bagio))
        if profile == "paper_trial":
            result["target_bytes"] = TARGET_TRIAL_BYTES
            result["met"] = bool(bag_bytes <= TARGET_TRIAL_BYTES and result["every_window_frame_kept"])
    return result


def _windows(events: list[tuple[str, int]]) -> list[tuple[int, int]]:
    """The measurement windows [settled, next setpoint/end/error) of an event list, in stamp ns."""
    windows, start = [], None
    for name, stamp in events:
        if name in ("setpoint", "end", "error") and start is not None:
            windows.append((start, stamp))
            start = None
        if name == "settled":
            start = stamp
    return windows


def _trial_frames(bag: Path, sent: dict[str, Any], bagio: Any) -> dict[str, Any]:
    """Which frames the paper-trial bag kept: every one in the window, a reference candidate."""
    messages = bagio.read_messages(bag, ["/camera/image_raw"]).on("/camera/image_raw")
    stored = {bagio.header_stamp_ns(m.data) for m in messages}
    encodings = sorted({str(m.decode().encoding) for m in messages[:1] + messages[-1:]})
    events = sent["event_stamps"]
    windows = _windows([(str(name), int(stamp)) for name, stamp in sent["events"]])
    window = [t for t in sent["frame_stamps"] if any(a <= t < b for a, b in windows)]
    before_reference = [t for t in sent["frame_stamps"] if t <= events["reference"]]
    return {
        "frames_published": len(sent["frame_stamps"]),
        "frames_stored": len(stored),
        "stored_encodings": encodings,
        "windows": len(windows),
        "bytes_per_stored_frame": sum(f.stat().st_size for f in bag.iterdir()) / max(1, len(stored)),
        "window_frames": len(window),
        "window_frames_stored": sum(t in stored for t in window),
        "every_window_frame_kept": all(t in stored for t in window),
        "reference_candidates_stored": sum(t in stored for t in before_reference[-2:]),
    }


def writer_throughput(width: int, height: int, work: Path, n_frames: int = 60) -> dict[str, Any]:
    """The bag writer alone (no DDS, one thread): payload MB/s and messages/s, zstd and none."""
    import numpy as np

    from tentacle_core import bags as bagio

    ts = bagio.typestore()
    frames, grey_frames = [], []
    for k, pixels in enumerate(_frames(width, height, 4) + _frames(width, height, 4, grey=True)):
        header = ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=k, nanosec=0), frame_id="camera"
        )
        msg = ts.types["sensor_msgs/msg/Image"](
            header=header,
            height=height,
            width=width,
            encoding="bgr8",
            is_bigendian=0,
            step=3 * width,
            data=pixels.reshape(-1),
        )
        cdr = bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
        if k < 4:
            frames.append(cdr)
        else:  # stored as the recorder stores a grey frame; the conversion is timed below
            t0 = time.perf_counter()
            mono = bagio.mono8_if_grey(cdr)
            conversion_s = time.perf_counter() - t0
            assert mono is not None, "a grey frame was not recognised as grey"
            grey_frames.append(mono)
    field = ts.types["sensor_msgs/msg/MagneticField"](
        header=ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="b"
        ),
        magnetic_field=ts.types["geometry_msgs/msg/Vector3"](x=0.0, y=-0.005, z=0.0),
        magnetic_field_covariance=np.zeros(9),
    )
    small = bytes(ts.serialize_cdr(field, "sensor_msgs/msg/MagneticField"))
    out: dict[str, Any] = {"frames": n_frames, "small_per_frame": 50, "mono8_conversion_s": conversion_s}
    for case, compression, images in (
        ("zstd", "zstd", frames),
        ("none", "none", frames),
        ("zstd_mono8", "zstd", grey_frames),
    ):
        bag = work / f"writer_{case}"
        t0 = time.perf_counter()
        with bagio.BagWriter(bag, compression=compression) as writer:
            writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", "sensor")
            writer.add_topic("/coil_driver/field", "sensor_msgs/msg/MagneticField")
            for i in range(n_frames):
                writer.write("/camera/image_raw", i * 66_000_000, images[i % len(images)])
                for j in range(50):
                    writer.write("/coil_driver/field", i * 66_000_000 + j, small)
        seconds = time.perf_counter() - t0
        payload = writer.bytes_written
        out[case] = {
            "seconds": seconds,
            "messages_per_s": n_frames * 51 / seconds,
            "megabytes_per_s": payload / seconds / 1e6,
            "frames_per_s": n_frames / seconds,
            "bag_bytes_per_frame": bagio.storage_file(bag).stat().st_size / n_frames,
        }
        shutil.rmtree(bag, ignore_errors=True)
    return out


def chart(result: dict[str, Any], path: Path) -> None:
    """Bytes per paper trial (before/after, target), and published against recorded messages."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    trial, thr, ramps = result["paper_trial"], result["throughput"], result["single_ramp"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 4.4), gridspec_kw={"width_ratios": [1.4, 3]})
    bars = [
        ("paper trial\nbefore: raw", trial["published_payload_bytes"], "grey"),
        ("paper trial\nafter", trial["bag_bytes"], "tab:blue"),
        ("ramp\nbefore: raw", ramps["grey"]["published_payload_bytes"], "grey"),
        *((f"ramp\n{k}{' (mono8)' if k == 'grey' else ''}", r["bag_bytes"], "tab:green") for k, r in ramps.items()),
    ]
    ax.bar(range(len(bars)), [b / 1e6 for _, b, _ in bars], color=[c for _, _, c in bars])
    for i, (_, b, _) in enumerate(bars):
        ax.annotate(f"{b / 1e6:.0f}", (i, b / 1e6), ha="center", va="bottom", fontsize=7)
    ax.axhline(TARGET_TRIAL_BYTES / 1e6, color="r", ls="--", label="paper-trial target 20 MB")
    ax.set_xticks(range(len(bars)), [n for n, _, _ in bars], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("MB per trial")
    ax.set_title(f"paper trial {trial['bag_bytes'] / 1e6:.1f} MB; single ramp (zstd, every measured frame)", fontsize=9)
    ax.legend(fontsize=8)
    topics = list(thr["published"])
    x = np.arange(len(topics))
    bx.bar(x - 0.2, [thr["published"][t] for t in topics], 0.4, label="published")
    bx.bar(x + 0.2, [thr["recorded"][t] for t in topics], 0.4, label="recorded")
    bx.set_xticks(x, [t.split("/")[-1] for t in topics], rotation=20)
    bx.set_yscale("log")
    bx.set_ylabel("messages")
    bx.set_title(
        f"every frame, {thr['duration_s']:.0f} s of {thr['width']}x{thr['height']} bgr8 at {thr['fps']:.0f} fps:\n"
        f"{thr['megabytes_per_s']:.0f} MB/s offered, {thr['messages_per_s']:.0f} msg/s kept, lost {sum(thr['lost'].values())} "
        f"(load {result['load_average'][0]:.0f} on 2 cores)"
    )
    bx.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s throughput run, 15 s paper trial")
    parser.add_argument("--duration", type=float, default=None, help="throughput run, s (default 15)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=1024)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--camera-qos", choices=["sensor", "reliable"], default="sensor")
    parser.add_argument("--viewer", action="store_true", help="a viewer attached to every channel meanwhile")
    parser.add_argument("--publish", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument(
        "--profile",
        choices=["throughput", "paper_trial", "single_ramp"],
        default="throughput",
        help=argparse.SUPPRESS,
    )
    parser.add_argument("--grey", action="store_true", help=argparse.SUPPRESS)
    opts = parser.parse_args(argv)
    duration = opts.duration or (10.0 if opts.quick else 15.0)
    if opts.publish is not None:
        return publish(
            opts.publish, duration, opts.width, opts.height, opts.fps, opts.camera_qos, opts.profile, opts.grey
        )
    work = Path(tempfile.mkdtemp(prefix="bench_bags_"))
    trial_s = 15.0 if opts.quick else PAPER_TRIAL_S
    camera = (opts.width, opts.height, opts.fps, opts.camera_qos, work)
    try:
        writer = writer_throughput(opts.width, opts.height, work, 20 if opts.quick else 60)
        trial = run(trial_s, *camera, profile="paper_trial")
        # the quick smoke records the grey ramp only (the one that exercises the mono8 storage)
        ramps = {
            "grey": run(SINGLE_RAMP_S, *camera, profile="single_ramp", grey=True),
            **({} if opts.quick else {"colour": run(SINGLE_RAMP_S, *camera, profile="single_ramp")}),
        }
        thr = run(duration, *camera, viewer=opts.viewer)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    ramp_kept = all(r["every_window_frame_kept"] for r in ramps.values())
    result = {
        "bytes_per_paper_trial": trial["bag_bytes"],
        "bytes_per_paper_trial_before": trial["published_payload_bytes"],
        "paper_trial_target_bytes": TARGET_TRIAL_BYTES,
        "paper_trial_met": trial["met"],
        "bytes_per_single_ramp_colour": ramps["colour"]["bag_bytes"] if "colour" in ramps else None,
        "bytes_per_single_ramp_grey_as_mono8": ramps["grey"]["bag_bytes"],
        "bytes_per_single_ramp_before": ramps["grey"]["published_payload_bytes"],
        "single_ramp_every_window_frame_kept": ramp_kept,
        "single_ramp_write_megabytes_per_s": {k: r["bag_megabytes_per_s"] for k, r in ramps.items()},
        "zero_loss": thr["zero_loss"],
        "messages_per_s": thr["messages_per_s"],
        "megabytes_per_s": thr["megabytes_per_s"],
        "analysis_time_s": thr["analysis_time_s"],
        "writer_megabytes_per_s_zstd": writer["zstd"]["megabytes_per_s"],
        "writer_messages_per_s_zstd": writer["zstd"]["messages_per_s"],
        "writer": writer,
        "paper_trial": trial,
        "single_ramp": ramps,
        "throughput": thr,
        "quick": opts.quick,
        "size_and_confidence": (
            f"one paper-trial timeline of {trial_s:.0f} s, {len(ramps)} single-ramp timeline(s) of "
            f"{SINGLE_RAMP_S:.0f} s and one {duration:.0f} s recording of every frame; the "
            "byte counts are exact for these frames (the noise sets them: +-1 %), the rates are one run on 2 shared "
            "cores (noisy: say the load with them)"
        ),
        "load_average": os.getloadavg(),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "bags_quick" if opts.quick else "bags"  # a smoke run does not overwrite the record
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    chart(result, RESULTS / f"{stem}.png")
    hidden = ("paper_trial", "single_ramp", "throughput", "writer")
    print(json.dumps({k: v for k, v in result.items() if k not in hidden}, indent=2))
    return 0 if result["zero_loss"] and result["paper_trial_met"] and ramp_kept else 1


if __name__ == "__main__":
    sys.exit(main())
