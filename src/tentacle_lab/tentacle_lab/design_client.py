"""`tentacle design --dx-mm A B C [--field-mt F] [--field-angle-deg A] [--fidelity fem3d [--verify]] [--json]`:
ask the running design service. Repeating ``--dx-mm A B C --field-mt F`` (and ``--field-angle-deg A``
per pair) asks for ONE tentacle that makes each shape at its field (a multi-shape design). ``--fidelity fem3d`` designs on the multi-fidelity model (elastica + a correction learned
from fem3d) and, with ``--verify``, checks the design in fem3d (service methods ``fem3d``, ``fem3d+verify``).
Every design reports the raw MAPE tentacles made with the scene's fabrication tolerances are expected
to show (p50, p90); the least sensitive of the designs that reach the request is returned unless
``--no-robust`` asks for the nearest solution."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

SERVICE = "/tentacle_design/design"


def request_design(
    session: Any,
    desired_dx_m: list[float],
    field_tesla: float = 0.0,
    method: str = "",
    publish: bool = False,
    timeout_s: float = 60.0,
    field_angle_rad: float = 0.0,
    field_tesla_per_shape: list[float] | None = None,
    field_angle_rad_per_shape: list[float] | None = None,
    robust: bool = True,
) -> Any:
    """Call the design service through a :class:`~tentacle_ros.client.RosSession`.

    With ``field_tesla_per_shape`` it is a multi-shape request: ``desired_dx_m`` then holds every
    shape, flattened shape by shape. ``robust=False`` asks for the nearest solution instead of the
    design least sensitive to fabrication.
    """
    from tentacle_msgs.srv import DesignTentacle

    request = DesignTentacle.Request(
        desired_dx=[float(v) for v in desired_dx_m],
        field_tesla=float(field_tesla),
        method=method,
        publish=publish,
        field_angle_rad=float(field_angle_rad),
        field_tesla_per_shape=[float(b) for b in field_tesla_per_shape or []],
        field_angle_rad_per_shape=[float(a) for a in field_angle_rad_per_shape or []],
        no_robust=not robust,
    )
    return session.call(DesignTentacle, SERVICE, request, timeout_s)


def response_to_dict(response: Any) -> dict[str, Any]:
    """The response as plain JSON data (SI units, as in the message).

    ``success`` is true only for a design that makes the request (``feasible``); ``designed`` says
    whether the solver returned a design at all (for an out-of-reach request: the nearest reachable
    shape's, which a trial may still make).
    """
    keys = (
        "success",
        "message",
        "phi",
        "predicted_dx",
        "verified_dx",
        "verified_by",
        "feasible",
        "stable",
        "solve_time_s",
        "grid_phi",
        "grid_predicted_dx",
        "error_mape",
        "scale",
        "min_field_tesla",
        "method_used",
        "alternative_phi",
        "n_shapes",
        "error_max_per_shape",
        "error_mape_per_shape",
        "error_max",
        "feasible_per_shape",
        "limiting_shape",
        "path_stable",
        "path_message",
        "expected_raw_mape_p50",
        "expected_raw_mape_p90",
        "expected_dx_sigma_m",
        "expected_raw_mape_p50_per_shape",
        "expected_raw_mape_p90_per_shape",
        "expected_method",
        "robust",
        "alternative_expected_raw_mape_p50",
    )
    out: dict[str, Any] = {}
    for key in keys:
        value = getattr(response, key)
        if isinstance(value, (str, bool, float, int)):
            out[key] = value
        elif key == "feasible_per_shape":
            out[key] = [bool(v) for v in value]
        else:
            out[key] = [float(v) for v in value]
    out["designed"] = bool(response.success)
    out["success"] = bool(response.success and response.feasible)
    return out


def _mm(values: Any) -> str:
    return "(" + ", ".join(f"{v * 1e3:.2f}" for v in values) + ") mm"


def out_of_reach_line(desired_dx_m: list[float], field_tesla: float, response: Any) -> str:
    """One line for an out-of-reach request: how far the nearest reachable shape misses, and what would
    reach it (a smaller copy of the shape, a stronger field); '' for a feasible design.

    Args:
        desired_dx_m: the request, m per segment.
        field_tesla: the field it was asked at (0: the design node's default).
        response: the design service's response.
    """
    if response.feasible or not response.success:
        return ""
    k = len(response.phi)
    verified = list(response.verified_dx)[:k]
    miss_m = max((abs(v - r) for v, r in zip(verified, desired_dx_m)), default=math.nan)
    field = f"{field_tesla * 1e3:+.1f} mT" if field_tesla else "the default field"
    text = (
        f"{_mm(desired_dx_m[:k])} is out of reach at {field}: the tentacle cannot make that shape at this field; "
        f"nearest reachable {_mm(verified)} (misses by up to {miss_m * 1e3:.2f} mm)"
    )
    if math.isfinite(response.scale) and response.scale > 1.0:
        text += f"; the shape at 1/{response.scale:.2f} of its size is reachable"
    if response.min_field_tesla:
        text += f"; the full shape at {abs(response.min_field_tesla) * 1e3:.0f} mT"
    else:
        text += "; no field up to the coil's limit makes the full shape"
    return text


def expected_line(response: Any) -> str:
    """What tentacles made to this design will show (the scene's fabrication tolerances); '' if unknown."""
    p50, p90 = float(response.expected_raw_mape_p50), float(response.expected_raw_mape_p90)
    if not (math.isfinite(p50) and math.isfinite(p90)):
        return ""
    sigma = ", ".join(f"{v * 1e3:.3f}" for v in response.expected_dx_sigma_m)
    choice = "least sensitive design" if response.robust else "nearest solution (--no-robust)"
    text = (
        f"expected on made tentacles: raw MAPE p50 {100 * p50:.1f} %, p90 {100 * p90:.1f} %; "
        f"dx spread (1 sigma) {sigma} mm [{choice}, {response.expected_method}]"
    )
    others = [v for v in response.alternative_expected_raw_mape_p50 if math.isfinite(v)]
    if others:
        text += f"; the {len(others)} other design(s): p50 {100 * min(others):.1f} to {100 * max(others):.1f} %"
    return text


def format_multishape(
    desired_dx_m: list[float], fields_tesla: list[float], angles_rad: list[float], response: Any
) -> str:
    """One block per shape (requested and verified, mm), then the set's answer."""
    if not response.success:
        return f"design failed: {response.message}"
    k = len(response.phi)
    lines = [
        "phi (deg): "
        + ", ".join(f"{math.degrees(p):.1f}" for p in response.phi)
        + "   nearest grid: "
        + ", ".join(f"{math.degrees(p):.1f}" for p in response.grid_phi)
    ]
    for j, b in enumerate(fields_tesla):
        angle = f" at {math.degrees(angles_rad[j]):g} deg" if angles_rad and angles_rad[j] else ""
        rows = slice(j * k, (j + 1) * k)
        lines.append(
            f"shape {j + 1} at {b * 1e3:+.2f} mT{angle}: requested "
            + ", ".join(f"{v * 1e3:.3f}" for v in desired_dx_m[rows])
            + " mm, verified "
            + ", ".join(f"{v * 1e3:.3f}" for v in response.verified_dx[rows])
            + f" mm, max error {response.error_max_per_shape[j] * 1e3:.3f} mm, "
            f"{response.error_mape_per_shape[j] * 100:.2f} % MAPE"
        )
    lines.append(
        f"feasible: {response.feasible}   stable at every field: {response.stable}   "
        f"field path: {'ok' if response.path_stable else 'NOT ok'}   worst error: "
        f"{response.error_max * 1e3:.3f} mm   method: {response.method_used}   "
        f"time: {response.solve_time_s * 1e3:.0f} ms"
    )
    if not response.feasible and response.limiting_shape >= 0:
        lines.append(f"limiting pair: shape {response.limiting_shape + 1}")
    if expected_line(response):
        lines.append(expected_line(response))
    if response.message:
        lines.append(f"note: {response.message}")
    if response.path_message and not response.path_stable:
        lines.append(f"field path: {response.path_message}")
    return "\n".join(lines)


def format_table(desired_dx_m: list[float], response: Any, field_tesla: float = 0.0) -> str:
    """A readable table: requested, predicted, verified (mm) and phi (deg) per segment."""
    if not response.success:
        return f"design failed: {response.message}"
    lines = [
        f"{'segment':>7} {'requested':>10} {'predicted':>10} {'verified':>10} {'phi':>8} {'grid phi':>9}",
        f"{'':>7} {'mm':>10} {'mm':>10} {'mm':>10} {'deg':>8} {'deg':>9}",
    ]
    for k, r in enumerate(desired_dx_m):
        lines.append(
            f"{k + 1:>7} {r * 1e3:>10.3f} {response.predicted_dx[k] * 1e3:>10.3f} {response.verified_dx[k] * 1e3:>10.3f}"
            f" {math.degrees(response.phi[k]):>8.1f} {math.degrees(response.grid_phi[k]):>9.1f}"
        )
    lines.append(f"grid design's predicted dx: {', '.join(f'{v * 1e3:.3f}' for v in response.grid_predicted_dx)} mm")
    lines.append(
        f"feasible: {response.feasible}   stable: {response.stable}   verified by: {response.verified_by}"
        f"   error: {response.error_mape * 100:.2f} % MAPE   method: {response.method_used}"
        f"   time: {response.solve_time_s * 1e3:.0f} ms"
    )
    if not response.feasible:
        lines.append(out_of_reach_line(desired_dx_m, field_tesla, response))
    n_alt = len(response.alternative_phi) // max(1, len(desired_dx_m))
    if n_alt:
        lines.append(f"{n_alt} other design(s) reach the same shape")
    if expected_line(response):
        lines.append(expected_line(response))
    if response.message:
        lines.append(f"note: {response.message}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tentacle design", description=__doc__)
    parser.add_argument(
        "--dx-mm",
        nargs="+",
        type=float,
        required=True,
        action="append",
        help="desired dx per segment, mm (repeat for a multi-shape design, one per --field-mt)",
    )
    parser.add_argument(
        "--field-mt",
        type=float,
        action="append",
        default=[],
        help="field in mT (0 or none = the node's default; one per --dx-mm for several shapes)",
    )
    parser.add_argument(
        "--field-angle-deg",
        type=float,
        action="append",
        default=[],
        help="field direction, degrees counter-clockwise from -y (one per pair, or none: 0)",
    )
    parser.add_argument("--method", default="", help="design method ('' = the node's default)")
    parser.add_argument(
        "--fidelity",
        choices=("elastica", "fem3d"),
        default="elastica",
        help="model the design is refined on: elastica (default) or fem3d (the multi-fidelity "
        "model: fem3d accuracy at the elastica's speed)",
    )
    parser.add_argument(
        "--verify",
        action="store_true",
        help="with --fidelity fem3d: verify the design in fem3d (seconds); without it the "
        "predicted fem3d error is reported",
    )
    parser.add_argument(
        "--no-robust",
        action="store_true",
        help="return the nearest solution, not the design least sensitive to fabrication (the scene's "
        "fabrication tolerances); both report the expected error on made tentacles",
    )
    parser.add_argument("--publish", action="store_true", help="latch the design for the plant")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the service")
    parser.add_argument("--json", action="store_true", help="print the response as one JSON object")
    args = parser.parse_args(argv)
    if args.fidelity == "fem3d":
        if args.method:
            parser.error("--fidelity fem3d chooses the method itself; drop --method")
        args.method = "fem3d+verify" if args.verify else "fem3d"
    elif args.verify:
        parser.error("--verify needs --fidelity fem3d (the default fidelity always verifies in the elastica)")
    n = len(args.dx_mm)
    if n > 1 and len(args.field_mt) != n:
        parser.error(f"{n} shapes (--dx-mm) need {n} --field-mt, one after each, got {len(args.field_mt)}")
    if n == 1 and len(args.field_mt) > 1:
        parser.error("one --field-mt per --dx-mm")
    if args.field_angle_deg and len(args.field_angle_deg) != n:
        parser.error(f"give --field-angle-deg once per shape ({n}) or not at all")
    if not all(math.isfinite(v) for v in [*(v for shape in args.dx_mm for v in shape), *args.field_mt]):
        parser.error("--dx-mm and --field-mt take finite numbers (no nan or inf)")
    desired = [v * 1e-3 for shape in args.dx_mm for v in shape]
    fields = [b * 1e-3 for b in args.field_mt]
    angles = [math.radians(a) for a in args.field_angle_deg]
    from tentacle_ros.client import RosSession, RosTimeout

    with RosSession("tentacle_design_cli", events=True) as session:
        try:
            if n > 1:
                response = request_design(
                    session,
                    desired,
                    0.0,
                    args.method,
                    args.publish,
                    args.timeout,
                    field_tesla_per_shape=fields,
                    field_angle_rad_per_shape=angles,
                    robust=not args.no_robust,
                )
            else:
                response = request_design(
                    session,
                    desired,
                    fields[0] if fields else 0.0,
                    args.method,
                    args.publish,
                    args.timeout,
                    field_angle_rad=angles[0] if angles else 0.0,
                    robust=not args.no_robust,
                )
        except RosTimeout as exc:
            print(f"tentacle design: {exc}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(response_to_dict(response)))
    elif n > 1:
        print(format_multishape(desired, fields, angles, response))
    else:
        print(format_table(desired, response, fields[0] if fields else 0.0))
    # 0 only for a design that makes the request; an out-of-reach one (the nearest shape) is 1
    return 0 if response.success and response.feasible else 1
