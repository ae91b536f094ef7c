"""Declaring ROS parameters with descriptors and ranges in one line each."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


def declare(
    node: Any,
    name: str,
    default: Any,
    description: str,
    value_range: tuple[float, float] | None = None,
    read_only: bool = False,
) -> Any:
    """Declare ``name`` on ``node`` with a descriptor (and a range for numbers); return its value.

    The range is enforced by rclpy: a params file or ``-p`` outside it fails at start, and a later
    set_parameters outside it is refused with the range in the reason.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None:
        lo, hi = value_range
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"parameter {name}: a range needs a numeric default, got {default!r}")
        if isinstance(default, int):
            descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return node.declare_parameter(name, default, descriptor).value
