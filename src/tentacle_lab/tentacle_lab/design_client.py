"""`tentacle design --dx-mm A B C [--field-mt F] [--fidelity fem3d [--verify]] [--json]`: ask the running
design service. ``--fidelity fem3d`` designs on the multi-fidelity model (elastica + a correction learned
from fem3d) and, with ``--verify``, checks the design in fem3d (service methods ``fem3d``, ``fem3d+verify``)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

SERVICE = "/tentacle_design/design"


def request_design(session: Any, desired_dx_m: list[float], field_tesla: float = 0.0, method: str = "",
                   publish: bool = False, timeout_s: float = 60.0) -> Any:
    """Call the design service through a :class:`~tentacle_ros.client.RosSession`."""
    from tentacle_msgs.srv import DesignTentacle

    request = DesignTentacle.Request(desired_dx=[float(v) for v in desired_dx_m], field_tesla=float(field_tesla),
                                     method=method, publish=publish)
    return session.call(DesignTentacle, SERVICE, request, timeout_s)


def response_to_dict(response: Any) -> dict[str, Any]:
    """The response as plain JSON data (SI units, as in the message)."""
    keys = ("success", "message", "phi", "predicted_dx", "verified_dx", "verified_by", "feasible", "stable",
            "solve_time_s", "grid_phi", "grid_predicted_dx", "error_mape", "scale", "min_field_tesla",
            "method_used", "alternative_phi")
    out = {}
    for key in keys:
        value = getattr(response, key)
        out[key] = [float(v) for v in value] if not isinstance(value, (str, bool, float, int)) else value
    return out


def format_table(desired_dx_m: list[float], response: Any) -> str:
    """A readable table: requested, predicted, verified (mm) and phi (deg) per segment."""
    if not response.success:
        return f"design failed: {response.message}"
    lines = [f"{'segment':>7} {'requested':>10} {'predicted':>10} {'verified':>10} {'phi':>8} {'grid phi':>9}",
             f"{'':>7} {'mm':>10} {'mm':>10} {'mm':>10} {'deg':>8} {'deg':>9}"]
    for k, r in enumerate(desired_dx_m):
        lines.append(
            f"{k + 1:>7} {r * 1e3:>10.3f} {response.predicted_dx[k] * 1e3:>10.3f} {response.verified_dx[k] * 1e3:>10.3f}"
            f" {math.degrees(response.phi[k]):>8.1f} {math.degrees(response.grid_phi[k]):>9.1f}"
        )
    lines.append(f"grid design's predicted dx: {', '.join(f'{v * 1e3:.3f}' for v in response.grid_predicted_dx)} mm")
    lines.append(f"feasible: {response.feasible}   stable: {response.stable}   verified by: {response.verified_by}"
                 f"   error: {response.error_mape * 100:.2f} % MAPE   method: {response.method_used}"
                 f"   time: {response.solve_time_s * 1e3:.0f} ms")
    if not response.feasible:
        lines.append(f"out of reach: best match up to scale x{response.scale:.3f}; "
                     + (f"reachable from {response.min_field_tesla * 1e3:.2f} mT" if response.min_field_tesla > 0
                        else "not reachable within the coil's limit"))
    n_alt = len(response.alternative_phi) // max(1, len(desired_dx_m))
    if n_alt:
        lines.append(f"{n_alt} other design(s) reach the same shape")
    if response.message:
        lines.append(f"note: {response.message}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tentacle design", description=__doc__)
    parser.add_argument("--dx-mm", nargs="+", type=float, required=True, help="desired dx per segment, mm")
    parser.add_argument("--field-mt", type=float, default=0.0, help="field in mT (0 = the node's default)")
    parser.add_argument("--method", default="", help="design method ('' = the node's default)")
    parser.add_argument("--fidelity", choices=("elastica", "fem3d"), default="elastica",
                        help="model the design is refined on: elastica (default) or fem3d (the multi-fidelity "
                             "model: fem3d accuracy at the elastica's speed)")
    parser.add_argument("--verify", action="store_true",
                        help="with --fidelity fem3d: verify the design in fem3d (seconds); without it the "
                             "predicted fem3d error is reported")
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
    desired = [v * 1e-3 for v in args.dx_mm]
    from tentacle_ros.client import RosSession, RosTimeout

    with RosSession("tentacle_design_cli") as session:
        try:
            response = request_design(session, desired, args.field_mt * 1e-3, args.method, args.publish, args.timeout)
        except RosTimeout as exc:
            print(f"tentacle design: {exc}", file=sys.stderr)
            return 3
    if args.json:
        print(json.dumps(response_to_dict(response)))
    else:
        print(format_table(desired, response))
    return 0 if response.success else 1
