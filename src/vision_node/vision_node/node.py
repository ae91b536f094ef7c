"""The ``vision`` node: camera frames in, core deflections out (the algorithm is in segmentation.py).

Subscribes ``/camera/image_raw`` (sensor-data QoS), publishes ``/vision/deflections``
(``tentacle_msgs/SegmentDeflections``, source "vision") for every frame — ``valid = false`` with the
reason when a frame cannot be measured; the source of the image scale in every status, so bags
record it — and ``/vision/debug_image``. Services ``/vision/capture_reference`` (the latest frame
becomes the reference: take it with the field off) and ``/vision/reset``. Parameters: see
``config/vision.yaml`` (rod kind, camera orientation, scale source, lens calibration file; ``base_px``
and ``base_direction_deg`` for the base mode: every frame measured on its own from where the rod leaves
its base, no reference; ``clamp_px`` to point at the clamp when the reference frame is ambiguous).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from tentacle_core.scene import SceneError, load_scene
from tentacle_core.vision.calibration import CalibrationError, LensCalibration, load_lens_calibration
from tentacle_core.vision.from_base import measure_from_base
from tentacle_core.vision.rod import HANGING_DIRECTIONS
from tentacle_core.vision.segmentation import (
    ROD_KINDS,
    DeflectionMeter,
    FrameMeasurement,
    SegmentationConfig,
    annotate,
)
from tentacle_msgs.msg import SegmentDeflections
from tentacle_ros.conversions import ConversionError, image_to_msg, msg_to_image, segment_deflections_msg
from tentacle_ros.params import declare
from tentacle_ros.qos import SENSOR, STATE
from tentacle_ros.spin import spin_node


class VisionNode(Node):
    """ROS wiring around :class:`DeflectionMeter`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("vision", **kwargs)
        self._px_per_m = declare(
            self, "px_per_m", 0.0, "image scale, px/m; 0 = from the calibration square", (0.0, 1e8)
        )
        self._square_m = declare(self, "reference_square_m", 0.005, "side of the calibration square, m", (1e-4, 0.1))
        self._min_contrast = declare(
            self, "min_contrast", 30.0, "grey levels a core is darker than the rod", (1.0, 255.0)
        )
        self._scene_file = declare(
            self, "scene_file", "", "scene name in config/scenes/ or a scene file ('' = default)"
        )
        self._scene_name = declare(self, "scene", "tentacle", "which rod is in view: tentacle or single (the specimen)")
        self._debug = declare(self, "publish_debug", True, "publish /vision/debug_image")
        self._debug_every = declare(self, "debug_every_n", 1, "publish every n-th debug image", (1, 1000))
        self._debug_scale = declare(
            self, "debug_scale", 0.5, "size of the debug image relative to the frame", (0.1, 1.0)
        )
        self._auto_reference = declare(
            self, "auto_reference", False, "take the first measurable frame as the reference"
        )
        self._rod_kind = declare(self, "rod_kind", "cores", "cores (dark cores show) or uniform (a rod of one grey)")
        self._hangs_towards = declare(
            self, "hangs_towards", "down", "image direction the rod hangs: down, up, left, right"
        )
        self._rod_length_m = declare(
            self, "rod_length_m", 0.0, "the rod's free length, m (0: the scene's)", (0.0, 10.0)
        )
        self._scale_from_rod_length = declare(
            self, "scale_from_rod_length", False, "scale from the rod's length in the reference (when px_per_m is 0)"
        )
        self._lens_file = declare(self, "lens_calibration_file", "", "lens calibration JSON ('' = none)")
        roi_desc = ParameterDescriptor(
            description="where the reference looks for the rod: [u0, v0, u1, v1] px; [] = all",
            type=ParameterType.PARAMETER_INTEGER_ARRAY,
        )
        self._roi_px: list[int] = list(
            self.declare_parameter("roi_px", Parameter.Type.INTEGER_ARRAY, roi_desc).value or []
        )
        base_desc = ParameterDescriptor(
            description="[u, v] px where the rod leaves its base (clamp edge, catheter exit): measure every "
            "frame from it, no reference; [] = the reference mode",
            type=ParameterType.PARAMETER_DOUBLE_ARRAY,
        )
        self._base_px: list[float] = list(
            self.declare_parameter("base_px", Parameter.Type.DOUBLE_ARRAY, base_desc).value or []
        )
        self._base_direction_deg = declare(
            self,
            "base_direction_deg",
            270.0,
            "direction the rod leaves the base in, on screen, counter-clockwise from +u (270: down)",
            (-360.0, 720.0),
        )
        clamp_desc = ParameterDescriptor(
            description="[u, v] px of the clamp (or catheter exit) when the reference frame is ambiguous; [] = found",
            type=ParameterType.PARAMETER_DOUBLE_ARRAY,
        )
        self._clamp_px: list[float] = list(
            self.declare_parameter("clamp_px", Parameter.Type.DOUBLE_ARRAY, clamp_desc).value or []
        )
        try:
            self._scene = load_scene(self._scene_name, self._scene_file or None)
        except SceneError as exc:
            self.get_logger().error(f"{exc}; using the default scene")
            self._scene = load_scene()
        self._lens = self._load_lens(self._lens_file)
        self._config = self._segmentation_config()
        self.add_on_set_parameters_callback(self._check_parameters)
        self._meter = self._new_meter()
        self._last_frame: np.ndarray | None = None
        self._last_header: Any = None
        self._count = 0
        self.add_post_set_parameters_callback(self._on_parameters)
        self._pub = self.create_publisher(SegmentDeflections, "~/deflections", STATE)
        self._debug_pub = self.create_publisher(Image, "~/debug_image", SENSOR)
        self.create_subscription(Image, "camera/image_raw", self._on_image, SENSOR)
        self.create_service(Trigger, "~/capture_reference", self._on_capture_reference)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.get_logger().info(
            f"vision ready: {self._config.rod_kind} rod hanging {self._hangs_towards}, {self._config.n_cores} points, "
            + ("lens calibrated, " if self._lens is not None else "")
            + "scale "
            + (f"{self._px_per_m / 1e3:.2f} px/mm" if self._px_per_m > 0 else "from the calibration square")
        )

    def _load_lens(self, path: str) -> LensCalibration | None:
        if not path:
            return None
        try:
            return load_lens_calibration(path)
        except CalibrationError as exc:
            self.get_logger().error(f"{exc}; measuring without a lens calibration")
            return None

    def _segmentation_config(self) -> SegmentationConfig:
        overrides: dict[str, object] = {
            "min_contrast": self._min_contrast,
            "rod_kind": self._rod_kind,
            "hangs_towards": self._hangs_towards,
        }
        if self._rod_length_m > 0:
            overrides["rod_length_m"] = self._rod_length_m
        return SegmentationConfig.from_scene(self._scene, **overrides)

    def _new_meter(self) -> DeflectionMeter:
        return DeflectionMeter(
            self._config,
            self._px_per_m,
            self._square_m,
            lens=self._lens,
            scale_from_rod_length=self._scale_from_rod_length and self._px_per_m <= 0,
            roi_px=(self._roi_px[0], self._roi_px[1], self._roi_px[2], self._roi_px[3])
            if len(self._roi_px) == 4
            else None,
        )

    def _check_parameters(self, parameters: list[Parameter[Any]]) -> SetParametersResult:
        """Refuse a scene that does not load, an unknown rod kind or orientation, with the reason."""
        for p in parameters:
            reason = ""
            if p.name == "scene":
                try:
                    load_scene(p.value, self._scene_file or None)
                except SceneError as exc:
                    reason = str(exc)
            elif p.name == "rod_kind" and p.value not in ROD_KINDS:
                reason = f"rod_kind must be one of {ROD_KINDS}, got {p.value!r}"
            elif p.name == "hangs_towards" and p.value not in HANGING_DIRECTIONS:
                reason = f"hangs_towards must be one of {sorted(HANGING_DIRECTIONS)}, got {p.value!r}"
            elif (
                p.name == "roi_px"
                and p.value
                and not (
                    len(p.value) == 4 and p.value[0] < p.value[2] and p.value[1] < p.value[3] and min(p.value) >= 0
                )
            ):
                reason = f"roi_px must be [] or [u0, v0, u1, v1] with u0 < u1, v0 < v1, got {list(p.value)}"
            elif (
                p.name in ("base_px", "clamp_px")
                and p.value
                and not (len(p.value) == 2 and all(np.isfinite(v) and v >= 0 for v in p.value))
            ):
                reason = f"{p.name} must be [] or [u, v] (finite pixel coordinates >= 0), got {list(p.value)}"
            elif p.name == "lens_calibration_file" and p.value:
                try:
                    load_lens_calibration(p.value)
                except CalibrationError as exc:
                    reason = str(exc)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    _MEASURING = (
        "scene",
        "px_per_m",
        "reference_square_m",
        "min_contrast",
        "rod_kind",
        "hangs_towards",
        "rod_length_m",
        "scale_from_rod_length",
        "lens_calibration_file",
        "roi_px",
        "base_px",
        "base_direction_deg",
        "clamp_px",
    )

    def _on_parameters(self, parameters: list[Parameter[Any]]) -> None:
        """Apply a new scale, rod or thresholds (the reference is dropped: its scale may differ)."""
        for p in parameters:
            if p.name == "scene":
                self._scene = load_scene(p.value, self._scene_file or None)
            elif p.name == "lens_calibration_file":
                self._lens = self._load_lens(p.value)
            elif p.name == "roi_px":
                self._roi_px = list(p.value or [])
            elif p.name in ("base_px", "clamp_px"):
                setattr(self, f"_{p.name}", list(p.value or []))
            elif p.name in self._MEASURING:
                setattr(self, "_square_m" if p.name == "reference_square_m" else f"_{p.name}", p.value)
            elif p.name in ("publish_debug", "debug_every_n", "debug_scale", "auto_reference"):
                setattr(
                    self,
                    {
                        "publish_debug": "_debug",
                        "debug_every_n": "_debug_every",
                        "debug_scale": "_debug_scale",
                        "auto_reference": "_auto_reference",
                    }[p.name],
                    p.value,
                )
        if any(p.name in self._MEASURING for p in parameters):
            self._config = self._segmentation_config()
            self._meter = self._new_meter()
            self.get_logger().warning("parameters changed: reference cleared, capture a new one")

    def _on_image(self, msg: Image) -> None:
        """Measure one frame and publish the result (valid or not)."""
        n = self._config.n_cores
        try:
            frame = msg_to_image(msg)
        except ConversionError as exc:
            self._publish(FrameMeasurement.invalid(n, f"bad image: {exc}"), msg.header)
            return
        self._last_frame, self._last_header = frame, msg.header
        if len(self._base_px) == 2:
            self._publish(self._measure_from_base(frame), msg.header)
            return
        if self._auto_reference and not self._meter.has_reference:
            result = self._meter.capture_reference(frame)
            if result.valid:
                self.get_logger().info("reference taken from the first measurable frame")
        result = self._meter.measure(frame)
        self._publish(result, msg.header)
        self._count += 1
        if self._debug and self._count % self._debug_every == 0 and self._debug_pub.get_subscription_count() > 0:
            image = annotate(frame, result, self._meter.reference, self._debug_scale)
            self._debug_pub.publish(image_to_msg(image, "bgr8", msg.header.frame_id, msg.header.stamp))

    def _measure_from_base(self, frame: np.ndarray) -> FrameMeasurement:
        """The base mode: each frame on its own (:mod:`tentacle_core.vision.from_base`), as deflections
        from the straight rod along the base axis (dx the lateral offset, dy the rise, at the stations)."""
        n = self._config.n_cores
        length = self._config.rod_length_m if self._config.rod_length_m > 0 else self._config.scene_length_m
        stations = self._config.stations_for(length)
        try:
            r = measure_from_base(
                frame,
                (self._base_px[0], self._base_px[1]),
                self._base_direction_deg,
                self._px_per_m,
                stations_m=stations,
            )
        except ValueError as exc:
            return FrameMeasurement.invalid(n, f"base mode: {exc}")
        if not r.valid:
            return FrameMeasurement.invalid(n, f"base mode: {r.status}")
        status = f"{r.status} [base mode{'; scale: ' + r.scale_source if r.scale_source else ', no scale'}]"
        if self._px_per_m <= 0:
            return FrameMeasurement.invalid(n, f"base mode needs px_per_m > 0 for deflections in metres: {status}")
        poi = r.poi_m
        return FrameMeasurement(
            valid=True,
            status=status,
            dx_m=poi[:, 0].copy(),
            dy_m=poi[:, 1] + stations,
            x_m=poi[:, 0].copy(),
            y_m=poi[:, 1].copy(),
            confidence=np.where(np.isfinite(poi[:, 0]), 1.0, 0.0),
            poi_px=np.full((n, 2), np.nan),
            tip_dx_m=r.tip_x_m,
            tip_dy_m=r.tip_y_m + r.arc_length_m if r.tip_found else float("nan"),
            px_per_m=self._px_per_m,
            tip_found=r.tip_found,
            tip_status=r.tip_status,
            tip_px=r.tip_px,
            centreline_px=r.centreline_px,
            scale_source=r.scale_source,
        )

    def _publish(self, result: FrameMeasurement, header: Any) -> None:
        out = segment_deflections_msg(
            result.dx_m,
            result.dy_m,
            result.valid,
            result.status,
            "vision",
            x_m=result.x_m,
            y_m=result.y_m,
            confidence=result.confidence,
            tip_dx_m=result.tip_dx_m,
            tip_dy_m=result.tip_dy_m,
        )
        out.header.stamp = header.stamp
        out.header.frame_id = "tentacle_base"
        self._pub.publish(out)

    def _on_capture_reference(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Take the latest frame as the reference (field off, tentacle hanging straight)."""
        if self._last_frame is None:
            response.success, response.message = False, "no frame received on camera/image_raw yet"
            return response
        result = self._meter.capture_reference(self._last_frame)
        response.success = result.valid
        if result.valid:
            response.message = f"reference taken at {result.px_per_m / 1e3:.3f} px/mm ({result.scale_source})"
        else:
            response.message = result.status
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Forget the reference."""
        self._meter.reset()
        response.success, response.message = True, "reference cleared"
        return response


def main(args: list[str] | None = None) -> None:
    """Run the vision node until interrupted."""
    spin_node(VisionNode, args)


if __name__ == "__main__":
    main()
