"""The `tentacle` command: one entry point for the lab's operator tasks.

Each command lives in its own module and is imported only when it runs (``COMMANDS``); the module
named there holds its options (``tentacle COMMAND --help``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable


def _predict(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="tentacle predict", description="Forward statics of one design.")
    parser.add_argument(
        "--model",
        default="auto",
        help="linear, elastica, multifidelity (elastica + fem3d correction), fem2d, fem3d or auto (default)",
    )
    parser.add_argument(
        "--phi-deg", nargs="+", type=float, required=True, help="magnetisation angle per segment, degrees"
    )
    parser.add_argument(
        "--field-mt", type=float, default=None, help="signed field along -y in mT (default: the scene's)"
    )
    parser.add_argument(
        "--field-angle-deg",
        type=float,
        default=0.0,
        help="field direction, degrees counter-clockwise from -y (0: one-axis; 90: along +x)",
    )
    parser.add_argument(
        "--scene",
        default="tentacle",
        metavar="NAME|FILE",
        help="a scene of config/scenes/ (tentacle, single, paper_strip, ...) or a scene file",
    )
    parser.add_argument(
        "--tolerance",
        type=float,
        default=0.02,
        help="for --model auto: allowed error as a fraction of the largest deflection",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    from tentacle_core.physics import InputError
    from tentacle_core.physics.auto import predict
    from tentacle_core.physics.field import FieldVector
    from tentacle_core.scene import SceneError, load_scene

    try:
        scene = load_scene(args.scene)
        field_tesla = scene.default_field_tesla if args.field_mt is None else args.field_mt * 1e-3
        phi = [math.radians(a) for a in args.phi_deg]
        field = FieldVector(field_tesla, math.radians(args.field_angle_deg))
        result, reason = predict(scene, phi, field, model=args.model, tolerance_fraction=args.tolerance)
    except (InputError, SceneError) as exc:
        print(f"tentacle predict: {exc}", file=sys.stderr)
        return 2
    out = result.to_json()
    # per-node arrays (warm-start angles, mesh) are for programs, not for a one-line answer
    out["diagnostics"] = {k: v for k, v in out["diagnostics"].items() if not (isinstance(v, list) and len(v) > 8)}
    out["model_reason"] = reason
    out["field_tesla"] = field_tesla
    out["field_angle_rad"] = math.radians(args.field_angle_deg)
    out["scene"] = scene.name
    out["phi_rad"] = phi
    if args.json:
        print(json.dumps(out))
    else:
        print(f"model: {result.model} ({reason})")
        angle = f" at {args.field_angle_deg:g} deg" if args.field_angle_deg else ""
        print(
            f"field: {field_tesla * 1e3:+.2f} mT{angle}   status: {result.status}   "
            f"converged: {result.converged}   stable: {result.stable}   time: {result.solve_time_s * 1e3:.1f} ms"
        )
        for k, (dx, dy) in enumerate(zip(result.dx_m, result.dy_m)):
            print(
                f"  segment {k + 1}: phi {args.phi_deg[k]:7.1f} deg   dx {dx * 1e3:+8.3f} mm   dy {dy * 1e3:+8.3f} mm"
            )
        print(f"  tip dx {result.tip_dx_m * 1e3:+.3f} mm")
        if result.message:
            print(f"note: {result.message}")
    return 0 if result.valid else 1


def _lazy(module: str, function: str = "main") -> Callable[[list[str]], int]:
    def run(argv: list[str]) -> int:
        import importlib

        return int(getattr(importlib.import_module(module), function)(argv) or 0)

    return run


COMMANDS: dict[str, tuple[Callable[[list[str]], int], str]] = {
    "up": (_lazy("tentacle_lab.launcher"), "start the node graph (config/lab.yaml)"),
    "predict": (_predict, "forward statics of one design"),
    "design": (_lazy("tentacle_lab.design_client"), "ask the running design service for a design"),
    "trial": (_lazy("tentacle_lab.trial"), "run a recorded trial on the lab"),
    "analyze": (_lazy("tentacle_lab.analyze"), "report (Table I, MAPE, Fig. 8/9) from trial bags"),
    "replay": (_lazy("tentacle_lab.replay", "replay_main"), "republish a bag's topics"),
    "record": (_lazy("tentacle_lab.recorder", "record_main"), "record topics into a bag"),
    "bag": (_lazy("tentacle_lab.bag_tool"), "repair a damaged bag, or show what a bag holds"),
    "view": (_lazy("tentacle_lab.viewer"), "serve the lab to Foxglove (ws://127.0.0.1:8765)"),
    "calibrate": (_lazy("tentacle_lab.calibrate"), "fit the rod model (and the rig: clamp, tip mass) to trial bags"),
    "campaign": (_lazy("tentacle_lab.campaign"), "rounds of design, trial, calibration and redesign on the lab"),
    "demo": (_lazy("tentacle_lab.demo"), "the simulated lab end to end: trials, report, charts (make demo)"),
    "paper": (_lazy("tentacle_lab.paper"), "the paper reproduced offline, its experiment predicted"),
    "measure": (_lazy("tentacle_lab.measure"), "measure deflections on image files"),
    "coil": (_lazy("tentacle_lab.coil_check"), "coil check: identify the supplies, read back, a 1 mT test ramp"),
}


#: every command's exit status (docs/contract.md): done, the request could not be met, bad input
EXIT_DONE, EXIT_NOT_MET, EXIT_BAD_INPUT = 0, 1, 2


def usage() -> str:
    """The command list: one aligned line per command."""
    width = max(len(name) for name in COMMANDS)
    lines = [
        "usage: tentacle COMMAND [options]   (tentacle COMMAND --help for a command's options)",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {help_text}" for name, (_fn, help_text) in COMMANDS.items()]
    lines += [
        "",
        "exit status: 0 done, 1 the request could not be met, 2 bad input (130: interrupted)",
    ]
    return "\n".join(lines)


#: commands that talk to a running lab: each says which one first (``--domain N`` picks another)
LAB_CLIENTS = ("design", "trial", "campaign", "replay", "record", "view")


def _choose_lab(name: str, argv: list[str]) -> list[str]:
    """Take ``--domain N`` out of ``argv``, set the DDS environment, say which lab ``name`` talks to.

    An environment ``ROS_DOMAIN_ID`` wins over ``--domain`` (as in ROS); without either the domain is
    the running lab's of this checkout (``runs/lab.json``), else ``lab.domain`` of config/lab.yaml.

    Raises:
        ValueError: ``--domain`` without a valid domain.
    """
    import os

    from tentacle_ros.dds import check_domain, configure_environment, lab_description

    rest, domain = list(argv), None
    if "--domain" in rest:
        i = rest.index("--domain")
        if i + 1 >= len(rest):
            raise ValueError("--domain needs a ROS domain id (0..232)")
        domain = check_domain(rest[i + 1], "--domain")
        del rest[i : i + 2]
    note = ""
    if domain is not None:
        if os.environ.get("ROS_DOMAIN_ID", "").strip() not in ("", str(domain)):
            note = f" (ROS_DOMAIN_ID of the environment wins over --domain {domain})"
        else:
            os.environ["ROS_DOMAIN_ID"] = str(domain)
    configure_environment()
    print(f"tentacle {name}: talking to {lab_description()}{note}", file=sys.stderr)
    return rest


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), file=sys.stdout if argv else sys.stderr)
        return EXIT_DONE if argv else EXIT_BAD_INPUT
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"tentacle: unknown command '{name}' (expected one of {', '.join(COMMANDS)})", file=sys.stderr)
        return EXIT_BAD_INPUT
    if name in LAB_CLIENTS and not any(a in ("-h", "--help") for a in rest):
        try:
            rest = _choose_lab(name, rest)
        except ValueError as exc:
            print(f"tentacle {name}: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    try:
        return COMMANDS[name][0](rest)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `tentacle analyze … | head`: the reader left, nothing is wrong
        sys.stderr.close()
        return 0
    except Exception as exc:
        # rclpy's refusal of an option that neither the command nor ROS knows (`tentacle view --bogus`);
        # matched by name so that this dispatcher does not import rclpy
        if type(exc).__name__ == "UnknownROSArgsError":
            print(f"tentacle {name}: unknown option(s) {exc} (tentacle {name} --help)", file=sys.stderr)
            return EXIT_BAD_INPUT
        raise


if __name__ == "__main__":
    sys.exit(main())
