"""Benchmark of camera_node: frames per second at 1280x1024 from a folder of rendered frames, with camera_info.

Writes ``bench/results/camera.json`` and ``camera.png`` (``--quick``: ``camera_quick.*``).
Rendered tentacles (``tentacle_core.sim.render``, bgr8, 1280x1024, PNG on disk like a recorded
run) are played by the ``camera_node`` console script as its own process, from the shipped
``config/camera_node.yaml`` with ``source`` set to the folder and a camera_info YAML; this process
subscribes over DDS (sensor-data QoS) and counts what arrives. Two runs: ``fps`` 15 (the lab's rate:
is every frame delivered on time?) and ``fps`` 0 (as fast as the node can read, decode and publish).
Per run: frames received per second (mean over the window and the worst 1 s window), camera_info
messages with the same stamp, the node's own late/dropped counts from /diagnostics, and the
interval between frames.

Wall-clock rates depend on what else runs on the machine, so each run also gives the node's own
CPU time per frame published (``/proc``: decode, message, serialisation, DDS) and the rate that
implies on one free core. Target: >= 15 frames per second at 1280x1024 with camera_info. Usage:
``.venv/bin/python -m bench.camera [--quick] [--seconds S]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
CONFIG = Path(__file__).resolve().parents[1] / "config" / "camera_node.yaml"
WIDTH, HEIGHT = 1280, 1024


def render_frames(folder: Path, n: int) -> None:
    """``n`` rendered tentacles, bending more and more, as PNG files (what a recorded run looks like)."""
    import cv2

    from tentacle_core.scene import load_scene
    from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, render_frame

    scene, rng = load_scene(), np.random.default_rng(0)
    for i in range(n):
        s, xy = arc_centreline(scene.length_m, 40.0 * i / max(n - 1, 1))
        image, _ = render_frame(scene, s, xy, CameraConfig(WIDTH, HEIGHT), Appearance(), rng)
        cv2.imwrite(str(folder / f"frame_{i:04d}.png"), image)


def write_lens(path: Path) -> None:
    from tentacle_core.vision.camera_info import CameraInfo, write_camera_info

    focal = 20000.0 * 0.2
    k = (focal, 0.0, (WIDTH - 1) / 2, 0.0, focal, (HEIGHT - 1) / 2, 0.0, 0.0, 1.0)
    write_camera_info(path, CameraInfo(WIDTH, HEIGHT, k, (0.0,) * 5))


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc), load-independent unlike wall time."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def one_run(folder: Path, lens: Path, fps: float, seconds: float) -> dict[str, Any]:
    """camera_node as a process at ``fps``; what this process receives in ``seconds``."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import CameraInfo, Image

    from tentacle_ros.qos import SENSOR

    exe = Path(sys.executable).parent / "camera_node"
    cmd = [str(exe), "--ros-args", "--params-file", str(CONFIG)]
    for name, value in (("source", str(folder)), ("fps", fps), ("camera_info_file", str(lens)), ("loop", True)):
        cmd += ["-p", f"{name}:={str(value).lower() if isinstance(value, bool) else value}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("camera_bench", context=context)
    arrivals: list[tuple[float, int, int, Any]] = []
    infos: set[tuple[int, int]] = set()
    diagnostics: dict[str, str] = {}

    def on_image(msg: Any) -> None:
        arrivals.append((time.monotonic(), msg.width, msg.height, (msg.header.stamp.sec, msg.header.stamp.nanosec)))

    def on_info(msg: Any) -> None:
        if msg.width == WIDTH and msg.k[0] > 0:
            infos.add((msg.header.stamp.sec, msg.header.stamp.nanosec))

    def on_diag(msg: Any) -> None:
        for status in msg.status:
            if status.name.startswith("camera:"):
                diagnostics.update({kv.key: kv.value for kv in status.values})

    node.create_subscription(Image, "/camera/image_raw", on_image, SENSOR)
    node.create_subscription(CameraInfo, "/camera/camera_info", on_info, SENSOR)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        start = time.monotonic()
        while not arrivals and time.monotonic() - start < 60.0:  # discovery
            executor.spin_once(timeout_sec=0.05)
        if not arrivals:
            raise SystemExit(f"bench.camera: no frame from camera_node within 60 s at fps {fps}")
        window_start = time.monotonic() + 1.0  # the first second (discovery, prefetch) is left out
        end = window_start + seconds
        cpu = {}
        while time.monotonic() < end + 1.5:  # diagnostics come once a second: wait for one after the window
            executor.spin_once(timeout_sec=0.01)
            now = time.monotonic()
            if "start" not in cpu and now >= window_start:
                cpu["start"], published_start = process_cpu_s(proc.pid), len(arrivals)
            if "end" not in cpu and now >= end:
                cpu["end"], published_end = process_cpu_s(proc.pid), len(arrivals)
    finally:
        proc.send_signal(signal.SIGINT)
        log, _ = proc.communicate(timeout=15)
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    frames = [a for a in arrivals if window_start <= a[0] < end]
    times = np.array([a[0] for a in frames])
    windows = [int(np.sum((times >= s) & (times < s + 1.0))) for s in np.arange(window_start, end - 1.0, 0.25)]
    matched = sum(1 for a in frames if a[3] in infos)
    gaps = np.diff(times) if times.size > 1 else np.array([np.nan])
    cpu_per_frame_ms = (cpu["end"] - cpu["start"]) / max(published_end - published_start, 1) * 1e3
    return {
        "fps_asked": fps,
        "node_cpu_per_frame_ms": cpu_per_frame_ms,
        "node_fps_on_one_free_core": 1000.0 / cpu_per_frame_ms,
        "seconds": seconds,
        "frames_received": len(frames),
        "size_px": [frames[0][1], frames[0][2]] if frames else None,
        "fps_received_mean": float((len(times) - 1) / (times[-1] - times[0])) if len(times) > 1 else 0.0,
        "fps_received_worst_1s": float(min(windows)) if windows else 0.0,
        "frames_with_camera_info": matched,
        "interval_ms": {
            "median": float(np.nanmedian(gaps) * 1e3),
            "p99": float(np.nanpercentile(gaps, 99) * 1e3),
            "max": float(np.nanmax(gaps) * 1e3),
        },
        "node_diagnostics": {
            k: diagnostics.get(k) for k in ("frames_published", "fps", "late_frames", "dropped_frames")
        },
        "node_exit_code": proc.returncode,
        "intervals_s": gaps.tolist(),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 4 s window per run (about half a minute)")
    parser.add_argument("--seconds", type=float, default=None, help="measuring window per run (default 15 s)")
    parser.add_argument("--frames", type=int, default=None, help="rendered frames in the folder (default 60)")
    args = parser.parse_args(argv)
    seconds = args.seconds or (4.0 if args.quick else 15.0)
    n_frames = args.frames or (12 if args.quick else 60)
    # a domain no lab, test run or other benchmark holds, held until this process ends (one from the
    # process id alone landed on a test run's domain and fed its tests this benchmark's lab)
    from tentacle_ros.dds import use_unused_domain

    use_unused_domain()
    from tentacle_ros.dds import configure_environment

    configure_environment()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "frames"
        folder.mkdir()
        t0 = time.monotonic()
        render_frames(folder, n_frames)
        render_s = time.monotonic() - t0
        lens = Path(tmp) / "lens.yaml"
        write_lens(lens)
        runs = [one_run(folder, lens, fps, seconds) for fps in (15.0, 0.0)]
    paced, fastest = runs
    report: dict[str, Any] = {
        "benchmark": "camera",
        "quick": args.quick,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other work",
        "load_average_1min": os.getloadavg()[0],
        "frames": {"count": n_frames, "size_px": [WIDTH, HEIGHT], "encoding": "bgr8", "format": "png"},
        "render_s": render_s,
        "size": f"{seconds:g} s per run, {n_frames} frames looped; the mean over >= {int(15 * seconds)} frames",
        "runs": [{k: v for k, v in r.items() if k != "intervals_s"} for r in runs],
        "targets": {
            "at_least_15_fps_at_1280x1024": paced["fps_received_worst_1s"] >= 15.0
            or fastest["fps_received_mean"] >= 15.0,
            "asked_15_fps_delivered": paced["fps_received_mean"] >= 14.5,
            "node_cpu_allows_15_fps_on_one_core": fastest["node_fps_on_one_free_core"] >= 15.0,
            "every_frame_has_camera_info": all(r["frames_with_camera_info"] == r["frames_received"] for r in runs),
        },
    }
    name = "camera_quick" if args.quick else "camera"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(report, indent=2))
    plot(runs, RESULTS / f"{name}.png")
    print(json.dumps({"runs": report["runs"], "targets": report["targets"]}, indent=2))
    return report


def plot(runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    labels = [f"fps {r['fps_asked']:g}" if r["fps_asked"] else "as fast as possible" for r in runs]
    means = [r["fps_received_mean"] for r in runs]
    worst = [r["fps_received_worst_1s"] for r in runs]
    x = np.arange(len(runs))
    left.bar(x - 0.2, means, 0.4, label="mean")
    left.bar(x + 0.2, worst, 0.4, label="worst 1 s")
    left.axhline(15.0, color="k", ls="--", lw=1, label="target 15 fps")
    left.set_xticks(x, labels)
    left.set_ylabel("frames per second received (1280x1024 bgr8)")
    left.legend()
    for r, label in zip(runs, labels):
        gaps = np.asarray(r["intervals_s"], float) * 1e3
        right.hist(gaps[np.isfinite(gaps)], bins=40, alpha=0.6, label=label)
    right.set_xlabel("interval between frames, ms")
    right.set_ylabel("frames")
    right.legend()
    fig.suptitle("camera_node from a folder of rendered frames, over DDS")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
