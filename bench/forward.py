"""Forward-model benchmark: error against fem3d, speed against accuracy, convergence tables, the
single-segment ramp and the full 13,824-design elastica sweep (SPEC §4). Writes
bench/results/forward.json and forward.png (``--quick``: forward_quick.*) and, on a default or full
run, config/model_accuracy.yaml (the measured errors that ``physics.auto`` reads).

Three references:

* **fem3d** at ``--fem3d-level`` (default 1, the reference of ``auto``; its own discretisation error is
  measured against level 2 on ``--fem3d-check-designs`` designs) on the benchmark's designs. A design
  where fem3d does not converge, is unstable or is not reached within ``--fem3d-budget-s`` falls back
  to the fine elastica as its reference, named per design. Error against it = model form +
  discretisation.
* **the shipped fem3d datasets** (config/datasets/, the multi-fidelity model's data: 128+ designs at
  5 mT): every model's worst error at that field is taken over them too, and the table keeps the
  worse of the two, so it never claims less than the data the project ships shows.
* **fine elastica**: Richardson extrapolation of elastica at 192 and 384 elements (checked against
  shooting to ~1e-9 in the tests). Error against it = discretisation (for elastica) or the difference
  from the planar inextensible rod (for the others).

Sizes (every FEM part has a wall-time budget, so the run time is bounded on a busy machine too; a
budget is checked before each solve, so every part solves at least its first design):
default ~3-4 min on a quiet machine (fem3d 30 s on the benchmark designs, 30 s at the other fields
shared equally, i.e. the first design of each field, 10 s per FEM level, fem2d 45 s on the dataset;
fem3d's own discretisation entry carried over from the last run that measured it): the 5 mT figures
rest on the shipped fem3d dataset's every design (176), which costs no FEM here; ``--full`` ~40 min
or more (600 / 300 s, the reference level checked against the finer one on two designs, 150 s per
level, fem2d on every dataset design); ``--quick`` < 1 min (no table). The JSON says the size, the
confidence, the wall time of each part and the load average.
``--dask-address tcp://HOST:8786`` sends the one-design-at-a-time FEM solves to a Dask cluster.

    .venv/bin/python -m bench.forward [--quick | --full] [--dask-address ADDR]
    .venv/bin/python -m bench.forward --add-multifidelity   (only the multi-fidelity row, from its fit file)
    .venv/bin/python -m bench.forward [--fem3d-level 1] [--fem3d-budget-s S] [--fem3d-fields-budget-s S]
        [--fem-budget-s S] [--fem3d-check-designs N] [--fem3d-check-budget-s S] [--dataset-fem2d-budget-s S]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bench import cluster
from tentacle_core.physics import get_model
from tentacle_core.physics.auto import ACCURACY_FILE, COST_ORDER
from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.physics.multifidelity import dataset_path
from tentacle_core.physics.regime import regime_of
from tentacle_core.scene import load_scene

RESULTS = Path(__file__).resolve().parent / "results"
ELASTICA_REF = "elastica Richardson extrapolation of n_elements 192 and 384"
#: designs (indices into design_set) solved with fem3d at the fields other than 5 mT, and checked at
#: the next finer fem3d level: non-antiparallel and near-antiparallel ones
SUBSET = (0, 9, 4, 8)
#: below this largest |dx| a design counts as not deflecting (relative errors are undefined there)
NO_DEFLECTION_M = 1e-6
#: designs for the level check: non-antiparallel (near-antiparallel ones take minutes at the finer level)
CHECK = (0, 9, 1)


class PartTimer:
    """Wall time of each named part of the run, in order (the JSON's ``part_wall_s``)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def done(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] = round(now - self._last, 2)
        self._last = now


def fem3d_name(level: int) -> str:
    return f"fem3d mesh_level {level}"


def design_set(n_random: int) -> np.ndarray:
    """Fixed designs (rad): random ones plus near-antiparallel and symmetric cases."""
    rng = np.random.default_rng(20240501)
    special = np.radians(
        [
            [90, 90, 90],
            [-90, -90, -90],
            [0, 0, 0],
            [180, 180, 180],
            [175, 180, 185],
            [165, 170, 175],
            [180, 0, 180],
            [150, 180, 210],
            [180, 90, -90],
            [45, -90, 135],
        ]
    )
    return np.concatenate([special, rng.uniform(-np.pi, np.pi, (n_random, 3))])


def elastica_reference(scene, phi: np.ndarray, field: float) -> np.ndarray:
    """Richardson-extrapolated elastica dx (N, K)."""
    el = get_model("elastica")
    a = el.solve_batch(scene, phi, field, n_elements=192)
    b = el.solve_batch(scene, phi, field, n_elements=384)
    return (4 * b.dx_m - a.dx_m) / 3


def rel_errors(dx: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per design: max_k |dx - ref| / max_k |ref| (NaN where the model failed)."""
    scale = np.maximum(np.abs(ref).max(axis=1), 1e-9)
    return np.abs(dx - ref).max(axis=1) / scale


def easy_first(scene, phi: np.ndarray, field: float) -> np.ndarray:
    """Order of solving for the slow FEM: the near-antiparallel designs (where Newton from the elastica
    shape can fail and the field ramp takes minutes) last, so a budget covers the most designs."""
    near = np.array([regime_of(scene, p, field).endswith("antiparallel") for p in phi], dtype=bool)
    return np.argsort(near, kind="stable")


def run_single(
    name: str, scene, phi: np.ndarray, field: float, options: dict, budget_s: float, order: np.ndarray | None = None
) -> dict:
    """Solve designs one by one (in ``order``) until the budget is spent.

    Returns dx (N, K; NaN where not valid or not run), status (N), times (s, NaN where not run) and
    ran (N, bool)."""
    n, k = len(phi), scene.n_segments
    dx, status = np.full((n, k), np.nan), ["not_run (budget spent)"] * n
    times, ran = np.full(n, np.nan), np.zeros(n, bool)
    sequence = list(range(n) if order is None else order)
    if cluster.client() is not None:  # every design at once on the cluster, within the same budget
        answers = cluster.map_within_budget(
            solve_one, [(name, scene, phi[i], field, options) for i in sequence], budget_s
        )
        for i, (done, answer, seconds) in zip(sequence, answers):
            if done:
                dx[i], status[i] = answer if isinstance(answer, tuple) else (np.nan, f"error: {answer}"[:120])
                times[i], ran[i] = seconds, True
        return {"dx": dx, "status": status, "times": times, "ran": ran}
    start = time.perf_counter()
    for i in sequence:
        if time.perf_counter() - start > budget_s:
            break
        t0 = time.perf_counter()
        dx[i], status[i] = solve_one(name, scene, phi[i], field, options)
        times[i], ran[i] = time.perf_counter() - t0, True
    return {"dx": dx, "status": status, "times": times, "ran": ran}


def solve_one(name: str, scene, phi: np.ndarray, field: float, options: dict) -> tuple[np.ndarray, str]:
    """One design: (dx, NaN where not valid; status). A model that crashes is recorded as failing."""
    try:
        r = get_model(name).solve(scene, phi, field, **options)
    except Exception as exc:  # recorded, not fatal: the table says the model failed there
        return np.full(scene.n_segments, np.nan), f"error: {type(exc).__name__}: {exc}"[:120]
    return (np.where(r.valid, r.dx_m, np.nan) if r.status != "outside_validity" else r.dx_m), r.status


def fem3d_reference(
    scene, phi: np.ndarray, field: float, level: int, budget_s: float, ref_el: np.ndarray
) -> dict[str, Any]:
    """fem3d where it converges to a stable shape, else the fine elastica, named per design."""
    out = run_single("fem3d", scene, phi, field, {"mesh_level": level}, budget_s, easy_first(scene, phi, field))
    status, dx3 = out["status"], out["dx"]
    ok = np.array([s == "ok" for s in status]) & np.isfinite(dx3).all(axis=1)
    ref = np.where(ok[:, None], dx3, ref_el)
    names = [fem3d_name(level) if o else f"{ELASTICA_REF} (fem3d: {s})" for o, s in zip(ok, status)]
    return {"ref": ref, "ok": ok, "names": names, "status": status, "run": out}


def error_stats(err: np.ndarray, near: np.ndarray) -> dict[str, Any]:
    def agg(fn, mask):
        v = err[mask]
        return float(fn(v)) if v.size and np.isfinite(v).any() else None

    every = np.ones(err.size, bool)
    return {
        "max_rel_error": agg(np.nanmax, every),
        "median_rel_error": agg(np.nanmedian, every),
        "max_rel_error_near_antiparallel": agg(np.nanmax, near),
        "median_rel_error_near_antiparallel": agg(np.nanmedian, near),
        "max_rel_error_other": agg(np.nanmax, ~near),
        "median_rel_error_other": agg(np.nanmedian, ~near),
        "n_failed": int((~np.isfinite(err)).sum()),
    }


def summarise(
    name: str, options: dict, out: dict, refs: dict[str, np.ndarray], phi: np.ndarray, scene, field: float
) -> dict[str, Any]:
    """A convergence-table row: time and errors against each reference (first = the primary one)."""
    ran = out["ran"]
    near = np.array([regime_of(scene, p, field).endswith("antiparallel") for p in phi[ran]], dtype=bool)
    st = [s for s, r in zip(out["status"], ran) if r]
    row: dict[str, Any] = {
        "model": name,
        "options": options,
        "n_designs": int(ran.sum()),
        "time_per_design_s": float(np.median(out["times"][ran])) if ran.any() else None,
        "non_ok_status_counts": {s: st.count(s) for s in set(st) if s != "ok"},
    }
    for i, (key, ref) in enumerate(refs.items()):
        stats = error_stats(rel_errors(out["dx"][ran], ref[ran]), near)
        if i == 0:
            row.update(stats)  # the primary columns (vs fem3d)
        row[f"vs_{key}"] = stats
    return row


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
        "n_designs": int(phi.shape[0]),
        "step_deg": step_deg,
        "field_tesla": 0.005,
        "n_elements": int(d["n_elements"]),
        "wall_time_s": wall,
        "converged": int(r.converged.sum()),
        "stable": int(r.stable.sum()),
        "unstable": int((r.converged & ~r.stable).sum()),
        "branch_switched": int((r.status == "branch_switch").sum()),
        "mean_newton_iterations": float(d["iterations"].mean()),
        "peak_traced_memory_mb": peak / 2**20,
        "max_rss_mb_process": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def single_design_time(scene, repeats: int, model: str = "elastica") -> float:
    el = get_model(model)
    phi = np.radians([45, -90, 135])
    el.solve(scene, phi, 0.005)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        el.solve(scene, phi, 0.005)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def ramp(models: list[tuple[str, dict]], level: int, budget_s: float) -> dict[str, Any]:
    """Single-segment specimen, phi = 90 deg, -10 ... +10 mT: tip dx per model against fem3d
    (where it converges, stable, within the budget) and against the fine elastica."""
    scene = load_scene("single")
    fields = np.round(np.arange(-10, 11, 2) * 1e-3, 6)
    el = get_model("elastica")
    a = np.array([el.solve(scene, [math.pi / 2], b, n_elements=192).tip_dx_m for b in fields])
    b2 = np.array([el.solve(scene, [math.pi / 2], b, n_elements=384).tip_dx_m for b in fields])
    ref_el = (4 * b2 - a) / 3
    f3 = get_model("fem3d")
    tip3, stat3, t3, t0 = [], [], [], time.perf_counter()
    for b in fields:
        if time.perf_counter() - t0 > budget_s:
            stat3.append("not_run (budget spent)")
            tip3.append(float("nan"))
            continue
        t1 = time.perf_counter()
        r = f3.solve(scene, [math.pi / 2], b, mesh_level=level)
        t3.append(time.perf_counter() - t1)
        tip3.append(r.tip_dx_m if r.valid else float("nan"))
        stat3.append(r.status)
    tip3 = np.array(tip3)
    ok = np.isfinite(tip3)
    finer = []  # the next finer level at every field, when the budget allows: the reference's own error
    if level + 1 < f3.n_levels and time.perf_counter() - t0 < budget_s / 2:
        for b in fields:
            r = f3.solve(scene, [math.pi / 2], b, mesh_level=level + 1)
            finer.append(r.tip_dx_m if r.valid else float("nan"))
    ref = np.where(ok, tip3, ref_el)
    out: dict[str, Any] = {
        "field_tesla": fields.tolist(),
        "reference_tip_dx_m": ref.tolist(),
        "reference_per_field": [fem3d_name(level) if o else f"{ELASTICA_REF} (fem3d: {s})" for o, s in zip(ok, stat3)],
        "elastica_reference_tip_dx_m": ref_el.tolist(),
        "fem3d_reference": {
            "mesh_level": level,
            "status": stat3,
            "time_per_field_s": t3,
            "max_rel_diff_vs_elastica_ref": float(np.nanmax(np.abs(tip3 - ref_el)) / np.abs(ref_el).max())
            if ok.any()
            else None,
            "finer_level_tip_dx_m": finer,
            "max_rel_diff_vs_finer_level": float(np.nanmax(np.abs(tip3 - np.array(finer))) / np.abs(ref_el).max())
            if finer
            else None,
        },
        "lambda_at_fields": [scene.magneto_elastic_number(b) for b in fields],
        "models": {},
    }
    for name, opts in models:
        tips, stat, times = [], [], []
        for b in fields:
            t1 = time.perf_counter()
            r = get_model(name).solve(scene, [math.pi / 2], b, **opts)
            times.append(time.perf_counter() - t1)
            tips.append(r.tip_dx_m if r.converged else float("nan"))
            stat.append(r.status)
        tips_a = np.array(tips)
        out["models"][name] = {
            "options": opts,
            "tip_dx_m": tips,
            "status": stat,
            "median_time_s": float(np.median(times)),
            "max_rel_error": float(np.nanmax(np.abs(tips_a - ref)) / np.abs(ref).max()),
            "max_rel_error_vs_elastica": float(np.nanmax(np.abs(tips_a - ref_el)) / np.abs(ref_el).max()),
        }
    return out


def worst_by_regime(scene, phi: np.ndarray, field: float, errors: np.ndarray) -> dict[str, float]:
    """The largest error per regime (a model that failed on a design counts as 100 %)."""
    worst: dict[str, float] = {}
    for p, e in zip(phi, errors):
        key = regime_of(scene, p, field)
        worst[key] = max(worst.get(key, 0.0), float(e) if np.isfinite(e) else 1.0)
    return worst


def dataset_errors(scene, field: float, fem2d_budget_s: float) -> dict[str, Any] | None:
    """Every model's worst error per regime on the fem3d dataset shipped for ``field`` (config/datasets/),
    None where there is none: the table must not claim less than the data the project ships shows.
    fem2d (a second per design) is solved on as many of its designs as ``fem2d_budget_s`` allows."""
    path = dataset_path(scene, field)
    if not path.is_file():
        return None
    data = BabbleDataset.load(path)
    if not data.matches(scene, abs(field), "fem3d"):
        return None
    ok = data.valid
    phi, ref = data.phi_rad[ok], data.dx_m[ok]
    out: dict[str, Any] = {"file": path.name, "n_designs": int(ok.sum()), "errors": {}, "worst_design_deg": {}}
    for name in ("linear", "elastica"):
        r = get_model(name).solve_batch(scene, phi, field)
        e = rel_errors(np.where(r.converged[:, None], r.dx_m, np.nan), ref)
        out["errors"][name] = worst_by_regime(scene, phi, field, e)
        out["worst_design_deg"][name] = np.degrees(phi[int(np.nanargmax(e))]).round(1).tolist()
    # fem2d: spread over the regimes (antiparallel ones interleaved), as many as the budget allows
    fem2d = run_single("fem2d", scene, phi, field, {}, fem2d_budget_s)
    ran = fem2d["ran"] & np.isfinite(fem2d["dx"]).all(axis=1)
    if ran.any():
        e = rel_errors(fem2d["dx"][ran], ref[ran])
        out["errors"]["fem2d"] = worst_by_regime(scene, phi[ran], field, e)
    out["designs_by_regime"] = {}
    for p in phi:
        key = regime_of(scene, p, field)
        out["designs_by_regime"][key] = out["designs_by_regime"].get(key, 0) + 1
    out["fem2d_designs"] = int(fem2d["ran"].sum())
    out["fem2d_failed"] = int((fem2d["ran"] & ~ran).sum())
    return out


def accuracy_table(
    scene,
    phi: np.ndarray,
    fields: list[float],
    ref5: dict,
    fem_rows: dict[str, dict],
    level: int,
    budget_s: float,
    dataset_fem2d_budget_s: float = 60.0,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Worst per-regime error of each model at its default discretisation (config/model_accuracy.yaml),
    against fem3d where it ran (all designs at 5 mT, SUBSET at the other fields), else the fine elastica;
    and, at a field where a fem3d dataset is shipped, against every design of it too (the table keeps
    the worse of the two).

    Returns (the table, the fem3d runs at the other fields and the dataset errors, for the JSON)."""
    errs: dict[str, dict[str, float]] = {"linear": {}, "elastica": {}}
    cost: dict[str, list[float]] = {"linear": [], "elastica": []}
    refs_used: dict[str, dict[str, int]] = {}
    per_field: dict[str, Any] = {}
    for b in fields:
        shipped = dataset_errors(scene, b, dataset_fem2d_budget_s)
        if shipped is not None:
            per_field.setdefault("datasets", {})[f"{b:g}"] = shipped
            for name, worst in shipped["errors"].items():
                table_errors = errs.setdefault(name, {}) if name in errs else fem_rows.get(name, {}).get("errors")
                if table_errors is None:
                    continue
                for key, e in worst.items():
                    table_errors[key] = max(table_errors.get(key, 0.0), e)
            label = f"fem3d dataset {shipped['file']}"
            for key, count in shipped["designs_by_regime"].items():
                refs_used.setdefault(key, {}).setdefault(label, 0)
                refs_used[key][label] += count
        ref_el = elastica_reference(scene, phi, b)
        if abs(b - 0.005) < 1e-12:
            ref, names = ref5["ref"], ref5["names"]
        else:
            sub = np.array([i for i in SUBSET if i < len(phi)], dtype=int)
            # an equal share per field, so every field (regime) gets at least its first fem3d design
            share = budget_s / max(1, sum(abs(f - 0.005) >= 1e-12 for f in fields)) if budget_s > 0 else 0.0
            r3 = fem3d_reference(scene, phi[sub], b, level, share, ref_el[sub])
            ref = ref_el.copy()
            ref[sub] = r3["ref"]
            names = [ELASTICA_REF] * len(phi)
            for j, i in enumerate(sub):
                names[i] = r3["names"][j]
            per_field.setdefault("fem3d", {})[f"{b:g}"] = {
                "designs": sub.tolist(),
                "status": r3["status"],
                "times_s": r3["run"]["times"].tolist(),
                "rel_diff_fem3d_vs_elastica_ref": rel_errors(r3["ref"], ref_el[sub]).tolist(),
            }
        for name in ("linear", "elastica"):
            t0 = time.perf_counter()
            r = get_model(name).solve_batch(scene, phi, b)
            cost[name].append((time.perf_counter() - t0) / len(phi))
            e = rel_errors(np.where(r.converged[:, None], r.dx_m, np.nan), ref)
            for key, worst in worst_by_regime(scene, phi, b, e).items():
                errs[name][key] = max(errs[name].get(key, 0.0), worst)
        for p, nm in zip(phi, names):
            key = regime_of(scene, p, b)
            label = fem3d_name(level) if nm == fem3d_name(level) else ELASTICA_REF
            refs_used.setdefault(key, {}).setdefault(label, 0)
            refs_used[key][label] += 1
    models: dict[str, dict[str, Any]] = {
        n: {"time_per_design_s": float(np.median(cost[n])), "errors": errs[n]} for n in errs
    }
    models.update(fem_rows)
    references = {k: "; ".join(f"{v} designs vs {lab}" for lab, v in sorted(d.items())) for k, d in refs_used.items()}
    table = {
        "reference": f"{fem3d_name(level)} where it converges to a stable shape, else {ELASTICA_REF}",
        "references": references,
        "metric": "max over designs of max_k |dx_k - ref_k| / max_k |ref_k|",
        "cost_order": list(COST_ORDER),
        "models": models,
    }
    return table, per_field


def fem_accuracy_rows(scene, phi, field, conv: dict[str, list], ref_level: int, check: dict | None) -> dict:
    """model_accuracy entries of fem2d (default level, vs the reference) and fem3d (its own
    discretisation error: reference level vs the next finer one on the check designs)."""
    rows: dict[str, dict] = {}
    plain = regime_of(scene, [0.0, 0.0, 0.0], field)
    fem2d = get_model("fem2d") if "fem2d" in conv else None
    for r in conv.get("fem2d", []):
        if fem2d is not None and r["options"]["mesh_level"] == fem2d.default_options["mesh_level"] and r["n_designs"]:
            e = {plain: r["max_rel_error_other"], plain + "_antiparallel": r["max_rel_error_near_antiparallel"]}
            rows["fem2d"] = {
                "time_per_design_s": r["time_per_design_s"],
                "errors": {k: v for k, v in e.items() if v is not None},
            }
    if check and check.get("errors_by_regime"):
        rows["fem3d"] = {
            "time_per_design_s": check["time_per_design_s_reference_level"],
            "errors": check["errors_by_regime"],
            "note": f"error of mesh_level {ref_level} against mesh_level {ref_level + 1} "
            f"on {check['n_designs']} designs (its own discretisation error)",
        }
    return rows


def multifidelity_row(
    scene, phi: np.ndarray | None = None, field: float = 0.005, ref5: dict | None = None
) -> dict[str, Any]:
    """The multi-fidelity model's entry: worst error per regime on the held-out fem3d designs of its
    dataset (its fit file) and, when given, on this benchmark's designs where fem3d converged; the
    time per design of a batch and of one call."""
    from tentacle_core.physics.multifidelity import dataset_path, fit_path

    fit = json.loads(fit_path(dataset_path(scene, field)).read_text())
    held = fit["held_out"]
    # the worse of the held-out set and the cross-validation over all designs, per regime
    errors = {
        k: max(v, held.get("cv8_errors_by_regime", {}).get(k, 0.0))
        for k, v in held["held_out_errors_by_regime"].items()
    }
    model = get_model("multifidelity")
    probe = phi if phi is not None else np.radians([[30.0, 100.0, 75.0], [10.0, 250.0, 300.0]])
    model.solve_batch(scene, probe, field)  # loads the dataset and factorises the GP once
    t0 = time.perf_counter()
    batch = model.solve_batch(scene, np.tile(probe, (max(1, 200 // len(probe)), 1)), field)
    per_design = (time.perf_counter() - t0) / batch.dx_m.shape[0]
    single = single_design_time(scene, 50, "multifidelity")
    row: dict[str, Any] = {
        "time_per_design_s": per_design,
        "time_single_call_s": single,
        "errors": errors,
        "note": f"worst of {held['n_held_out']} held-out fem3d designs of {fit['dataset']} "
        f"(trained on {held['n_train']}) and 8-fold cross-validation over all "
        f"{held.get('cv8_n_designs', held['n_train'] + held['n_held_out'])} of them",
        "fit_file": fit_path(dataset_path(scene, field)).name,
        "fit_created_utc": fit.get("created_utc"),
        "held_out_max_rel_error": held["held_out_max_rel_error"],
        "held_out_errors_by_regime": held["held_out_errors_by_regime"],
        "cv8_max_rel_error": held.get("cv8_max_rel_error"),
        "cv8_median_rel_error": held.get("cv8_median_rel_error"),
        "cv8_errors_by_regime": held.get("cv8_errors_by_regime", {}),
        "cv8_n_designs": held.get("cv8_n_designs"),
        "elastica_held_out_max_rel_error": held.get("elastica_held_out_max_rel_error"),
    }
    if phi is not None and ref5 is not None:
        e = rel_errors(model.solve_batch(scene, phi, field).dx_m, ref5["ref"])
        # a design that does not deflect ((0, 0, 0) along the field) has no relative error to speak of:
        # the correction's sub-micrometre noise over fem3d's 1e-10 m would read as thousands of percent
        deflects = np.abs(ref5["ref"]).max(axis=1) >= NO_DEFLECTION_M
        for p, ok, ei in zip(phi, ref5["ok"] & deflects, e):
            if ok and np.isfinite(ei):
                key = regime_of(scene, p, field)
                errors[key] = max(errors.get(key, 0.0), float(ei))
        row["note"] += f" and {int(np.sum(ref5['ok'] & deflects))} benchmark designs vs fem3d (that deflect)"
    return row


def carried_fem3d_row() -> dict[str, Any] | None:
    """fem3d's own entry (its discretisation error) from the table on disk, said to be carried over: a
    run that does not check the finer level keeps the last measurement instead of dropping the row."""
    if not ACCURACY_FILE.is_file():
        return None
    row = (yaml.safe_load(ACCURACY_FILE.read_text()) or {}).get("models", {}).get("fem3d")
    if not row:
        return None
    note = str(row.get("note", "")).split(" (carried over")[0]
    row["note"] = note + " (carried over from the last run that measured it: python -m bench.forward --full)"
    return dict(row)


def add_multifidelity(stem: str = "forward") -> dict[str, Any]:
    """Add the multi-fidelity model to an existing forward.json/png and config/model_accuracy.yaml
    without rerunning the rest (``--add-multifidelity``: after a new dataset or fit)."""
    scene = load_scene()
    path = RESULTS / f"{stem}.json"
    result = json.loads(path.read_text())
    row = multifidelity_row(scene)
    result["multifidelity"] = row
    if "model_accuracy" in result:
        result["model_accuracy"]["models"]["multifidelity"] = {
            k: row[k] for k in ("time_per_design_s", "errors", "note")
        }
    path.write_text(json.dumps(result, indent=1, default=float))
    chart(result, RESULTS / f"{stem}.png")
    if stem == "forward":
        text = ACCURACY_FILE.read_text()
        header = "".join(line + "\n" for line in text.splitlines() if line.startswith("#"))
        table = yaml.safe_load(text)
        table["models"]["multifidelity"] = {k: row[k] for k in ("time_per_design_s", "errors", "note")}
        table["cost_order"] = list(COST_ORDER)
        ACCURACY_FILE.write_text(header + yaml.safe_dump(table, sort_keys=False))
    return row


def chart(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, axe, ax2) = plt.subplots(1, 3, figsize=(17, 5))
    for axis, key, title in (
        (ax, "max_rel_error", f"error vs {result['reference_short']}"),
        (axe, "vs_elastica", f"error vs {ELASTICA_REF}"),
    ):
        for name, rows in result["convergence"].items():
            pts = []
            for r in rows:
                e = r[key] if key == "max_rel_error" else r.get(key, {}).get("max_rel_error")
                if key == "max_rel_error" and r.get("is_reference"):
                    e = r.get("own_discretisation_error")  # the reference against the next finer level
                if r["time_per_design_s"] and e is not None:
                    pts.append((r["time_per_design_s"], e, ",".join(f"{v}" for v in r["options"].values())))
            if pts:
                t, e, tags = zip(*pts)
                axis.loglog(t, np.maximum(e, 1e-8), "o-", label=name)
                for ti, ei, tag in zip(t, e, tags):
                    axis.annotate(tag, (ti, max(ei, 1e-8)), fontsize=6, xytext=(3, 3), textcoords="offset points")
        mf = result.get("multifidelity")
        if key == "max_rel_error" and mf:
            worst = max(mf["errors"].values())
            axis.loglog([mf["time_per_design_s"]], [worst], "*", ms=14, label="multifidelity (held-out fem3d)")
        axis.set_xlabel("time per design (s), 2 shared cores")
        axis.set_ylabel("max relative dx error over designs")
        axis.set_title(
            f"5 mT design set: {title}\n(labels: n_elements / mesh_level; the reference level: vs the next finer)"
            if key == "max_rel_error"
            else f"5 mT design set: {title}",
            fontsize=8,
        )
        axis.legend()
        axis.grid(True, which="both", alpha=0.3)
    rp = result["ramp"]
    ax2.plot(
        np.array(rp["field_tesla"]) * 1e3,
        np.array(rp["reference_tip_dx_m"]) * 1e3,
        "k-",
        lw=3,
        alpha=0.4,
        label="reference (fem3d)",
    )
    for name, m in rp["models"].items():
        ax2.plot(np.array(rp["field_tesla"]) * 1e3, np.array(m["tip_dx_m"]) * 1e3, "o--", label=name)
    ax2.set_xlabel("field (mT)")
    ax2.set_ylabel("tip dx (mm)")
    ax2.set_title("single segment, phi = 90 deg")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def fem3d_check(
    scene, phi, field, level: int, ref5: dict, ref_run_times: list, budget_s: float, n_check: int
) -> tuple[dict | None, dict | None]:
    """The reference level against the next finer one on a few designs: (summary, finer run)."""
    idx = np.array([i for i in CHECK if i < len(phi)][:n_check], dtype=int)
    if not idx.size or level + 1 >= get_model("fem3d").n_levels:
        return None, None
    fine = run_single("fem3d", scene, phi[idx], field, {"mesh_level": level + 1}, budget_s)
    fine["idx"] = idx
    n = int(fine["ran"].sum())
    err = rel_errors(ref5["ref"][idx], fine["dx"])
    err = np.where(ref5["ok"][idx] & fine["ran"], err, np.nan)
    by_regime: dict[str, float] = {}
    for i, e in zip(idx, err):
        if np.isfinite(e):
            k = regime_of(scene, phi[i], field)
            by_regime[k] = max(by_regime.get(k, 0.0), float(e))
    summary = {
        "designs_deg": np.degrees(phi[idx]).round(3).tolist(),
        "n_designs": int(n),
        "finer_level": level + 1,
        "finer_status": fine["status"],
        "finer_times_s": fine["times"].tolist(),
        "rel_diff_per_design": err.tolist(),
        "max_rel_diff": float(np.nanmax(err)) if np.isfinite(err).any() else None,
        "time_per_design_s_finer_level": float(np.nanmedian(fine["times"])) if n else None,
        "time_per_design_s_reference_level": float(np.nanmedian(ref_run_times))
        if np.isfinite(ref_run_times).any()
        else None,
        "errors_by_regime": by_regime,
    }
    return summary, fine


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small version (< 1 min) for smoke tests")
    ap.add_argument("--full", action="store_true", help="the long version (~40 min: larger fem budgets)")
    ap.add_argument("--dask-address", default=None, help="Dask scheduler for the FEM solves (default: this process)")
    ap.add_argument(
        "--dataset-fem2d-budget-s",
        type=float,
        default=None,
        help="wall time for fem2d on the shipped fem3d dataset's designs (45; full: 900; quick: 0)",
    )
    ap.add_argument(
        "--add-multifidelity",
        action="store_true",
        help="only add the multi-fidelity model to the existing results and accuracy table",
    )
    ap.add_argument("--fem3d-level", type=int, default=None, help="reference fem3d mesh level (1; quick: 0)")
    ap.add_argument(
        "--fem3d-budget-s",
        type=float,
        default=None,
        help="wall time for the fem3d reference on the 5 mT design set (30; full: 600; quick: 8)",
    )
    ap.add_argument(
        "--fem3d-fields-budget-s",
        type=float,
        default=None,
        help="wall time for fem3d at the other fields of the accuracy table, shared equally (30; full: 300; quick: 0)",
    )
    ap.add_argument(
        "--fem3d-check-designs",
        type=int,
        default=None,
        help="designs on which the reference level is checked against the next finer one (0; full: 2)",
    )
    ap.add_argument("--fem3d-check-budget-s", type=float, default=None, help="wall time for that check (0; full: 300)")
    ap.add_argument(
        "--fem-budget-s",
        type=float,
        default=None,
        help="wall time per FEM model and level of the convergence table (10; full: 150; quick: 8)",
    )
    args = ap.parse_args(argv)
    if args.add_multifidelity:
        return {"multifidelity": add_multifidelity()}
    quick = args.quick
    cluster.connect(args.dask_address)

    def pick(value: float | None, full: float, default: float, small: float) -> float:
        """An option's value: as given, else by size (--full, the default, --quick)."""
        return value if value is not None else small if quick else full if args.full else default

    level = int(pick(args.fem3d_level, 1, 1, 0))
    budget3 = pick(args.fem3d_budget_s, 600.0, 30.0, 8.0)
    budget_fields = pick(args.fem3d_fields_budget_s, 300.0, 30.0, 0.0)
    # the finer fem3d level takes minutes a design (over ten on a busy machine): --full measures it
    n_check = int(pick(args.fem3d_check_designs, 2, 0, 0))
    budget_check = pick(args.fem3d_check_budget_s, 300.0, 0.0, 0.0)
    budget_fem = pick(args.fem_budget_s, 150.0, 10.0, 8.0)
    budget_dataset = pick(args.dataset_fem2d_budget_s, 900.0, 45.0, 0.0)
    scene = load_scene()
    phi = design_set(2 if quick else 22)
    field = 0.005
    t_start = time.perf_counter()
    load_start = os.getloadavg()[0]
    parts = PartTimer()
    ref_el = elastica_reference(scene, phi, field)
    ref5 = fem3d_reference(scene, phi, field, level, budget3, ref_el)
    parts.done("fem3d reference at 5 mT")
    print(
        f"fem3d reference: {int(ref5['ok'].sum())}/{len(phi)} designs ok, {time.perf_counter() - t_start:.0f} s",
        flush=True,
    )
    refs = {"fem3d": ref5["ref"], "elastica": ref_el}
    fallback = {
        str(i): {
            "phi_deg": np.degrees(phi[i]).round(3).tolist(),
            "fem3d_status": ref5["status"][i],
            "reference": ref5["names"][i],
        }
        for i in np.flatnonzero(~ref5["ok"])
    }
    result: dict[str, Any] = {
        "quick": quick,
        "field_tesla": field,
        "reference": f"per design: {fem3d_name(level)} where it converges to a stable shape, else {ELASTICA_REF}",
        "reference_short": f"fem3d L{level} (elastica where fem3d fails)",
        "second_reference": ELASTICA_REF,
        "fem3d_reference_summary": {
            "mesh_level": level,
            "n_designs": len(phi),
            "n_ok": int(ref5["ok"].sum()),
            "budget_s": budget3,
            "time_per_design_s": ref5["run"]["times"].tolist(),
            "fallback_designs": fallback,
        },
        "designs_deg": np.degrees(phi).round(3).tolist(),
        "convergence": {},
        "timing_note": "2 shared cores; other jobs ran at the same time: timings are noisy",
    }
    el_levels = [12, 24, 48, 96] if quick else [12, 24, 48, 96, 192, 384]
    rows = []
    for n in el_levels:
        out = run_single("elastica", scene, phi, field, {"n_elements": n}, 1e9)
        rows.append(summarise("elastica", {"n_elements": n}, out, refs, phi, scene, field))
    result["convergence"]["elastica"] = rows
    el_default = run_single("elastica", scene, phi, field, {}, 1e9)
    lin = run_single("linear", scene, phi, field, {}, 1e9)
    result["convergence"]["linear"] = [summarise("linear", {}, lin, refs, phi, scene, field)]
    parts.done("elastica and linear convergence")
    print(f"elastica/linear done, {time.perf_counter() - t_start:.0f} s", flush=True)
    # fem2d levels; fem3d levels around the reference (the reference level is the reference run itself)
    check, fine = fem3d_check(scene, phi, field, level, ref5, ref5["run"]["times"], budget_check, n_check)
    result["fem3d_convergence_check"] = check
    fem2d_runs: dict[int, dict] = {}
    fem2d_levels = [0, 2] if quick else [0, 1, 2, 3]
    rows = []
    for lvl in fem2d_levels:
        sub = phi[: 4 if lvl > 2 else len(phi)]
        fem2d_runs[lvl] = run_single("fem2d", scene, sub, field, {"mesh_level": lvl}, budget_fem)
        rows.append(
            summarise(
                "fem2d",
                {"mesh_level": lvl},
                fem2d_runs[lvl],
                {k: v[: len(sub)] for k, v in refs.items()},
                sub,
                scene,
                field,
            )
        )
    result["convergence"]["fem2d"] = rows
    rows = []
    for lvl in sorted({0, level}):
        out = (
            ref5["run"]
            if lvl == level
            else run_single("fem3d", scene, phi, field, {"mesh_level": lvl}, budget_fem, easy_first(scene, phi, field))
        )
        row = summarise("fem3d", {"mesh_level": lvl}, out, refs, phi, scene, field)
        if lvl == level:
            row["is_reference"] = True
            row["own_discretisation_error"] = check["max_rel_diff"] if check else None
        rows.append(row)
    if fine is not None and fine["ran"].any():
        idx = fine["idx"]
        rows.append(
            summarise(
                "fem3d", {"mesh_level": level + 1}, fine, {k: v[idx] for k, v in refs.items()}, phi[idx], scene, field
            )
        )
    result["convergence"]["fem3d"] = rows
    ran = {int(r["options"]["mesh_level"]): int(r["n_designs"]) for r in rows}  # a level's budget may stop it early
    result["fem_notes"] = (
        f"fem2d levels {fem2d_levels} (level 3 on 4 designs), fem3d designs solved per level "
        f"{ran} of {len(phi)} ({level + 1} on {n_check} by design); "
        f"budget {budget_fem:.0f} s per level ({budget3:.0f} s for the reference)"
    )
    parts.done("fem2d and fem3d convergence")
    print(f"fem convergence done, {time.perf_counter() - t_start:.0f} s", flush=True)
    # per design: which reference, and how far each model is from it
    e_el = rel_errors(el_default["dx"], ref5["ref"])
    e_el_fine = rel_errors(el_default["dx"], ref_el)
    d2 = fem2d_runs.get(get_model("fem2d").default_options["mesh_level"]) or fem2d_runs[max(fem2d_runs)]
    e_2d = rel_errors(d2["dx"], ref5["ref"][: len(d2["dx"])])
    result["per_design"] = [
        {
            "phi_deg": np.degrees(p).round(3).tolist(),
            "regime": regime_of(scene, p, field),
            "reference": ref5["names"][i],
            "fem3d_status": ref5["status"][i],
            "fem3d_time_s": float(ref5["run"]["times"][i]) if ref5["run"]["ran"][i] else None,
            "fem3d_vs_elastica_ref": float(rel_errors(ref5["ref"][i : i + 1], ref_el[i : i + 1])[0]),
            "elastica_error_vs_reference": float(e_el[i]),
            "elastica_error_vs_elastica_ref": float(e_el_fine[i]),
            "fem2d_error_vs_reference": float(e_2d[i]) if i < e_2d.size and np.isfinite(e_2d[i]) else None,
            "elastica_status": el_default["status"][i],
        }
        for i, p in enumerate(phi)
    ]
    result["ramp"] = ramp(
        [("linear", {}), ("elastica", {})] + ([] if quick else [("fem2d", {})]), level, 10.0 if quick else budget_fem
    )
    parts.done("single-segment ramp")
    print(f"ramp done, {time.perf_counter() - t_start:.0f} s", flush=True)
    result["single_design_time_s"] = {"elastica_default": single_design_time(scene, 20 if quick else 200)}
    result["sweep"] = sweep(scene, 30.0 if quick else 15.0)
    parts.done("elastica single-design time and sweep")
    fields = [0.005, 0.001] if quick else [5e-5, 2e-4, 5e-4, 1e-3, 2e-3, 0.005, 0.008]
    fem_rows = fem_accuracy_rows(scene, phi, field, result["convergence"], level, check)
    if not quick:
        result["multifidelity"] = multifidelity_row(scene, phi, field, ref5)
        fem_rows["multifidelity"] = {k: result["multifidelity"][k] for k in ("time_per_design_s", "errors", "note")}
        parts.done("multifidelity")
    table, per_field = accuracy_table(scene, phi, fields, ref5, fem_rows, level, budget_fields, budget_dataset)
    parts.done("accuracy table (other fields, shipped dataset)")
    if "fem3d" not in table["models"] and not quick:
        carried = carried_fem3d_row()
        if carried is not None:
            table["models"]["fem3d"] = carried
    result["model_accuracy"] = table
    result["fem3d_other_fields"] = per_field.get("fem3d", {})
    result["shipped_datasets"] = per_field.get("datasets", {})
    result["total_wall_s"] = time.perf_counter() - t_start
    result["part_wall_s"] = parts.seconds
    result["load_average_1min"] = {"start": load_start, "end": os.getloadavg()[0]}
    result["parallel_parts"] = cluster.describe()
    result["command"] = "python -m bench.forward" + (" --quick" if quick else " --full" if args.full else "")
    n_fem3d = int(ref5["ok"].sum())
    n_dataset = sum(d["n_designs"] for d in result["shipped_datasets"].values())
    result["size"] = (
        f"{len(phi)} benchmark designs at 5 mT (fem3d L{level} on {n_fem3d} within {budget3:.0f} s), "
        f"{len(fields)} fields, {n_dataset} designs of the shipped fem3d datasets; FEM budgets "
        f"{budget_fem:.0f} s per level, {budget_fields:.0f} s for fem3d at the other fields"
        + ("" if quick or args.full else " (default; --full: 600 s fem3d, 150 s per level, 300 s at the other fields)")
    )
    result["confidence"] = (
        "every error is a maximum over the designs solved: a lower bound on the true worst case, tighter "
        f"where more designs were solved (5 mT: {n_fem3d + n_dataset} fem3d designs; other fields: the few "
        "fem3d designs the budget allowed, else the fine elastica, which measures discretisation only); "
        "timings are medians on a shared 2-core machine"
    )
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "forward_quick" if quick else "forward"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=1, default=float))
    chart(result, RESULTS / f"{stem}.png")
    if not quick:
        header = (
            "# Written by bench/forward.py (python -m bench.forward); read by physics/auto.py.\n"
            "# Errors: worst over the benchmark designs in each regime, as a fraction of the largest |dx|,\n"
            "# against fem3d where it converged to a stable shape (see 'references'), else the fine elastica;\n"
            "# at a field with a shipped fem3d dataset (config/datasets/) also against its every design: the\n"
            "# worse of the two is kept. fem3d's own entry is its discretisation error (reference level vs\n"
            "# the next finer one); multifidelity's is its held-out and cross-validated error on its dataset.\n"
            f"# Size: {result['size']}.\n"
        )
        ACCURACY_FILE.write_text(header + yaml.safe_dump(table, sort_keys=False))
    return result


if __name__ == "__main__":
    res = main()
    if "sweep" not in res:  # --add-multifidelity
        print(json.dumps(res, indent=1, default=float))
        raise SystemExit(0)
    print(
        json.dumps(
            {
                "sweep": res["sweep"],
                "single_design_time_s": res["single_design_time_s"],
                "fem3d_reference": {
                    k: v for k, v in res["fem3d_reference_summary"].items() if k != "time_per_design_s"
                },
                "fem3d_convergence_check": res["fem3d_convergence_check"],
                "convergence": {
                    k: [
                        (
                            r["options"],
                            r["time_per_design_s"],
                            r["max_rel_error"],
                            r["median_rel_error"],
                            r["vs_elastica"]["max_rel_error"],
                        )
                        for r in v
                    ]
                    for k, v in res["convergence"].items()
                },
                "total_wall_s": res["total_wall_s"],
            },
            indent=1,
            default=float,
        )
    )
