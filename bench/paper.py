"""`tentacle paper` timed (issue 14): the study with its caches built, and its headline numbers.

Runs the study once to build what is missing (babbles of the paper strip's four variants, the
paper's network), then times a second run, phase by phase, as `tentacle paper` runs it (target
<= 3 min). Records the results the README quotes: Table I in the paper scene (fem2d MAPE per
scenario, target <= 1 %), the network's validation and design MAPE, the predicted experiment's
summed |dx| against the paper's experimental column (target within a factor 1.5) and its normalised
MAPE, and the Fig. 8 gap. Writes bench/results/paper.json and paper.png.

    python -m bench.paper [--quick | --full] [--cache-dir DIR]

Default: one run when the caches are already built (it is then the warm run), two when that run had
to build something; ``--full``: always a build run and a timed warm run.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="45-degree grid, 3 LM epochs, in a temporary cache")
    parser.add_argument("--full", action="store_true", help="always a build run and then a timed warm run")
    parser.add_argument("--cache-dir", default=None, help="default <repo>/cache (the quick run uses a temporary one)")
    args = parser.parse_args(argv)

    from tentacle_core.analysis.paper import StudySettings, run_study
    from tentacle_core.config import CACHE_DIR

    settings = StudySettings()
    tmp = None
    cache = Path(args.cache_dir) if args.cache_dir else CACHE_DIR
    if args.quick:
        settings = StudySettings.quick()
        tmp = tempfile.TemporaryDirectory()
        cache = Path(tmp.name)

    def say(message: str) -> None:
        print(f"bench.paper: {message}", file=sys.stderr, flush=True)

    def cache_files() -> set[tuple[str, float]]:
        return {(str(p), p.stat().st_mtime) for p in cache.rglob("*") if p.is_file()} if cache.is_dir() else set()

    before = cache_files()
    t0 = time.perf_counter()
    report = run_study(cache, settings, say)  # builds what the cache lacks
    build_s = time.perf_counter() - t0
    built = cache_files() != before
    warm_s = build_s
    if built or args.full or args.quick:  # the warm run is the figure: time one with everything cached
        t0 = time.perf_counter()
        report = run_study(cache, settings, say)
        warm_s = time.perf_counter() - t0
    if tmp is not None:
        tmp.cleanup()

    sc, exp, pipe = report["scenarios"], report["experiment"], report["pipeline"]
    result = {
        "quick": args.quick,
        "command": "python -m bench.paper" + (" --quick" if args.quick else " --full" if args.full else ""),
        "size": "the whole study as `tentacle paper` runs it" + (" (quick settings)" if args.quick else ""),
        "confidence": "one timed warm run on a shared machine (+-30 %); the MAPEs are deterministic",
        "first_run_s": build_s,
        "first_run_built_caches": built,
        "warm_run_s": warm_s,
        "target_warm_run_s": 180.0,
        "phases_s": report["timing_s"],
        "numerical_mape_fem2d": {k: r["numerical_mape"] for k, r in sc.items()},
        "target_numerical_mape": 0.01,
        "validation_mape_vectors": pipe["validation_mape_vectors"],
        "paper_validation_mape": pipe["paper_validation_mape"],
        "network_designs_mape": pipe["designs_mape"],
        "paper_designs_mape": pipe["paper_designs_mape"],
        "n_unique": pipe["n_unique"],
        "paper_n_unique": pipe["paper_n_unique"],
        "predicted_summed_abs_dx_mm": exp.get("summed_abs_dx_mm"),
        "paper_experiment_summed_abs_dx_mm": exp.get("paper_summed_abs_dx_mm"),
        "ratio_to_paper_experiment": exp.get("ratio_to_paper_experiment"),
        "target_ratio": [1 / 1.5, 1.5],
        "predicted_normalised_mape_vs_request": exp.get("normalised_mape_vs_request"),
        "paper_normalised_mape_vs_request": exp.get("paper_normalised_mape_vs_request"),
        "fig8_gap": report["fig8"]["gap_paper_model_to_physical"],
        "paper_fig8_gap": report["fig8"]["paper_fem_vs_experiment_gap"],
        "scenarios": sc,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = "paper_quick" if args.quick else "paper"
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phases = {k[:-2]: v for k, v in report["timing_s"].items() if k != "total_s"}
    fig, ax = plt.subplots(figsize=(6.0, 3.2))
    ax.barh(list(phases), list(phases.values()), color="tab:blue")
    ax.axvline(180.0, color="tab:red", ls="--", label="target 3 min (whole run)")
    ax.set_xlabel("s")
    ax.set_title(f"tentacle paper, caches built: {warm_s:.0f} s")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{name}.png", dpi=120)
    plt.close(fig)
    print(json.dumps({k: v for k, v in result.items() if k != "scenarios"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
