"""The fem3d dataset's build on Dask: wall time per worker count and the speed-up per worker.

Solves the first ``--designs`` designs of the multi-fidelity sample in fem3d (mesh level 1, as the
shipped dataset) with the babble on a Dask ``LocalCluster`` of 1 .. ``--max-workers`` single-threaded
worker processes, one design per chunk, cluster start-up included. Checks every answer against the
shipped dataset (the engine must not change the numbers), and scales the measured time per design to
the whole dataset. ``--quick``: elastica instead of fem3d (seconds).
Writes bench/results/dataset.json and dataset.png (``--quick``: dataset_quick.*).

    .venv/bin/python -m bench.dataset [--designs 2] [--max-workers 2] [--quick | --full]

Default: 2 designs per worker count (~3 min: the time per design to +-30 % on a busy machine, enough
for the build estimate); ``--full``: 8.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.physics.multifidelity import TARGET_MODEL, TARGET_OPTIONS, dataset_designs, dataset_path
from tentacle_core.physics.sweep import run_babble
from tentacle_core.scene import load_scene

RESULTS = Path(__file__).resolve().parent / "results"


def chart(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = result["runs"]
    workers = [r["workers"] for r in runs]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax.bar([str(w) for w in workers], [r["wall_s"] for r in runs], color="tab:blue")
    ax.set_xlabel("Dask workers (1 thread each)")
    ax.set_ylabel(f"wall time for {result['n_designs']} {result['model']} designs (s)")
    ax.set_title(f"babble on a LocalCluster, {result['cpu_count']} shared cores", fontsize=9)
    ax2.plot(workers, [r["speed_up"] for r in runs], "o-", label="measured")
    ax2.plot(workers, workers, "k--", alpha=0.4, label="ideal")
    ax2.set_xlabel("Dask workers")
    ax2.set_ylabel("speed-up over 1 worker")
    ax2.legend()
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--designs", type=int, default=None, help="designs solved per worker count (2; full: 8)")
    ap.add_argument("--full", action="store_true", help="8 designs per worker count")
    ap.add_argument("--max-workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="elastica designs (a smoke test)")
    args = ap.parse_args(argv)
    t_start, load_start = time.perf_counter(), os.getloadavg()[0]
    scene = load_scene()
    field = scene.default_field_tesla
    model, options = ("elastica", {}) if args.quick else (TARGET_MODEL, dict(TARGET_OPTIONS))
    designs, _ = dataset_designs(scene.n_segments)
    n_designs = args.designs or (8 if args.full else 2)
    designs = designs[:n_designs]
    shipped_file = dataset_path(scene, field)
    shipped = BabbleDataset.load(shipped_file) if shipped_file.is_file() else None
    runs: list[dict[str, Any]] = []
    for workers in range(1, args.max_workers + 1):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            data = run_babble(
                scene,
                field,
                Path(tmp) / "d.npz",
                model=model,
                chunk_size=1,
                workers=workers,
                engine="dask",
                progress=None,
                phi_rad=designs,
                model_options=options,
            )
            wall = time.perf_counter() - t0
        assert data is not None
        same = None
        if shipped is not None and not args.quick:
            n = min(len(designs), len(shipped))
            same = float(np.nanmax(np.abs(data.dx_m[:n] - shipped.dx_m[:n])))
        runs.append(
            {
                "workers": workers,
                "wall_s": wall,
                "designs_per_s": len(designs) / wall,
                "max_abs_diff_from_shipped_m": same,
                "valid": int(data.valid.sum()),
            }
        )
        print(f"{workers} worker(s): {wall:.1f} s for {len(designs)} designs", flush=True)
    for r in runs:
        r["speed_up"] = runs[0]["wall_s"] / r["wall_s"]
        r["efficiency_per_worker"] = r["speed_up"] / r["workers"]
    header = shipped.header if shipped is not None else {}
    n_full = int(header.get("n_designs", len(shipped) if shipped is not None else 0))
    result: dict[str, Any] = {
        "quick": args.quick,
        "model": model,
        "model_options": options,
        "field_tesla": field,
        "n_designs": len(designs),
        "cpu_count": os.cpu_count(),
        "load_average_1min": {"start": load_start, "end": os.getloadavg()[0]},
        "runs": runs,
        "speed_up_per_added_worker": [runs[i]["speed_up"] - runs[i - 1]["speed_up"] for i in range(1, len(runs))],
        "shipped_dataset": {
            "file": shipped_file.name,
            "n_designs": n_full,
            "valid": int(shipped.valid.sum()) if shipped is not None else None,
            "sampling": header.get("sampling"),
            "rebuild": header.get("rebuild"),
            "n_antiparallel": header.get("n_antiparallel"),
        },
        "full_build_estimate_s": {str(r["workers"]): n_full / r["designs_per_s"] for r in runs},
        "note": "2 cores shared with other jobs: the speed-up is bounded by the free cores, not by Dask",
        "command": "python -m bench.dataset" + (" --quick" if args.quick else " --full" if args.full else ""),
        "size": f"{len(designs)} fem3d designs per worker count, 1 to {args.max_workers} workers",
        "confidence": (
            f"time per design from {len(designs)} designs (one chunk each) with the cluster's start-up: "
            "+-30 % or more on the shared machine; the speed-up is bounded by the free cores"
        ),
    }
    result["wall_s"] = time.perf_counter() - t_start
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "dataset_quick" if args.quick else "dataset"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=1))
    chart(result, RESULTS / f"{stem}.png")
    return result


if __name__ == "__main__":
    main()
