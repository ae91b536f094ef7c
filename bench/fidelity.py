"""Designs at fem3d fidelity: the multi-fidelity model against fem3d, and designs on it.

* **Model**: its error against fem3d on the held-out designs of the shipped dataset (from the fit,
  recomputed here), the elastica's on the same designs, and the time per design (batch and one call);
  its 8-fold cross-validation over every design (each fold refitted without its designs) and the fit
  on the designs before the last extension checked on that extension, both recomputed here (~1 min).
* **Designs**: targets that fem3d really reaches (the held-out designs' fem3d deflections), designed
  with ``design_at_fem3d`` (no fem3d): latency p50/p95, predicted error; then ``--verify`` of them
  verified in fem3d (mesh level 1): the MAPE against the request that fem3d gives.

Writes bench/results/fidelity.json and fidelity.png. The design solver is the cached one (surrogate
and babble in cache/) when it exists, else grid screen + physics refinement.

    .venv/bin/python -m bench.fidelity [--verify 2] [--repeats 3] [--full] [--dask-address ADDR]

Default: 2 designs verified in fem3d (~1-2 min on a quiet machine); ``--full``: 8 and 5 latency passes. With
``--dask-address`` the fem3d verifications run on that Dask cluster, all at once.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench import cluster
from tentacle_core.config import CACHE_DIR
from tentacle_core.design.fidelity import design_at_fem3d
from tentacle_core.design.inverse import DesignSolver, load_design_config
from tentacle_core.physics import get_model
from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.physics.multifidelity import (
    ResidualGP,
    cross_validation,
    dataset_path,
    elastica_inputs,
    fit_path,
    relative_errors,
    training_split,
)
from tentacle_core.physics.sweep import load_or_run_babble
from tentacle_core.scene import load_scene

RESULTS = Path(__file__).resolve().parent / "results"
#: the shipped dataset before its last extension (16 designs near antiparallel, solved after the
#: model's inputs were chosen): fitted on these, the model is checked on the designs after them
DESIGNS_BEFORE_LAST_EXTENSION = 160


def correction_checks(scene: Any, data: BabbleDataset) -> dict[str, Any]:
    """The model's error where it was not trained, recomputed here: 8-fold cross-validation over every
    design (each fold refitted, hyperparameters included, without its designs) and the fit on the
    designs before the last extension checked on the extension's designs."""
    t0 = time.perf_counter()
    inputs, ok = elastica_inputs(scene, data.phi_rad, data.field_tesla)
    use = data.valid & ok
    fem3d = np.concatenate([data.dx_m, data.dy_m], axis=1)
    cv = cross_validation(scene, data.field_tesla, inputs.take(use), fem3d[use])
    cv["time_s"] = time.perf_counter() - t0
    first = np.arange(len(data)) < DESIGNS_BEFORE_LAST_EXTENSION
    out: dict[str, Any] = {"cross_validation": cv}
    later = use & ~first
    if later.any():
        gp = ResidualGP.fit(inputs.take(use & first), (fem3d - inputs.elastica_m)[use & first])
        mean, _ = gp.predict(inputs.take(later))
        k = scene.n_segments
        err = relative_errors((inputs.elastica_m[later] + mean)[:, :k], fem3d[later][:, :k])
        out["extension_check"] = {
            "fitted_on_first": int((use & first).sum()),
            "n_checked": int(later.sum()),
            "max_rel_error": float(np.max(err)),
            "median_rel_error": float(np.median(err)),
        }
    return out


def verify_one(solver: DesignSolver, desired: np.ndarray) -> Any:
    """One design at fem3d fidelity, verified in fem3d (a cluster task)."""
    return design_at_fem3d(solver, desired, verify=True)


def solver_for(scene: Any, field: float) -> tuple[DesignSolver, str]:
    """The cached design solver when its surrogate is there; else one without (grid + physics)."""
    config = load_design_config()
    surrogates = list(CACHE_DIR.glob(f"surrogate_{scene.fingerprint()}_{abs(field) * 1e6:.0f}uT.pt"))
    if surrogates:
        return DesignSolver.load_or_build(scene, field, CACHE_DIR, config=config), "surrogate+physics (cached)"
    grid = load_or_run_babble(
        scene,
        field,
        CACHE_DIR / f"babble_{scene.fingerprint()}_{abs(field) * 1e6:.0f}uT.npz",
        progress=None,
        engine="serial",
    )
    return DesignSolver(scene, field, grid, None, config, cache_dir=CACHE_DIR), "grid+physics (no cached surrogate)"


def chart(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    m = result["model"]
    bins = np.linspace(0, max(max(m["elastica_rel_errors"]), 1e-4) * 100, 25)
    ax.hist(np.array(m["elastica_rel_errors"]) * 100, bins=bins, alpha=0.6, label="elastica")
    ax.hist(np.array(m["multifidelity_rel_errors"]) * 100, bins=bins, alpha=0.6, label="multifidelity")
    ax.axvline(0.5, color="k", ls="--", lw=1, label="target 0.5 %")
    ax.set_xlabel("error vs fem3d, % of the largest deflection (held-out designs)")
    ax.set_ylabel("designs")
    ax.legend()
    d = result["designs"]
    ax2.hist(np.array(d["latency_s"]) * 1e3, bins=20)
    ax2.axvline(50, color="k", ls="--", lw=1, label="target p95 50 ms")
    ax2.axvline(d["latency_p95_s"] * 1e3, color="tab:red", lw=1, label=f"p95 {d['latency_p95_s'] * 1e3:.0f} ms")
    ax2.set_xlabel("design time without fem3d verification (ms)")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verify", type=int, default=None, help="designs verified in fem3d (each ~6-60 s; 2, full: 8)")
    ap.add_argument("--repeats", type=int, default=None, help="design passes over the targets (3; full: 5)")
    ap.add_argument("--full", action="store_true", help="8 fem3d verifications, 5 latency passes")
    ap.add_argument("--dask-address", default=None, help="Dask scheduler for the fem3d verifications")
    ap.add_argument("--quick", action="store_true", help="no fem3d verification, one pass")
    args = ap.parse_args(argv)
    n_verify = args.verify if args.verify is not None else 8 if args.full else 2
    repeats = args.repeats or (5 if args.full else 3)
    cluster.connect(args.dask_address)
    t_start, load_start = time.perf_counter(), os.getloadavg()[0]
    scene = load_scene()
    field = scene.default_field_tesla
    file = dataset_path(scene, field)
    data = BabbleDataset.load(file)
    fit = json.loads(fit_path(file).read_text())
    _, held = training_split(data)
    phi, fem_dx = data.phi_rad[held], data.dx_m[held]
    model = get_model("multifidelity")
    model.solve_batch(scene, phi[:1], field)  # load and factorise once
    t0 = time.perf_counter()
    batch = model.solve_batch(scene, np.tile(phi, (max(1, 200 // len(phi)), 1)), field)
    per_design = (time.perf_counter() - t0) / batch.dx_m.shape[0]
    singles = []
    for p in phi:
        t1 = time.perf_counter()
        model.solve(scene, p, field)
        singles.append(time.perf_counter() - t1)
    mf = model.solve_batch(scene, phi, field)
    el = get_model("elastica").solve_batch(scene, phi, field)
    err_mf, err_el = relative_errors(mf.dx_m, fem_dx), relative_errors(el.dx_m, fem_dx)
    checks = {} if args.quick else correction_checks(scene, data)
    solver, how = solver_for(scene, field)
    design_at_fem3d(solver, fem_dx[0])  # warm
    latency, latency_elastica, predicted_mape, feasible = [], [], [], []
    for _ in range(1 if args.quick else repeats):
        for desired in fem_dx:
            t1 = time.perf_counter()
            r = design_at_fem3d(solver, desired)
            latency.append(time.perf_counter() - t1)
            predicted_mape.append(r.error_mape)
            feasible.append(r.feasible)
            t1 = time.perf_counter()  # the same request at the elastica's fidelity, for the machine's load
            solver.design(desired, search_min_field=False)
            latency_elastica.append(time.perf_counter() - t1)
    verified = []
    targets = fem_dx[: 0 if args.quick else n_verify]
    if cluster.client() is not None:
        answers = [a for _, a, _ in cluster.map_within_budget(verify_one, [(solver, d) for d in targets], 1e9)]
    else:
        answers = [verify_one(solver, d) for d in targets]
    for desired, r in zip(targets, answers):
        if isinstance(r, BaseException):
            raise r
        verified.append(
            {
                "desired_dx_m": desired.tolist(),
                "phi_rad": r.phi_rad.tolist(),
                "fem3d_dx_m": r.verified_dx_m.tolist(),
                "predicted_dx_m": r.predicted_dx_m.tolist(),
                "fem3d_mape": r.error_mape,
                "feasible_in_fem3d": r.feasible,
                "stable": r.stable,
                "time_s": r.solve_time_s,
                "message": r.message,
            }
        )
    result: dict[str, Any] = {
        "dataset": file.name,
        "fit": {k: v for k, v in fit["held_out"].items() if k != "held_out_rel_errors"},
        "model": {
            "n_held_out": int(held.sum()),
            "max_rel_error": float(np.max(err_mf)),
            "median_rel_error": float(np.median(err_mf)),
            "elastica_max_rel_error": float(np.max(err_el)),
            "elastica_median_rel_error": float(np.median(err_el)),
            "multifidelity_rel_errors": err_mf.tolist(),
            "elastica_rel_errors": err_el.tolist(),
            "time_per_design_batch_s": per_design,
            "time_single_call_median_s": float(np.median(singles)),
            "time_single_call_p95_s": float(np.percentile(singles, 95)),
        },
        "designs": {
            "solver": how,
            "n": len(latency),
            "targets": "fem3d deflections of the held-out designs",
            "latency_s": latency,
            "latency_p50_s": float(np.median(latency)),
            "latency_p95_s": float(np.percentile(latency, 95)),
            "elastica_fidelity_latency_p50_s": float(np.median(latency_elastica)),
            "elastica_fidelity_latency_p95_s": float(np.percentile(latency_elastica, 95)),
            "predicted_mape_median": float(np.median(predicted_mape)),
            "predicted_mape_max": float(np.max(predicted_mape)),
            "feasible_fraction": float(np.mean(feasible)),
        },
        **checks,
        "verified_in_fem3d": verified,
        "verified_mape_max": max((v["fem3d_mape"] for v in verified), default=None),
        "command": "python -m bench.fidelity" + (" --quick" if args.quick else f" --verify {n_verify}"),
        "size": f"{len(fem_dx)} held-out fem3d targets x {1 if args.quick else repeats} passes; {len(verified)} verified",
        "confidence": (
            f"the model's errors over {len(fem_dx)} held-out designs, its 8-fold cross-validation over all "
            f"{len(data)} designs recomputed here ('cross_validation'; the fit's own in 'fit') and the check on "
            f"the designs after the first {DESIGNS_BEFORE_LAST_EXTENSION} ('extension_check'); the verified "
            f"MAPE is the worst of {len(verified)} fem3d solves"
        ),
        "parallel_parts": cluster.describe(),
        "timing_note": "2 cores shared with other jobs: timings are noisy",
        "wall_s": time.perf_counter() - t_start,
        "load_average_1min": {"start": load_start, "end": os.getloadavg()[0]},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "fidelity_quick" if args.quick else "fidelity"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=1))
    chart(result, RESULTS / f"{stem}.png")
    print(json.dumps({k: v for k, v in result["model"].items() if not k.endswith("errors")}, indent=1))
    print(json.dumps({k: v for k, v in result["designs"].items() if k != "latency_s"}, indent=1))
    print("verified MAPE max", result["verified_mape_max"])
    return result


if __name__ == "__main__":
    main()
