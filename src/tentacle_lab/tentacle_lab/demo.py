"""`tentacle demo` (`make demo`): the simulated lab end to end.

Starts the node graph of ``config/lab.yaml``, waits until the design solver is ready (the first run
builds and caches the dataset and surrogate), runs the paper's scenarios A, B and C and the
single-segment ramp as recorded trials, analyses the bags, prints the Table-I style report and
writes the charts, then runs a short campaign (`tentacle campaign`: design with the nominal scene,
calibrate from the bags, redesign) on the default plant and prints its before and after.
Everything lands under ``runs/demo_<time>/``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from tentacle_core.config import RUNS_DIR
from tentacle_lab.launcher import DEFAULT_LAB_FILE, LabConfigError, load_lab_config
from tentacle_lab.launcher import run as run_lab
from tentacle_lab.trial import TrialError, TrialPlan, run_trial

PAPER_SCENARIOS = ("A", "B", "C")
PAPER_SCENARIOS_NOTE = (
    "[demo] A, B and C are the paper's shapes, designed for a plane-strain strip without gravity; the round\n"
    "       rod hanging in gravity cannot make them at +5 mT, so each trial makes the nearest reachable shape,\n"
    "       and its design line says by how much that misses (docs/analysis.md: the paper's scenarios)"
)


class _Prefixed:
    """Indents the launcher's output so the demo's own lines stand out."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def write(self, text: str) -> None:
        if not self.quiet or "DIED" in text or "error" in text.lower():
            sys.stdout.write("    " + text if text.strip() else text)

    def flush(self) -> None:
        sys.stdout.flush()


def _trial_log(line: str) -> None:
    """A trial's progress, without the once-a-second settling lines (`tentacle trial` shows them)."""
    if "settling, latest" not in line:
        print(line, flush=True)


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


def run_demo_campaign(rounds: int, out_dir: Path) -> str:
    """A short `tentacle campaign` on the running lab; returns its before/after lines ('' for 0 rounds)."""
    if rounds <= 0:
        return ""
    from tentacle_lab.campaign import REACHABLE_REQUEST_MM, CampaignError, markdown, run_campaign

    request = tuple(v * 1e-3 for v in REACHABLE_REQUEST_MM)
    print(f"[demo] campaign: {rounds} rounds of design, trial, calibration and redesign for {REACHABLE_REQUEST_MM} mm")
    try:
        report = run_campaign(request, 0.005, rounds, out_dir, "demo-campaign")
    except CampaignError as exc:
        raise TrialError(f"campaign: {exc}") from exc
    first, last = report["rounds"][0], report["rounds"][-1]
    c, truth = last["calibration"], report.get("truth_simulation_only") or {}
    lines = [
        markdown(report),
        f"[demo] campaign before/after: raw MAPE {100 * first['raw_mape']:.1f} % (nominal design) -> "
        f"{100 * last['raw_mape']:.1f} % (round {last['round']}, calibrated); moment_scale "
        f"{c['moment_scale']:.3f} +- {c['moment_scale_stderr']:.3f}, modulus_scale {c['modulus_scale']:.3f} +- "
        f"{c['modulus_scale_stderr']:.3f}"
        + (
            f" (plant truth, simulation only: {truth['moment_scale']:.3f}, {truth['modulus_scale']:.3f})"
            if truth
            else ""
        ),
        f"[demo] campaign report: {out_dir / 'campaign.md'}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tentacle demo", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(DEFAULT_LAB_FILE))
    parser.add_argument("--scenarios", nargs="+", default=["A", "B", "C", "single-ramp"])
    parser.add_argument("--camera-every", type=int, default=5, help="record every N-th camera frame")
    parser.add_argument("--verbose", action="store_true", help="show every node's log")
    parser.add_argument(
        "--campaign-rounds",
        type=int,
        default=2,
        help="rounds of the design-calibrate-redesign campaign after the trials (0: none)",
    )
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
    campaign, campaign_error, stopped = "", "", ""
    try:
        if not all_up.wait(config.startup_timeout_s):
            raise TrialError("the lab's nodes did not come up (run with --verbose to see their logs)")
        print(f"[demo] all nodes up after {time.monotonic() - t0:.1f} s; waiting for the design solver")
        wait_for_design_solver(timeout_s=1800.0)
        t_trials = time.monotonic()
        print(f"[demo] design solver ready after {t_trials - t0:.1f} s")
        if any(s in PAPER_SCENARIOS for s in args.scenarios):
            print(PAPER_SCENARIOS_NOTE)
        for scenario in args.scenarios:
            print(f"[demo] trial {scenario}")
            plan = TrialPlan.from_scenario(scenario, record_camera_every=args.camera_every)
            bag, _summary = run_trial(plan, out_dir, log=_trial_log)
            bags.append(bag)
        print(f"[demo] {len(bags)} trials recorded in {time.monotonic() - t_trials:.1f} s")
        try:
            campaign = run_demo_campaign(args.campaign_rounds, out_dir / "campaign")
        except (TrialError, TimeoutError) as exc:  # the trials' report still stands: print it, then say why
            campaign_error = str(exc)
    except (TrialError, TimeoutError) as exc:
        stopped = str(exc)
    except KeyboardInterrupt:
        print("[demo] interrupted; the bags recorded so far are closed", file=sys.stderr)
        return 130
    finally:
        stop.set()
        lab.join(timeout=30)
    if stopped:  # the trials recorded before the stop still make a report
        if bags:
            print_report(bags, out_dir)
        print(f"[demo] stopped: {stopped}", file=sys.stderr)
        return 1
    report_dir = print_report(bags, out_dir)
    if campaign:
        print(campaign)
    print(f"[demo] bags: {out_dir}\n[demo] total {time.monotonic() - t0:.1f} s")
    if campaign_error:
        print(f"[demo] the campaign stopped: {campaign_error}", file=sys.stderr)
        return 1
    print(f"[demo] open {report_dir / 'report.md'} and its charts fig8.png, fig9.png")
    return 0


def print_report(bags: list[Path], out_dir: Path) -> Path:
    """Analyse the trials' bags, write the report beside them and print it; returns its folder."""
    from tentacle_core.analysis.compute import analyze
    from tentacle_core.analysis.report import markdown, write_report

    report = analyze(bags)
    report_dir = out_dir / "report"
    paths = write_report(report, report_dir)
    print(markdown(report))
    print(f"[demo] report and charts: {report_dir} ({', '.join(p.name for p in paths.values())})")
    return report_dir
