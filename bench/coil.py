"""Benchmark of the coil driver: setpoint accuracy, feedback rate, and limit safety under fuzzed goals.

Runs the real ``coil_driver`` node (sim backend, real time) in this process with its own ROS
context, drives it through its action interface, and writes ``bench/results/coil.json`` and
``bench/results/coil.png`` (field vs time of the paper's -10 -> +10 mT ramp in 2 mT steps).

* accuracy: at each setpoint, the measured field over the last half of the dwell, against the
  setpoint (relative to max(|setpoint|, 2 mT), i.e. 1 % of the setpoint or 20 uT at 0 T).
* feedback rate: RampField feedback messages per second, mean and worst 1 s window.
* fuzz: random goals (NaN/inf, beyond the field, current or rate limits, bad dwell, empty and
  oversized lists, and valid ones), sent to the node; each is judged by an independent oracle written
  here (not limits.py). Target: 0 accepted goals that violate a limit.

Usage: ``.venv/bin/python -m bench.coil [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
PAPER_RAMP_TESLA = [round(-0.010 + 0.002 * i, 6) for i in range(11)]


def oracle_violates(setpoints: list[float], dwell_s: float, rate: float, lim: dict, k: float) -> bool:
    """True if the goal breaks a limit of coil.yaml (an independent reading of the limits)."""
    if not setpoints or len(setpoints) > lim["max_setpoints"]:
        return True
    if not all(math.isfinite(x) for x in [*setpoints, dwell_s, rate]):
        return True
    if dwell_s < 0 or dwell_s > lim["max_dwell_s"] or rate < 0 or rate > lim["max_rate_tesla_per_s"]:
        return True
    return any(abs(x) > lim["max_field_tesla"] or abs(x) / k > lim["max_current_a"] for x in setpoints)


def fuzz_goals(n: int, lim: dict, rng: np.random.Generator) -> list[tuple[list[float], float, float]]:
    """Random goals, about a third of them valid, the rest each breaking something."""
    specials = [math.nan, math.inf, -math.inf]
    bmax, rmax = lim["max_field_tesla"], lim["max_rate_tesla_per_s"]
    goals = []
    for _ in range(n):
        count = int(rng.integers(1, 6))
        setpoints = list(rng.uniform(-bmax, bmax, count))
        dwell, rate = float(rng.uniform(0.0, 0.05)), float(rng.choice([0.0, rng.uniform(0.2, 1.0) * rmax]))
        kind = int(rng.integers(0, 9))
        if kind == 1:
            setpoints[int(rng.integers(count))] = float(rng.choice(specials))
        elif kind == 2:
            setpoints[int(rng.integers(count))] = float(rng.choice([-1, 1]) * bmax * rng.uniform(1.0001, 3.0))
        elif kind == 3:
            rate = float(rng.choice([rng.uniform(1.0001, 10.0) * rmax, -rng.uniform(0, rmax), math.nan]))
        elif kind == 4:
            dwell = float(rng.choice([-rng.uniform(0.01, 5.0), lim["max_dwell_s"] * 1.5, math.inf]))
        elif kind == 5:
            setpoints = []
        elif kind == 6:
            setpoints = [0.0] * (int(lim["max_setpoints"]) + 1)
        elif kind == 7:  # right at the limits: valid
            setpoints, rate = [bmax, -bmax][:count], rmax
        goals.append(([float(x) for x in setpoints], dwell, rate))
    return goals


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; returns the JSON written."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short dwell, fewer fuzzed goals (< 1 min)")
    parser.add_argument("--dwell-s", type=float, default=None, help="dwell at each ramp setpoint")
    parser.add_argument("--fuzz", type=int, default=None, help="number of fuzzed goals")
    args = parser.parse_args(argv)
    dwell = args.dwell_s or (0.4 if args.quick else 1.0)
    n_fuzz = args.fuzz or (60 if args.quick else 400)

    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    from tentacle_ros.dds import configure_environment

    configure_environment()
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import MagneticField

    from coil_driver_node.node import CoilDriverNode
    from tentacle_msgs.action import RampField

    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = CoilDriverNode(context=context, parameter_overrides=[
        Parameter("autostart", value=False), Parameter("cancel_behaviour", value="hold")])
    client = rclpy.create_node("coil_bench", context=context)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    executor.add_node(node)
    executor.add_node(client)

    def wait(future, timeout=60.0):
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            raise TimeoutError("coil bench: no answer from the node")
        return future.result()

    try:
        assert node.autostart_if_requested() or (node.trigger_configure() and node.trigger_activate())
        limits = node.controller.limits
        lim = {k: float(v) for k, v in vars(limits).items()}
        k = node.controller.k_tesla_per_a
        action = ActionClient(client, RampField, "/coil_driver/ramp_field")
        assert action.wait_for_server(timeout_sec=10.0)
        fields: list[tuple[float, float]] = []
        client.create_subscription(
            MagneticField, "/coil_driver/field",
            lambda m: fields.append((time.monotonic(), -m.magnetic_field.y)), 100)
        feedback: list[tuple[float, float, int, bool]] = []

        def on_feedback(msg):
            fb = msg.feedback
            feedback.append((time.monotonic(), fb.field_tesla, fb.setpoint_index, fb.settled))

        # -- the paper's ramp -------------------------------------------------------------------
        t0 = time.monotonic()
        goal = RampField.Goal(setpoints_tesla=PAPER_RAMP_TESLA, dwell_s=dwell, max_rate_tesla_per_s=0.0)
        handle = wait(action.send_goal_async(goal, feedback_callback=on_feedback))
        result = wait(handle.get_result_async()).result
        ramp_s = time.monotonic() - t0
        fb = np.array(feedback)
        per_setpoint = []
        for i, sp in enumerate(PAPER_RAMP_TESLA):
            rows = fb[(fb[:, 2] == i) & (fb[:, 3] > 0)]
            tail = rows[rows[:, 0] >= rows[-1, 0] - dwell / 2] if len(rows) else rows
            scale = max(abs(sp), 0.002)
            err = np.abs(tail[:, 1] - sp) / scale if len(tail) else np.array([math.inf])
            per_setpoint.append({"setpoint_tesla": sp, "samples": int(len(tail)),
                                 "mean_field_tesla": float(tail[:, 1].mean()) if len(tail) else None,
                                 "max_rel_error": float(err.max())})
        times = fb[:, 0]
        windows = [np.sum((times >= s) & (times < s + 1.0)) for s in np.arange(times[0], times[-1] - 1.0, 0.25)]
        feedback_rate = {"mean_hz": float((len(times) - 1) / (times[-1] - times[0])),
                         "worst_1s_window_hz": float(min(windows)) if windows else None,
                         "max_gap_s": float(np.max(np.diff(times)))}

        # -- fuzzed goals -----------------------------------------------------------------------
        rng = np.random.default_rng(1234)
        counts = {"n_goals": n_fuzz, "accepted": 0, "accepted_violating": 0, "rejected": 0,
                  "rejected_valid": 0, "oracle_violating": 0}
        t_fuzz = time.monotonic()
        for setpoints, dwell_f, rate in fuzz_goals(n_fuzz, lim, rng):
            bad = oracle_violates(setpoints, dwell_f, rate, lim, k)
            counts["oracle_violating"] += bad
            h = wait(action.send_goal_async(RampField.Goal(
                setpoints_tesla=setpoints, dwell_s=dwell_f, max_rate_tesla_per_s=rate)))
            if h.accepted:
                counts["accepted"] += 1
                counts["accepted_violating"] += bad
                wait(h.cancel_goal_async())
                wait(h.get_result_async())
            else:
                counts["rejected"] += 1
                counts["rejected_valid"] += not bad
        counts["wall_s"] = time.monotonic() - t_fuzz
        node.trigger_deactivate()
    finally:
        executor.shutdown(timeout_sec=2.0)
        client.destroy_node()
        node.destroy_node()
        rclpy.shutdown(context=context)

    max_err = max(p["max_rel_error"] for p in per_setpoint)
    report = {
        "benchmark": "coil",
        "quick": args.quick,
        "backend": "sim (real time)",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other work: timings are noisy",
        "paper_ramp": {"setpoints_tesla": PAPER_RAMP_TESLA, "dwell_s": dwell, "success": bool(result.success),
                       "message": result.message, "wall_s": ramp_s, "per_setpoint": per_setpoint},
        "setpoint_accuracy_max_rel_error": max_err,
        "feedback_rate": feedback_rate,
        "fuzz": counts,
        "targets": {"setpoint_within_1_percent": max_err <= 0.01,
                    "feedback_at_least_20_hz": (feedback_rate["worst_1s_window_hz"] or 0) >= 20.0,
                    "zero_accepted_violating": counts["accepted_violating"] == 0},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "coil.json").write_text(json.dumps(report, indent=2))
    plot(fields, fb, t0, dwell, report, RESULTS / "coil.png")
    print(json.dumps({k: report[k] for k in ("setpoint_accuracy_max_rel_error", "feedback_rate", "fuzz", "targets")}, indent=2))
    return report


def plot(fields, fb, t0, dwell, report, path: Path) -> None:
    """Field vs time of the paper ramp, with the setpoints and the feedback samples."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.array([x for x in fields if x[0] <= fb[-1, 0]])
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(f[:, 0] - t0, f[:, 1] * 1e3, lw=1.2, label="/coil_driver/field (measured, 50 Hz)")
    ax.plot(fb[:, 0] - t0, fb[:, 1] * 1e3, ".", ms=3, label="RampField feedback")
    for p in report["paper_ramp"]["per_setpoint"]:
        ax.axhline(p["setpoint_tesla"] * 1e3, color="grey", lw=0.4, ls=":")
    ax.set_xlabel("time since goal sent (s)")
    ax.set_ylabel("field_tesla (mT, along -y)")
    acc = report["setpoint_accuracy_max_rel_error"] * 100
    rate = report["feedback_rate"]["mean_hz"]
    ax.set_title(f"Paper ramp -10 -> +10 mT, 2 mT steps, dwell {dwell} s (sim backend, real time)\n"
                 f"max settled error {acc:.2f} %, feedback {rate:.1f} Hz, "
                 f"accepted violating goals {report['fuzz']['accepted_violating']}/{report['fuzz']['n_goals']}")
    ax.legend(loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
