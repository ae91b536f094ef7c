"""The trial report's Markdown (Table I) and figures (the paper's Fig. 8 and Fig. 9): drawing only.

Every number and curve comes computed in the :class:`~tentacle_core.analysis.compute.AnalysisReport`;
nothing here solves physics or reads bags.

Deflections are shown in mm; "% of max" is each value as a percentage of the largest |dx| of its own
row (requested, numerical or measured), which compares shapes independently of their amplitude.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from tentacle_core.analysis.compute import AnalysisReport


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:.1f} %"


def _row(values: Sequence[float] | None, n: int) -> list[str]:
    if values is None:
        return ["n/a"] * n
    peak = max((abs(v) for v in values), default=0.0)
    cells = []
    for v in values:
        share = f" ({100.0 * v / peak:+.0f} %)" if peak > 0 else ""
        cells.append(f"{v * 1e3:+.2f}{share}")
    return cells + ["n/a"] * (n - len(values))


def markdown(report: AnalysisReport) -> str:
    """Table I, the errors across scenarios, the single-segment table and the warnings."""
    lines = ["# Trial report", ""]
    shape = report.shape_trials
    n_measured = sum(1 for t in shape if t.mape_raw is not None)
    lines += [
        f"Shape scenarios: {len(shape)} ({n_measured} measured). Across scenarios (SPEC §1): "
        f"raw MAPE **{_pct(report.mape_raw)}**, normalised MAPE **{_pct(report.mape_normalised)}**; "
        f"numerical (verified) against requested: {_pct(report.numerical_mape)}.",
        "",
    ]
    if shape:
        n = max(len(t.requested_dx_m or t.measured_dx_m or t.numerical_dx_m or []) for t in shape) or 1
        lines += [
            "## Table I: deflection dx of each segment's point of interest",
            "",
            "mm, in brackets % of the row's largest |dx|.",
            "",
            "| scenario | row | " + " | ".join(f"segment {k + 1}" for k in range(n)) + " | raw MAPE | norm. MAPE |",
            "|---|---|" + "---|" * n + "---|---|",
        ]
        for t in shape:
            label = f"{t.scenario or 'custom'} ({t.trial_id})" if t.trial_id else (t.scenario or "custom")
            if t.metadata.get("scene"):  # the scene the plant made and vision measured (trial start event)
                label += f", scene {t.metadata['scene']}"
            if t.shapes:  # a multi-shape trial: one group of rows per (shape, field) pair
                for s in t.shapes:
                    at = f"{s.field_tesla * 1e3:+.1f} mT" + (
                        f" at {math.degrees(s.field_angle_rad):.0f} deg" if s.field_angle_rad else ""
                    )
                    lines.append(
                        f"| {label} shape {s.index + 1} ({at}) | requested | "
                        + " | ".join(_row(s.requested_dx_m, n))
                        + " | | |"
                    )
                    lines.append(
                        f"| | numerical ({t.verified_by or 'n/a'}) | "
                        + " | ".join(_row(s.numerical_dx_m, n))
                        + f" | {_pct(s.numerical_mape)} | |"
                    )
                    lines.append(
                        "| | measured | "
                        + " | ".join(_row(s.measured_dx_m, n))
                        + f" | {_pct(s.mape_raw)} | {_pct(s.mape_normalised)} |"
                    )
                continue
            lines.append(f"| {label} | requested | " + " | ".join(_row(t.requested_dx_m, n)) + " | | |")
            lines.append(
                f"| | numerical ({t.verified_by or 'n/a'}) | "
                + " | ".join(_row(t.numerical_dx_m, n))
                + f" | {_pct(t.numerical_mape)} | |"
            )
            lines.append(
                "| | measured | "
                + " | ".join(_row(t.measured_dx_m, n))
                + f" | {_pct(t.mape_raw)} | {_pct(t.mape_normalised)} |"
            )
        lines.append("")
    for t in report.trials:
        if not t.is_single:
            continue
        curves = report.fig8_curves.get(t.trial_id, {})
        lines += [
            f"## Single segment ({t.trial_id}): tip deflection against field (Fig. 8)",
            "",
            "| field (mT) | frames | measured (mm) | " + " | ".join(f"{m} (mm)" for m in curves) + " |",
            "|---|---|---|" + "---|" * len(curves),
        ]
        for i, w in enumerate(t.setpoints):
            measured = "n/a" if w.tip_dx_m is None else f"{w.tip_dx_m * 1e3:+.3f}"
            models = ["n/a" if (v := c[i]) is None else f"{v * 1e3:+.3f}" for c in curves.values()]
            lines.append(f"| {w.field_tesla * 1e3:+.1f} | {w.n_valid} | {measured} | " + " | ".join(models) + " |")
        lines.append("")
    lines += [
        "## Setpoints",
        "",
        "| trial | setpoint | field (mT) | valid / invalid frames | measured dx (mm) |",
        "|---|---|---|---|---|",
    ]
    for t in report.trials:
        for w in t.setpoints:
            dx = "n/a" if w.dx_m is None else ", ".join(f"{v * 1e3:+.2f}" for v in w.dx_m)
            lines.append(
                f"| {t.trial_id} | {w.index} | {w.field_tesla * 1e3:+.2f} | {w.n_valid} / {w.n_invalid} | {dx} |"
            )
    lines.append("")
    if report.warnings:
        lines += ["## Warnings", ""] + [f"- {w}" for w in report.warnings] + [""]
    return "\n".join(lines)


def _figure(n_panels: int, width: float = 4.0, height: float = 4.0) -> tuple[Any, list[Any]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, max(1, n_panels), figsize=(width * max(1, n_panels), height), squeeze=False)
    return fig, list(axes[0])


def _save(fig: object, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()  # type: ignore[attr-defined]
    fig.savefig(path, dpi=110)  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]


def plot_fig8(report: AnalysisReport, path: Path) -> None:
    """Measured tip deflection of each single-segment trial and each model, against field."""
    singles = [t for t in report.trials if t.is_single]
    fig, axes = _figure(len(singles), 5.0, 4.0)
    if not singles:
        axes[0].text(0.5, 0.5, "no single-segment trial in these bags", ha="center", va="center")
        axes[0].set_axis_off()
    for ax, t in zip(axes, singles):
        fields = np.array([w.field_tesla for w in t.setpoints]) * 1e3
        tips = np.array([np.nan if w.tip_dx_m is None else w.tip_dx_m for w in t.setpoints]) * 1e3
        ax.plot(fields, tips, "ko", label="measured (vision)")
        curves = report.fig8_dense.get(t.trial_id, {})
        dense = np.array(curves.get("field_tesla", []), dtype=float)
        for name, values in curves.items():
            if name != "field_tesla":
                ax.plot(dense * 1e3, np.array([np.nan if v is None else v for v in values]) * 1e3, "-", label=name)
        ax.set_xlabel("field (mT)")
        ax.set_ylabel("tip deflection dx (mm)")
        ax.set_title(f"single segment ({t.trial_id})")
        ax.grid(True, alpha=0.3)
        ax.legend()
    _save(fig, path)


def plot_fig9(report: AnalysisReport, path: Path) -> None:
    """Requested, numerical and measured shapes of each scenario: centrelines and PoIs (mm)."""
    shape = report.shape_trials
    fig, axes = _figure(len(shape), 3.2, 5.0)
    if not shape:
        axes[0].text(0.5, 0.5, "no shape scenario in these bags", ha="center", va="center")
        axes[0].set_axis_off()
    for ax, t in zip(axes, shape):
        centreline = report.fig9_centrelines.get(t.trial_id)
        line = None if centreline is None else np.asarray(centreline)
        poi_y = None
        if line is not None:
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, "b-", lw=1.5, label="numerical (model)")
        if t.shape_xy_m is not None:
            ax.plot(
                np.array(t.shape_xy_m[0]) * 1e3,
                np.array(t.shape_xy_m[1]) * 1e3,
                "g--",
                lw=1,
                label="plant (ground truth)",
            )
        if t.measured_y_m is not None:
            poi_y = np.array(t.measured_y_m)
        elif t.requested_dx_m is not None and report.core_centres_m:
            poi_y = -np.array(report.core_centres_m)[: len(t.requested_dx_m)]
        for values, style, label in (
            (t.requested_dx_m, "rs", "requested"),
            (t.numerical_dx_m, "b^", "numerical"),
            (t.measured_dx_m, "ko", "measured"),
        ):
            if values is not None and poi_y is not None and len(values) == len(poi_y):
                ax.plot(np.array(values) * 1e3, poi_y * 1e3, style, mfc="none", ms=8, label=label)
        ax.axvline(0.0, color="0.7", lw=0.8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"{t.scenario} ({t.trial_id})")
        ax.legend(fontsize=7)
    _save(fig, path)


def write_report(report: AnalysisReport, out_dir: str | Path) -> dict[str, Path]:
    """Write report.md, report.json, fig8.png and fig9.png into ``out_dir``; return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {name: out / name for name in ("report.md", "report.json", "fig8.png", "fig9.png")}
    paths["report.md"].write_text(markdown(report))
    paths["report.json"].write_text(json.dumps(report.to_json(), indent=2) + "\n")
    plot_fig8(report, paths["fig8.png"])
    plot_fig9(report, paths["fig9.png"])
    return paths
