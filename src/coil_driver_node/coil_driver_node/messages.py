"""Conversions from the controller's :class:`CoilSnapshot` to the driver's ROS messages.

``field_tesla`` is the signed component along -y (SPEC §1), so the MagneticField vector in
``tentacle_base`` is (0, -field_tesla, 0). Its covariance is the model's uncertainty: read-back noise
plus the field constant's calibration on every axis, and on x and z also the largest transverse
field the coil makes over the tentacle (from the Biot–Savart uniformity computed at start).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import MagneticField

from tentacle_core.coil.controller import CoilSnapshot
from tentacle_msgs.msg import CoilState
from tentacle_ros.diagnostics import ERROR, OK, WARN, build_status


def field_message(snap: CoilSnapshot, frame_id: str, stamp: Any, transverse_rel: float) -> MagneticField:
    """sensor_msgs/MagneticField (T) of the measured field."""
    msg = MagneticField()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.magnetic_field.y = -snap.field_tesla
    var = snap.field_variance_t2
    side = var + (transverse_rel * snap.field_tesla) ** 2
    msg.magnetic_field_covariance = [side, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, side]
    return msg


def state_message(snap: CoilSnapshot, frame_id: str, stamp: Any, lifecycle: str, backend: str) -> CoilState:
    """tentacle_msgs/CoilState: what the coil is doing, as read back."""
    msg = CoilState(
        field_tesla=snap.field_tesla, setpoint_tesla=snap.setpoint_tesla, target_tesla=snap.target_tesla,
        current_a=snap.current_a, voltage_v=snap.voltage_v, temperature_c=snap.temperature_c,
        enabled=snap.enabled, fault=bool(snap.fault_reason), fault_reason=snap.fault_reason,
        lifecycle_state=lifecycle, backend=backend,
    )
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    return msg


def diagnostic_statuses(
    snap: CoilSnapshot, lifecycle: str, backend: str, last_rejection: str, uniformity: Mapping[str, float]
) -> list[DiagnosticStatus]:
    """The coil's health (ERROR when faulted, WARN when not active) and the field uniformity."""
    level = ERROR if snap.fault_reason else (OK if lifecycle == "active" else WARN)
    coil = build_status("coil_driver: coil", level, snap.fault_reason or lifecycle, {
        "field_tesla": snap.field_tesla, "setpoint_tesla": snap.setpoint_tesla, "current_a": snap.current_a,
        "voltage_v": snap.voltage_v, "temperature_c": snap.temperature_c, "enabled": snap.enabled,
        "backend": backend, "last_rejection": last_rejection,
    })
    deviation = uniformity.get("region_max_rel_deviation", 0.0)
    uniform = build_status(
        "coil_driver: field uniformity", OK if deviation < 0.01 else WARN,
        f"max relative deviation {deviation * 100:.3f} % over the tentacle", uniformity,
    )
    return [coil, uniform]
