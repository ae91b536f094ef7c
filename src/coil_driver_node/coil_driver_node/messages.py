"""Conversions from the controller's :class:`CoilSnapshot` to the driver's ROS messages.

``/coil_driver/field`` carries the field VECTOR in ``tentacle_base``: ``magnetic_field.x`` = Bx,
``.y`` = By, ``.z`` = Bz (tesla). The signed scalar ``field_tesla`` is ``-magnetic_field.y``
(positive points from clamp to tip); the in-plane angle (docs/contract.md, counter-clockwise from -y) is
``atan2(Bx, -By)``. A one-axis coil makes (0, -field_tesla, 0). The covariance is the model's
uncertainty: each axis's read-back noise and field-constant calibration, and across each axis also
its largest transverse field over the tentacle (Biot–Savart, computed at start).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import MagneticField

from tentacle_core.coil.controller import CoilSnapshot
from tentacle_msgs.msg import CoilState
from tentacle_ros.diagnostics import ERROR, OK, WARN, build_status


def field_message(snap: CoilSnapshot, frame_id: str, stamp: Any) -> MagneticField:
    """sensor_msgs/MagneticField (T) of the measured field vector."""
    msg = MagneticField()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    b = snap.field_vector_tesla
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = float(b[0]), float(b[1]), float(b[2])
    msg.magnetic_field_covariance = [float(v) for v in snap.field_covariance_t2.reshape(9)]
    return msg


def state_message(
    snap: CoilSnapshot, frame_id: str, stamp: Any, lifecycle: str, backend: str, axis_names: Sequence[str]
) -> CoilState:
    """tentacle_msgs/CoilState: what the coil is doing, as read back."""
    msg = CoilState(
        field_tesla=snap.field_tesla,
        setpoint_tesla=snap.setpoint_tesla,
        target_tesla=snap.target_tesla,
        current_a=snap.current_a,
        voltage_v=snap.voltage_v,
        temperature_c=snap.temperature_c,
        enabled=snap.enabled,
        fault=bool(snap.fault_reason),
        fault_reason=snap.fault_reason,
        lifecycle_state=lifecycle,
        backend=backend,
        field_vector_tesla=[float(v) for v in snap.field_vector_tesla],
        setpoint_vector_tesla=[float(v) for v in snap.setpoint_vector_tesla],
        target_vector_tesla=[float(v) for v in snap.target_vector_tesla],
        axis_names=list(axis_names),
        axis_current_a=list(snap.currents_a),
        axis_voltage_v=list(snap.voltages_v),
        axis_temperature_c=list(snap.temperatures_c),
        total_power_w=snap.total_power_w,
        hold_remaining_s=snap.hold_remaining_s,
    )
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    return msg


def diagnostic_statuses(
    snap: CoilSnapshot,
    lifecycle: str,
    backend: str,
    last_rejection: str,
    uniformity: Sequence[Mapping[str, float]],
    axis_names: Sequence[str],
    max_hold_s: float,
    axis_faults: Sequence[str] = (),
) -> list[DiagnosticStatus]:
    """The coil's health (ERROR when faulted, WARN when not active), its hold, and each axis's uniformity.

    ``axis_faults``: per axis, the backend's own reason ("" when healthy), as ``axis_<name>_fault``.
    """
    level = ERROR if snap.fault_reason else (OK if lifecycle == "active" else WARN)
    values: dict[str, Any] = {
        "field_tesla": snap.field_tesla,
        "setpoint_tesla": snap.setpoint_tesla,
        "current_a": snap.current_a,
        "voltage_v": snap.voltage_v,
        "temperature_c": snap.temperature_c,
        "enabled": snap.enabled,
        "total_power_w": snap.total_power_w,
        "backend": backend,
        "last_rejection": last_rejection,
        "max_hold_s": max_hold_s,
        "hold_remaining_s": snap.hold_remaining_s,
        "last_hold_end": snap.hold_message,
    }
    for i, name in enumerate(axis_names):
        values[f"axis_{name}_current_a"] = snap.currents_a[i]
        values[f"axis_{name}_temperature_c"] = snap.temperatures_c[i]
        if i < len(axis_faults):
            values[f"axis_{name}_fault"] = axis_faults[i]
    for name, b in zip("xyz", snap.field_vector_tesla):
        values[f"field_{name}_tesla"] = float(b)
    coil = build_status("coil_driver: coil", level, snap.fault_reason or lifecycle, values)
    statuses = [coil]
    for name, u in zip(axis_names, uniformity):
        deviation = u.get("region_max_rel_deviation", 0.0)
        label = "coil_driver: field uniformity" + ("" if len(axis_names) == 1 else f" ({name})")
        statuses.append(
            build_status(
                label,
                OK if deviation < 0.01 else WARN,
                f"max relative deviation {deviation * 100:.3f} % over the tentacle",
                u,
            )
        )
    return statuses
