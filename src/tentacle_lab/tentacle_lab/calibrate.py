"""`tentacle calibrate BAG... [--json] [--out FILE] [--correction-out FILE]`: fit the model to what the lab's tentacles did.

Reads the vision's settled deflections at every recorded field of every trial bag, fits
``moment_scale`` (Br x field gain x cos twist: one product), ``modulus_scale``, the cores' mean
length, the rig's clamp compliance and tip mass (where the identification ramps identify them) and
each tentacle's own angle offsets and core moments (:mod:`tentacle_core.analysis.calibrate`),
prints the estimates with their standard errors, and with ``--out`` writes a calibrated scene file
that ``tentacle predict --scene FILE``, the design node (``scene_file``) and the analysis load.
``--correction-out`` also learns what the calibrated model still misses on these bags
(:mod:`tentacle_core.analysis.residual`, scored on trials held out) for the design node's
``correction_file``. No running lab is needed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any


def angle_spread_line(result: Any) -> str:
    """The spread of the made angles (the designs' fabrication tolerance), or why there is none."""
    sigma, err = getattr(result, "angle_sigma_rad", math.nan), getattr(result, "angle_sigma_rad_stderr", math.nan)
    if not math.isfinite(sigma):
        return "  angle spread  not measured (needs the angle offsets of 3 tentacles or more): the scene's is kept"
    return (
        f"  angle spread  {math.degrees(sigma):.2f} +- {math.degrees(err):.2f} deg (1 sigma over the tentacles; "
        "written as fabrication.angle_sigma_deg: the robust design uses it)"
    )


def format_result(result: Any) -> str:
    """A readable summary of a :class:`~tentacle_core.analysis.calibrate.CalibrationResult`."""

    def pm(value: float, err: float, scale: float = 1.0, digits: int = 4) -> str:
        e = "n/a" if not math.isfinite(err) else f"{err * scale:.{digits}f}"
        return f"{value * scale:.{digits}f} +- {e}"

    lines = [
        f"calibration of scene '{result.scene_name}' from {result.n_tentacles} tentacle(s), "
        f"{result.n_field_levels} field level(s), {result.n_residuals} measured values",
        f"  moment_scale  {pm(result.moment_scale, result.moment_scale_stderr)}   (Br x field gain x cos twist)",
        f"  modulus_scale {pm(result.modulus_scale, result.modulus_scale_stderr)}",
        f"  core length   {pm(result.core_length_m, result.core_length_m_stderr, 1e3, 3)} mm",
        f"  clamp compliance {pm(result.clamp_compliance_rad_per_nm, result.clamp_compliance_rad_per_nm_stderr, 1, 1)} "
        "rad/(N m)   (0: rigid or not identifiable, see the warnings)",
        f"  tip mass      {pm(result.tip_mass_kg, result.tip_mass_kg_stderr, 1e6, 3)} mg",
        f"  residual RMS {result.residual_rms_m * 1e3:.4f} mm, max {result.residual_max_m * 1e3:.4f} mm; "
        f"{result.n_parameters} parameters, {result.n_solves} batched solves, {result.fit_time_s:.2f} s",
    ]
    for label, offsets in result.angle_offsets_rad.items():
        errs = result.angle_offsets_stderr_rad.get(label, [])
        text = ", ".join(pm(math.degrees(v), math.degrees(e), digits=2) for v, e in zip(offsets, errs))
        lines.append(f"  {label}: angle offsets {text} deg (this tentacle only)")
    lines.append(angle_spread_line(result))
    for warning in result.warnings:
        lines.append(f"  WARNING: {warning}")
    return "\n".join(lines)


def run(
    bags: list[str], scene: str | None = None, out: str | None = None, correction_out: str | None = None
) -> tuple[Any, Path | None, dict[str, Any] | None]:
    """Calibrate from ``bags``; write the scene file to ``out`` and the learned correction to
    ``correction_out`` when given. Returns (result, scene path, correction summary)."""
    from tentacle_core.analysis.calibrate import calibrate, calibrated_scene, data_from_bags, write_scene_file
    from tentacle_core.analysis.residual import correction_summary, learn_correction
    from tentacle_core.scene import load_scene

    data = data_from_bags(bags, scene)
    nominal = load_scene(data.scene_spec)
    result = calibrate(data, nominal)
    path = write_scene_file(out, nominal, result, [str(b) for b in bags]) if out else None
    summary = None
    if correction_out:
        correction = learn_correction(data, calibrated_scene(nominal, result))
        correction.write(correction_out)
        summary = {**correction_summary(correction), "file": str(correction_out)}
    return result, path, summary


def format_correction(summary: dict[str, Any]) -> str:
    """The learned correction's figures, held-out score first."""
    held = summary["held_out"]
    score = (
        f"on held-out trials it removes {100 * held['closed_fraction']:.0f} % of the calibrated model's miss "
        f"({1e6 * held['gap_rms_m']:.1f} -> {1e6 * held['remaining_rms_m']:.1f} um RMS), truth within 2 sigma "
        f"{100 * held['coverage_2sigma']:.0f} % of the time"
        if held.get("scored")
        else f"not scored: {held.get('reason')}"
    )
    return (
        f"learned correction from {summary['n_setpoints']} setpoints of {summary['n_trials']} trial(s) "
        f"written to {summary['file']}: {score}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tentacle calibrate", description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+", help="trial bag folders (shape trials; an identification ramp helps)")
    parser.add_argument(
        "--scene",
        default=None,
        metavar="NAME|FILE",
        help="the nominal scene the designs were made in (default: the one the bags name)",
    )
    parser.add_argument("--out", default=None, metavar="FILE", help="write the calibrated scene file here")
    parser.add_argument(
        "--correction-out",
        default=None,
        metavar="FILE",
        help="also learn what the calibrated model still misses on these bags and write it here (JSON)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    from tentacle_core.analysis.calibrate import CalibrationError
    from tentacle_core.analysis.compute import AnalysisError
    from tentacle_core.analysis.residual import CorrectionError
    from tentacle_core.bags import BagError
    from tentacle_core.scene import SceneError

    try:
        result, path, correction = run(args.bags, args.scene, args.out, args.correction_out)
    except (CalibrationError, AnalysisError, BagError, SceneError, CorrectionError) as exc:
        print(f"tentacle calibrate: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({**result.to_json(), "scene_file": str(path) if path else None, "correction": correction}))
    else:
        print(format_result(result))
        if path:
            print(f"calibrated scene written to {path}")
        if correction:
            print(format_correction(correction))
    return 0 if result.success else 1
