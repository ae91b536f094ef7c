"""``tentacle coil check``: is the coil supply wired and answering? Identify, read back, a 1 mT test ramp.

    tentacle coil check [--coil-config FILE] [--backend scpi] [--field-mt 1.0] [--dwell-s 0.5] [--json]

Runs without ROS and without the lab (stop ``tentacle up`` first: one program per supply). Steps:

1. **identify**: opens every axis's VISA resource (``backends.scpi`` of the coil file), checks
   ``*IDN?`` against the model, initialises it (reset, current mode, the coil file's compliance,
   0 A, output off);
2. **read back**: current, voltage and the error queue with the output off;
3. **test ramp**: for each axis in turn, the field ramps to ``--field-mt`` along that axis at the
   coil file's rate limit, dwells, and ramps back to zero; judged by the read-back current (within
   1 % of the setpoint) and by the winding's resistance V/I against the coil file's (within 15 %: a
   wrong coil, a loose lug or a shorted turn shows here);
4. the outputs are switched off and the links closed whatever happened.

Exit status 0 when every step passed, 1 when one failed (the report says which and why), 2 for a
bad command line or coil file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from tentacle_core.coil.backends import BackendError, UnknownBackendError, create_backend
from tentacle_core.coil.controller import SUCCEEDED, CoilController
from tentacle_core.coil.helmholtz import CoilConfigError, load_coil_config
from tentacle_core.coil.limits import GoalRejected

FIELD_TOLERANCE_REL = 0.01
RESISTANCE_TOLERANCE_REL = 0.15


def _identify(backend: Any) -> list[dict[str, Any]]:
    resources = getattr(backend, "links", None)
    identities = getattr(backend, "identities", None) or [backend.name] * backend.n_axes
    return [
        {
            "axis": axis.name,
            "resource": resources[i].resource if resources else backend.name,
            "idn": identities[i],
        }
        for i, axis in enumerate(backend.config.axes)
    ]


def _read_back(backend: Any) -> dict[str, Any]:
    reading = backend.poll(time.monotonic())
    return {
        "currents_a": list(reading.currents_a),
        "voltages_v": list(reading.voltages_v),
        "faults": list(reading.faults),
        "ok": not reading.faults,
    }


def _test_axis(controller: CoilController, index: int, field_tesla: float, dwell_s: float) -> dict[str, Any]:
    """Ramp to ``field_tesla`` along axis ``index``, hold, ramp back; the read-back against both."""
    config = controller.config
    axis = config.axes[index]
    vector = field_tesla * np.asarray(axis.direction, dtype=float)
    goal = controller.reserve([], dwell_s, 0.0, vector.tolist())
    run = controller.start(goal)
    samples: list[tuple[float, float]] = []
    deadline = time.monotonic() + 4.0 * field_tesla / controller.limits.max_rate_tesla_per_s + dwell_s + 10.0
    while not run.done and time.monotonic() < deadline:
        controller.step()
        if run.settled:
            m = controller.backend.last_reading
            samples.append((m.currents_a[index], m.voltages_v[index]))
        time.sleep(0.01)
    expected_a = field_tesla / axis.field_constant_tesla_per_a
    result: dict[str, Any] = {"axis": axis.name, "setpoint_tesla": field_tesla, "expected_current_a": expected_a}
    if run.phase != SUCCEEDED or not samples:
        result.update(ok=False, reason=run.message or "the ramp did not finish in time")
        return result
    current = float(np.mean([c for c, _ in samples]))
    voltage = float(np.mean([v for _, v in samples]))
    resistance = voltage / current if current else float("nan")
    nominal = axis.coil.resistance_at(controller.backend.last_reading.temperatures_c[index])
    field_error = abs(current - expected_a) / expected_a
    resistance_error = abs(resistance - nominal) / nominal
    reasons = []
    if field_error > FIELD_TOLERANCE_REL:
        reasons.append(f"read-back current {current:.4f} A is {field_error * 100:.2f} % off {expected_a:.4f} A")
    if not resistance_error <= RESISTANCE_TOLERANCE_REL:
        reasons.append(
            f"the winding measures {resistance:.2f} ohm (V/I) but the coil file says {nominal:.2f} ohm: "
            "check the wiring, the coil, or resistance_ohm"
        )
    result.update(
        measured_current_a=current,
        measured_field_tesla=current * axis.field_constant_tesla_per_a,
        field_error_rel=field_error,
        measured_voltage_v=voltage,
        resistance_ohm=resistance,
        coil_file_resistance_ohm=nominal,
        ok=not reasons,
        reason="; ".join(reasons),
    )
    back = controller.reserve([], 0.1, 0.0, [0.0, 0.0, 0.0])
    zero = controller.start(back)
    while not zero.done and time.monotonic() < deadline + 10.0:
        controller.step()
        time.sleep(0.01)
    return result


def check(config_file: str | None, backend_name: str, field_tesla: float, dwell_s: float) -> dict[str, Any]:
    """Run every step; the report (``ok`` is False with ``reason`` at the first step that failed)."""
    config = load_coil_config(config_file)
    report: dict[str, Any] = {"backend": backend_name, "coil_file": config_file or "config/coil.yaml"}
    try:
        backend = create_backend(backend_name, config)
    except BackendError as exc:
        report.update(ok=False, step="identify", reason=str(exc))
        return report
    controller = CoilController(config, backend)
    try:
        report["identify"] = _identify(backend)
        report["read_back"] = _read_back(backend)
        if not report["read_back"]["ok"]:
            report.update(ok=False, step="read back", reason="; ".join(report["read_back"]["faults"]))
            return report
        controller.activate()
        report["ramps"] = [_test_axis(controller, i, field_tesla, dwell_s) for i in range(len(config.axes))]
        failed = [r for r in report["ramps"] if not r["ok"]]
        report.update(
            ok=not failed,
            step="test ramp" if failed else "done",
            reason="; ".join(f"axis {r['axis']}: {r['reason']}" for r in failed),
        )
    except (BackendError, GoalRejected) as exc:
        report.update(ok=False, step=report.get("step", "test ramp"), reason=str(exc))
    finally:
        try:
            controller.ramp_to_zero(timeout_s=5.0, reason="coil check finished")
        except BackendError:
            pass
        backend.close()
        report["fault"] = controller.fault_reason
    if controller.fault_reason and report.get("ok"):
        report.update(ok=False, reason=controller.fault_reason)
    return report


def _print(report: dict[str, Any]) -> None:
    for ident in report.get("identify", []):
        print(f"identify  axis {ident['axis']}: {ident['idn']}  ({ident['resource']})")
    back = report.get("read_back")
    if back:
        print(
            f"read back currents {back['currents_a']} A, voltages {back['voltages_v']} V, faults {back['faults'] or 'none'}"
        )
    for ramp in report.get("ramps", []):
        if "measured_current_a" in ramp:
            print(
                f"ramp      axis {ramp['axis']}: {ramp['setpoint_tesla'] * 1e3:.2f} mT -> {ramp['measured_current_a']:.4f} A "
                f"({ramp['field_error_rel'] * 100:.2f} % off), {ramp['measured_voltage_v']:.3f} V, "
                f"R = {ramp['resistance_ohm']:.2f} ohm (file {ramp['coil_file_resistance_ohm']:.2f})"
            )
    print("coil check: OK" if report["ok"] else f"coil check FAILED at {report.get('step')}: {report.get('reason')}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="tentacle coil", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    run = sub.add_parser("check", help="identify, read back, a test ramp on every axis")
    run.add_argument("--coil-config", default=None, help="coil file (default config/coil.yaml)")
    run.add_argument("--backend", default="scpi", help="backend of the coil file to check (default scpi)")
    run.add_argument("--field-mt", type=float, default=1.0, help="test field, mT (default 1)")
    run.add_argument("--dwell-s", type=float, default=0.5, help="hold at the test field, s")
    run.add_argument("--json", action="store_true", help="print the report as one JSON object")
    args = parser.parse_args(argv)
    if not (0.0 < args.field_mt <= 5.0) or not (0.0 < args.dwell_s <= 60.0):
        print("tentacle coil check: --field-mt must be in (0, 5] and --dwell-s in (0, 60]", file=sys.stderr)
        return 2
    try:
        report = check(args.coil_config, args.backend, args.field_mt * 1e-3, args.dwell_s)
    except (CoilConfigError, UnknownBackendError) as exc:
        print(f"tentacle coil check: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
    else:
        _print(report)
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
