"""Benchmark of the inverse statics: babble, surrogate, paper baseline and the design solver.

Writes bench/results/inverse.json and bench/results/inverse.png. Timings are wall times on a shared
2-core machine: treat them as noisy.

    .venv/bin/python -m bench.inverse            # default: 100 reachable and 100 unreachable targets,
                                                 # 10 minimum-field searches, the paper baseline trained
                                                 # 6 LM epochs (about 2 min on a quiet 2-core machine)
    .venv/bin/python -m bench.inverse --full     # 200 / 200 / 20, paper baseline up to the config's epochs
    .venv/bin/python -m bench.inverse --quick    # smoke run (< ~1 min)
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.design.inverse import DesignSolver, load_design_config
from tentacle_core.design.levenberg_marquardt import LMConfig
from tentacle_core.design.paper_baseline import PaperBaseline, magnetisation_vectors, mape
from tentacle_core.physics import get_model
from tentacle_core.physics.sweep import run_babble
from tentacle_core.scene import load_scene

RESULTS = Path(__file__).resolve().parent / "results"
SCENARIOS_MM = {"A": (2.0, 6.0, 5.0), "B": (-1.0, -2.0, 1.0), "C": (1.0, 0.0, -5.0)}
PAPER_FEM_MM = {"A": (2.1, 6.4, 5.4), "B": (-1.0, -1.9, 1.1), "C": (1.0, 0.1, -4.8)}
METHODS = ("paper_baseline", "surrogate", "surrogate+physics")
#: LM epochs of the paper baseline in a default run (``--full``: the config's ``max_epochs``)
DEFAULT_BASELINE_EPOCHS = 6


def _babble_timing(scene: Any, field: float) -> dict[str, float]:
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for engine in ("serial", "local"):
            t0 = time.perf_counter()
            data = run_babble(scene, field, Path(tmp) / f"{engine}.npz", engine=engine, progress=None)
            out[f"{engine}_s"] = time.perf_counter() - t0
        out["n_designs"] = len(data)
        out["n_valid"] = int(data.valid.sum())
    return out


def _baseline(solver: DesignSolver, cfg: dict[str, Any], max_epochs: int) -> tuple[PaperBaseline, dict[str, Any]]:
    level = solver.levels[solver._key(solver.field_tesla)]
    c = cfg["paper_baseline"]
    lm = LMConfig(max_epochs=max_epochs, max_fail=int(c["max_fail"]))
    baseline, report, split = PaperBaseline.train(
        level.phi, level.dx, float(c["theta_max_deg"]), lm=lm, seed=int(c["seed"])
    )
    out: dict[str, Any] = dict(vars(report))
    val = split["val"]
    phi = baseline.predict_phi(level.dx[val])
    verified = get_model("elastica").solve_batch(solver.scene, phi, solver.field_tesla)
    ok = verified.converged & verified.stable
    out["val_mape_vectors_check"] = mape(baseline.predict_vectors(level.dx[val]), magnetisation_vectors(level.phi[val]))
    out["val_mape_deflection_verified"] = mape(verified.dx_m[ok], level.dx[val][ok])
    out["val_verified_valid_share"] = float(ok.mean())
    out["paper_val_mape"] = 0.063
    solver.baseline = baseline  # the solver's "paper_baseline" method uses this very network
    return baseline, out


def _run(solver: DesignSolver, targets: np.ndarray, method: str, **kw: Any) -> dict[str, Any]:
    err_mm, times, feasible, res = [], [], [], []
    for d in targets:
        r = solver.design(d, method=method, **kw)
        err_mm.append(1e3 * r.error_max_m if np.isfinite(r.error_max_m) else np.nan)
        times.append(r.solve_time_s)
        feasible.append(r.feasible)
        res.append(r)
    verified = np.array([r.verified_dx_m for r in res])
    return {
        "median_error_mm": float(np.nanmedian(err_mm)),
        "p95_error_mm": float(np.nanpercentile(err_mm, 95)),
        "mape": mape(verified, targets),
        "median_time_ms": 1e3 * float(np.median(times)),
        "p95_time_ms": 1e3 * float(np.percentile(times, 95)),
        "feasible_share": float(np.mean(feasible)),
        "results": res,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small smoke run")
    parser.add_argument("--full", action="store_true", help="200 targets of each kind, 20 minimum-field searches")
    parser.add_argument("--cache-dir", type=Path, default=None, help="default: cache/ (full) or a temp dir (quick)")
    args = parser.parse_args(argv)
    scene, field = load_scene(), 0.005
    cfg = load_design_config()
    if args.quick:
        cfg["surrogate"].update(epochs=30)
        cfg["solver"]["field_levels_tesla"] = [0.005, 0.008]
    tmp = tempfile.TemporaryDirectory()
    cache = args.cache_dir or (Path(tmp.name) if args.quick else Path("cache"))
    n_targets, n_min_field = (20, 5) if args.quick else (200, 20) if args.full else (100, 10)
    # the paper baseline's Levenberg-Marquardt training is the slow part (about 7 s an epoch on a quiet
    # 2-core machine, 25 s on one at a load of 14; 100 epochs took 11 min): the default stops at 6
    full_epochs = int(cfg["paper_baseline"]["max_epochs"])
    baseline_epochs = 3 if args.quick else full_epochs if args.full else min(DEFAULT_BASELINE_EPOCHS, full_epochs)
    t_start = time.perf_counter()
    report: dict[str, Any] = {
        "quick": args.quick,
        "command": "python -m bench.inverse" + (" --quick" if args.quick else " --full" if args.full else ""),
        "size": (
            f"{n_targets} random reachable targets per method, {n_targets} unreachable ones, "
            f"{n_min_field} minimum-field searches, the 3 paper scenarios, the paper baseline trained "
            f"<= {baseline_epochs} LM epochs"
        ),
        "confidence": (
            f"median and p95 errors from {n_targets} targets (the p95 is the {max(1, n_targets // 20)}-th "
            "worst); shares (feasible, flagged) +- "
            f"{100 * 0.5 / n_targets**0.5:.0f} % at most (binomial standard error); timings noisy. The paper "
            f"baseline stopped at {baseline_epochs} of the config's {full_epochs} LM epochs"
            + (
                ""
                if baseline_epochs >= full_epochs
                else " unless early stopping ended it sooner: its errors are those of a network trained less than "
                "the paper's (an upper bound on the fully trained one's; --full trains it to the end)"
            )
        ),
        "field_tesla": field,
        "note": "wall times on a shared 2-core machine: noisy",
    }

    report["babble"] = _babble_timing(scene, field)
    print("babble", report["babble"])
    t0 = time.perf_counter()
    solver = DesignSolver.load_or_build(scene, field, cache, progress=print, config=cfg, prebuild_levels=not args.quick)
    report["solver_ready_s"] = time.perf_counter() - t0
    report["surrogate"] = solver.levels[solver._key(field)].surrogate.meta["report"]
    t0 = time.perf_counter()
    for _ in range(100):
        solver.predict([0.3, 1.2, 2.2])
    report["surrogate"]["predict_ms"] = 10 * (time.perf_counter() - t0)
    print("surrogate", report["surrogate"])
    _, report["paper_baseline"] = _baseline(solver, cfg, baseline_epochs)
    report["paper_baseline"]["max_epochs"] = baseline_epochs
    print("paper baseline", report["paper_baseline"])

    # paper scenarios, every method
    scen = {}
    d_all = np.array(list(SCENARIOS_MM.values())) * 1e-3
    for method in METHODS:
        rows = {}
        for (name, d_mm), d in zip(SCENARIOS_MM.items(), d_all):
            r = solver.design(d, method=method)
            rows[name] = {
                "desired_mm": list(d_mm),
                "verified_mm": (1e3 * r.verified_dx_m).round(3).tolist(),
                "phi_deg": np.rad2deg(r.phi_rad).round(2).tolist(),
                "feasible": r.feasible,
                "stable": r.stable,
                "error_max_mm": 1e3 * r.error_max_m,
                "mape": r.error_mape,
                "scale": r.scale,
                "shape_match_mm": (1e3 * r.shape_dx_m).round(3).tolist(),
                "min_field_mt": 1e3 * r.min_field_tesla,
                "near_bifurcation": r.near_bifurcation,
                "time_ms": 1e3 * r.solve_time_s,
                "message": r.message,
            }
        got = np.array([rows[n]["verified_mm"] for n in SCENARIOS_MM])
        want = np.array(list(SCENARIOS_MM.values()))
        scaled = got * (np.abs(want).sum(1) / np.abs(got).sum(1))[:, None]
        rows["raw_mape"] = mape(got, want)
        rows["normalised_shape_mape"] = mape(scaled, want)
        scen[method] = rows
    fem = np.array(list(PAPER_FEM_MM.values()))
    want = np.array(list(SCENARIOS_MM.values()))
    scen["paper_fem"] = {
        "raw_mape": mape(fem, want),
        "normalised_shape_mape": mape(fem * (np.abs(want).sum(1) / np.abs(fem).sum(1))[:, None], want),
    }
    report["scenarios"] = scen
    for m in METHODS:
        print(
            m,
            {
                n: (
                    scen[m][n]["feasible"],
                    scen[m][n]["verified_mm"],
                    round(scen[m][n]["scale"], 2),
                    scen[m][n]["min_field_mt"],
                )
                for n in SCENARIOS_MM
            },
        )

    # random reachable targets: random continuous designs solved forward in elastica
    n = n_targets
    rng = np.random.default_rng(7)
    phi = rng.uniform(0, 2 * np.pi, (2 * n, 3))
    fw = get_model("elastica").solve_batch(scene, phi, field)
    targets = fw.dx_m[fw.converged & fw.stable][:n]
    methods: dict[str, Any] = {}
    for method in METHODS:
        out = _run(solver, targets, method, search_min_field=False)
        out.pop("results")
        methods[method] = out
        print("reachable", method, out)
    report["reachable"] = {"n_targets": int(len(targets)), "methods": methods}

    # unreachable: reachable targets scaled to 1.3 x beyond the reachable box in some segment
    level = solver.levels[solver._key(field)]
    box = np.max(np.abs(level.dx), axis=0)
    scale = 1.3 * np.min(box / np.maximum(np.abs(targets), 1e-12), axis=1)
    far = targets * scale[:, None]
    out = _run(solver, far, "auto", search_min_field=False)
    res = out.pop("results")
    report["unreachable"] = {
        "n_targets": int(len(far)),
        "flagged_share": 1.0 - out["feasible_share"],
        "median_time_ms": out["median_time_ms"],
        "median_scale_reported": float(np.nanmedian([r.scale for r in res])),
        "median_scale_applied": float(np.median(scale)),
    }
    k = n_min_field
    t0 = time.perf_counter()
    mins = [solver.design(d).min_field_tesla for d in far[:k]]
    report["unreachable"]["min_field_search"] = {
        "n": k,
        "found_share": float(np.mean(np.array(mins) > 0)),
        "mean_time_s": (time.perf_counter() - t0) / k,
        "fields_mt": [1e3 * m for m in mins],
    }
    print("unreachable", report["unreachable"])
    report["wall_time_s"] = time.perf_counter() - t_start
    report["load_average"] = list(os.getloadavg())
    _write(report, args.quick)
    tmp.cleanup()
    return 0


def _write(report: dict[str, Any], quick: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    RESULTS.mkdir(parents=True, exist_ok=True)
    name = "inverse_quick" if quick else "inverse"
    (RESULTS / f"{name}.json").write_text(json.dumps(report, indent=2, default=float))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for method, row in report["reachable"]["methods"].items():
        ax1.errorbar(row["median_time_ms"], row["median_error_mm"], fmt="o", ms=8, label=method)
        ax1.annotate(
            f"MAPE {100 * row['mape']:.2f} %",
            (row["median_time_ms"], row["median_error_mm"]),
            textcoords="offset points",
            xytext=(6, 6),
            fontsize=8,
        )
    ax1.axhline(0.05, ls="--", c="grey", lw=0.8, label="target 0.05 mm")
    ax1.axvline(50, ls=":", c="grey", lw=0.8, label="target 50 ms")
    ax1.set(
        xscale="log",
        yscale="log",
        xlabel="median time per design incl. verification (ms)",
        ylabel="median verified error (mm, max over segments)",
        title=f"{report['reachable']['n_targets']} random reachable targets (noisy timings)",
    )
    ax1.legend(fontsize=8)
    names = list(SCENARIOS_MM)
    x = np.arange(len(names))
    for i, method in enumerate(METHODS):
        err = [report["scenarios"][method][n]["error_max_mm"] for n in names]
        ax2.bar(x + (i - 1) * 0.27, err, 0.27, label=method)
    ax2.set(
        xticks=x,
        xticklabels=[f"{n} {SCENARIOS_MM[n]}" for n in names],
        yscale="log",
        ylabel="verified error (mm, max over segments)",
        title="paper scenarios at +5 mT (nearest reachable)",
    )
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{name}.png", dpi=120)
    plt.close(fig)
    print(f"wrote {RESULTS / name}.json and .png")


if __name__ == "__main__":
    raise SystemExit(main())
