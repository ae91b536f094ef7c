"""The trial report's Markdown (Table I) and figures (the paper's Fig. 8 and Fig. 9): drawing only.

Every number and curve comes computed in the :class:`~tentacle_core.analysis.compute.AnalysisReport`;
nothing here solves physics or reads bags.

Deflections are shown in mm; "% of max" is each value as a percentage of the largest |dx| of its own
row (requested, numerical or measured), which compares shapes independently of their amplitude. Every
table says which point it measures: a segment's point of interest is its core's centroid; the tip is
the rod's free end (the single-segment specimen's Fig. 8 is drawn at its tip).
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
        f"Shape scenarios: {len(shape)} ({n_measured} measured). Across scenarios (docs/analysis.md): "
        f"raw MAPE **{_pct(report.mape_raw)}**, normalised MAPE **{_pct(report.mape_normalised)}**; "
        f"numerical (verified) against requested: {_pct(report.numerical_mape)}.",
        "",
    ]
    if shape:
        n = max(len(t.requested_dx_m or t.measured_dx_m or t.numerical_dx_m or []) for t in shape) or 1
        lines += [
            "## Table I: deflection dx of each segment's point of interest (its core's centroid)",
            "",
            "mm at the design field, in brackets % of the row's largest |dx|; numerical: the design's "
            "deflections by the model that verified it; measured: the vision's median over the settled window.",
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
            f"## Single segment ({t.trial_id}): deflection against field (Fig. 8)",
            "",
            "mm. Tip: the free end of the specimen (Fig. 8 plots it); core centroid: the point of interest "
            "(the centroid of the doped length, nearer the clamp, so it moves less). Models: at the tip; "
            "n/a where a model is outside its validity or did not converge.",
            "",
            "| field (mT) | frames | measured tip dx | measured core-centroid dx | "
            + " | ".join(f"{m} tip dx" for m in curves)
            + " |",
            "|---|---|---|---|" + "---|" * len(curves),
        ]
        for i, w in enumerate(t.setpoints):
            tip = "n/a" if w.tip_dx_m is None else f"{w.tip_dx_m * 1e3:+.3f}"
            centroid = "n/a" if not w.dx_m else f"{w.dx_m[0] * 1e3:+.3f}"
            models = ["n/a" if (v := c[i]) is None else f"{v * 1e3:+.3f}" for c in curves.values()]
            lines.append(
                f"| {w.field_tesla * 1e3:+.1f} | {w.n_valid} | {tip} | {centroid} | " + " | ".join(models) + " |"
            )
        lines.append("")
    lines += [
        "## Setpoints",
        "",
        "Every settled setpoint of every trial: the vision's median dx at each core's centroid (point of "
        "interest), segment 1 first.",
        "",
        "| trial | setpoint | field (mT) | valid / invalid frames | measured core-centroid dx (mm) |",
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


def _legend_below(fig: Any, axes: list[Any]) -> None:
    """One legend for the whole figure, below the panels (outside every axes); one entry per label."""
    entries: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            entries.setdefault(label, handle)
    if entries:
        fig.legend(
            list(entries.values()),
            list(entries),
            loc="lower center",
            ncol=min(len(entries), 3),
            fontsize=8,
            frameon=False,
        )
        fig.tight_layout(rect=(0.0, 0.06 * math.ceil(len(entries) / 3), 1.0, 1.0))
    else:
        fig.tight_layout()


def _save(fig: Any, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)


def _valid_span(fields: np.ndarray, values: Sequence[float | None]) -> tuple[float, float] | None:
    """The field range over which a curve has valid points (None: fewer than two, no line to draw)."""
    valid = [b for b, v in zip(fields, values) if v is not None and math.isfinite(v)]
    return (min(valid), max(valid)) if len(valid) >= 2 else None


def _mm_tuple(values: Sequence[float] | None) -> str:
    return "n/a" if values is None else "(" + ", ".join(f"{v * 1e3:.1f}" for v in values) + ")"


def plot_fig8(report: AnalysisReport, path: Path) -> None:
    """Measured tip deflection of each single-segment trial and each model, against field.

    A model with no valid point in the range (outside its validity everywhere) gets no line and no
    legend entry; the Markdown table says n/a for it.
    """
    singles = [t for t in report.trials if t.is_single]
    fig, axes = _figure(len(singles), 5.0, 4.2)
    if not singles:
        axes[0].text(0.5, 0.5, "no single-segment trial in these bags", ha="center", va="center")
        axes[0].set_axis_off()
    for ax, t in zip(axes, singles):
        fields = np.array([w.field_tesla for w in t.setpoints]) * 1e3
        tips = np.array([np.nan if w.tip_dx_m is None else w.tip_dx_m for w in t.setpoints]) * 1e3
        ax.plot(fields, tips, "ko", label="measured tip (vision)")
        curves = report.fig8_dense.get(t.trial_id, {})
        dense = np.array(curves.get("field_tesla", []), dtype=float)
        left_out = []
        for name, values in curves.items():
            if name == "field_tesla":
                continue
            span = _valid_span(dense * 1e3, values)
            # a curve valid over a sliver of the range would be a legend entry with no line to see
            if span is None or span[1] - span[0] < 0.1 * float(np.ptp(dense * 1e3)):
                left_out.append(name if span is None else f"{name} (valid {span[0]:+.1f}…{span[1]:+.1f} mT)")
                continue
            tip_mm = np.array([np.nan if v is None else v for v in values], dtype=float) * 1e3
            ax.plot(dense * 1e3, tip_mm, "-", label=f"{name} model, tip")
        if left_out:
            ax.text(
                0.02,
                0.02,
                f"not drawn, outside its validity: {', '.join(left_out)}",
                transform=ax.transAxes,
                fontsize=7,
                color="0.4",
            )
        ax.set_xlabel("field (mT)")
        ax.set_ylabel("tip deflection dx (mm)")
        ax.set_title(f"single segment ({t.trial_id}): tip dx against field", fontsize=9)
        ax.grid(True, alpha=0.3)
    _legend_below(fig, axes)
    _save(fig, path)


def _fig9_title(t: Any) -> str:
    field = "n/a" if t.field_tesla is None else f"{t.field_tesla * 1e3:+.0f} mT"
    return (
        f"{t.scenario or 'custom'}: request {_mm_tuple(t.requested_dx_m)} mm at {field}\n"
        f"measured: raw MAPE {_pct(t.mape_raw)}, normalised {_pct(t.mape_normalised)}"
    )


def plot_fig9(report: AnalysisReport, path: Path) -> None:
    """Requested, designed and measured shapes of each scenario: centrelines and core centroids (mm).

    Each panel's title names the request, its field and the measured MAPE; one legend below the panels.
    """
    shape = report.shape_trials
    fig, axes = _figure(len(shape), 3.4, 5.4)
    if not shape:
        axes[0].text(0.5, 0.5, "no shape scenario in these bags", ha="center", va="center")
        axes[0].set_axis_off()
    for ax, t in zip(axes, shape):
        centreline = report.fig9_centrelines.get(t.trial_id)
        model = t.verified_by or "model"
        if centreline is not None:
            line = np.asarray(centreline)
            ax.plot(line[:, 0] * 1e3, line[:, 1] * 1e3, "b-", lw=1.5, label="design: centreline by its model")
        if t.shape_xy_m is not None:
            ax.plot(
                np.array(t.shape_xy_m[0]) * 1e3,
                np.array(t.shape_xy_m[1]) * 1e3,
                "g--",
                lw=1,
                label="plant's centreline (ground truth)",
            )
        poi_y = None
        if t.measured_y_m is not None:
            poi_y = np.array(t.measured_y_m)
        elif t.requested_dx_m is not None and report.core_centres_m:
            poi_y = -np.array(report.core_centres_m)[: len(t.requested_dx_m)]
        for values, style, label in (
            (t.requested_dx_m, "rs", "requested core centroids"),
            (t.numerical_dx_m, "b^", "design: core centroids by its model"),
            (t.measured_dx_m, "ko", "measured core centroids (vision)"),
        ):
            if values is not None and poi_y is not None and len(values) == len(poi_y):
                ax.plot(np.array(values) * 1e3, poi_y * 1e3, style, mfc="none", ms=8, label=label)
        ax.axvline(0.0, color="0.7", lw=0.8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(_fig9_title(t) + (f"\ndesign verified by {model}" if t.verified_by else ""), fontsize=8)
    _legend_below(fig, axes)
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
