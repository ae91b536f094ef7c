"""Forward-model benchmark: speed against accuracy, convergence tables, the single-segment ramp and the
full 13,824-design elastica sweep (SPEC §4). Writes bench/results/forward.json, forward.png and, on a
full run, config/model_accuracy.yaml (the measured errors that ``physics.auto`` reads).

Reference: fem3d is far too slow here for the design set (minutes per design at its default mesh on
this machine), so the reference is the Richardson extrapolation of elastica at 192 and 384 elements
(checked against shooting to ~1e-9 in the tests). Errors of fem2d/fem3d against it are therefore
model differences (plane strain, 3D section, finite strain), not discretisation errors alone.

    .venv/bin/python -m bench.forward [--quick] [--fem-budget-s 300] [--fem3d-designs 1]
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tentacle_design_node.physics import get_model
from tentacle_design_node.physics.auto import ACCURACY_FILE, COST_ORDER, regime_of
from tentacle_design_node.scene import load_scene

RESULTS = Path(__file__).resolve().parent / "results"
REFERENCE = "elastica Richardson extrapolation of n_elements 192 and 384"


def design_set(n_random: int) -> np.ndarray:
    """Fixed designs (rad): random ones plus near-antiparallel and symmetric cases."""
    rng = np.random.default_rng(20240501)
    special = np.radians([
        [90, 90, 90], [-90, -90, -90], [0, 0, 0], [180, 180, 180], [175, 180, 185],
        [165, 170, 175], [180, 0, 180], [150, 180, 210], [180, 90, -90], [45, -90, 135],
    ])
    return np.concatenate([special, rng.uniform(-np.pi, np.pi, (n_random, 3))])


def reference(scene, phi: np.ndarray, field: float) -> np.ndarray:
    """Richardson-extrapolated elastica dx (N, K)."""
    el = get_model("elastica")
    a = el.solve_batch(scene, phi, field, n_elements=192)
    b = el.solve_batch(scene, phi, field, n_elements=384)
    return (4 * b.dx_m - a.dx_m) / 3


def rel_errors(dx: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per design: max_k |dx - ref| / max_k |ref| (NaN where the model failed)."""
    scale = np.maximum(np.abs(ref).max(axis=1), 1e-9)
    return np.abs(dx - ref).max(axis=1) / scale


def run_single(name: str, scene, phi: np.ndarray, field: float, options: dict, budget_s: float) -> dict:
    """Solve designs one by one until the budget is spent; dx, valid, status, times."""
    model = get_model(name)
    dx, status, times = [], [], []
    start = time.perf_counter()
    for p in phi:
        if time.perf_counter() - start > budget_s:
            break
        t0 = time.perf_counter()
        try:
            r = model.solve(scene, p, field, **options)
            dx.append(np.where(r.valid, r.dx_m, np.nan) if r.status != "outside_validity" else r.dx_m)
            status.append(r.status)
        except Exception as exc:  # a model that crashes is recorded as failing, not fatal here
            dx.append(np.full(scene.n_segments, np.nan))
            status.append(f"error: {type(exc).__name__}: {exc}"[:120])
        times.append(time.perf_counter() - t0)
    return {"dx": np.array(dx).reshape(-1, scene.n_segments), "status": status, "times": times}


def summarise(name: str, options: dict, out: dict, ref: np.ndarray, phi: np.ndarray, scene) -> dict[str, Any]:
    n = len(out["times"])
    err = rel_errors(out["dx"], ref[:n])
    near = np.array([regime_of(scene, p, 0.005).endswith("antiparallel") for p in phi[:n]], dtype=bool)
    fails = {s: out["status"].count(s) for s in set(out["status"]) if s not in ("ok",)}

    def worst(mask: np.ndarray) -> float | None:
        v = err[mask]
        return float(np.nanmax(v)) if v.size and np.isfinite(v).any() else None

    return {
        "model": name, "options": options, "n_designs": n,
        "time_per_design_s": float(np.median(out["times"])) if n else None,
        "max_rel_error": worst(np.ones(n, bool)), "median_rel_error": float(np.nanmedian(err)) if n else None,
        "max_rel_error_near_antiparallel": worst(near), "max_rel_error_other": worst(~near),
        "non_ok_status_counts": fails,
    }


def sweep(scene, step_deg: float) -> dict[str, Any]:
    """All grid designs at 5 mT with elastica: wall time, counts and peak memory."""
    g = np.radians(np.arange(0.0, 360.0, step_deg))
    phi = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    el = get_model("elastica")
    t0 = time.perf_counter()
    r = el.solve_batch(scene, phi, 0.005)
    wall = time.perf_counter() - t0
    tracemalloc.start()
    el.solve_batch(scene, phi, 0.005)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    d = r.diagnostics
    return {
        "n_designs": int(phi.shape[0]), "step_deg": step_deg, "field_tesla": 0.005,
        "n_elements": int(d["n_elements"]), "wall_time_s": wall,
        "converged": int(r.converged.sum()), "stable": int(r.stable.sum()),
        "unstable": int((r.converged & ~r.stable).sum()),
        "branch_switched": int((r.status == "branch_switch").sum()),
        "mean_newton_iterations": float(d["iterations"].mean()),
        "peak_traced_memory_mb": peak / 2**20,
        "max_rss_mb_process": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def single_design_time(scene, repeats: int) -> float:
    el = get_model("elastica")
    phi = np.radians([45, -90, 135])
    el.solve(scene, phi, 0.005)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        el.solve(scene, phi, 0.005)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def ramp(models: list[tuple[str, dict]], budget_s: float) -> dict[str, Any]:
    """Single-segment specimen, phi = 90 deg, -10 ... +10 mT: tip deflection per model."""
    scene = load_scene("single")
    fields = np.round(np.arange(-10, 11, 2) * 1e-3, 6)
    el = get_model("elastica")
    a = [el.solve(scene, [math.pi / 2], b, n_elements=192).tip_dx_m for b in fields]
    b2 = [el.solve(scene, [math.pi / 2], b, n_elements=384).tip_dx_m for b in fields]
    ref = (4 * np.array(b2) - np.array(a)) / 3
    out: dict[str, Any] = {"field_tesla": fields.tolist(), "reference_tip_dx_m": ref.tolist(), "models": {}}
    for name, opts in models:
        tips, stat, t0 = [], [], time.perf_counter()
        for b in fields:
            if time.perf_counter() - t0 > budget_s:
                break
            r = get_model(name).solve(scene, [math.pi / 2], b, **opts)
            tips.append(r.tip_dx_m if r.converged else float("nan"))
            stat.append(r.status)
        err = np.abs(np.array(tips) - ref[: len(tips)]) / np.abs(ref).max()
        out["models"][name] = {"options": opts, "tip_dx_m": tips, "status": stat,
                               "max_rel_error": float(np.nanmax(err)) if len(tips) else None,
                               "lambda_at_fields": [scene.magneto_elastic_number(b) for b in fields[: len(tips)]]}
    return out


def accuracy_table(scene, phi: np.ndarray, fields: list[float], fem: dict[str, dict]) -> dict[str, Any]:
    """Worst per-regime error of each model at its default discretisation (config/model_accuracy.yaml)."""
    models: dict[str, dict[str, Any]] = {}
    for name in ("linear", "elastica"):
        errs: dict[str, float] = {}
        cost = []
        for b in fields:
            ref = reference(scene, phi, b)
            t0 = time.perf_counter()
            r = get_model(name).solve_batch(scene, phi, b)
            cost.append((time.perf_counter() - t0) / len(phi))
            e = rel_errors(np.where(r.converged[:, None], r.dx_m, np.nan), ref)
            for p, ei in zip(phi, e):
                key = regime_of(scene, p, b)
                errs[key] = max(errs.get(key, 0.0), float(ei) if np.isfinite(ei) else 1.0)
        models[name] = {"time_per_design_s": float(np.median(cost)), "errors": errs}
    for name, info in fem.items():
        models[name] = {"time_per_design_s": info["time"], "errors": info["errors"]}
    return {"reference": REFERENCE, "metric": "max over designs of max_k |dx_k - ref_k| / max_k |ref_k|",
            "cost_order": list(COST_ORDER), "models": models}


def chart(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    for name, rows in result["convergence"].items():
        pts = [(r["time_per_design_s"], r["max_rel_error"]) for r in rows
               if r["time_per_design_s"] and r["max_rel_error"] is not None]
        if pts:
            t, e = zip(*pts)
            ax.loglog(t, np.maximum(e, 1e-12), "o-", label=name)
    ax.set_xlabel("time per design (s)")
    ax.set_ylabel("max relative dx error vs reference")
    ax.set_title(f"5 mT design set; reference: {REFERENCE}", fontsize=8)
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    rp = result["ramp"]
    ax2.plot(np.array(rp["field_tesla"]) * 1e3, np.array(rp["reference_tip_dx_m"]) * 1e3, "k-", label="reference")
    for name, m in rp["models"].items():
        n = len(m["tip_dx_m"])
        ax2.plot(np.array(rp["field_tesla"][:n]) * 1e3, np.array(m["tip_dx_m"]) * 1e3, "o--", label=name)
    ax2.set_xlabel("field (mT)")
    ax2.set_ylabel("tip dx (mm)")
    ax2.set_title("single segment, phi = 90 deg")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small version (< 1 min) for smoke tests")
    ap.add_argument("--fem-budget-s", type=float, default=300.0, help="wall-time budget per FEM model and level")
    ap.add_argument("--fem3d-designs", type=int, default=1, help="designs solved with fem3d (level 0)")
    args = ap.parse_args(argv)
    quick = args.quick
    scene = load_scene()
    phi = design_set(4 if quick else 22)
    field = 0.005
    ref = reference(scene, phi, field)
    result: dict[str, Any] = {"quick": quick, "reference": REFERENCE, "field_tesla": field,
                              "designs_deg": np.degrees(phi).round(3).tolist(), "convergence": {},
                              "timing_note": "2 shared cores; other jobs ran at the same time: timings are noisy"}
    el_levels = [12, 24, 48, 96] if quick else [12, 24, 48, 96, 192, 384]
    rows = []
    for n in el_levels:
        out = run_single("elastica", scene, phi, field, {"n_elements": n}, 1e9)
        rows.append(summarise("elastica", {"n_elements": n}, out, ref, phi, scene))
    result["convergence"]["elastica"] = rows
    lin = run_single("linear", scene, phi, field, {}, 1e9)
    result["convergence"]["linear"] = [summarise("linear", {}, lin, ref, phi, scene)]
    fem_info: dict[str, dict] = {}
    fem_plan = {"fem2d": ([0] if quick else [0, 1, 2, 3], len(phi)), "fem3d": ([] if quick else [0], args.fem3d_designs)}
    result["fem_notes"] = {}
    for name, (levels, n_designs) in fem_plan.items():
        try:
            get_model(name)
        except Exception as exc:
            result["fem_notes"][name] = f"unavailable: {exc}"
            continue
        rows = []
        for lvl in levels:
            sub = phi[: (2 if quick else n_designs) if lvl <= 2 else 4]
            out = run_single(name, scene, sub, field, {"mesh_level": lvl}, args.fem_budget_s)
            rows.append(summarise(name, {"mesh_level": lvl}, out, ref, sub, scene))
        result["convergence"][name] = rows
        result["fem_notes"][name] = (f"levels {levels}; each on at most {n_designs} designs (4 at levels > 2) "
                                     f"within {args.fem_budget_s:.0f} s per level; fem3d is slow here")
        if rows:
            best = rows[min(len(rows) - 1, 2)]
            if best["max_rel_error"] is not None:
                plain = regime_of(scene, [0.0, 0.0, 0.0], field)
                errors = {plain: best["max_rel_error_other"], plain + "_antiparallel": best["max_rel_error_near_antiparallel"]}
                fem_info[name] = {"time": best["time_per_design_s"],
                                  "errors": {k: v for k, v in errors.items() if v is not None}}
    result["ramp"] = ramp([("linear", {}), ("elastica", {})]
                          + ([] if quick else [("fem2d", {})]), 5.0 if quick else args.fem_budget_s)
    result["single_design_time_s"] = {"elastica_default": single_design_time(scene, 20 if quick else 200)}
    result["sweep"] = sweep(scene, 30.0 if quick else 15.0)
    fields = [0.005, 0.001] if quick else [5e-5, 2e-4, 5e-4, 1e-3, 2e-3, 0.005, 0.008]
    table = accuracy_table(scene, phi, fields, fem_info)
    result["model_accuracy"] = table
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "forward.json").write_text(json.dumps(result, indent=1, default=float))
    chart(result, RESULTS / "forward.png")
    if not quick:
        header = ("# Written by bench/forward.py (python -m bench.forward); read by physics/auto.py.\n"
                  "# Errors: worst over the benchmark designs in each regime, as a fraction of the largest |dx|.\n")
        ACCURACY_FILE.write_text(header + yaml.safe_dump(table, sort_keys=False))
    return result


if __name__ == "__main__":
    res = main()
    sw = res["sweep"]
    print(json.dumps({"sweep": sw, "single_design_time_s": res["single_design_time_s"],
                      "convergence": {k: [(r["options"], r["time_per_design_s"], r["max_rel_error"])
                                          for r in v] for k, v in res["convergence"].items()}}, indent=1))
