"""The design solver's CPU time against another version of it, request by request, in one process.

For speed work on a shared machine, whose speed moves by a factor of two within minutes: two
benchmark runs one after the other compare the machine's moods, not the code. Here both versions
live in one process (the other checkout's ``tentacle_core`` copied under another package name) and
design the same random reachable requests at 5 mT in turn, alternating which goes first, so that
both see the same machine at the same moment. Reports each version's CPU time per design (p50, p95,
mean), the ratio of the means and the median of the per-request ratios, and how many answers are
identical (the angles to the last bit, and the expected p50 where there is one).

    .venv/bin/python -m bench.ab_design --base /path/to/other/checkout [--requests N] [--nearest] [--seed S]

A checkout of the commit to compare with: ``git worktree add /tmp/base <commit>``. Both versions read
this checkout's ``config/`` and the same solver cache. Writes bench/results/ab_design.json (each
run appended to ``runs``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
ALIAS = "tentacle_core_ab_base"


def _import_base(checkout: Path, into: Path) -> Any:
    """The other checkout's ``tentacle_core`` as package :data:`ALIAS` (its imports rewritten)."""
    source = checkout / "src" / "tentacle_core" / "tentacle_core"
    if not (source / "__init__.py").is_file():
        raise SystemExit(f"{checkout} has no src/tentacle_core/tentacle_core: give the root of a checkout")
    target = into / ALIAS
    shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    for path in target.rglob("*.py"):
        path.write_text(re.sub(r"\btentacle_core\b", ALIAS, path.read_text()))
    sys.path.insert(0, str(into))
    return importlib.import_module(ALIAS)


def _stats(a: np.ndarray) -> dict[str, float]:
    return {"p50_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)), "mean_ms": float(a.mean())}


def _commit(root: Path) -> str:
    """The checkout's commit, marked when its code (src/) has uncommitted changes (a results file
    written by an earlier run does not count)."""
    out = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(
        ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", "src"],
        capture_output=True,
        text=True,
    )
    return out.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", type=Path, required=True, help="root of the checkout to compare with")
    parser.add_argument("--requests", type=int, default=200)
    parser.add_argument("--nearest", action="store_true", help="the nearest solution (no_robust) instead")
    parser.add_argument("--seed", type=int, default=21)
    args = parser.parse_args(argv)

    from threadpoolctl import threadpool_limits

    from tentacle_core.config import CONFIG_DIR
    from tentacle_core.design.inverse import DesignSolver, load_design_config
    from tentacle_core.design.multishape import design_one_shape
    from tentacle_core.physics import get_model
    from tentacle_core.physics.field import FieldVector
    from tentacle_core.scene import load_scene

    threadpool_limits(limits=1)
    os.environ["TENTACLE_CONFIG_DIR"] = str(CONFIG_DIR)  # the copy finds no config of its own
    cache = CONFIG_DIR.parent / "cache"
    with tempfile.TemporaryDirectory() as tmp:
        _import_base(args.base.resolve(), Path(tmp))
        base_scene = importlib.import_module(f"{ALIAS}.scene")
        base_inverse = importlib.import_module(f"{ALIAS}.design.inverse")
        base_multishape = importlib.import_module(f"{ALIAS}.design.multishape")
        base_field = importlib.import_module(f"{ALIAS}.physics.field")
        mine = DesignSolver.load_or_build(
            load_scene(), 0.005, cache, config=load_design_config(None), train_surrogate=False
        )
        theirs = base_inverse.DesignSolver.load_or_build(
            base_scene.load_scene(), 0.005, cache, config=base_inverse.load_design_config(None), train_surrogate=False
        )
        for solver in (mine, theirs):
            if hasattr(solver, "warm_up"):
                solver.warm_up()
        robust = not args.nearest
        rng = np.random.default_rng(args.seed)
        phis = rng.uniform(0.0, 2 * math.pi, (args.requests, 3))
        targets = get_model("elastica").solve_batch(load_scene(), phis, 0.005).dx_m
        cpu: dict[str, list[float]] = {"base": [], "this": []}
        identical = 0
        for i, target in enumerate(targets):
            answers: dict[str, Any] = {}
            for which in ("base", "this") if i % 2 else ("this", "base"):
                t0 = time.process_time()
                if which == "base":
                    answers[which] = base_multishape.design_one_shape(
                        theirs, target, base_field.FieldVector(0.005, 0.0), "auto", robust
                    )
                else:
                    answers[which] = design_one_shape(mine, target, FieldVector(0.005, 0.0), "auto", robust)
                cpu[which].append(time.process_time() - t0)
            a, b = answers["base"], answers["this"]
            same_p50 = (a.expected is None) == (b.expected is None) and (
                a.expected is None or np.array_equal(a.expected.raw_mape_p50, b.expected.raw_mape_p50)
            )
            identical += bool(np.array_equal(a.phi_rad, b.phi_rad) and same_p50)
    base_ms, this_ms = np.array(cpu["base"]) * 1e3, np.array(cpu["this"]) * 1e3

    run = {
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "base": _commit(args.base.resolve()),
        "this": _commit(Path(__file__).resolve().parent.parent),
        "command": "python -m bench.ab_design " + " ".join(sys.argv[1:] if argv is None else argv),
        "design": "nearest solution" if args.nearest else "least sensitive (default)",
        "requests": args.requests,
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "base_cpu": _stats(base_ms),
        "this_cpu": _stats(this_ms),
        "ratio_of_means": float(this_ms.mean() / base_ms.mean()),
        "median_per_request_ratio": float(np.median(this_ms / base_ms)),
        "identical_answers": identical,
    }
    print(json.dumps(run, indent=1))
    path = RESULTS / "ab_design.json"
    record = json.loads(path.read_text()) if path.is_file() else {"machine": "", "runs": []}
    record["runs"].append(run)
    path.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
