"""`tentacle campaign (--scenario S | --dx-mm A B C) --rounds N [--json]`: design, make, measure, calibrate, redesign.

On the running lab (started here, as `tentacle demo` does, when no design service answers):

1. round 1 designs the request with the nominal scene (the design node's ``scene_file`` as found);
2. each round is a recorded trial with the identification ramp (`tentacle trial --identify`); the
   simulated plant fabricates a new tentacle for each design it receives (new random fabrication
   deviations, the same systematic ones, as a real lab would);
3. after each round every bag so far is calibrated (`tentacle calibrate`) and the calibrated scene is
   written; the design node is switched to it through its parameter service (``scene_file``, with
   ``train_surrogate`` false: a calibrated scene designs by grid + physics in seconds, where a new
   surrogate would take minutes) and the next round designs with it.

At the end the design node gets its scene back. The report (``runs/campaign_<time>/``: campaign.md,
campaign.json, campaign.png) shows per round the requested, predicted and measured deflections,
raw and normalised MAPE (the paper's formula), the calibration with standard errors, and, in
simulation only and labelled so, the plant's true values (read from the plant's parameters, which
nothing else reads).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tentacle_core.config import RUNS_DIR

DESIGN_NODE = "tentacle_design"
PLANT_NODE = "sim_camera"
#: a request the shipped plant (config/sim_camera.yaml) reaches at +5 mT, in mm: the demo's and the
#: benchmark's (the paper's A, B and C are out of the round rod's reach at 5 mT; see the README)
REACHABLE_REQUEST_MM = (-0.7, -4.0, -9.5)
#: the plant's reality-gap parameters (docs/contract.md)
PLANT_PARAMETERS = (
    "remanence_scale",
    "modulus_scale",
    "twist_deg",
    "field_gain",
    "angle_error_deg",
    "segment_length_mean_m",
    "segment_length_sigma_m",
    "clamp_compliance_rad_per_nm",
    "tip_mass_kg",
)


class CampaignError(RuntimeError):
    """The campaign could not go on; the message says at which round and why."""


# -- parameters of other nodes -------------------------------------------------------------------
def get_parameters(session: Any, node: str, names: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """The values of ``names`` on ``node`` (names it does not declare are left out)."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    response = session.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=list(names)), 30.0)
    return {n: parameter_value_to_python(v) for n, v in zip(names, response.values) if v.type != 0}


def set_parameters(session: Any, node: str, **values: Any) -> None:
    """Set parameters on ``node``; raises CampaignError with the node's reason when one is refused."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    params = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
    # a loaded machine (or a scene change that loads a solver) can keep the node busy for a while
    response = session.call(SetParameters, f"/{node}/set_parameters", SetParameters.Request(parameters=params), 30.0)
    for name, result in zip(values, response.results):
        if not result.successful:
            raise CampaignError(f"{node}: parameter {name} refused: {result.reason}")


def plant_truth(session: Any, scene_spec: str = "tentacle") -> dict[str, float] | None:
    """The simulated plant's systematic values (simulation only), or None without a simulated plant."""
    from tentacle_core.scene import load_scene
    from tentacle_core.sim.plant import Fabrication

    if not session.node.count_publishers("/sim_camera/shape"):
        return None
    try:
        p = get_parameters(session, PLANT_NODE, PLANT_PARAMETERS)
    except TimeoutError:
        return None
    if set(PLANT_PARAMETERS) - set(p):
        return None
    fabrication = Fabrication(
        remanence_scale=p["remanence_scale"],
        modulus_scale=p["modulus_scale"],
        twist_rad=math.radians(p["twist_deg"]),
        field_gain=p["field_gain"],
        angle_sigma_rad=math.radians(p["angle_error_deg"]),
        segment_length_mean_m=p["segment_length_mean_m"],
        segment_length_sigma_m=p["segment_length_sigma_m"],
        clamp_compliance_rad_per_nm=p["clamp_compliance_rad_per_nm"],
        tip_mass_kg=p["tip_mass_kg"],
    )
    return fabrication.truth(load_scene(scene_spec))


def wait_for_designs(session: Any, desired_dx_m: list[float], field_tesla: float, timeout_s: float) -> None:
    """Wait until the design service answers a design (after a scene change it reloads)."""
    from tentacle_lab.design_client import request_design

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        response = request_design(session, desired_dx_m, field_tesla, publish=False, timeout_s=60.0)
        if response.success or "not ready" not in response.message:
            return
        session.spin_for(0.5)
    raise CampaignError(f"the design service did not get ready within {timeout_s:.0f} s")


# -- the campaign --------------------------------------------------------------------------------
def run_campaign(
    desired_dx_m: tuple[float, ...],
    field_tesla: float,
    rounds: int,
    out_dir: Path,
    scenario: str = "custom",
    log: Callable[[str], None] = print,
    lab_file: Path | None = None,
) -> dict[str, Any]:
    """Run ``rounds`` rounds on the running lab; returns the report (also written under ``out_dir``).

    ``lab_file``: the lab file whose ``watch`` settings the trials use (default ``config/lab.yaml``)."""
    from tentacle_core.analysis.calibrate import calibrate, calibrated_scene, data_from_bags, write_scene_file
    from tentacle_core.analysis.compute import analyze_bag, mape_normalised, mape_raw
    from tentacle_core.analysis.residual import CorrectionError, correction_summary, gap_report, learn_correction
    from tentacle_core.scene import load_scene
    from tentacle_lab.trial import TrialPlan, run_trial, setpoints_for
    from tentacle_ros.client import RosSession

    if rounds < 1:
        raise CampaignError("--rounds must be at least 1")
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    campaign_id = out_dir.name if out_dir.name.startswith("campaign_") else f"{out_dir.parent.name}/{out_dir.name}"
    with RosSession("tentacle_campaign") as session:
        original = get_parameters(session, DESIGN_NODE, ["scene_file", "train_surrogate"])
        nominal_spec = original.get("scene_file") or "tentacle"
        truth = plant_truth(session)
        wait_for_designs(session, list(desired_dx_m), field_tesla, 1800.0)  # a first start may train a surrogate
    nominal = load_scene(nominal_spec)
    report: dict[str, Any] = {
        "campaign_id": campaign_id,
        "scenario": scenario,
        "requested_m": list(desired_dx_m),
        "field_tesla": field_tesla,
        "rounds": [],
        "nominal_scene": nominal.name,
        "truth_simulation_only": truth,
    }
    bags: list[Path] = []
    scene_file = correction_file = ""
    scene_before: Any = None  # the previous round's calibrated scene and learned correction
    correction: Any = None
    try:
        for n in range(1, rounds + 1):
            t_round = time.monotonic()
            if n > 1:
                with RosSession("tentacle_campaign") as session:
                    # SetParameters applies one parameter after another: train_surrogate must be off
                    # before the new scene starts its solver build, or it trains a surrogate (minutes)
                    set_parameters(
                        session,
                        DESIGN_NODE,
                        train_surrogate=False,
                        scene_file=scene_file,
                        correction_file=correction_file,
                    )
                    wait_for_designs(session, list(desired_dx_m), field_tesla, 180.0)
            log(
                f"[campaign] round {n}/{rounds}: designing with "
                f"{'the nominal scene' if n == 1 else Path(scene_file).name}"
            )
            plan = TrialPlan(
                scenario,
                tuple(desired_dx_m),
                field_tesla,
                setpoints_for(field_tesla, True),
                record_camera_every=0,
                metadata={"campaign": campaign_id, "round": n, "design_scene": scene_file or nominal_spec},
            )
            bag, summary = run_trial(plan, out_dir, log=log, lab_file=lab_file)
            bags.append(bag)
            trial = analyze_bag(bag)
            if trial.bag_damage:
                log(f"[campaign] round {n}: warning: {trial.bag_damage}")
            measured = trial.measured_dx_m
            if measured is None:
                raise CampaignError(f"round {n}: no valid measurement at the design field ({trial.warnings})")
            data = data_from_bags(bags, nominal_spec)
            # this round's trial against the previous round's parameters and correction: held out
            gap = gap_report(data.tentacles[-1], nominal, scene_before, correction) if data.tentacles else {}
            result = calibrate(data, nominal)
            scene_file = str(
                write_scene_file(out_dir / f"round_{n}_scene.yaml", nominal, result, [str(b) for b in bags])
            )
            scene_before = calibrated_scene(nominal, result)
            try:
                correction = learn_correction(data, scene_before)
                correction_file = str(correction.write(out_dir / f"round_{n}_correction.json"))
            except CorrectionError as exc:
                log(f"[campaign] round {n}: no learned correction ({exc})")
                correction, correction_file = None, ""
            entry = {
                "round": n,
                "bag": str(bag),
                "design_scene": plan.metadata["design_scene"],
                "phi_rad": trial.phi_rad,
                "requested_m": list(desired_dx_m),
                "predicted_m": trial.numerical_dx_m,
                "measured_m": measured,
                "raw_mape": mape_raw([measured], [list(desired_dx_m)]),
                "normalised_mape": mape_normalised([measured], [list(desired_dx_m)]),
                "feasible": summary.get("feasible"),
                "calibration": result.to_json(),
                "calibrated_scene_file": scene_file,
                "gap": gap,
                "correction": correction_summary(correction) if correction is not None else None,
                "correction_file": correction_file,
                "duration_s": time.monotonic() - t_round,
                **expected_for_round(plan.metadata["design_scene"], trial.phi_rad, desired_dx_m, field_tesla),
            }
            entry["miss"] = miss_verdict(entry["raw_mape"], entry["expected_raw_mape_p90"])
            report["rounds"].append(entry)
            log(
                f"[campaign] round {n}: measured {_mm(measured)} for {_mm(desired_dx_m)}: raw MAPE "
                f"{100 * entry['raw_mape']:.1f} %, normalised {100 * entry['normalised_mape']:.1f} %; calibrated "
                f"moment_scale {result.moment_scale:.3f} +- {result.moment_scale_stderr:.3f}, modulus_scale "
                f"{result.modulus_scale:.3f} +- {result.modulus_scale_stderr:.3f}, clamp "
                f"{result.clamp_compliance_rad_per_nm:.3g} rad/(N m), tip {result.tip_mass_kg * 1e6:.2f} mg "
                f"({result.fit_time_s:.1f} s); {_gap_text(gap)}"
            )
            log(
                f"[campaign] round {n}: expected on made tentacles raw MAPE p50 "
                f"{100 * entry['expected_raw_mape_p50']:.1f} %, p90 {100 * entry['expected_raw_mape_p90']:.1f} % "
                f"(design scene's fabrication tolerances); measured {100 * entry['raw_mape']:.1f} %: {entry['miss']}"
            )
    finally:
        with contextlib.suppress(Exception), RosSession("tentacle_campaign_restore") as session:
            set_parameters(
                session,
                DESIGN_NODE,
                scene_file=original.get("scene_file", ""),
                train_surrogate=bool(original.get("train_surrogate", True)),
            )
    report["duration_s"] = time.monotonic() - t0
    write_report(report, out_dir)
    return report


def expected_for_round(
    design_scene: str, phi_rad: Any, desired_dx_m: Any, field_tesla: float
) -> dict[str, float | str]:
    """The raw MAPE the round's design was expected to show on made tentacles (the design scene's
    fabrication tolerances propagated as the design service does: ``tentacle_core.design.robust``)."""
    import numpy as np

    from tentacle_core.design.robust import ShapePair, expected_errors
    from tentacle_core.scene import load_scene

    nan: dict[str, float | str] = {
        "expected_raw_mape_p50": math.nan,
        "expected_raw_mape_p90": math.nan,
        "expected_method": "",
    }
    if phi_rad is None or not field_tesla:
        return nan
    scene = load_scene(design_scene)
    # a negative field is the positive one on phi + pi (physics/field.py)
    phi = np.mod(np.asarray(phi_rad, dtype=float) + (math.pi if field_tesla < 0 else 0.0), 2 * math.pi)
    (e,) = expected_errors(scene, phi[None, :], [ShapePair(np.asarray(desired_dx_m, dtype=float), abs(field_tesla))])
    if not e.valid:
        return {**nan, "expected_method": e.method}
    return {
        "expected_raw_mape_p50": e.raw_mape_p50,
        "expected_raw_mape_p90": e.raw_mape_p90,
        "expected_method": e.method,
    }


def miss_verdict(measured_raw_mape: float, expected_p90: float) -> str:
    """Bad luck or a bad model: a miss within the expected spread of made tentacles is the former."""
    if not math.isfinite(expected_p90):
        return "no expected error to compare with"
    if measured_raw_mape <= expected_p90:
        return "within the fabrication spread (below the expected p90: bad luck, not the model)"
    return "beyond the fabrication spread (above the expected p90): the model is off, calibrate"


def _gap_text(gap: dict[str, Any]) -> str:
    """The round's held-out gap: what the parameters and the correction closed of the nominal model's miss."""
    if not gap or gap.get("calibrated_rms_m") is None:
        return f"gap to the nominal model {1e6 * gap.get('nominal_rms_m', math.nan):.0f} um RMS" if gap else "no gap"
    text = f"gap {1e6 * gap['nominal_rms_m']:.0f} um RMS: parameters closed {100 * gap['closed_by_parameters']:.0f} %"
    if gap.get("corrected_rms_m") is not None:
        text += f", the learned correction {100 * gap['closed_by_correction']:.0f} %"
        text += " (extrapolated)" if gap.get("correction_extrapolated") else ""
    return text


def _mm(values: Any) -> str:
    return "(" + ", ".join(f"{1e3 * float(v):+.2f}" for v in values) + ") mm"


# -- the report ----------------------------------------------------------------------------------
def _expected_cell(r: dict[str, Any]) -> str:
    """``p50 / p90 %`` of the round's expected raw MAPE (older reports: '-')."""
    p50, p90 = r.get("expected_raw_mape_p50"), r.get("expected_raw_mape_p90")
    if p50 is None or p90 is None or not (math.isfinite(p50) and math.isfinite(p90)):
        return "-"
    return f"{100 * p50:.1f} / {100 * p90:.1f} %"


def markdown(report: dict[str, Any]) -> str:
    """The campaign as a Markdown report (numbers from the report; nothing recomputed)."""
    truth = report.get("truth_simulation_only")
    lines = [
        f"# Campaign {report['campaign_id']}",
        "",
        f"Request {_mm(report['requested_m'])} at {report['field_tesla'] * 1e3:+.2f} mT; "
        f"{len(report['rounds'])} round(s) in {report.get('duration_s', 0.0):.0f} s. Round 1 designs with the "
        f"nominal scene '{report['nominal_scene']}', each later round with the calibration from every bag before it.",
        "",
        "| round | designed with | predicted (mm) | measured (mm) | raw MAPE | expected p50 / p90 | "
        "normalised MAPE | moment_scale | modulus_scale | core length (mm; a nuisance parameter) | fit |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in report["rounds"]:
        c = r["calibration"]
        pred = _mm(r["predicted_m"]) if r.get("predicted_m") else "-"
        lines.append(
            f"| {r['round']} | {Path(r['design_scene']).name} | {pred} | {_mm(r['measured_m'])} | "
            f"{100 * r['raw_mape']:.1f} % | {_expected_cell(r)} | {100 * r['normalised_mape']:.1f} % | "
            f"{_pm(c['moment_scale'], c['moment_scale_stderr'])} | {_pm(c['modulus_scale'], c['modulus_scale_stderr'])} | "
            f"{_pm(c['core_length_m'], c['core_length_m_stderr'], 1e3)} | {c['fit_time_s']:.1f} s |"
        )
    lines += [
        "",
        "Each round's trial against the previous round's calibration (held out): the RMS miss of the nominal "
        "model over its setpoints, and how much of it the calibrated parameters (moment, modulus, core length, "
        "clamp compliance, tip mass) and the correction learned from the earlier bags closed.",
        "",
        "| round | clamp compliance (1e3 rad/(N m)) | tip mass (mg) | nominal miss (um) | closed by parameters | "
        "closed by the learned correction |",
        "|---|---|---|---|---|---|",
    ]
    for r in report["rounds"]:
        c, gap = r["calibration"], r.get("gap") or {}
        tip = c.get("tip_mass_kg")
        lines.append(
            f"| {r['round']} | {_pm(c.get('clamp_compliance_rad_per_nm'), c.get('clamp_compliance_rad_per_nm_stderr'), 1e-3)} | "
            f"{_pm(tip, c.get('tip_mass_kg_stderr'), 1e6)} | {_num(gap.get('nominal_rms_m'), 1e6, '.0f')} | "
            f"{_num(gap.get('closed_by_parameters'), 100, '.0f', ' %')} | "
            f"{_num(gap.get('closed_by_correction'), 100, '.0f', ' %')}"
            f"{' (extrapolated)' if gap.get('correction_extrapolated') else ''} |"
        )
    if truth:
        lines += [
            "",
            "**The plant's true values (simulation only; no calibration or design reads them):** "
            f"moment_scale {truth['moment_scale']:.4f} (Br x {truth['remanence_scale']:.3f}, field gain "
            f"{truth['field_gain']:.3f}, twist {truth['twist_deg']:.1f} deg), modulus_scale "
            f"{truth['modulus_scale']:.4f}, core length {truth['core_length_m'] * 1e3:.2f} +- "
            f"{truth['segment_length_sigma_m'] * 1e3:.2f} mm, angle error sigma {truth['angle_error_deg']:.2f} deg, "
            f"clamp compliance {truth.get('clamp_compliance_rad_per_nm', 0.0):.4g} rad/(N m), tip mass "
            f"{truth.get('tip_mass_kg', 0.0) * 1e6:.2f} mg.",
        ]
    warnings = [w for r in report["rounds"] for w in r["calibration"].get("warnings", [])]
    lines += [""] + [f"- WARNING (round calibration): {w}" for w in dict.fromkeys(warnings)]
    return "\n".join(lines).rstrip() + "\n"


def _num(value: float | None, scale: float, fmt: str, unit: str = "") -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value * scale:{fmt}}{unit}"


def _pm(value: float | None, err: float | None, scale: float = 1.0) -> str:
    if value is None:
        return "-"
    return f"{value * scale:.3f} ± {err * scale:.3f}" if err is not None else f"{value * scale:.3f}"


def draw_chart(report: dict[str, Any], path: Path) -> Path:
    """MAPE by round, and the calibrated estimates with their standard errors (and the truth, simulated)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rounds = [r["round"] for r in report["rounds"]]
    fig, (ax_err, ax_est) = plt.subplots(1, 2, figsize=(10, 4))
    ax_err.plot(rounds, [100 * r["raw_mape"] for r in report["rounds"]], "o-", label="raw MAPE")
    ax_err.plot(rounds, [100 * r["normalised_mape"] for r in report["rounds"]], "s--", label="normalised MAPE")
    expected = [(r["round"], r.get("expected_raw_mape_p50"), r.get("expected_raw_mape_p90")) for r in report["rounds"]]
    expected = [(n, a, b) for n, a, b in expected if a is not None and b is not None and math.isfinite(a + b)]
    if expected:  # the fabrication spread the design expected: a miss inside it is luck, outside it the model
        ax_err.fill_between(
            [n for n, _, _ in expected],
            [0.0] * len(expected),
            [100 * b for _, _, b in expected],
            color="C2",
            alpha=0.15,
            label="expected p90 (fabrication)",
        )
        ax_err.plot([n for n, _, _ in expected], [100 * a for _, a, _ in expected], "C2^:", label="expected p50")
    ax_err.axhline(5.0, color="grey", lw=0.8, ls=":", label="5 % target")
    ax_err.set(xlabel="round", ylabel="MAPE (%)", title="shape error by round", xticks=rounds)
    ax_err.legend()
    truth = report.get("truth_simulation_only") or {}
    for key, marker in (("moment_scale", "o"), ("modulus_scale", "s")):
        values = [r["calibration"][key] for r in report["rounds"]]
        errs = [r["calibration"][f"{key}_stderr"] or 0.0 for r in report["rounds"]]
        line = ax_est.errorbar(
            rounds, values, yerr=errs, marker=marker, capsize=3, label=f"{key} (calibrated after round)"
        )
        if key in truth:
            ax_est.axhline(
                truth[key], color=line[0].get_color(), ls=":", lw=1, label=f"{key}, plant truth (simulation)"
            )
    ax_est.set(xlabel="round", ylabel="scale", title="calibration by round", xticks=rounds)
    ax_est.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_report(report: dict[str, Any], out_dir: Path) -> None:
    """campaign.json, campaign.md and campaign.png under ``out_dir``."""
    (out_dir / "campaign.json").write_text(json.dumps(report, indent=1, default=float))
    (out_dir / "campaign.md").write_text(markdown(report))
    if report["rounds"]:
        draw_chart(report, out_dir / "campaign.png")


# -- the lab ------------------------------------------------------------------------------------
def design_service_up(timeout_s: float = 3.0) -> bool:
    """Whether a design service answers in this ROS domain."""
    from tentacle_ros.client import RosSession

    with RosSession("tentacle_campaign_probe") as session:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(name == "/tentacle_design/design" for name, _ in session.node.get_service_names_and_types()):
                return True
            session.spin_for(0.2)
    return False


@contextlib.contextmanager
def running_lab(lab_file: str | None = None, verbose: bool = False) -> Iterator[None]:
    """The lab of ``lab_file`` running for the duration (the demo's way); nothing when one already runs."""
    from tentacle_lab.launcher import load_lab_config
    from tentacle_lab.launcher import run as run_lab
    from tentacle_ros.dds import running_lab as running_lab_record

    # this checkout's `tentacle up` says so in runs/lab.json: a probe of a few seconds misses a lab on a
    # loaded machine, and a second lab on the same domain answers goals meant for the first
    record = running_lab_record()
    # ... on this domain: a ROS_DOMAIN_ID of its own (a second lab, a benchmark) starts its own lab
    on_this_domain = record is not None and str(record.domain) == (os.environ.get("ROS_DOMAIN_ID", "0") or "0")
    if on_this_domain or design_service_up():
        yield
        return
    config = load_lab_config(lab_file)
    stop, all_up = threading.Event(), threading.Event()
    sink = sys.stdout if verbose else open(os.devnull, "w")
    lab = threading.Thread(target=run_lab, args=(config, stop, all_up.set, sink), daemon=True)
    lab.start()
    try:
        if not all_up.wait(config.startup_timeout_s):
            raise CampaignError("the lab's nodes did not come up (run with --verbose to see their logs)")
        yield
    finally:
        stop.set()
        lab.join(timeout=30)
        if sink is not sys.stdout:
            sink.close()


def main(argv: list[str] | None = None) -> int:
    from tentacle_lab.trial import SCENARIOS_M, TrialError

    parser = argparse.ArgumentParser(prog="tentacle campaign", description=__doc__.splitlines()[0])
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--scenario", choices=sorted(SCENARIOS_M))
    what.add_argument("--dx-mm", nargs="+", type=float, help="the request: dx per segment, mm")
    parser.add_argument("--rounds", type=int, default=3, help="design-trial-calibrate rounds (default 3)")
    parser.add_argument("--field-mt", type=float, default=5.0, help="design field, mT (default 5)")
    parser.add_argument("--runs-dir", default=str(RUNS_DIR))
    parser.add_argument("--config", default=None, help="lab file to start when no lab runs (default config/lab.yaml)")
    parser.add_argument("--verbose", action="store_true", help="show the nodes' logs when the lab is started here")
    parser.add_argument(
        "--json",
        action="store_true",
        help='print {"rounds": [{"raw_mape", "normalised_mape", "calibration": {...}}, ...]}',
    )
    args = parser.parse_args(argv)
    if not 1 <= args.rounds <= 20:
        parser.error("--rounds must lie in 1..20")
    desired = SCENARIOS_M[args.scenario] if args.scenario else tuple(v * 1e-3 for v in args.dx_mm)
    if not all(math.isfinite(v) for v in desired) or not math.isfinite(args.field_mt):
        parser.error("the request and the field must be finite numbers")
    out_dir = Path(args.runs_dir) / time.strftime("campaign_%Y%m%d_%H%M%S")
    say = (lambda text: print(text, file=sys.stderr)) if args.json else print
    try:
        with running_lab(args.config, args.verbose):
            report = run_campaign(
                desired,
                args.field_mt * 1e-3,
                args.rounds,
                out_dir,
                args.scenario or "custom",
                say,
                Path(args.config) if args.config else None,
            )
    except (CampaignError, TrialError, TimeoutError, ValueError) as exc:
        from tentacle_ros.client import reason_of

        print(f"tentacle campaign: {reason_of(exc)}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(report, default=float))
    else:
        print(markdown(report))
        print(f"report: {out_dir / 'campaign.md'}, {out_dir / 'campaign.json'}, {out_dir / 'campaign.png'}")
    return 0
