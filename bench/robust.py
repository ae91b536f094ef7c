"""Robust design: is the expected error honest, and is the chosen design the least sensitive one?

For random reachable requests at 5 mT (the deflections of random designs, so each is exactly
reachable), the design solver (the shipped configuration) designs twice: robust (the default: the
least sensitive of the reaching designs) and ``robust=False`` (the nearest solution). The chosen
design, the best and the worst alternative it found (by expected p50) and the nearest solution are
then made ``--tentacles`` times in the plant (``tentacle_core.sim.plant``: shooting on each core as made;
angle sigma and core-length sigma of the scene's ``fabrication`` block, nothing else wrong) with the
SAME fabrication errors for every design of a request (common random numbers: the comparison between
designs carries no sampling noise of its own), and the measured raw MAPE p50/p90 compared with the
expected ones the solver reported.

Reports, per request: expected and measured p50/p90 of every design; the chosen design's measured p50
against the best and the worst alternative's and the nearest solution's. Targets (issue 23): the
chosen design's measured p50 within 15 % of the best alternative's and never worse than the nearest
solution's (requests with several designs), expected p50 and p90 within 1.5x of the measured on
>= 90 % of the requests, design latency with robustness p95 <= 50 ms (in-process here, robust and
not robust timed alternately in one run: their ratio is the figure to trust on a busy machine).

    .venv/bin/python -m bench.robust [--quick] [--full] [--requests N] [--tentacles M]

Default 10 requests x 40 tentacles of each design (~2 min on a quiet 2-core machine, 15-20 min at a
load average of 25). A 40-tentacle p50 scatters 0.8-1.3x around the true median (90 % interval), so
each 1.5x check fails by chance for about 1 design in 100. ``--full``: the issue's 30 requests
(bench/results/robust_full.*); ``--quick``: 3 x 12, a smoke test (robust_quick.*); ``--latency-only``:
the design latency alone (robust_latency.json). Writes bench/results/robust.json and robust.png.

A request that misses a choice target (within 15 % of the best, never worse than the nearest) at 40
tentacles has each of its designs made again 400 times with fresh draws: the JSON keeps both
measurements (``misses``, ``misses_remeasured``), and the summary says whether any miss stands.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
FIELD_T = 0.005
TARGETS = {"chosen_vs_best_rel": 0.15, "honest_factor": 1.5, "honest_share": 0.9, "latency_p95_ms": 50.0}
#: tentacles of each design of a request that misses a choice target at 40 (fresh draws)
REMEASURE_TENTACLES = 400
#: the two choice targets, as a miss names them
WITHIN_BEST, NOT_WORSE = "within 15 % of the best", "never worse than the nearest"


def requests(n: int, seed: int) -> list[np.ndarray]:
    """Deflections of ``n`` random stable designs at 5 mT (reachable by construction)."""
    from tentacle_core.physics import get_model
    from tentacle_core.scene import load_scene

    rng = np.random.default_rng(seed)
    scene, model = load_scene(), get_model("elastica")
    out: list[np.ndarray] = []
    while len(out) < n:
        res = model.solve_batch(scene, rng.uniform(0.0, 2 * math.pi, (1, 3)), FIELD_T)
        if bool(res.valid[0]) and np.max(np.abs(res.dx_m[0])) > 0.5e-3:  # a shape, not a straight rod
            out.append(res.dx_m[0])
    return out


def measure(scene: Any, phi: np.ndarray, desired: np.ndarray, n: int, seed: int) -> dict[str, Any]:
    """Raw MAPE of ``n`` plant tentacles of ``phi`` (the same fabrication draws for every design)."""
    from tentacle_core.design.robust import raw_mape
    from tentacle_core.sim.plant import Fabrication, PlantSolver, fabricate

    tol = scene.fabrication
    fab = Fabrication(angle_sigma_rad=tol.angle_sigma_rad, segment_length_sigma_m=tol.core_length_sigma_m)
    rng = np.random.default_rng(seed)
    errors, unstable = [], 0
    for _ in range(n):
        result = PlantSolver(fabricate(scene, phi, fab, rng)).solve(FIELD_T)
        unstable += int(not result.valid)
        errors.append(float(raw_mape(result.dx_m, desired)) if result.valid else math.inf)
    e = np.array(errors)
    return {"p50": float(np.quantile(e, 0.5)), "p90": float(np.quantile(e, 0.9)), "unstable": unstable}


def one_request(solver: Any, desired: np.ndarray, n_tentacles: int, seed: int) -> dict[str, Any]:
    """Design robust and not, make every design found, compare."""
    from tentacle_core.design.inverse import circular_distance

    t0 = time.perf_counter()
    robust = solver.design(desired, FIELD_T)
    t_robust = time.perf_counter() - t0
    t0 = time.perf_counter()
    nearest = solver.design(desired, FIELD_T, robust=False)
    t_plain = time.perf_counter() - t0
    designs = [(robust.phi_rad, robust.expected, "chosen")]
    alternatives = [(a, e) for a, e in zip(robust.alternatives, robust.alternatives_expected) if e is not None]
    alternatives.sort(key=lambda ae: ae[1].raw_mape_p50 if ae[1] is not None else math.inf)
    if alternatives:  # the best and the worst alternative found (by their expected p50)
        designs.append((*alternatives[0], "best alternative"))
    if len(alternatives) > 1:
        designs.append((*alternatives[-1], "worst alternative"))
    if all(circular_distance(nearest.phi_rad, d[0]) > math.radians(5.0) for d in designs):
        designs.append((nearest.phi_rad, nearest.expected, "nearest"))
    rows = []
    for phi, expected, role in designs:
        m = measure(solver.scene, phi, desired, n_tentacles, seed)
        is_nearest = circular_distance(nearest.phi_rad, phi) <= math.radians(5.0)
        rows.append(
            {
                "role": role,
                "is_nearest_solution": bool(is_nearest),
                "phi_deg": [round(math.degrees(v), 2) for v in phi],
                "expected_p50": expected.raw_mape_p50 if expected is not None else math.nan,
                "expected_p90": expected.raw_mape_p90 if expected is not None else math.nan,
                "expected_method": expected.method if expected is not None else "",
                "measured_p50": m["p50"],
                "measured_p90": m["p90"],
                "unstable_tentacles": m["unstable"],
            }
        )
    chosen = rows[0]
    measured = [r["measured_p50"] for r in rows]
    near = next(r for r in rows if r["is_nearest_solution"])
    return {
        "desired_mm": [round(v * 1e3, 4) for v in desired],
        "feasible": bool(robust.feasible),
        "n_designs": 1 + len(robust.alternatives),
        "n_designs_measured": len(rows),
        "designs": rows,
        "chosen_measured_p50": chosen["measured_p50"],
        "best_measured_p50": float(min(measured)),
        "worst_measured_p50": float(max(measured)),
        "nearest_measured_p50": near["measured_p50"],
        "chosen_expected_p50": chosen["expected_p50"],
        "best_expected_p50": float(np.nanmin([r["expected_p50"] for r in rows])),
        "worst_expected_p50": float(np.nanmax([r["expected_p50"] for r in rows])),
        "design_ms": {"robust": 1e3 * t_robust, "not_robust": 1e3 * t_plain},
    }


def latency(solver: Any, n: int, seed: int) -> dict[str, Any]:
    """Design time robust and not, alternately, on ``n`` further random requests: wall time, and the
    process's CPU time (one BLAS thread: on a machine shared with other work, the CPU time is what the
    design costs a free core, the wall time what it cost here)."""
    wall: dict[str, list[float]] = {"robust": [], "not_robust": []}
    cpu: dict[str, list[float]] = {"robust": [], "not_robust": []}
    for desired in requests(n, seed + 1000):
        for key, flag in (("not_robust", False), ("robust", True)):
            t0, c0 = time.perf_counter(), time.process_time()
            solver.design(desired, FIELD_T, robust=flag)
            wall[key].append(1e3 * (time.perf_counter() - t0))
            cpu[key].append(1e3 * (time.process_time() - c0))
    return {
        key: {
            "n": len(v),
            "p50_ms": float(np.quantile(v, 0.5)),
            "p95_ms": float(np.quantile(v, 0.95)),
            "max_ms": float(np.max(v)),
            "cpu_p50_ms": float(np.quantile(cpu[key], 0.5)),
            "cpu_p95_ms": float(np.quantile(cpu[key], 0.95)),
        }
        for key, v in wall.items()
    }


def _choice_misses(entry: dict[str, Any], key: str = "measured_p50") -> list[str]:
    """Which of the two choice targets ``entry`` misses by the designs' ``key`` (its roles' values)."""
    if entry["n_designs"] < 2 or not entry["feasible"]:
        return []
    values = [r[key] for r in entry["designs"]]
    chosen = values[0]
    nearest = next(r[key] for r in entry["designs"] if r["is_nearest_solution"])
    misses = []
    if chosen > (1 + TARGETS["chosen_vs_best_rel"]) * min(values):
        misses.append(WITHIN_BEST)
    if chosen > nearest * (1 + 1e-9):
        misses.append(NOT_WORSE)
    return misses


def remeasure_misses(scene: Any, entries: list[dict[str, Any]], n: int, seed: int) -> None:
    """Every design of a request that misses a choice target at the issue's 40 tentacles, made again
    ``n`` times with fresh draws (``measured_p50_remeasured``): a median of 40 is good to about 8 %,
    which is the size of the differences between the designs these misses compare, so this tells a
    wrong choice from the 40 tentacles' scatter. The entry records what it still misses
    (``misses_remeasured``)."""
    for i, entry in enumerate(entries):
        entry["misses"] = _choice_misses(entry)
        if not entry["misses"]:
            continue
        desired = np.asarray(entry["desired_mm"]) * 1e-3
        for row in entry["designs"]:
            row["measured_p50_remeasured"] = measure(scene, np.radians(row["phi_deg"]), desired, n, 5000 + seed + i)[
                "p50"
            ]
        entry["remeasured_tentacles"] = n
        entry["misses_remeasured"] = _choice_misses(entry, "measured_p50_remeasured")
        print(
            f"[robust] request {i + 1} misses {', '.join(entry['misses'])} at 40 tentacles; "
            f"with {n}: {', '.join(entry['misses_remeasured']) or 'none'}",
            flush=True,
        )


def summarise(entries: list[dict[str, Any]], lat: dict[str, Any], load: list[float]) -> dict[str, Any]:
    """The targets of issue 23 on these requests."""
    several = [e for e in entries if e["n_designs"] >= 2 and e["feasible"]]
    misses = [_choice_misses(e) for e in several]
    within = [WITHIN_BEST not in m for m in misses]
    not_worse = [NOT_WORSE not in m for m in misses]
    f = TARGETS["honest_factor"]

    def honest(r: dict[str, Any]) -> bool:
        ok = [1 / f <= r[f"expected_{q}"] / r[f"measured_{q}"] <= f for q in ("p50", "p90")]
        return bool(all(ok)) if all(math.isfinite(r[f"measured_{q}"]) for q in ("p50", "p90")) else False

    chosen_honest = [honest(e["designs"][0]) for e in entries]
    all_honest = [honest(r) for e in entries for r in e["designs"]]
    ratios = [r["expected_p50"] / r["measured_p50"] for e in entries for r in e["designs"] if r["measured_p50"] > 0]
    return {
        "requests": len(entries),
        "requests_with_several_designs": len(several),
        "chosen_within_15pct_of_best_share": float(np.mean(within)) if within else math.nan,
        "chosen_not_worse_than_nearest_share": float(np.mean(not_worse)) if not_worse else math.nan,
        "chosen_over_best_measured_p50": [e["chosen_measured_p50"] / e["best_measured_p50"] for e in several],
        "chosen_over_nearest_measured_p50": [e["chosen_measured_p50"] / e["nearest_measured_p50"] for e in several],
        "honest_share_chosen": float(np.mean(chosen_honest)),
        "honest_share_every_design": float(np.mean(all_honest)),
        "expected_over_measured_p50": {
            "median": float(np.median(ratios)),
            "min": float(np.min(ratios)),
            "max": float(np.max(ratios)),
        },
        "measured_p50_median": {
            "chosen": float(np.median([e["chosen_measured_p50"] for e in entries])),
            "nearest": float(np.median([e["nearest_measured_p50"] for e in entries])),
            "worst": float(np.median([e["worst_measured_p50"] for e in entries])),
        },
        "latency": lat,
        "load_average": load,
        "targets": TARGETS,
        "met": {
            "chosen_within_15pct_of_best": bool(within and all(within)),
            "never_worse_than_nearest": bool(not_worse and all(not_worse)),
            "honest_on_90pct": bool(np.mean(chosen_honest) >= TARGETS["honest_share"]),
            "latency_p95": bool(lat["robust"]["p95_ms"] <= TARGETS["latency_p95_ms"]),
            "choice_after_remeasuring_misses": not any(e.get("misses_remeasured", e.get("misses")) for e in entries),
        },
    }


def chart(entries: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5))
    for q, marker in (("p50", "o"), ("p90", "^")):
        for role, colour in (
            ("chosen", "C0"),
            ("best alternative", "C2"),
            ("worst alternative", "C7"),
            ("nearest", "C3"),
        ):
            rows = [r for e in entries for r in e["designs"] if r["role"] == role]
            ax.scatter(
                [100 * r[f"measured_{q}"] for r in rows],
                [100 * r[f"expected_{q}"] for r in rows],
                marker=marker,
                c=colour,
                s=22,
                label=f"{role} {q}",
                alpha=0.8,
            )
    top = max(100 * max(r["measured_p90"], r["expected_p90"]) for e in entries for r in e["designs"])
    top = top if math.isfinite(top) else 100.0
    line = np.array([0.5, top * 1.2])
    ax.plot(line, line, "k-", lw=0.8)
    ax.plot(line, 1.5 * line, "k:", lw=0.8, label="1.5x")
    ax.plot(line, line / 1.5, "k:", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("measured raw MAPE on plant tentacles (%)")
    ax.set_ylabel("expected raw MAPE reported by the solver (%)")
    ax.set_title("expected vs measured (every design found)")
    ax.legend(fontsize=7, ncol=2)
    idx = np.arange(len(entries))
    bx.bar(idx - 0.3, [100 * e["chosen_measured_p50"] for e in entries], 0.2, label="chosen (robust)")
    bx.bar(idx - 0.1, [100 * e["best_measured_p50"] for e in entries], 0.2, label="best measured")
    bx.bar(idx + 0.1, [100 * e["nearest_measured_p50"] for e in entries], 0.2, label="nearest (--no-robust)")
    bx.bar(idx + 0.3, [100 * e["worst_measured_p50"] for e in entries], 0.2, label="worst measured")
    bx.set_xlabel("request")
    bx.set_ylabel("measured p50 raw MAPE (%)")
    bx.set_title("measured p50 by design, per request")
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def latency_only(solver: Any) -> int:
    """``--latency-only``: the design latency alone (a quick rerun when the machine is quiet)."""
    from tentacle_core.values import json_safe

    solver.design(requests(1, 99)[0], FIELD_T)  # first call: imports and caches
    lat = latency(solver, 60, 0)
    load = [round(x, 1) for x in os.getloadavg()]
    out: dict[str, Any] = {
        "command": "python -m bench.robust --latency-only",
        "machine": f"{os.cpu_count()}-core VM, no GPU, shared with other work",
        "load_average": load,
        "latency": lat,
        "target_p95_ms": TARGETS["latency_p95_ms"],
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "robust_latency.json").write_text(json.dumps(json_safe(out), indent=1) + "\n")
    r, p = lat["robust"], lat["not_robust"]
    print(
        f"[robust] design latency robust p50/p95 {r['p50_ms']:.0f}/{r['p95_ms']:.0f} ms wall, "
        f"{r['cpu_p50_ms']:.0f}/{r['cpu_p95_ms']:.0f} ms CPU; not robust {p['p50_ms']:.0f}/{p['p95_ms']:.0f} ms wall, "
        f"{p['cpu_p50_ms']:.0f}/{p['cpu_p95_ms']:.0f} ms CPU (load {load[0]})"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 requests x 12 tentacles (smoke test)")
    parser.add_argument("--full", action="store_true", help="the issue's 30 requests x 40 tentacles")
    parser.add_argument("--requests", type=int, default=None)
    parser.add_argument("--tentacles", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--latency-only",
        action="store_true",
        help="only the design latency (robust and not, 60 requests): bench/results/robust_latency.json",
    )
    args = parser.parse_args(argv)
    n_req = args.requests or (3 if args.quick else 30 if args.full else 10)
    n_tent = args.tentacles or (12 if args.quick else 40)
    from tentacle_core.config import CACHE_DIR
    from tentacle_core.design.inverse import DesignSolver
    from tentacle_core.design.robust import tolerances_text
    from tentacle_core.scene import load_scene

    scene = load_scene()
    solver = DesignSolver.load_or_build(scene, FIELD_T, CACHE_DIR, progress=print)
    if args.latency_only:
        return latency_only(solver)
    t_start = time.monotonic()
    entries = []
    for i, desired in enumerate(requests(n_req, args.seed)):
        entry = one_request(solver, desired, n_tent, args.seed + i)
        entries.append(entry)
        print(
            f"[robust] request {i + 1}/{n_req}: {entry['n_designs']} designs, measured p50 chosen "
            f"{100 * entry['chosen_measured_p50']:.1f} % (expected {100 * entry['chosen_expected_p50']:.1f} %), "
            f"best {100 * entry['best_measured_p50']:.1f} %, nearest {100 * entry['nearest_measured_p50']:.1f} %, "
            f"worst {100 * entry['worst_measured_p50']:.1f} %",
            flush=True,
        )
    remeasure_misses(scene, entries, REMEASURE_TENTACLES if not args.quick else 4 * n_tent, args.seed)
    lat = latency(solver, 10 if args.quick else 40, args.seed)
    summary = summarise(entries, lat, [round(x, 1) for x in os.getloadavg()])
    out = {
        "command": "python -m bench.robust" + (" --quick" if args.quick else " --full" if args.full else ""),
        "machine": f"{os.cpu_count()}-core VM, no GPU, shared with other work (timings noisy; load average given)",
        "scene": scene.name,
        "fabrication": tolerances_text(scene.fabrication),
        "field_tesla": FIELD_T,
        "size": {"requests": n_req, "tentacles_per_design": n_tent},
        "confidence": (
            f"a {n_tent}-tentacle p50 scatters about 0.8-1.3x around the true median (90 % interval, "
            "measured with 160 tentacles); designs of one request share their fabrication draws"
        ),
        "wall_s": round(time.monotonic() - t_start, 1),
        "summary": summary,
        "requests": entries,
    }
    RESULTS.mkdir(exist_ok=True)
    stem = "robust_quick" if args.quick else "robust_full" if args.full else "robust"
    from tentacle_core.values import json_safe

    (RESULTS / f"{stem}.json").write_text(json.dumps(json_safe(out), indent=1) + "\n")
    chart(entries, RESULTS / f"{stem}.png")
    s = summary
    print(
        f"[robust] {s['requests']} requests: chosen within 15 % of the best on "
        f"{100 * s['chosen_within_15pct_of_best_share']:.0f} % of those with several designs, never worse "
        f"than the nearest on {100 * s['chosen_not_worse_than_nearest_share']:.0f} %; expected within 1.5x on "
        f"{100 * s['honest_share_chosen']:.0f} % (chosen), {100 * s['honest_share_every_design']:.0f} % (every "
        f"design); latency robust p95 {lat['robust']['p95_ms']:.0f} ms, not robust {lat['not_robust']['p95_ms']:.0f} "
        f"ms (load {s['load_average'][0]})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
