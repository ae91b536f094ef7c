"""Benchmark of the campaign: raw MAPE by round on a realistic plant, calibration error and time, field trim.

Two parts, written to ``bench/results/campaign.json`` and ``bench/results/campaign.png``:

* **offline** (no ROS): tentacles fabricated by the plant (``config/sim_camera.yaml``'s reality gap,
  its compliant clamp and tip mass included, each a new random draw) are solved by the plant's own model (shooting on each core as made),
  camera-like noise is added (3 um, the vision benchmark's PoI error after the window median), and
  the calibration fits them: the error of moment_scale and modulus_scale against the plant's truth
  in units of the reported standard error, over seeds and numbers of identification levels, and the
  time to calibrate from five bags' worth of data;
* **live**: the real lab (`tentacle up`'s nodes: coil driver, design node, plant and camera, vision)
  with the shipped plant, in its own ROS domain: a three-round `tentacle campaign` on a request the
  plant can reach, and a field trim (`tentacle trial --trim`) of the round-1 design, so that what a
  trim alone closes can be set against what redesign closes. The design node runs with
  ``train_surrogate: false`` (grid + physics designs, also in round 1), so that no round waits minutes
  for a surrogate.

Usage: ``.venv/bin/python -m bench.campaign [--quick]`` (default: 2 offline seeds and a 3-round live
campaign, about 3.5 min on a quiet machine; quick: one seed, two rounds, written to ``campaign_quick.*``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]
FIELD_TESLA = 0.005
NOISE_M = 3e-6
DESIGNS_DEG = ((90.0, 90.0, 90.0), (40.0, 50.0, 265.0), (60.0, 120.0, 200.0), (100.0, 30.0, 250.0), (45.0, 135.0, 90.0))


def shipped_fabrication():
    """The plant of ``config/sim_camera.yaml`` (what `tentacle up` runs)."""
    from tentacle_core.sim.plant import Fabrication

    p = yaml.safe_load((ROOT / "config" / "sim_camera.yaml").read_text())["sim_camera"]["ros__parameters"]
    return Fabrication(
        remanence_scale=p["remanence_scale"],
        modulus_scale=p["modulus_scale"],
        twist_rad=math.radians(p["twist_deg"]),
        field_gain=p["field_gain"],
        angle_sigma_rad=math.radians(p["angle_error_deg"]),
        segment_length_mean_m=p["segment_length_mean_m"],
        segment_length_sigma_m=p["segment_length_sigma_m"],
        clamp_compliance_rad_per_nm=p.get("clamp_compliance_rad_per_nm", 0.0),
        tip_mass_kg=p.get("tip_mass_kg", 0.0),
    )


def offline(seeds: int) -> dict:
    """Calibration accuracy against the truth by number of identification levels, and its time."""
    from tentacle_core.analysis.calibrate import CalibrationData, TentacleRecord, calibrate
    from tentacle_core.scene import load_scene
    from tentacle_core.sim.plant import PlantSolver, fabricate
    from tentacle_lab.trial import IDENTIFICATION_TESLA

    scene = load_scene()
    fab = shipped_fabrication()
    truth = fab.truth(scene)
    levels_sets = {n: (FIELD_TESLA, *IDENTIFICATION_TESLA[:n]) for n in (0, 1, 2, 4)}
    rows = []
    for seed in range(seeds):
        rng = np.random.default_rng(100 + seed)
        tentacles = [(np.radians(d), PlantSolver(fabricate(scene, np.radians(d), fab, rng))) for d in DESIGNS_DEG]
        solved = {}
        for _phi, plant in tentacles:
            for b in {b for levels in levels_sets.values() for b in levels}:
                r = plant.solve(b)
                solved[(id(plant), b)] = (r.dx_m + rng.normal(0, NOISE_M, 3), r.dy_m + rng.normal(0, NOISE_M, 3))
        for n_levels, fields in levels_sets.items():
            for n_bags in (1, 3, 5):
                records = [
                    TentacleRecord(
                        f"t{i}",
                        phi,
                        np.array(fields),
                        np.array([solved[(id(p), b)][0] for b in fields]),
                        np.array([solved[(id(p), b)][1] for b in fields]),
                    )
                    for i, (phi, p) in enumerate(tentacles[:n_bags])
                ]
                res = calibrate(CalibrationData("tentacle", records), scene)
                row = {
                    "seed": seed,
                    "identification_levels": n_levels,
                    "bags": n_bags,
                    "fit_time_s": res.fit_time_s,
                    "residual_rms_m": res.residual_rms_m,
                    "warnings": res.warnings,
                }
                for key in ("moment_scale", "modulus_scale"):
                    est, se = getattr(res, key), getattr(res, f"{key}_stderr")
                    row[key] = est
                    row[f"{key}_stderr"] = se if math.isfinite(se) else None
                    row[f"{key}_error"] = est / truth[key] - 1.0
                    row[f"{key}_z"] = (est - truth[key]) / se if math.isfinite(se) and se > 0 else None
                # the rig (a compliant clamp, a tip mass): fitted from three bags with the ramp, else held at 0
                for key in ("clamp_compliance_rad_per_nm", "tip_mass_kg"):
                    row[key] = getattr(res, key)
                    row[f"{key}_relative_error"] = getattr(res, key) / truth[key] - 1 if truth.get(key) else None
                rows.append(row)
                print(
                    f"  offline seed {seed} levels {n_levels} bags {n_bags}: moment {row['moment_scale_error']:+.3f} "
                    f"(z {row['moment_scale_z'] if row['moment_scale_z'] is None else round(row['moment_scale_z'], 2)}), "
                    f"modulus {row['modulus_scale_error']:+.3f}, {res.fit_time_s:.2f} s",
                    flush=True,
                )
    summary = {}
    for n_levels in levels_sets:
        for n_bags in (1, 3, 5):
            sel = [r for r in rows if r["identification_levels"] == n_levels and r["bags"] == n_bags]
            entry = {"fit_time_s_max": max(r["fit_time_s"] for r in sel)}
            for key in ("moment_scale", "modulus_scale"):
                errs = [abs(r[f"{key}_error"]) for r in sel]
                zs = [abs(r[f"{key}_z"]) for r in sel if r[f"{key}_z"] is not None]
                ses = [r[f"{key}_stderr"] / truth[key] for r in sel if r[f"{key}_stderr"] is not None]
                entry[key] = {
                    "abs_error_max": max(errs),
                    "abs_error_median": float(np.median(errs)),
                    "relative_stderr_median": float(np.median(ses)) if ses else None,
                    "covered_within_2se": (sum(z <= 2 for z in zs) / len(zs)) if zs else None,
                }
            for key in ("clamp_compliance_rad_per_nm", "tip_mass_kg"):
                errs = [abs(r[f"{key}_relative_error"]) for r in sel if r[f"{key}_relative_error"] is not None]
                entry[key] = {"abs_relative_error_max": max(errs) if errs else None}
            summary[f"levels_{n_levels}_bags_{n_bags}"] = entry
    return {"truth": truth, "noise_m": NOISE_M, "designs_deg": DESIGNS_DEG, "rows": rows, "summary": summary}


def lab_files(folder: Path) -> Path:
    """A lab file: the shipped nodes and parameter files, the design node without surrogate training."""
    design = yaml.safe_load((ROOT / "config" / "tentacle_design.yaml").read_text())
    design["tentacle_design"]["ros__parameters"]["train_surrogate"] = False
    (folder / "tentacle_design.yaml").write_text(yaml.safe_dump(design))
    lab = yaml.safe_load((ROOT / "config" / "lab.yaml").read_text())
    nodes = {
        k: v for k, v in lab["lab"]["nodes"].items() if k in ("coil_driver", "tentacle_design", "sim_camera", "vision")
    }
    for spec in nodes.values():
        spec["params_file"] = str(ROOT / spec["params_file"])
    nodes["tentacle_design"]["params_file"] = str(folder / "tentacle_design.yaml")
    lab["lab"]["nodes"] = nodes
    lab["lab"].pop("view", None)
    path = folder / "lab.yaml"
    path.write_text(yaml.safe_dump(lab))
    return path


def live(rounds: int, out_dir: Path) -> dict:
    """A campaign and a trim on the running lab."""
    from tentacle_lab.campaign import REACHABLE_REQUEST_MM, run_campaign, wait_for_designs
    from tentacle_lab.demo import _Prefixed
    from tentacle_lab.launcher import load_lab_config
    from tentacle_lab.launcher import run as run_lab
    from tentacle_lab.trial import TrialPlan, run_trial, setpoints_for
    from tentacle_ros.client import RosSession

    request = tuple(v * 1e-3 for v in REACHABLE_REQUEST_MM)
    with tempfile.TemporaryDirectory() as tmp:
        config = load_lab_config(lab_files(Path(tmp)))
        stop, all_up = threading.Event(), threading.Event()
        lab = threading.Thread(target=run_lab, args=(config, stop, all_up.set, _Prefixed(True)), daemon=True)
        lab.start()
        try:
            if not all_up.wait(config.startup_timeout_s):
                raise SystemExit("bench.campaign: the lab did not come up")
            with RosSession("bench_campaign_wait") as session:
                wait_for_designs(session, list(request), FIELD_TESLA, 600.0)
            t0 = time.monotonic()
            report = run_campaign(request, FIELD_TESLA, rounds, out_dir / "campaign", "bench")
            campaign_s = time.monotonic() - t0
            # the field trim of a nominal design on a new tentacle, for the trim-vs-redesign comparison
            t1 = time.monotonic()
            _bag, summary = run_trial(
                TrialPlan(
                    "bench-trim",
                    request,
                    FIELD_TESLA,
                    setpoints_for(FIELD_TESLA, False),
                    record_camera_every=0,
                    trim=True,
                ),
                out_dir,
            )
            trim_s = time.monotonic() - t1
        finally:
            stop.set()
            lab.join(timeout=30)
    trim = summary["trim"]
    steps = trim["steps"]
    return {
        "campaign": report,
        "campaign_wall_s": campaign_s,
        "trim": trim,
        "trim_trial_wall_s": trim_s,
        "trim_steps": len(steps) - 1,
        "trim_duration_s": trim["duration_s"],
    }


def vision_rate(out_dir: Path) -> float | None:
    """Valid /vision/deflections per second recorded in the trim trial's bag (its feedback rate)."""
    from tentacle_core.analysis.compute import TOPIC_DEFLECTIONS, stamp_ns
    from tentacle_core.bags import read_messages

    bags = sorted(out_dir.glob("bench-trim_*"))
    if not bags:
        return None
    stamps = [stamp_ns(m.decode()) for m in read_messages(bags[-1], topics=(TOPIC_DEFLECTIONS,)).messages]
    if len(stamps) < 2:
        return None
    return (len(stamps) - 1) / ((max(stamps) - min(stamps)) * 1e-9)


def draw(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    rounds = result["live"]["campaign"]["rounds"]
    n = [r["round"] for r in rounds]
    ax = axes[0]
    ax.plot(n, [100 * r["raw_mape"] for r in rounds], "o-", label="raw MAPE (redesign)")
    ax.plot(n, [100 * r["normalised_mape"] for r in rounds], "s--", label="normalised MAPE")
    trim = result["live"]["trim"]
    ax.axhline(100 * trim["best_raw_mape"], color="C2", ls="-.", label="round-1 design + field trim")
    ax.axhline(5, color="grey", ls=":", lw=0.8, label="5 % target")
    ax.set(xlabel="round", ylabel="MAPE (%)", title="live campaign: shape error", xticks=n)
    ax.legend(fontsize=8)
    ax = axes[1]
    truth = result["live"]["campaign"].get("truth_simulation_only") or {}
    for key, marker in (("moment_scale", "o"), ("modulus_scale", "s")):
        line = ax.errorbar(
            n,
            [r["calibration"][key] for r in rounds],
            yerr=[r["calibration"][f"{key}_stderr"] or 0 for r in rounds],
            marker=marker,
            capsize=3,
            label=key,
        )
        if key in truth:
            ax.axhline(truth[key], color=line[0].get_color(), ls=":", label=f"{key} truth (simulation)")
    ax.set(xlabel="round", ylabel="scale", title="calibration after each round", xticks=n)
    ax.legend(fontsize=8)
    ax = axes[2]
    summary = result["offline"]["summary"]
    levels = sorted({int(k.split("_")[1]) for k in summary})
    for n_bags, marker in ((1, "o"), (5, "s")):
        for key, color in (("moment_scale", "C0"), ("modulus_scale", "C1")):
            ax.semilogy(
                levels,
                [100 * summary[f"levels_{lv}_bags_{n_bags}"][key]["abs_error_max"] for lv in levels],
                marker=marker,
                color=color,
                ls="-" if n_bags == 1 else "--",
                label=f"{key}, {n_bags} bag(s)",
            )
    ax.set(
        xlabel="identification levels besides the design field",
        ylabel="max |error| over seeds (%)",
        title="offline: calibration error vs truth",
        xticks=levels,
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    # a domain no lab, test run or other benchmark holds, held until this process ends (one from the
    # process id alone landed on a test run's domain and fed its tests this benchmark's lab)
    from tentacle_ros.dds import use_unused_domain

    use_unused_domain()
    RESULTS.mkdir(parents=True, exist_ok=True)
    out_dir = ROOT / "runs" / time.strftime("bench_campaign_%Y%m%d_%H%M%S")
    t0 = time.monotonic()
    from tentacle_lab.campaign import REACHABLE_REQUEST_MM

    result: dict = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "request_mm": REACHABLE_REQUEST_MM,
        "field_tesla": FIELD_TESLA,
        "quick": args.quick,
    }
    print("offline calibration study", flush=True)
    result["offline"] = offline(1 if args.quick else 2)
    print("live campaign", flush=True)
    result["live"] = live(2 if args.quick else 3, out_dir)
    result["live"]["vision_feedback_hz"] = vision_rate(out_dir)
    rounds = result["live"]["campaign"]["rounds"]
    truth = result["live"]["campaign"].get("truth_simulation_only") or {}
    last = rounds[-1]["calibration"]
    five = result["offline"]["summary"].get("levels_4_bags_5", {})
    result["targets"] = {
        "round1_raw_mape": rounds[0]["raw_mape"],
        "final_raw_mape": rounds[-1]["raw_mape"],
        "final_raw_mape_target": 0.05,
        "moment_scale_error": last["moment_scale"] / truth["moment_scale"] - 1 if truth else None,
        "modulus_scale_error": last["modulus_scale"] / truth["modulus_scale"] - 1 if truth else None,
        "moment_scale_z": (last["moment_scale"] - truth["moment_scale"]) / last["moment_scale_stderr"]
        if truth
        else None,
        "modulus_scale_z": (last["modulus_scale"] - truth["modulus_scale"]) / last["modulus_scale_stderr"]
        if truth
        else None,
        "calibrate_five_bags_s": five.get("fit_time_s_max"),
        "calibrate_five_bags_target_s": 10.0,
        "campaign_wall_s": result["live"]["campaign_wall_s"],
        "campaign_target_s": 180.0,
        "trim_duration_s": result["live"]["trim_duration_s"],
        "trim_target_s": 10.0,
        "trim_raw_mape": [result["live"]["trim"]["start_raw_mape"], result["live"]["trim"]["best_raw_mape"]],
    }
    result["wall_s"] = time.monotonic() - t0
    result["load_average"] = list(os.getloadavg())
    result["size"] = (
        f"offline: {1 if args.quick else 3} seed(s) per number of identification levels; live: one "
        f"{len(rounds)}-round campaign and one field trim on the simulated lab"
    )
    result["confidence"] = (
        "the live MAPEs are one campaign (one draw of the fabricated tentacle and of the camera noise: repeat "
        "the run for their spread); the calibration errors are maxima over the offline seeds"
    )
    name = "campaign_quick" if args.quick else "campaign"  # a smoke run does not overwrite the record
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=1, default=float))
    draw(result, RESULTS / f"{name}.png")
    print(json.dumps(result["targets"], indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
