"""`tentacle calibrate BAG... [--json] [--out FILE]`: fit the model to what the lab's tentacles did.

Reads the vision's settled deflections at every recorded field of every trial bag, fits
``moment_scale`` (Br x field gain x cos twist: one product), ``modulus_scale``, the cores' mean
length and each tentacle's own angle offsets and core moments (:mod:`tentacle_core.analysis.calibrate`),
prints the estimates with their standard errors, and with ``--out`` writes a calibrated scene file
that ``tentacle predict --scene FILE``, the design node (``scene_file``) and the analysis load.
No running lab is needed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any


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
        f"  residual RMS {result.residual_rms_m * 1e3:.4f} mm, max {result.residual_max_m * 1e3:.4f} mm; "
        f"{result.n_parameters} parameters, {result.n_solves} batched solves, {result.fit_time_s:.2f} s",
    ]
    for label, offsets in result.angle_offsets_rad.items():
        errs = result.angle_offsets_stderr_rad.get(label, [])
        text = ", ".join(pm(math.degrees(v), math.degrees(e), digits=2) for v, e in zip(offsets, errs))
        lines.append(f"  {label}: angle offsets {text} deg (this tentacle only)")
    for warning in result.warnings:
        lines.append(f"  WARNING: {warning}")
    return "\n".join(lines)


def run(bags: list[str], scene: str | None = None, out: str | None = None) -> tuple[Any, Path | None]:
    """Calibrate from ``bags``; write the scene file to ``out`` when given. Returns (result, path)."""
    from tentacle_core.analysis.calibrate import calibrate, data_from_bags, write_scene_file
    from tentacle_core.scene import load_scene

    data = data_from_bags(bags, scene)
    nominal = load_scene(data.scene_spec)
    result = calibrate(data, nominal)
    path = write_scene_file(out, nominal, result, [str(b) for b in bags]) if out else None
    return result, path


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
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    from tentacle_core.analysis.calibrate import CalibrationError
    from tentacle_core.analysis.compute import AnalysisError
    from tentacle_core.bags import BagError
    from tentacle_core.scene import SceneError

    try:
        result, path = run(args.bags, args.scene, args.out)
    except (CalibrationError, AnalysisError, BagError, SceneError) as exc:
        print(f"tentacle calibrate: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({**result.to_json(), "scene_file": str(path) if path else None}))
    else:
        print(format_result(result))
        if path:
            print(f"calibrated scene written to {path}")
    return 0 if result.success else 1
