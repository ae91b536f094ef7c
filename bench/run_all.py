"""`make bench`: every benchmark in turn; each writes bench/results/<name>.json and a chart.

Each benchmark's default size is the one that still supports the figure it reports (its JSON says
the size and the confidence) and takes a few minutes, so the whole set finishes in <= 30 min on the
shared 2-core machine; ``--full`` runs the long versions of those that have one, ``--quick`` the
small ones (a smoke test of the whole set). ``--dask-address tcp://HOST:8786`` sends the
one-design-at-a-time FEM solves of the benchmarks that have them to a Dask cluster. Every run writes
bench/results/run_all.json: each benchmark's wall time and exit code, and the total.

    python -m bench.run_all [--quick | --full] [--only NAME ...] [--dask-address ADDR]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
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
HAS_FULL = ("forward", "inverse", "design_service", "dataset", "fidelity", "multishape", "paper")
HAS_DASK = ("forward", "fidelity")
RESULTS = Path(__file__).resolve().parent / "results"


def arguments(name: str, quick: bool, full: bool, dask_address: str | None) -> list[str]:
    """The command line one benchmark gets from the run's options."""
    argv = ["--quick"] if quick else ["--full"] if full and name in HAS_FULL else []
    if dask_address and name in HAS_DASK:
        argv += ["--dask-address", dask_address]
    return argv


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the small versions (a smoke test)")
    parser.add_argument("--full", action="store_true", help="the long versions where a benchmark has one")
    parser.add_argument("--only", nargs="+", choices=BENCHMARKS)
    parser.add_argument("--dask-address", default=None, help="Dask scheduler for the FEM solves")
    args = parser.parse_args(argv)
    failed = []
    times: dict[str, dict[str, float | int]] = {}
    started = time.monotonic()
    names = args.only or BENCHMARKS
    progress = Progress(len(names), "bench", "benchmarks", stream=sys.stdout, min_interval_s=0.0)
    for done, name in enumerate(names):
        print(f"== bench.{name}", flush=True)
        t0 = time.monotonic()
        try:
            bench_argv = arguments(name, args.quick, args.full, args.dask_address)
            result = importlib.import_module(f"bench.{name}").main(bench_argv)
            code = result if isinstance(result, int) else 0  # some return their results instead
        except SystemExit as exc:  # a benchmark that gives up says why
            code = exc.code if isinstance(exc.code, int) else 1
            print(exc, file=sys.stderr)
        print(f"== bench.{name}: exit {code} after {time.monotonic() - t0:.0f} s", flush=True)
        times[name] = {"wall_s": round(time.monotonic() - t0, 1), "exit": code}
        progress(done + 1, note=f"last: {name}")
        if code:
            failed.append(name)
    total = time.monotonic() - started
    summary = {
        "command": "python -m bench.run_all" + (" --quick" if args.quick else " --full" if args.full else ""),
        "benchmarks": times,
        "total_wall_s": round(total, 1),
        "load_average_at_end": round(os.getloadavg()[0], 1),
        "target_total_s": 1800,
    }
    stem = "run_all_quick" if args.quick else "run_all_full" if args.full else "run_all"
    if not args.only:  # a partial run does not overwrite the record of the whole set
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / f"{stem}.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"bench: {len(names)} benchmarks in {total / 60:.1f} min", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
