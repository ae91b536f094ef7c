"""`tentacle paper [--json]`: the paper reproduced in its own scene, and its experiment predicted.

Offline (no running graph). Every number comes from :mod:`tentacle_core.analysis.paper`; this module
only writes the report (``runs/paper_<time>/``: ``report.md``, ``report.json``, ``table1.png``,
``fig8.png``) and prints. Deflections are shown in mm, fields in mT, MAPEs in %.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any


def _pct(value: float | None) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100.0 * value:.1f} %"


def _mm(values: list[float] | None) -> str:
    return "n/a" if values is None else "(" + ", ".join(f"{v:+.2f}" for v in values) + ")"


def _deg(values: list[float] | None) -> str:
    return "n/a" if values is None else "(" + ", ".join(f"{v:.0f}" for v in values) + ")"


def markdown(report: dict[str, Any]) -> str:
    """The report's tables in Markdown."""
    sc, pipe, exp = report["scenarios"], report["pipeline"], report["experiment"]
    lines = [
        "# The paper, reproduced",
        "",
        f"Paper scene `{report['scene']}` (2D plane-strain strip per unit depth, no gravity, cores ending at "
        f"14/28/42 mm); physical scene `{report['physical_scene']}` (the lab's round rod, gravity). "
        f"Field {report['field_tesla'] * 1e3:.0f} mT. Deflections dx in mm, of each core's centroid (the point "
        "of interest) unless a table says tip.",
        "",
        "## The open choices: reachable sets of the paper strip",
        "",
        "Largest |dx| each core's centroid reaches over the sweep; how far each scenario's nearest reachable "
        "shape misses it (the largest per-segment miss, mm).",
        "",
        "| variant | gravity (m/s²) | core centres (mm) | largest \\|dx\\| per segment | A | B | C |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row in report["choices"].items():
        cells = []
        for k in ("A", "B", "C"):
            r = row["scenarios"][k]
            cells.append("reachable" if r["reachable"] else f"misses by {r['max_miss_mm']:.2f}")
        lines.append(
            f"| {name} | {row['gravity_m_per_s2']:g} | {_deg(row['core_centres_mm'])} | "
            f"{_mm(row['largest_dx_mm'])} | " + " | ".join(cells) + " |"
        )
    lines += [
        "",
        "## Table I, numerical column",
        "",
        "dx of each core's centroid (mm) at the design field: our design verified in fem2d and in the elastica.",
        "",
        "| scenario | requested | ours, fem2d | ours, elastica | MAPE (fem2d) | paper FEM | paper MAPE | "
        "design φ (deg) | distinct designs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for k, r in sc.items():
        lines.append(
            f"| {k} | {_mm(r['requested_mm'])} | {_mm(r['numerical_mm'])} | {_mm(r['numerical_elastica_mm'])} | "
            f"{_pct(r['numerical_mape'])} | {_mm(r['paper_numerical_mm'])} | {_pct(r['paper_numerical_mape'])} | "
            f"{_deg(r['phi_deg'])} | {r['n_distinct_designs']} |"
        )
    why = pipe["why"]
    lines += [
        "",
        "## The paper's pipeline on the paper scene",
        "",
        f"- Virtual motor babble: {pipe['n_designs']} designs, {pipe['n_valid']} converged and stable.",
        f"- θmax = {pipe['theta_max_deg']:g}° redundancy rule: **{pipe['n_unique']}** kept (the paper: {pipe['paper_n_unique']}).",
        f"- 6 × 20 sigmoid network, Levenberg–Marquardt, inverse direction: {pipe['network']['epochs']} epochs "
        f"({pipe['network']['stop_reason']}); validation MAPE on the magnetisation vectors **{_pct(pipe['validation_mape_vectors'])}** "
        f"(the paper: {_pct(pipe['paper_validation_mape'])}); its validation designs solved reach their shapes within "
        f"{_pct(pipe['validation_shape_mape'])} (MAPE of dx).",
        f"- Its designs for A, B, C verified in fem2d: MAPE **{_pct(pipe['designs_mape'])}** (the paper: {_pct(pipe['paper_designs_mape'])}).",
        f"- Why the vector MAPE stays high: {_pct(why['validation_with_a_twin'])} of the validation designs have another "
        f"babble design whose shape is within {_pct(why['twin_shape_tolerance'])} of theirs; the magnetisation vectors of "
        f"such twins differ by {_pct(why['twin_vector_mape_median'])} (median MAPE). An inverse network fed one shape "
        f"answers one design, about the average of its twins, which reaches neither's shape.",
        "",
        "| scenario | network φ (deg) | network design, fem2d | MAPE | distinct designs reaching it | their vector MAPE, max |",
        "|---|---|---|---|---|---|",
    ]
    for k, d in pipe["designs"].items():
        s = why["scenario_design_spread"].get(k, {})
        lines.append(
            f"| {k} | {_deg(d['phi_deg'])} | {_mm(d['fem2d_mm'])} | {_pct(d['fem2d_mape'])} | "
            f"{s.get('n_distinct_designs', 0)} | {_pct(s.get('vector_mape_max'))} |"
        )
    lines += _experiment_lines("The experiment, predicted (the lab's round rod, cores centred)", exp)
    lines += _experiment_lines(
        "Sensitivity: the round rod with cores ending at 14/28/42 mm", report["experiment_cores_ending_14_28_42"]
    )
    gap = report["gap_decomposition"]
    if gap:
        lines += [
            "",
            "## From the paper's model to the tentacle as made, one choice at a time",
            "",
            "Median over the distinct designs of each scenario, elastica; dx of each core's centroid, mm.",
            "",
            "| step | A | B | C | summed \\|dx\\| | / paper experiment | norm. MAPE vs request | "
            "norm. MAPE vs paper experiment |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in gap:
            d = row["dx_mm"]
            lines.append(
                f"| {row['step']} | {_mm(d['A'])} | {_mm(d['B'])} | {_mm(d['C'])} | "
                f"{row['summed_abs_dx_mm']:.1f} | {row['ratio_to_paper_experiment']:.2f} | "
                f"{_pct(row['normalised_mape_vs_request'])} | {_pct(row['normalised_mape_vs_paper_experiment'])} |"
            )
        lines += [
            "",
            "The paper's experiment: (+0.90, +2.60, +2.20), (-0.40, -0.90, +0.40), (+0.40, -0.50, -3.30); "
            "summed 11.6 mm; its normalised MAPE vs request 7.8 %.",
        ]
    fig8 = report["fig8"]
    lines += [
        "",
        "## Fig. 8: the single segment, φ = 90°",
        "",
        "Tip dx (mm, the specimen's free end) at each field (mT).",
        "",
        "| model | " + " | ".join(f"{b:+.0f}" for b in fig8["fields_mt"]) + " |",
        "|---|" + "---|" * len(fig8["fields_mt"]),
    ]
    for label, tips in fig8["tip_dx_mm"].items():
        lines.append(f"| {label} | " + " | ".join("n/a" if v is None else f"{v:+.2f}" for v in tips) + " |")
    lines += [""] + [
        f"- Gap of the {label} to the physical elastica: **{_pct(g)}** (the paper's FEM against its "
        f"experiment: {_pct(fig8['paper_fem_vs_experiment_gap'])})."
        for label, g in fig8["gap_paper_model_to_physical"].items()
    ]
    t = report["timing_s"]
    lines += ["", "Time: " + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in t.items()), ""]
    return "\n".join(lines)


def _experiment_lines(title: str, exp: dict[str, Any]) -> list[str]:
    lines = [
        "",
        f"## {title}",
        "",
        f"Each distinct design of the paper scene made {exp['fabrication']['draws_per_design']} times in "
        f"`{exp['physical_scene']}` (cores {exp['fabrication']['core_length_mean_mm']:.1f} ± "
        f"{exp['fabrication']['core_length_sd_mm']:.2f} mm), solved by the simulated plant; the mean per design. dx of each core's centroid, mm.",
        "",
        "| scenario | paper experiment | predicted (median over designs) | spread min | spread max | "
        "network's design | no fabrication error |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, r in exp["scenarios"].items():
        lines.append(
            f"| {k} | {_mm(r['paper_experimental_mm'])} | {_mm(r['predicted_experimental_mm'])} | "
            f"{_mm(r['spread_min_mm'])} | {_mm(r['spread_max_mm'])} | {_mm(r['network_design_mm'])} | "
            f"{_mm(r['nominal_no_fabrication_error_mm'])} |"
        )
    if "summed_abs_dx_mm" in exp:
        lines += [
            "",
            f"Summed \\|dx\\| over A, B, C: predicted **{exp['summed_abs_dx_mm']:.1f} mm**, the paper's experiment "
            f"{exp['paper_summed_abs_dx_mm']:.1f} mm (ratio {exp['ratio_to_paper_experiment']:.2f}). Against the request: "
            f"raw MAPE {_pct(exp['raw_mape_vs_request'])} (the paper's experiment: {_pct(exp['paper_raw_mape_vs_request'])}), "
            f"normalised **{_pct(exp['normalised_mape_vs_request'])}** (the paper: {_pct(exp['paper_normalised_mape_vs_request'])}). "
            f"Against the paper's experimental shapes: raw {_pct(exp['raw_mape_vs_paper_experiment'])}, "
            f"normalised {_pct(exp['normalised_mape_vs_paper_experiment'])}. The network's designs alone: summed "
            f"{exp['network_summed_abs_dx_mm']:.1f} mm, normalised MAPE {_pct(exp['network_normalised_mape_vs_request'])} "
            f"vs request, {_pct(exp['network_normalised_mape_vs_paper_experiment'])} vs the paper's experiment.",
        ]
    return lines


def draw(report: dict[str, Any], out_dir: Path) -> list[Path]:
    """``table1.png`` (requested, numerical and experimental columns) and ``fig8.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    names = list(report["scenarios"])
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.6), sharey=False)
    series = [
        ("requested_mm", "requested", "0.6"),
        ("paper_numerical_mm", "paper FEM", "tab:blue"),
        ("numerical_mm", "ours, fem2d (paper scene)", "tab:cyan"),
        ("paper_experimental_mm", "paper experiment", "tab:red"),
        ("predicted_experimental_mm", "predicted experiment", "tab:orange"),
    ]
    width = 0.16
    for ax, k in zip(axes, names):
        row = report["scenarios"][k]
        for i, (key, label, colour) in enumerate(series):
            values = row.get(key)
            if values is None:
                continue
            x = [s + (i - 2) * width for s in range(len(values))]
            err = None
            if key == "predicted_experimental_mm" and row["predicted_experimental_spread_mm"][0] is not None:
                lo, hi = row["predicted_experimental_spread_mm"]
                err = [[v - a for v, a in zip(values, lo)], [b - v for v, b in zip(values, hi)]]
            ax.bar(x, values, width, label=label, color=colour, yerr=err, capsize=2)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"scenario {k}")
        ax.set_xticks(range(3), [f"segment {s + 1}" for s in range(3)])
        ax.set_ylabel("dx (mm)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    files.append(out_dir / "table1.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    fig8 = report["fig8"]
    fig, ax = plt.subplots(figsize=(5.5, 4.0))
    for label, tips in fig8["tip_dx_mm"].items():
        ax.plot(fig8["fields_mt"], tips, marker="o", ms=3, label=label)
    ax.set_xlabel("field (mT)")
    ax.set_ylabel("tip dx (mm)")
    ax.set_title("Fig. 8: single segment, phi = 90 deg")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    files.append(out_dir / "fig8.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)
    return files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tentacle paper", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--json", action="store_true", help="print the report as one JSON object (SI inside, *_mm in mm)"
    )
    parser.add_argument("--cache-dir", default=None, help="datasets and networks (default <repo>/cache)")
    parser.add_argument("--runs-dir", default=None, help="where runs/paper_<time>/ goes (default <repo>/runs)")
    parser.add_argument("--no-fig8-fem", action="store_true", help="skip the fem2d curve of Fig. 8 (faster)")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a small version for checks: 45-degree grid, 3 LM epochs, 2 fabrication draws, "
        "one fem2d step (its numbers are not the study's)",
    )
    args = parser.parse_args(argv)

    from tentacle_core.analysis.paper import StudySettings, run_study
    from tentacle_core.config import CACHE_DIR, RUNS_DIR

    def say(message: str) -> None:
        print(f"tentacle paper: {message}", file=sys.stderr, flush=True)

    settings = StudySettings(fig8_fem=not args.no_fig8_fem)
    if args.quick:
        settings = StudySettings.quick()
    report = run_study(Path(args.cache_dir) if args.cache_dir else CACHE_DIR, settings, say)
    out_dir = (Path(args.runs_dir) if args.runs_dir else RUNS_DIR) / time.strftime("paper_%Y%m%d_%H%M%S")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "report.json").write_text(json.dumps(report, indent=1))
    text = markdown(report)
    (out_dir / "report.md").write_text(text)
    draw(report, out_dir)
    say(f"report in {out_dir}")
    print(json.dumps(report) if args.json else text)
    return 0
