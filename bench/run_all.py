"""`make bench`: every benchmark in turn; each writes bench/results/<name>.json and a chart.

Each benchmark's default size is the one that still supports the figure it reports (its JSON says
the size and the confidence) and takes a few minutes, so the whole set finishes in <= 30 min on the
shared 2-core machine; ``--full`` runs the long versions of those that have one, ``--quick`` the
small ones (a smoke test of the whole set). ``--dask-address tcp://HOST:8786`` sends the
one-design-at-a-time FEM solves of the benchmarks that have them to a Dask cluster. Every run writes
bench/results/run_all.json: each benchmark's wall time, CPU time, budget and exit code, and the total.

Each benchmark has a wall-time budget for its default size on a quiet machine (:data:`BUDGET_S`; the
groups' totals are what their owners hold their defaults to, and they add up to <= 30 min). The run
prints the budgets first, then each benchmark's wall and CPU time against its budget, then the total.
A benchmark over its budget is named, not failed: on a loaded machine its CPU time says whether the
benchmark or the machine was slow.

    python -m bench.run_all [--quick | --full] [--only NAME ...] [--dask-address ADDR]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import resource
import sys
import time
import traceback
from pathlib import Path

from tentacle_core.progress import Progress

BENCHMARKS = (
    "forward",
    "inverse",
    "vision",
    "camera",
    "vision_real",
    "coil",
    "bags",
    "design_service",
    "viewer",
    "dataset",
    "fidelity",
    "multishape",
    "robust",
    "campaign",
    "paper",
)
#: benchmarks with a long version (``--full``) and those whose FEM solves can go to a Dask cluster
HAS_FULL = (
    "forward",
    "inverse",
    "design_service",
    "dataset",
    "fidelity",
    "multishape",
    "robust",
    "vision",
    "vision_real",
    "paper",
    "coil",
    "viewer",
)
HAS_DASK = ("forward", "fidelity")
#: wall-time budget of each default-size benchmark on a quiet machine, s; the groups (one owner each)
#: hold their totals: vision 3 min, design 6 min, FEM 8 min, the rest 12 min (together 29 min)
BUDGET_GROUPS: tuple[tuple[str, dict[str, float]], ...] = (
    ("vision", {"vision": 115.0, "camera": 50.0, "vision_real": 15.0}),
    ("design", {"design_service": 120.0, "multishape": 120.0, "robust": 120.0}),
    ("FEM", {"forward": 240.0, "fidelity": 150.0, "dataset": 90.0}),
    ("lab", {"inverse": 110.0, "bags": 150.0, "paper": 80.0, "campaign": 170.0, "coil": 100.0, "viewer": 100.0}),
)
BUDGET_S: dict[str, float] = {name: s for _, group in BUDGET_GROUPS for name, s in group.items()}
TARGET_TOTAL_S = 1800.0
RESULTS = Path(__file__).resolve().parent / "results"


def arguments(name: str, quick: bool, full: bool, dask_address: str | None) -> list[str]:
    """The command line one benchmark gets from the run's options."""
    argv = ["--quick"] if quick else ["--full"] if full and name in HAS_FULL else []
    if dask_address and name in HAS_DASK:
        argv += ["--dask-address", dask_address]
    return argv


def _children_cpu_s() -> float:
    """CPU seconds (user + system) of this process and every child it has waited for, so far."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def print_budgets(names: tuple[str, ...] | list[str]) -> None:
    """The budget of each benchmark about to run, per group, and their total."""
    print("budgets (default size, quiet machine):", flush=True)
    for group, members in BUDGET_GROUPS:
        chosen = [n for n in members if n in names]
        if chosen:
            line = ", ".join(f"{n} {members[n] / 60:.1f}" for n in chosen)
            print(f"  {group}: {line} (min; group {sum(members[n] for n in chosen) / 60:.1f} min)", flush=True)
    total = sum(BUDGET_S.get(n, 0.0) for n in names)
    print(f"  total budget {total / 60:.1f} min (target {TARGET_TOTAL_S / 60:.0f} min)", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the small versions (a smoke test)")
    parser.add_argument("--full", action="store_true", help="the long versions where a benchmark has one")
    parser.add_argument("--only", nargs="+", choices=BENCHMARKS)
    parser.add_argument("--dask-address", default=None, help="Dask scheduler for the FEM solves")
    args = parser.parse_args(argv)
    failed = []
    load_at_start = round(os.getloadavg()[0], 1)
    times: dict[str, dict[str, float | int]] = {}
    started = time.monotonic()
    names = args.only or BENCHMARKS
    if not args.quick and not args.full:
        print_budgets(names)
    progress = Progress(len(names), "bench", "benchmarks", stream=sys.stdout, min_interval_s=0.0)
    for done, name in enumerate(names):
        print(f"== bench.{name}", flush=True)
        t0, cpu0 = time.monotonic(), _children_cpu_s()
        try:
            bench_argv = arguments(name, args.quick, args.full, args.dask_address)
            result = importlib.import_module(f"bench.{name}").main(bench_argv)
            code = result if isinstance(result, int) else 0  # some return their results instead
        except SystemExit as exc:  # a benchmark that gives up says why
            code = exc.code if isinstance(exc.code, int) else 1
            print(exc, file=sys.stderr)
        except Exception:  # a benchmark that crashes fails alone: the run goes on to the next
            traceback.print_exc()
            code = 1
        wall_s, cpu_s = time.monotonic() - t0, _children_cpu_s() - cpu0
        budget = BUDGET_S.get(name)
        against = "" if args.quick or args.full or budget is None else f" of a {budget:.0f} s budget"
        over = " (over budget)" if against and budget is not None and wall_s > budget else ""
        print(f"== bench.{name}: exit {code} after {wall_s:.0f} s{against}{over}, CPU {cpu_s:.0f} s", flush=True)
        times[name] = {"wall_s": round(wall_s, 1), "cpu_s": round(cpu_s, 1), "budget_s": budget, "exit": code}
        progress(done + 1, note=f"last: {name}")
        if code:
            failed.append(name)
    total = time.monotonic() - started
    summary = {
        "command": "python -m bench.run_all" + (" --quick" if args.quick else " --full" if args.full else ""),
        "benchmarks": times,
        "total_wall_s": round(total, 1),
        "total_budget_s": sum(BUDGET_S.get(n, 0.0) for n in names),
        "load_average_at_start": load_at_start,
        "load_average_at_end": round(os.getloadavg()[0], 1),
        "target_total_s": TARGET_TOTAL_S,
    }
    stem = "run_all_quick" if args.quick else "run_all_full" if args.full else "run_all"
    if not args.only:  # a partial run does not overwrite the record of the whole set
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / f"{stem}.json").write_text(json.dumps(summary, indent=1) + "\n")
    budget_total = sum(BUDGET_S.get(n, 0.0) for n in names)
    against = (
        "" if args.quick or args.full else f"budget {budget_total / 60:.1f} min, target {TARGET_TOTAL_S / 60:.0f} min; "
    )
    print(
        f"bench: {len(names)} benchmarks in {total / 60:.1f} min ({against}load {load_at_start} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end)",
        flush=True,
    )
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
