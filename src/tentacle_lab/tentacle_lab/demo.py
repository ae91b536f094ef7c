"""`tentacle demo` (`make demo`): the simulated lab end to end.

Starts the node graph of ``config/lab.yaml``, waits until the design solver is ready (the first run
builds and caches the dataset and surrogate), runs the paper's scenarios A, B and C and the
single-segment ramp as recorded trials, analyses the bags, prints the Table-I style report and
writes the charts. Everything lands under ``runs/demo_<time>/``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from tentacle_lab.launcher import DEFAULT_LAB_FILE, LabConfigError, load_lab_config
from tentacle_lab.launcher import run as run_lab
from tentacle_lab.trial import RUNS_DIR, TrialError, TrialPlan, run_trial


class _Prefixed:
    """Indents the launcher's output so the demo's own lines stand out."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def write(self, text: str) -> None:
        if not self.quiet or "DIED" in text or "error" in text.lower():
            sys.stdout.write("    " + text if text.strip() else text)

    def flush(self) -> None:
        sys.stdout.flush()


def wait_for_design_solver(timeout_s: float) -> None:
    """Poll the design node's predict service until its surrogate answers (logs progress)."""
    from tentacle_msgs.srv import PredictShape
    from tentacle_ros.client import RosSession

    with RosSession("tentacle_demo_wait") as session:
        end = time.monotonic() + timeout_s
        last = ""
        while time.monotonic() < end:
            request = PredictShape.Request(phi=[1.57, 1.57, 1.57], field_tesla=0.005, model="surrogate")
            response = session.call(PredictShape, "/tentacle_design/predict", request, timeout_s=60.0)
            if response.success:
                return
            if response.message != last:
                print(f"  design node: {response.message}")
                last = response.message
            session.spin_for(2.0)
    raise TrialError(f"the design solver was not ready within {timeout_s:.0f} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tentacle demo", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(DEFAULT_LAB_FILE))
    parser.add_argument("--scenarios", nargs="+", default=["A", "B", "C", "single-ramp"])
    parser.add_argument("--camera-every", type=int, default=5, help="record every N-th camera frame")
    parser.add_argument("--verbose", action="store_true", help="show every node's log")
    args = parser.parse_args(argv)
    try:
        config = load_lab_config(args.config)
    except LabConfigError as exc:
        print(f"tentacle demo: {exc}", file=sys.stderr)
        return 2

    out_dir = RUNS_DIR / time.strftime("demo_%Y%m%d_%H%M%S")
    out_dir.mkdir(parents=True, exist_ok=True)
    stop, all_up = threading.Event(), threading.Event()
    lab = threading.Thread(target=run_lab, args=(config, stop, all_up.set, _Prefixed(not args.verbose)), daemon=True)
    t0 = time.monotonic()
    print(f"[demo] starting the lab: {', '.join(n.name for n in config.nodes)}")
    lab.start()
    bags: list[Path] = []
    try:
        if not all_up.wait(config.startup_timeout_s):
            raise TrialError("the lab's nodes did not come up (run with --verbose to see their logs)")
        print(f"[demo] all nodes up after {time.monotonic() - t0:.1f} s; waiting for the design solver")
        wait_for_design_solver(timeout_s=1800.0)
        t_trials = time.monotonic()
        print(f"[demo] design solver ready after {t_trials - t0:.1f} s")
        for scenario in args.scenarios:
            print(f"[demo] trial {scenario}")
            plan = TrialPlan.from_scenario(scenario, record_camera_every=args.camera_every)
            bag, _summary = run_trial(plan, out_dir)
            bags.append(bag)
        print(f"[demo] {len(bags)} trials recorded in {time.monotonic() - t_trials:.1f} s")
    except (TrialError, TimeoutError) as exc:
        print(f"[demo] stopped: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("[demo] interrupted; the bags recorded so far are closed", file=sys.stderr)
        return 130
    finally:
        stop.set()
        lab.join(timeout=30)

    from tentacle_core.analysis.compute import analyze
    from tentacle_core.analysis.report import markdown, write_report

    report = analyze(bags)
    report_dir = out_dir / "report"
    write_report(report, report_dir)
    print(markdown(report))
    print(f"[demo] bags: {out_dir}\n[demo] report and charts: {report_dir}\n[demo] total {time.monotonic() - t0:.1f} s")
    return 0
