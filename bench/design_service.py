"""Latency of the design service from separate client processes (issue: design node targets).

Starts `tentacle_design_node` as its own process (with the cached solver), then:
  * one client process: 200 `design` calls (with physics verification) and 200 `predict` calls
    (surrogate), p50/p95/p99;
  * 4 concurrent client processes: 250 calls each (1,000 in all, designs and predicts mixed), counting
    failed or dropped calls.
Writes bench/results/design_service.json and .png.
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

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"

CLIENT = r"""
import json, math, sys, time
import numpy as np
from tentacle_ros.client import RosSession
from tentacle_msgs.srv import DesignTentacle, PredictShape
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene

kind, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
rng = np.random.default_rng(seed)
scene = load_scene()
phis = rng.uniform(0, 2 * math.pi, (n, 3))
targets = get_model("elastica").solve_batch(scene, phis, 0.005).dx_m
out = {"latency_s": [], "kind": [], "failed": 0, "messages": []}
with RosSession(f"bench_client_{seed}") as s:
    design = s.node.create_client(DesignTentacle, "/tentacle_design/design")
    predict = s.node.create_client(PredictShape, "/tentacle_design/predict")
    s.wait_until(lambda: design.service_is_ready() and predict.service_is_ready(), 60, "services")
    for i in range(n):
        which = kind if kind != "mixed" else ("design" if i % 2 == 0 else "predict")
        if which == "design":
            client, req = design, DesignTentacle.Request(desired_dx=[float(v) for v in targets[i]])
        else:
            client, req = predict, PredictShape.Request(phi=[float(v) for v in phis[i]], field_tesla=0.005)
        t0 = time.perf_counter()
        try:
            resp = s.wait_for(client.call_async(req), 30.0, which)
            ok = resp.success
            if not ok:
                out["messages"].append(resp.message)
        except TimeoutError as exc:
            ok = False
            out["messages"].append(str(exc))
        out["latency_s"].append(time.perf_counter() - t0)
        out["kind"].append(which)
        out["failed"] += 0 if ok else 1
print(json.dumps(out))
"""


def run_clients(kind: str, n: int, n_clients: int) -> list[dict]:
    procs = [
        subprocess.Popen([sys.executable, "-c", CLIENT, kind, str(n), str(seed)], stdout=subprocess.PIPE, text=True)
        for seed in range(n_clients)
    ]
    return [json.loads(p.communicate(timeout=1800)[0].strip().splitlines()[-1]) for p in procs]


def percentiles(latencies: list[float]) -> dict[str, float]:
    a = np.asarray(latencies) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p95_ms": float(np.percentile(a, 95)),
        "p99_ms": float(np.percentile(a, 99)),
        "mean_ms": float(a.mean()),
        "n": int(a.size),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 calls instead of 200, 4 x 25 instead of 4 x 250")
    args = parser.parse_args(argv)
    n_single, n_each = (20, 25) if args.quick else (200, 250)
    from tentacle_ros.dds import configure_environment

    configure_environment()
    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    log = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)
    node = subprocess.Popen(
        [str(Path(sys.executable).parent / "tentacle_design_node")], stdout=log, stderr=subprocess.STDOUT
    )
    try:
        ready = False
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1800 and not ready:
            time.sleep(0.5)
            ready = "design solver ready" in Path(log.name).read_text()
            if node.poll() is not None:
                raise SystemExit("design node died:\n" + Path(log.name).read_text()[-3000:])
        startup_s = time.monotonic() - t0
        single_design = run_clients("design", n_single, 1)[0]
        single_predict = run_clients("predict", n_single, 1)[0]
        concurrent = run_clients("mixed", n_each, 4)
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(timeout=30)
    lat_design = [t for c in concurrent for t, k in zip(c["latency_s"], c["kind"]) if k == "design"]
    lat_predict = [t for c in concurrent for t, k in zip(c["latency_s"], c["kind"]) if k == "predict"]
    result = {
        "machine": "2-core CI-class VM, no GPU (shared with other work: timings noisy)",
        "command": "python -m bench.design_service" + (" --quick" if args.quick else ""),
        "node_ready_s": startup_s,
        "design_single_client": {**percentiles(single_design["latency_s"]), "failed": single_design["failed"]},
        "predict_single_client": {**percentiles(single_predict["latency_s"]), "failed": single_predict["failed"]},
        "concurrent_4_clients": {
            "calls": sum(len(c["latency_s"]) for c in concurrent),
            "failed_or_dropped": sum(c["failed"] for c in concurrent),
            "design": percentiles(lat_design),
            "predict": percentiles(lat_predict),
            "failure_messages": sorted({m for c in concurrent for m in c["messages"]})[:10],
        },
        "targets": {"design_p95_ms": 50.0, "predict_p95_ms": 5.0, "failed_in_1000_concurrent": 0},
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "design_service.json").write_text(json.dumps(result, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    data = [
        np.asarray(single_design["latency_s"]) * 1e3,
        np.asarray(single_predict["latency_s"]) * 1e3,
        np.asarray(lat_design) * 1e3,
        np.asarray(lat_predict) * 1e3,
    ]
    ax.boxplot(data, whis=(1, 99), showfliers=False)
    ax.set_xticks([1, 2, 3, 4], ["design\n1 client", "predict\n1 client", "design\n4 clients", "predict\n4 clients"])
    ax.set_yscale("log")
    ax.set_ylabel("latency (ms), whiskers p1-p99")
    ax.axhline(50, color="r", ls="--", lw=0.8, label="design target p95 50 ms")
    ax.axhline(5, color="g", ls="--", lw=0.8, label="predict target p95 5 ms")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / "design_service.png", dpi=120)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
