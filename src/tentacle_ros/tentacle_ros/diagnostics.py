"""A small ``/diagnostics`` publisher (diagnostic_updater is not available from PyPI wheels).

Usage in a node::

    self.diag = DiagnosticsPublisher(self, hardware_id="helmholtz_sim")
    self.diag.publish([build_status("coil_driver: coil", OK, "ok", {"field_mT": 5.0})])

:func:`build_status` is plain message construction (usable without a node); values are turned into
strings (floats with 6 significant digits, bools as ``true``/``false``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE

DIAGNOSTICS_TOPIC = "/diagnostics"


def format_value(value: Any) -> str:
    """The string a KeyValue carries for ``value``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else str(value)
    return str(value)


def build_status(
    name: str,
    level: int,
    message: str,
    values: Mapping[str, Any] | None = None,
    hardware_id: str = "",
) -> DiagnosticStatus:
    """One DiagnosticStatus with its key-values.

    Raises:
        ValueError: ``level`` is not OK, WARN, ERROR or STALE.
    """
    level_byte = bytes([level]) if isinstance(level, int) else level
    if level_byte not in (OK, WARN, ERROR, STALE):
        raise ValueError(f"diagnostic level {level!r}: expected OK, WARN, ERROR or STALE")
    return DiagnosticStatus(
        level=level_byte,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=format_value(v)) for k, v in (values or {}).items()],
    )


class DiagnosticsPublisher:
    """Publishes DiagnosticArrays on ``/diagnostics`` for one node.

    Args:
        node: any rclpy node (lifecycle or not).
        hardware_id: filled into statuses that leave it empty.
        topic: defaults to the absolute ``/diagnostics``.
    """

    def __init__(self, node: Any, hardware_id: str = "", topic: str = DIAGNOSTICS_TOPIC) -> None:
        self.node = node
        self.hardware_id = hardware_id
        self.publisher = node.create_publisher(DiagnosticArray, topic, 10)

    def publish(self, statuses: Sequence[DiagnosticStatus]) -> DiagnosticArray:
        """Stamp and publish the statuses; returns the message sent."""
        for status in statuses:
            if not status.hardware_id:
                status.hardware_id = self.hardware_id
        msg = DiagnosticArray(status=list(statuses))
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(msg)
        return msg

    def destroy(self) -> None:
        """Remove the publisher from the node."""
        self.node.destroy_publisher(self.publisher)
