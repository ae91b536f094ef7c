"""Benchmark: the live view. Frames to a viewer, their latency, and what a viewer costs the lab.

Processes, as in the lab: a camera (rendered 1280x720 bgr8 frames of the tentacle, published at
30 fps with fresh stamps), the real ``vision_node``, the viewer bridge (``tentacle view``), and a
Foxglove client (``foxglove.sdk.v1``) in a process of its own, subscribed to the camera, the
deflections and the debug image. This process counts the vision's deflections over ROS.

Phases (each ``--phase-s`` long, all of them ``--rounds`` times in turn, because the machine's
other load shifts; rates are medians over the rounds): no viewer; one viewer; one viewer without the debug image (the
vision draws it only while someone watches); one *slow* viewer (reads a message every 0.25 s: its
backlog fills and the server drops for it). Reported: frames per second at the viewer,
frame-to-viewer latency (arrival wall time minus the frame's header stamp, same clock), the
vision's rate in each phase. Then ``bench.bags`` runs with a viewer attached to every channel
(``--viewer``), in turn with the same recording without one, and both losses are reported. Targets: >= 15 fps at 1280x720 while the vision keeps
>= 20 Hz, latency <= 100 ms, 0 messages lost by the recorder.

Sizes: the default runs one round of 8 s phases and 10 s recordings (about 2 min on a quiet
2-core machine); ``--full`` three rounds of 12 s phases and 20 s recordings (rates are then medians of three);
``--quick`` one round of 8 s phases and 10 s recordings (``viewer_quick.*``).

Writes bench/results/viewer.json and bench/results/viewer.png.
``.venv/bin/python -m bench.viewer [--quick | --full]``
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
WIDTH, HEIGHT, FPS = 1280, 720, 30.0
TARGETS = {"viewer_fps": 15.0, "vision_hz": 20.0, "latency_p95_s": 0.100, "recorder_lost": 0}


def camera(duration_s: float, fps: float) -> int:
    """The camera process: a few rendered frames of a bent tentacle, published in turn, stamped now."""
    import numpy as np

    from tentacle_ros.dds import configure_environment

    configure_environment()
    import rclpy

    from tentacle_core.scene import load_scene
    from tentacle_core.sim.render import CameraConfig, arc_centreline, render_frame
    from tentacle_ros.conversions import image_to_msg
    from tentacle_ros.qos import SENSOR

    scene = load_scene()
    cam = CameraConfig(width_px=WIDTH, height_px=HEIGHT, px_per_m=12000.0)
    rng = np.random.default_rng(0)
    frames = [
        render_frame(scene, *arc_centreline(scene.length_m, curvature), cam, rng=rng)[0]
        for curvature in (0.0, 0.0, 5.0, 10.0, 15.0, 10.0, 5.0)
    ]
    msgs = [image_to_msg(f, "bgr8", "camera") for f in frames]
    rclpy.init()
    node = rclpy.create_node("bench_viewer_camera")
    pub = node.create_publisher(type(msgs[0]), "/camera/image_raw", SENSOR)
    clock = node.get_clock()
    start = time.monotonic()
    k = 0
    while time.monotonic() < start + duration_s:
        msg = msgs[0] if k < 20 else msgs[k % len(msgs)]  # straight first: the vision's reference
        msg.header.stamp = clock.now().to_msg()
        pub.publish(msg)
        k += 1
        time.sleep(max(0.0, start + k / fps - time.monotonic()))
    print(json.dumps({"published": k, "rate_hz": k / (time.monotonic() - start)}), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


VIEWER_TOPICS = ("/camera/image_raw", "/vision/deflections", "/vision/debug_image")


def client(
    url: str,
    duration_s: float,
    out: Path,
    read_period_s: float,
    every_channel: bool = False,
    topics: list[str] | None = None,
) -> int:
    """The viewer process: subscribe, receive for ``duration_s``, write arrivals and latencies."""
    from tentacle_lab.viewer_client import FoxgloveClient, cdr_stamp_ns

    topics = list(topics or VIEWER_TOPICS)
    deadline = time.monotonic() + 30.0
    while True:
        try:
            viewer = FoxgloveClient(url)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    with viewer:
        viewer.wait_for_channels(topics)
        if every_channel:
            topics = list(viewer.channels)
        viewer.subscribe(*topics)
        arrivals: dict[str, list[float]] = {t: [] for t in topics}
        latency: list[float] = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            if read_period_s > 0:
                time.sleep(read_period_s)  # a slow viewer: the server must drop for it, not the lab
            for msg in viewer.receive(0.05 if read_period_s == 0 else 0.001, until=lambda got: True):
                arrivals[msg.topic].append(time.monotonic())
                if msg.topic == "/camera/image_raw":
                    latency.append((msg.received_ns - cdr_stamp_ns(msg.payload)) * 1e-9)
    out.write_text(
        json.dumps({"arrivals": arrivals, "latency_s": latency, "cpu_s": time.process_time(), "wall_s": duration_s})
    )
    return 0


def cpu_s(pid: int) -> float:
    """CPU time (user + system) a process has used so far, s (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class DeflectionCounter:
    """Counts /vision/deflections in this process (the lab's side of the measurement)."""

    def __init__(self) -> None:
        from tentacle_ros.dds import configure_environment

        configure_environment()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from tentacle_msgs.msg import SegmentDeflections

        rclpy.init()
        self.node = rclpy.create_node("bench_viewer_probe")
        self.times: list[float] = []
        self.valid = 0

        def on_msg(msg: SegmentDeflections) -> None:
            self.times.append(time.monotonic())
            self.valid += bool(msg.valid)

        self.node.create_subscription(SegmentDeflections, "/vision/deflections", on_msg, 50)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def rate_between(self, t0: float, t1: float) -> float:
        return sum(t0 <= t < t1 for t in self.times) / max(1e-9, t1 - t0)

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(timeout=2)
        self.node.destroy_node()
        rclpy.shutdown()


def _rate(times: list[float], t0: float, t1: float) -> float:
    return sum(t0 <= t < t1 for t in times) / max(1e-9, t1 - t0)


def _percentile(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(values, q)) if values else float("nan")


PHASES = (
    ("no viewer", None, ()),
    ("one viewer", 0.0, VIEWER_TOPICS),
    ("viewer, no debug image", 0.0, VIEWER_TOPICS[:2]),
    ("slow viewer", 0.25, VIEWER_TOPICS),
)


def _aggregate(runs: list[dict]) -> dict:
    """One phase over its rounds: medians of the rates, latencies pooled, CPU averaged."""
    import numpy as np

    latency = [v for r in runs for v in r["latency_s"]]
    cpu = {k: float(np.mean([r["cpu_cores"][k] for r in runs])) for k in runs[0]["cpu_cores"]}
    out = {
        k: float(np.median([r[k] for r in runs]))
        for k in ("vision_hz", "viewer_fps", "viewer_deflections_hz", "viewer_debug_image_hz")
    }
    out.update(
        vision_hz_by_round=[r["vision_hz"] for r in runs],
        viewer_fps_by_round=[r["viewer_fps"] for r in runs],
        viewer_frames=sum(r["viewer_frames"] for r in runs),
        cpu_cores=cpu,
        latency_p50_s=_percentile(latency, 50),
        latency_p95_s=_percentile(latency, 95),
        latency_max_s=max(latency) if latency else float("nan"),
        latency_s=latency,
    )
    return out


def run_view(phase_s: float, rounds: int, work: Path) -> dict:
    """The phases, interleaved ``rounds`` times (the machine's other load shifts); returns their numbers."""
    env = {
        **os.environ,
        "ROS_DOMAIN_ID": os.environ.get("ROS_DOMAIN_ID", str(120 + os.getpid() % 30)),
        "PYTHONUNBUFFERED": "1",
    }
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    py, port = sys.executable, _free_port()
    url = f"ws://127.0.0.1:{port}"
    warmup_s = 6.0
    total_s = warmup_s + rounds * len(PHASES) * (phase_s + 3.0) + 8.0
    procs = {
        "vision": subprocess.Popen(
            [
                str(Path(py).parent / "vision_node"),
                "--ros-args",
                "--params-file",
                str(REPO / "config" / "vision.yaml"),
                "-p",
                "auto_reference:=true",
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        ),
        "viewer": subprocess.Popen(
            [str(Path(py).parent / "tentacle"), "view", "--port", str(port)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        ),
    }
    counter = DeflectionCounter()
    try:
        time.sleep(2.0)
        procs["camera"] = subprocess.Popen(
            [py, "-m", "bench.viewer", "--camera", "--duration", str(total_s)],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        time.sleep(warmup_s)
        measured: dict[str, list[dict]] = {name: [] for name, _, _ in PHASES}
        for k in range(rounds):
            for name, read_period, topics in PHASES:
                t0 = time.monotonic()
                cpu0 = {p: cpu_s(procs[p].pid) for p in ("vision", "viewer", "camera")}
                out = work / f"{name.replace(' ', '_').replace(',', '')}_{k}.json"
                if read_period is None:
                    time.sleep(phase_s)
                    viewer = {"arrivals": {}, "latency_s": []}
                else:
                    subprocess.run(
                        [
                            py,
                            "-m",
                            "bench.viewer",
                            "--client",
                            url,
                            "--duration",
                            str(phase_s),
                            "--out",
                            str(out),
                            "--read-period",
                            str(read_period),
                            "--topics",
                            *topics,
                        ],
                        cwd=REPO,
                        env=env,
                        check=True,
                        timeout=phase_s + 60,
                    )
                    viewer = json.loads(out.read_text())
                t1 = time.monotonic()
                # share of one core each process used in this phase (the machine's other load aside)
                cpu = {p: (cpu_s(procs[p].pid) - cpu0[p]) / (t1 - t0) for p in cpu0}
                cpu["viewer client"] = viewer.get("cpu_s", 0.0) / viewer.get("wall_s", 1.0)
                arrivals = viewer["arrivals"]
                frames = arrivals.get("/camera/image_raw", [])
                window = (frames[len(frames) // 10], frames[-1]) if len(frames) > 10 else (t0, t1)
                measured[name].append(
                    {
                        "vision_hz": counter.rate_between(t0, t1),
                        "cpu_cores": cpu,
                        "viewer_fps": _rate(frames, *window) if len(frames) > 10 else 0.0,
                        "viewer_frames": len(frames),
                        "viewer_deflections_hz": _rate(arrivals.get("/vision/deflections", []), *window),
                        "viewer_debug_image_hz": _rate(arrivals.get("/vision/debug_image", []), *window),
                        "latency_s": viewer["latency_s"],
                    }
                )
        phases = {name: _aggregate(runs) for name, runs in measured.items()}
        cam_out, _ = procs["camera"].communicate(timeout=total_s + 30)
        camera_stats = json.loads(cam_out.decode().strip().splitlines()[-1])
    finally:
        counter.close()
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(2)
        for proc in procs.values():
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
    return {"camera": camera_stats, "phases": phases, "rounds": rounds, "valid_deflections": counter.valid}


def chart(result: dict, path: Path) -> None:
    """Rates by phase against the targets; latency distribution with one viewer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    phases = result["phases"]
    names = list(phases)
    x = np.arange(len(names))
    fig, (ax, cx, bx) = plt.subplots(1, 3, figsize=(16, 4.5))
    ax.bar(x - 0.2, [phases[n]["vision_hz"] for n in names], 0.4, label="vision deflections (Hz)")
    ax.bar(x + 0.2, [phases[n]["viewer_fps"] for n in names], 0.4, label="frames at the viewer (fps)")
    ax.axhline(TARGETS["vision_hz"], color="tab:blue", ls="--", lw=1, label="vision target")
    ax.axhline(TARGETS["viewer_fps"], color="tab:orange", ls="--", lw=1, label="viewer target")
    ax.set_xticks(x, names, fontsize=8)
    ax.set_title(
        f"camera {WIDTH}x{HEIGHT} bgr8 at {result['camera']['rate_hz']:.0f} fps; recorder lost "
        f"{result['recorder']['lost_total']} with a viewer, "
        f"{result['recorder_without_viewer']['lost_total']} without",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    bottom = np.zeros(len(names))
    for proc in ("camera", "vision", "viewer", "viewer client"):
        share = np.array([phases[n]["cpu_cores"].get(proc, 0.0) for n in names])
        cx.bar(x, share, 0.6, bottom=bottom, label="bridge" if proc == "viewer" else proc)
        bottom += share
    cx.set_xticks(x, names, fontsize=8)
    cx.set_ylabel("CPU cores used")
    cx.set_title(f"load average {result['load_average'][0]:.1f} on 2 cores", fontsize=9)
    cx.legend(fontsize=8)
    lat = np.asarray(phases["one viewer"]["latency_s"]) * 1e3
    if lat.size:
        bx.hist(lat, bins=40, color="tab:green")
    bx.axvline(TARGETS["latency_p95_s"] * 1e3, color="r", ls="--", label="target (p95)")
    bx.set_xlabel("frame-to-viewer latency (ms), one viewer")
    bx.set_ylabel("frames")
    bx.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one round of 8 s phases and 10 s bags")
    parser.add_argument("--full", action="store_true", help="three rounds of 12 s phases and 20 s bags")
    parser.add_argument("--phase-s", type=float, default=None, help="length of each phase (default 8 s, --full 12 s)")
    parser.add_argument("--rounds", type=int, default=None, help="rounds of the phases (default 1, --full 3)")
    parser.add_argument("--bag-s", type=float, default=None)
    parser.add_argument("--camera", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--client", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--duration", type=float, default=10.0, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--read-period", type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument("--every-channel", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--topics", nargs="+", default=None, help=argparse.SUPPRESS)
    opts = parser.parse_args(argv)
    if opts.camera:
        return camera(opts.duration, FPS)
    if opts.client is not None:
        return client(opts.client, opts.duration, opts.out, opts.read_period, opts.every_channel, opts.topics)
    phase_s = opts.phase_s or (12.0 if opts.full else 8.0)
    rounds = opts.rounds or (3 if opts.full else 1)
    bag_s = opts.bag_s or (20.0 if opts.full else 10.0)
    from bench import bags

    with tempfile.TemporaryDirectory(prefix="bench_viewer_") as tmp:
        result = run_view(phase_s, rounds, Path(tmp))
        # the same recording without and with a viewer, interleaved: what the viewer changes, here and now
        recordings: dict[bool, list[dict]] = {False: [], True: []}
        for k in range(rounds):
            for with_viewer in (False, True):
                folder = Path(tmp) / f"bag_{k}_{'with' if with_viewer else 'without'}"
                folder.mkdir()
                recordings[with_viewer].append(
                    bags.run(bag_s, WIDTH, HEIGHT, FPS, "sensor", folder, viewer=with_viewer)
                )
    last = recordings[True][-1]
    result["recorder"] = {
        k: last[k]
        for k in ("duration_s", "published", "recorded", "lost", "zero_loss", "messages_per_s", "viewer_received")
    }
    result["recorder"]["lost_total"] = sum(sum(r["lost"].values()) for r in recordings[True])
    result["recorder"]["lost_by_round"] = [r["lost"] for r in recordings[True]]
    result["recorder_without_viewer"] = {
        "lost_by_round": [r["lost"] for r in recordings[False]],
        "lost_total": sum(sum(r["lost"].values()) for r in recordings[False]),
    }
    one = result["phases"]["one viewer"]
    result["targets"] = TARGETS
    result["met"] = {
        "viewer_fps": one["viewer_fps"] >= TARGETS["viewer_fps"],
        "vision_hz": min(p["vision_hz"] for n, p in result["phases"].items() if n != "no viewer")
        >= TARGETS["vision_hz"],
        "latency_p95_s": one["latency_p95_s"] <= TARGETS["latency_p95_s"],
        "recorder_lost": result["recorder"]["lost_total"] == 0,
    }
    result.update(
        quick=opts.quick,
        phase_s=phase_s,
        size=f"{rounds} round(s) of 4 phases of {phase_s:.0f} s; {rounds} recording(s) of {bag_s:.0f} s with and "
        "without a viewer",
        confidence=(
            "one round: each rate is one phase's mean and the p95 latency pools one phase's frames (some 120 at "
            "15 fps); the machine's other load shifts between phases, so compare phases of one run"
            if rounds == 1
            else f"rates are medians over {rounds} rounds; latencies pool every round's frames"
        ),
        load_average=os.getloadavg(),
        note="2 CPU cores shared with other jobs (load_average at the end); timings are noisy",
    )
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = "viewer_quick" if opts.quick else "viewer"  # a smoke run does not overwrite the record
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
    chart(result, RESULTS / f"{name}.png")
    summary = {n: {k: v for k, v in p.items() if not isinstance(v, list)} for n, p in result["phases"].items()}
    print(
        json.dumps(
            {
                "phases": summary,
                "recorder": result["recorder"],
                "recorder_without_viewer": result["recorder_without_viewer"],
                "met": result["met"],
            },
            indent=2,
        )
    )
    if opts.quick:  # a smoke run: too short to judge the targets, it only has to run end to end
        return 0
    return 0 if all(result["met"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
