"""Latency of the design service under load: 1, 2, 4 and 8 client processes calling it at once.

Starts `tentacle_design_node` as its own process three times: with its design workers
(``design_workers``, default 2: concurrent designs solved in parallel, and the requests that wait for a
worker gathered into one batched solve), with ``design_workers:=0`` (one design at a time in the node's
process), and with the workers again for requests that ask for the nearest solution (``no_robust``:
the design the 50 ms target was set on, before the least sensitive design became the default and cost
about twice its CPU). For each it runs 1, 2, 4 and 8 client processes that call
``/tentacle_design/design`` back to back (reachable targets from random designs, physics
verification included), all starting together; then one client's ``predict`` calls (surrogate).
Reports p50/p95/p99 per client count and serving mode, every call that failed or got no answer, and
every call that was sent again after ``RESEND_AFTER_S`` without an answer (``calls_resent``: under
many clients a call is lost now and then; a lab client resends, ``RosSession.request``).
The two modes run in the same session on the same machine, so their ratio is the figure to trust
when the machine is busy (say its load with any figure).

    .venv/bin/python -m bench.design_service [--quick] [--full] [--calls N]

Default: 60 calls per client (1,500 calls per mode over the four client counts: p95 from >= 60
calls per count, p99 from >= 240 at 4 and 8 clients); ``--full``: 250 per client; ``--quick``: 10
per client, workers only. Writes bench/results/design_service.json and .png (``--quick``:
design_service_quick.*).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
CLIENT_COUNTS = (1, 2, 4, 8)
#: a call unanswered this long is sent again, as a lab client does (RosSession.request: under many
#: clients a call is lost now and then, below our code); the first answer counts, its latency from the
#: first send
RESEND_AFTER_S = 5.0

# one client process: waits for the services, says it is ready, waits for "go", then calls back to back
CLIENT = r"""
import json, math, os, sys, time
import numpy as np
from tentacle_ros.client import RosSession
from tentacle_msgs.srv import DesignTentacle, PredictShape
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene

kind, n, seed, flag_dir, RESEND_S = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], float(sys.argv[5])
rng = np.random.default_rng(seed)
scene = load_scene()
phis = rng.uniform(0, 2 * math.pi, (n, 3))
targets = get_model("elastica").solve_batch(scene, phis, 0.005).dx_m
out = {"latency_s": [], "failed": 0, "messages": [], "resent": 0}
with RosSession(f"bench_client_{seed}", events=True) as s:  # as `tentacle design` calls
    design = s.node.create_client(DesignTentacle, "/tentacle_design/design")
    predict = s.node.create_client(PredictShape, "/tentacle_design/predict")
    s.wait_until(lambda: design.service_is_ready() and predict.service_is_ready(), 120, "services")
    open(os.path.join(flag_dir, f"ready_{seed}"), "w").close()
    deadline = time.monotonic() + 300
    while not os.path.exists(os.path.join(flag_dir, "go")) and time.monotonic() < deadline:
        time.sleep(0.01)
    for i in range(n):
        if kind.startswith("design"):
            client, req = design, DesignTentacle.Request(desired_dx=[float(v) for v in targets[i]])
            req.no_robust = kind == "design_nearest"
        else:
            client, req = predict, PredictShape.Request(phi=[float(v) for v in phis[i]], field_tesla=0.005)
        t0 = time.perf_counter()
        try:
            resp, sends = s.request(client, req, 60.0, kind, resend_after_s=RESEND_S)
            out["resent"] += sends > 1
            ok = resp.success
            if not ok:
                out["messages"].append(resp.message)
        except TimeoutError as exc:
            ok = False
            out["messages"].append(str(exc))
        out["latency_s"].append(time.perf_counter() - t0)
        out["failed"] += 0 if ok else 1
print(json.dumps(out))
"""


def unused_ros_domain() -> int:
    """A ROS domain (120..219) with no Fast DDS shared-memory ports on this host and not claimed by a lab
    (``tentacle up``): clients and node must meet no other process's ``/tentacle_design``."""
    from tentacle_ros.dds import domain_claimed

    taken = set()
    for f in Path("/dev/shm").glob("fastdds_port*"):
        digits = f.name[len("fastdds_port") :].split("_")[0]
        if digits.isdigit():
            taken.add((int(digits) - 7400) // 250)
    start = os.getpid() % 100
    for k in range(100):
        domain = 120 + (start + k) % 100
        if domain not in taken and not domain_claimed(domain):
            return domain
    return 120 + start


def run_clients(kind: str, n: int, n_clients: int, seed0: int) -> list[dict[str, Any]]:
    """``n_clients`` processes of ``n`` calls each, started together once every one has found the service."""
    with tempfile.TemporaryDirectory() as flags:
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", CLIENT, kind, str(n), str(seed0 + i), flags, str(RESEND_AFTER_S)],
                stdout=subprocess.PIPE,
                text=True,
            )
            for i in range(n_clients)
        ]
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and len(list(Path(flags).glob("ready_*"))) < n_clients:
            if any(p.poll() is not None for p in procs):
                break
            time.sleep(0.05)
        (Path(flags) / "go").touch()
        results = []
        for p in procs:
            stdout = p.communicate(timeout=1800)[0].strip()
            lines = stdout.splitlines()
            if p.returncode != 0 or not lines:
                results.append(
                    {"latency_s": [], "failed": n, "messages": [f"client exited {p.returncode}"], "resent": 0}
                )
            else:
                results.append(json.loads(lines[-1]))
        return results


def percentiles(latencies: list[float]) -> dict[str, float]:
    a = np.asarray(latencies) * 1e3
    if a.size == 0:
        return {"p50_ms": float("nan"), "p95_ms": float("nan"), "p99_ms": float("nan"), "mean_ms": float("nan"), "n": 0}
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p95_ms": float(np.percentile(a, 95)),
        "p99_ms": float(np.percentile(a, 99)),
        "mean_ms": float(a.mean()),
        "n": int(a.size),
    }


def start_node(design_workers: int) -> tuple[subprocess.Popen[bytes], Path, float]:
    """The design node as its own process; returns once it logs that its solver (and workers) are ready."""
    log = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)
    node = subprocess.Popen(
        [
            str(Path(sys.executable).parent / "tentacle_design_node"),
            "--ros-args",
            "-p",
            f"design_workers:={design_workers}",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1800:
        text = Path(log.name).read_text()
        if "design solver ready" in text:
            return node, Path(log.name), time.monotonic() - t0
        if node.poll() is not None:
            raise SystemExit("design node died:\n" + text[-3000:])
        time.sleep(0.5)
    node.kill()
    raise SystemExit("design node not ready within 30 min:\n" + Path(log.name).read_text()[-3000:])


def stop_node(node: subprocess.Popen[bytes]) -> None:
    node.send_signal(signal.SIGINT)
    try:
        node.wait(timeout=30)
    except subprocess.TimeoutExpired:
        node.kill()


def measure_mode(design_workers: int, n_each: int, with_predict: bool, nearest: bool = False) -> dict[str, Any]:
    """Every client count against one node; the node's start-up time; predict from one client.
    ``nearest``: the requests ask for the nearest solution (``no_robust``), not the least sensitive design."""
    node, log, ready_s = start_node(design_workers)
    mode: dict[str, Any] = {
        "design_workers": design_workers,
        "design": "nearest solution (no_robust)" if nearest else "least sensitive (default)",
        "node_ready_s": ready_s,
        "clients": {},
    }
    try:
        for count in CLIENT_COUNTS:
            clients = run_clients("design_nearest" if nearest else "design", n_each, count, seed0=100 * count)
            latencies = [t for c in clients for t in c["latency_s"]]
            mode["clients"][str(count)] = {
                **percentiles(latencies),
                "calls": count * n_each,
                "failed_or_dropped": sum(c["failed"] for c in clients) + count * n_each - len(latencies),
                "resent": sum(c["resent"] for c in clients),
                "failure_messages": sorted({m for c in clients for m in c["messages"]})[:5],
                "latency_ms": [round(t * 1e3, 3) for t in latencies],
            }
        if with_predict:
            predicts = run_clients("predict", n_each, 1, seed0=7)[0]
            mode["predict_single_client"] = {**percentiles(predicts["latency_s"]), "failed": predicts["failed"]}
    finally:
        stop_node(node)
        log.unlink(missing_ok=True)
    return mode


def chart(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    styles = {"workers": ("C0", "o"), "in_process": ("C3", "s"), "workers_nearest": ("C2", "^")}
    for name, mode in result["modes"].items():
        colour, marker = styles.get(name, ("C2", "^"))
        counts = [int(c) for c in mode["clients"]]
        label = f"{mode['design_workers']} design workers" if mode["design_workers"] else "in-process (one at a time)"
        if name == "workers_nearest":
            label += ", nearest solution"
        for key, ls in (("p50_ms", ":"), ("p95_ms", "-"), ("p99_ms", "--")):
            values = [mode["clients"][str(c)][key] for c in counts]
            ax.plot(counts, values, ls=ls, color=colour, marker=marker, label=f"{label} {key[:3]}")
    ax.axhline(50.0, color="k", lw=0.8, ls="-.", label="target p95 50 ms at 4 clients")
    ax.set_xscale("log", base=2)
    ax.set_xticks(list(CLIENT_COUNTS), [str(c) for c in CLIENT_COUNTS])
    ax.set_xlabel("client processes calling /tentacle_design/design at once")
    ax.set_ylabel("design latency (ms)")
    ax.set_title(f"Design service under load ({result['calls_per_client']} calls per client, {result['load']})")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 calls per client, workers only (smoke test)")
    parser.add_argument("--full", action="store_true", help="250 calls per client")
    parser.add_argument("--calls", type=int, default=None, help="calls per client (default 60)")
    args = parser.parse_args(argv)
    n_each = args.calls or (10 if args.quick else 250 if args.full else 60)
    from tentacle_ros.dds import configure_environment

    configure_environment()
    # a domain of its own: another lab process on the same domain answers as /tentacle_design too
    os.environ["ROS_DOMAIN_ID"] = str(unused_ros_domain())
    load_before = os.getloadavg()[0]
    t0 = time.monotonic()
    modes = {"workers": measure_mode(2, n_each, with_predict=True)}
    if not args.quick:
        modes["in_process"] = measure_mode(0, n_each, with_predict=False)
        modes["workers_nearest"] = measure_mode(2, n_each, with_predict=False, nearest=True)
    workers4 = modes["workers"]["clients"]["4"]
    result: dict[str, Any] = {
        "machine": f"{os.cpu_count()}-core VM, no GPU, shared with other work (timings noisy)",
        "load": f"load average {load_before:.1f} at start, {os.getloadavg()[0]:.1f} at end",
        "command": "python -m bench.design_service" + (" --quick" if args.quick else " --full" if args.full else ""),
        "size": f"{n_each} design calls per client process, client counts {list(CLIENT_COUNTS)}",
        "confidence": (
            f"p95 from {n_each} to {8 * n_each} calls per point, p99 from {4 * n_each} calls at 4 clients; "
            "on a shared machine the run-to-run spread of p95 is tens of percent: compare the two modes "
            "of one run"
        ),
        "calls_per_client": n_each,
        "resend_after_s": RESEND_AFTER_S,
        "calls_resent": {name: {c: m["clients"][c]["resent"] for c in m["clients"]} for name, m in modes.items()},
        "wall_time_s": time.monotonic() - t0,
        "modes": modes,
        "target": {"design_p95_ms_at_4_clients": 50.0, "failed_or_dropped": 0},
        "met": {
            "no_call_lost": all(
                m["clients"][c]["failed_or_dropped"] == 0 for m in modes.values() for c in m["clients"]
            ),
            "least_sensitive_p95_at_4_clients": bool(workers4["p95_ms"] <= 50.0),
        },
    }
    if "workers_nearest" in modes:
        result["met"]["nearest_solution_p95_at_4_clients"] = bool(
            modes["workers_nearest"]["clients"]["4"]["p95_ms"] <= 50.0
        )
    if "in_process" in modes:
        result["p95_ratio_in_process_over_workers"] = {
            c: modes["in_process"]["clients"][c]["p95_ms"] / modes["workers"]["clients"][c]["p95_ms"]
            for c in modes["workers"]["clients"]
        }
    RESULTS.mkdir(exist_ok=True)
    stem = "design_service_quick" if args.quick else "design_service"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=1))
    chart(result, RESULTS / f"{stem}.png")
    summary = {
        name: {c: {k: round(v[k], 1) for k in ("p50_ms", "p95_ms", "p99_ms")} for c, v in m["clients"].items()}
        for name, m in modes.items()
    }
    print(
        json.dumps(
            {"load": result["load"], "met": result["met"], "resent": result["calls_resent"], "p95_p99": summary},
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
