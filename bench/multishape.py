"""Multi-shape design (issue 17): one magnetisation for several (shape, field) pairs.

With the shipped config and the cached solver (cache/, built on first use):
  * accuracy in the core: sets the tentacle can make (the elastica's deflections of one random design
    at +5 and -5 mT; at 5 mT along -y and at a random angle in [-90, 90] deg; three shapes +5 mT,
    -5 mT, 5 mT at 45 deg) are designed and the answer verified in the physics: MAPE per shape
    (target <= 2 %), the share reached, the field-path check;
  * reachability: sets that are not makeable (a shape and its opposite at the same field; a shape
    and 3x a shape) must be flagged infeasible, the second with the scaled pair as the limit;
  * latency through the service: `tentacle_design_node` as its own process, one client process
    making two-shape (+5/-5 mT) requests, p50/p95/p99 (target p95 <= 200 ms).
Writes bench/results/multishape.json and .png.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
FIELD_T = 0.005

CLIENT = r"""
import json, math, sys, time
import numpy as np
from tentacle_ros.client import RosSession
from tentacle_msgs.srv import DesignTentacle
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene

n, seed, b = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
rng = np.random.default_rng(seed)
scene, model = load_scene(), get_model("elastica")
targets = []
while len(targets) < n:
    phi = rng.uniform(0, 2 * math.pi, (1, 3))
    a, c = model.solve_batch(scene, phi, b), model.solve_batch(scene, phi, -b)
    if a.valid[0] and c.valid[0]:
        targets.append(np.concatenate([a.dx_m[0], c.dx_m[0]]))
out = {"latency_s": [], "failed": 0, "feasible": 0, "server_s": [], "messages": []}
with RosSession(f"bench_multishape_{seed}") as s:
    design = s.node.create_client(DesignTentacle, "/tentacle_design/design")
    s.wait_until(design.service_is_ready, 60, "design service")
    for t in targets:
        req = DesignTentacle.Request(desired_dx=[float(v) for v in t], field_tesla_per_shape=[b, -b])
        t0 = time.perf_counter()
        try:
            resp = s.wait_for(design.call_async(req), 30.0, "design")
            ok = resp.success
            out["feasible"] += int(ok and resp.feasible)
            out["server_s"].append(resp.solve_time_s)
            if not ok:
                out["messages"].append(resp.message)
        except TimeoutError as exc:
            ok = False
            out["messages"].append(str(exc))
        out["latency_s"].append(time.perf_counter() - t0)
        out["failed"] += 0 if ok else 1
print(json.dumps(out))
"""


def makeable_sets(kind: str, n: int, rng: np.random.Generator) -> list[tuple[np.ndarray, list, np.ndarray]]:
    """(desired (S, K), fields, true phi) of ``n`` random designs that are stable at every field."""
    from tentacle_core.physics import get_model
    from tentacle_core.physics.field import FieldVector
    from tentacle_core.scene import load_scene

    scene, model = load_scene(), get_model("elastica")
    out = []
    while len(out) < n:
        phi = rng.uniform(0.0, 2 * math.pi, 3)
        if kind == "plus_minus_5mT":
            fields: list = [FIELD_T, -FIELD_T]
        elif kind == "two_angles":
            fields = [FieldVector(FIELD_T, 0.0), FieldVector(FIELD_T, math.radians(rng.uniform(-90.0, 90.0)))]
        else:
            fields = [FIELD_T, -FIELD_T, FieldVector(FIELD_T, math.radians(45.0))]
        results = [model.solve(scene, phi, f) for f in fields]
        if all(r.valid for r in results):
            out.append((np.stack([r.dx_m for r in results]), fields, phi))
    return out


def accuracy(designer, kind: str, n: int, rng: np.random.Generator) -> dict:
    """Design every set, verify each answer again in the elastica (independently of the solver)."""
    from tentacle_core.physics import get_model
    from tentacle_core.scene import load_scene

    scene, model = load_scene(), get_model("elastica")
    mapes, times, feasible, path_ok, recheck = [], [], 0, 0, []
    for desired, fields, _phi in makeable_sets(kind, n, rng):
        result = designer.design(desired, fields)
        times.append(result.solve_time_s)
        feasible += int(result.feasible)
        path_ok += int(result.path.stable)
        for j, f in enumerate(fields):
            check = model.solve(scene, result.phi_rad, f)
            d = desired[j]
            mapes.append(float(np.sum(np.abs(check.dx_m - d)) / np.sum(np.abs(d))) if check.valid else math.inf)
            recheck.append(float(np.max(np.abs(check.dx_m - result.verified_dx_m[j]))) if check.valid else math.inf)
    m = np.asarray(mapes)
    return {
        "sets": n,
        "shapes_per_set": len(fields),
        "feasible_sets": feasible,
        "path_stable_sets": path_ok,
        "mape_per_shape": {
            "median": float(np.median(m)),
            "p95": float(np.percentile(m, 95)),
            "max": float(m.max()),
            "share_within_2_percent": float(np.mean(m <= 0.02)),
        },
        "verified_equals_recheck_max_m": float(np.max(recheck)),
        "design_time_ms": {"median": 1e3 * float(np.median(times)), "p95": 1e3 * float(np.percentile(times, 95))},
        "mapes": m.tolist(),
    }


def unreachable(designer, n: int, rng: np.random.Generator) -> dict:
    """Sets that are not makeable: a shape and its opposite at one field; a shape and 3x a shape."""
    opposite = scaled = limit_two = 0
    others = []
    for desired, _fields, _phi in makeable_sets("plus_minus_5mT", n, rng):
        a = desired[0]
        r1 = designer.design([a, -a], [FIELD_T, FIELD_T])
        opposite += int(not r1.feasible and r1.limiting_shape in (0, 1))
        r2 = designer.design([a, 3.0 * desired[1]], [FIELD_T, -FIELD_T])
        scaled += int(not r2.feasible)
        limit_two += int(not r2.feasible and r2.limiting_shape == 1)
        if r2.feasible or r2.limiting_shape != 1:
            others.append(
                {
                    "feasible": r2.feasible,
                    "limiting_shape": r2.limiting_shape,
                    "feasible_alone": r2.feasible_per_shape.tolist(),
                    "message": r2.message,
                }
            )
    return {
        "sets_each": n,
        "opposite_at_one_field_flagged": opposite,
        "tripled_second_flagged": scaled,
        "tripled_second_limited_by_pair_2": limit_two,
        "tripled_other_answers": others,
    }


def issue_example(designer) -> dict:
    """The issue's example, `--dx-mm 1 0 -5 --field-mt 5 --dx-mm -1 -2 1 --field-mt -5` (paper C at +5 mT,
    paper B at -5 mT; neither is reachable alone at 5 mT in this scene, see the README)."""
    r = designer.design([[1e-3, 0.0, -5e-3], [-1e-3, -2e-3, 1e-3]], [FIELD_T, -FIELD_T])
    return {
        "feasible": r.feasible,
        "limiting_shape": r.limiting_shape,
        "feasible_alone": r.feasible_per_shape.tolist(),
        "nearest_reachable_set_mm": (r.verified_dx_m * 1e3).round(3).tolist(),
        "error_max_mm": (r.error_max_m * 1e3).round(3).tolist(),
        "path_stable": r.path.stable,
        "message": r.message,
        "time_ms": 1e3 * r.solve_time_s,
    }


def service_latency(n: int) -> dict:
    from tentacle_ros.dds import configure_environment

    configure_environment()
    os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    log = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)
    node = subprocess.Popen(
        [str(Path(sys.executable).parent / "tentacle_design_node")], stdout=log, stderr=subprocess.STDOUT
    )
    try:
        t0 = time.monotonic()
        while "design solver ready" not in Path(log.name).read_text():
            time.sleep(0.5)
            if node.poll() is not None or time.monotonic() - t0 > 1800:
                raise SystemExit("design node did not come up:\n" + Path(log.name).read_text()[-3000:])
        client = subprocess.run(
            [sys.executable, "-c", CLIENT, str(n), "7", str(FIELD_T)], capture_output=True, text=True, timeout=1800
        )
        out = json.loads(client.stdout.strip().splitlines()[-1])
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(timeout=30)
    a = np.asarray(out["latency_s"]) * 1e3
    return {
        "calls": int(a.size),
        "failed": out["failed"],
        "feasible": out["feasible"],
        "p50_ms": float(np.percentile(a, 50)),
        "p95_ms": float(np.percentile(a, 95)),
        "p99_ms": float(np.percentile(a, 99)),
        "server_median_ms": 1e3 * float(np.median(out["server_s"])),
        "failure_messages": sorted(set(out["messages"]))[:5],
        "latency_ms": a.tolist(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 sets per case and 20 service calls")
    parser.add_argument("--full", action="store_true", help="100 sets per case, 30 unreachable, 200 service calls")
    args = parser.parse_args(argv)
    n_sets, n_bad, n_calls = (10, 5, 20) if args.quick else (100, 30, 200) if args.full else (50, 20, 100)
    t_start, load_before = time.monotonic(), os.getloadavg()[0]
    from tentacle_core.config import CACHE_DIR
    from tentacle_core.design.inverse import DesignSolver
    from tentacle_core.design.multishape import MultiShapeDesigner
    from tentacle_core.scene import load_scene

    solver = DesignSolver.load_or_build(load_scene(), FIELD_T, CACHE_DIR, progress=print)
    designer = MultiShapeDesigner(solver)
    rng = np.random.default_rng(17)
    cases = {kind: accuracy(designer, kind, n_sets, rng) for kind in ("plus_minus_5mT", "two_angles", "three_shapes")}
    result = {
        "machine": "2-core VM, no GPU, shared with other work (timings noisy)",
        "command": "python -m bench.multishape" + (" --quick" if args.quick else " --full" if args.full else ""),
        "size": f"{n_sets} makeable sets per case, {n_bad} unreachable ones, {n_calls} service calls",
        "confidence": (
            f"the share reached +-{100 * 0.5 / n_sets**0.5:.0f} % at most (binomial standard error); "
            f"p95 latency from {n_calls} calls (the {max(1, n_calls // 20)}-th slowest); timings noisy"
        ),
        "makeable_sets": cases,
        "unreachable_sets": unreachable(designer, n_bad, rng),
        "issue_example": issue_example(designer),
        "service_two_shapes": service_latency(n_calls),
        "targets": {"mape_per_shape": 0.02, "service_p95_ms": 200.0, "unreachable_flagged": "all"},
    }
    result["wall_s"] = round(time.monotonic() - t_start, 1)
    result["load"] = f"load average {load_before:.1f} at start, {os.getloadavg()[0]:.1f} at end"
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "multishape.json").write_text(json.dumps(result, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for kind, case in cases.items():
        m = np.sort(np.asarray(case["mapes"])) * 100
        left.plot(m, np.arange(1, m.size + 1) / m.size, label=kind.replace("_", " "))
    left.axvline(2.0, color="r", ls="--", lw=0.8, label="target 2 %")
    left.set_xscale("log")
    left.set_xlabel("MAPE per shape, verified in the elastica (%)")
    left.set_ylabel("share of shapes")
    left.legend(fontsize=8)
    lat = np.asarray(result["service_two_shapes"]["latency_ms"])
    right.hist(lat, bins=30)
    right.axvline(200.0, color="r", ls="--", lw=0.8, label="target p95 200 ms")
    right.axvline(result["service_two_shapes"]["p95_ms"], color="k", lw=0.8, label="p95")
    right.set_xlabel("two-shape design through the service (ms)")
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / "multishape.png", dpi=120)
    summary = {k: v for k, v in result.items() if k != "makeable_sets"}
    summary["makeable_sets"] = {k: {kk: vv for kk, vv in v.items() if kk != "mapes"} for k, v in cases.items()}
    summary["service_two_shapes"] = {k: v for k, v in result["service_two_shapes"].items() if k != "latency_ms"}
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
