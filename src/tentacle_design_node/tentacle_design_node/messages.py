"""Design results into DesignTentacle responses and TentacleDesign messages (no algorithm here)."""

from __future__ import annotations

import math
from typing import Any

from tentacle_core.design.inverse import shape_scale
from tentacle_core.design.multishape import MultiShapeResult
from tentacle_core.design.paper_baseline import mape
from tentacle_core.values import float_list as floats
from tentacle_msgs.msg import TentacleDesign


def _fill_common(response: Any, result: Any) -> None:
    """The fields a single-shape and a multi-shape result share."""
    response.message = result.message
    response.phi = floats(result.phi_rad)
    response.predicted_dx = floats(result.predicted_dx_m)
    response.verified_dx = floats(result.verified_dx_m)
    response.verified_by = result.verified_by
    response.feasible = bool(result.feasible)
    response.stable = bool(result.stable)
    response.grid_phi = floats(result.grid_phi_rad)


def _fill_expected(response: Any, expected: Any, n_shapes: int, n_segments: int) -> None:
    """The expected error on made tentacles (an ExpectedError of design/robust.py, or None: NaN)."""
    if expected is None or not expected.valid:
        response.expected_raw_mape_p50 = response.expected_raw_mape_p90 = math.nan
        response.expected_dx_sigma_m = [math.nan] * (n_shapes * n_segments)
        response.expected_raw_mape_p50_per_shape = [math.nan] * n_shapes
        response.expected_raw_mape_p90_per_shape = [math.nan] * n_shapes
        response.expected_method = "" if expected is None else expected.method
        return
    response.expected_raw_mape_p50 = float(expected.raw_mape_p50)
    response.expected_raw_mape_p90 = float(expected.raw_mape_p90)
    response.expected_dx_sigma_m = floats(expected.dx_sigma_m.ravel())
    response.expected_raw_mape_p50_per_shape = floats(expected.raw_mape_p50_per_shape)
    response.expected_raw_mape_p90_per_shape = floats(expected.raw_mape_p90_per_shape)
    response.expected_method = expected.method


def fill_single(response: Any, result: Any) -> None:
    """A single-shape DesignResult into the response (its multi-shape fields as one shape)."""
    _fill_common(response, result)
    response.grid_predicted_dx = floats(result.grid_predicted_dx_m)
    response.error_mape = float(result.error_mape)
    response.scale = float(result.scale)
    response.min_field_tesla = float(result.min_field_tesla)
    response.method_used = result.method_used
    response.alternative_phi = [float(v) for alt in result.alternatives for v in alt]
    response.n_shapes = 1
    response.error_max_per_shape = [float(result.error_max_m)]
    response.error_mape_per_shape = [float(result.error_mape)]
    response.error_max = float(result.error_max_m)
    response.limiting_shape = -1 if result.feasible else 0
    response.path_stable = bool(result.stable and not result.near_bifurcation)
    response.path_message = "near a bifurcation on the ramp from zero" if result.near_bifurcation else ""
    _fill_expected(response, result.expected, 1, len(result.phi_rad))
    response.robust = bool(result.robust)
    response.alternative_expected_raw_mape_p50 = [
        float(e.raw_mape_p50) if e is not None and e.valid else math.nan for e in result.alternatives_expected
    ]


def fill_multishape(response: Any, result: MultiShapeResult) -> None:
    """A MultiShapeResult into the response (per-shape arrays flattened shape by shape)."""
    _fill_common(response, result)
    desired, verified = result.desired_dx_m.ravel(), result.verified_dx_m.ravel()
    response.error_mape = float(mape(verified, desired)) if result.stable else math.inf
    response.scale = float(shape_scale(verified, desired)) if result.stable else math.nan
    response.method_used = result.method_used
    response.n_shapes = result.n_shapes
    response.error_max_per_shape = floats(result.error_max_m)
    response.error_mape_per_shape = floats(result.error_mape)
    response.error_max = float(result.worst_error_m)
    response.feasible_per_shape = [bool(v) for v in result.feasible_per_shape]
    response.limiting_shape = int(result.limiting_shape)
    response.path_stable = bool(result.path.stable)
    response.path_message = result.path.message
    _fill_expected(response, result.expected, result.n_shapes, len(result.phi_rad))
    response.robust = bool(result.robust)


def design_message(
    request: Any, response: Any, field_tesla: float, field_angle_rad: float, stamp: Any
) -> TentacleDesign:
    """The latched design of an accepted response (per-shape fields filled for a multi-shape one)."""
    msg = TentacleDesign()
    msg.header.stamp = stamp
    msg.header.frame_id = "tentacle_base"
    msg.phi, msg.grid_phi = response.phi, response.grid_phi
    msg.field_tesla, msg.field_angle_rad = float(field_tesla), float(field_angle_rad)
    msg.predicted_dx, msg.verified_dx = response.predicted_dx, response.verified_dx
    msg.verified_by, msg.feasible, msg.stable = response.verified_by, response.feasible, response.stable
    msg.method = response.method_used
    if len(request.field_tesla_per_shape):
        k = len(response.phi)
        msg.desired_dx = floats(request.desired_dx)[:k]
        msg.verified_dx = floats(response.verified_dx)[:k]
        msg.predicted_dx = floats(response.predicted_dx)[:k]
        msg.field_tesla_per_shape = floats(request.field_tesla_per_shape)
        msg.field_angle_rad_per_shape = floats(request.field_angle_rad_per_shape) or [0.0] * len(
            request.field_tesla_per_shape
        )
        msg.desired_dx_per_shape = floats(request.desired_dx)
        msg.verified_dx_per_shape = floats(response.verified_dx)
    else:
        msg.desired_dx = floats(request.desired_dx)
    return msg
