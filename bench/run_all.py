"""`make bench`: every benchmark in turn; each writes bench/results/<name>.json and a chart.

`python -m bench.run_all --quick` runs the small versions (a smoke test of the whole set).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time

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
    "campaign",
    "paper",
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", nargs="+", choices=BENCHMARKS)
    args = parser.parse_args(argv)
    failed = []
    names = args.only or BENCHMARKS
    progress = Progress(len(names), "bench", "benchmarks", stream=sys.stdout, min_interval_s=0.0)
    for done, name in enumerate(names):
        print(f"== bench.{name}", flush=True)
        t0 = time.monotonic()
        try:
            result = importlib.import_module(f"bench.{name}").main(["--quick"] if args.quick else [])
            code = result if isinstance(result, int) else 0  # some return their results instead
        except SystemExit as exc:  # a benchmark that gives up says why
            code = exc.code if isinstance(exc.code, int) else 1
            print(exc, file=sys.stderr)
        print(f"== bench.{name}: exit {code} after {time.monotonic() - t0:.0f} s", flush=True)
        progress(done + 1, note=f"last: {name}")
        if code:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
