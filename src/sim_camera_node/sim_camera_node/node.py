"""The ``sim_camera`` node: the simulated plant (a fabricated tentacle in the coil's field) and its camera.

Holds the tentacle of the latched design ``/tentacle_design/current_design`` (or of the parameter
``phi_deg`` when set) as made with the reality gap of its parameters (``tentacle_core.sim.plant``:
a new random deviation per tentacle made, the same systematic ones), follows ``/coil_driver/field``
(field_tesla = -magnetic_field.y, docs/contract.md; with an x component the in-plane vector), solves the shape with the plant model ``model`` (cached by
field) and publishes at ``rate_hz``:
``/camera/image_raw`` and ``/camera/camera_info`` (best effort, like real cameras),
``/sim_camera/ground_truth`` (SegmentDeflections, source "ground_truth") and ``/sim_camera/shape``.
Parameters: see ``config/sim_camera.yaml``.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, MagneticField

from tentacle_core.physics.base import ForwardResult
from tentacle_core.physics.field import FieldVector
from tentacle_core.scene import SceneError, load_scene
from tentacle_core.sim.plant import Fabrication, ShapeCache, fabricate, smooth_centreline
from tentacle_core.sim.render import Appearance, CameraConfig, RenderTruth, expose, render_clean
from tentacle_msgs.msg import SegmentDeflections, TentacleDesign, TentacleShape
from tentacle_ros.conversions import camera_info_msg, image_to_msg, segment_deflections_msg, to_float_list
from tentacle_ros.params import declare
from tentacle_ros.qos import LATCHED, SENSOR, STATE
from tentacle_ros.spin import spin_node


class SimCameraNode(Node):
    """ROS wiring around the plant (plant.py) and the renderer (render.py)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_camera", **kwargs)
        d = partial(declare, self)
        self._model_name = d(
            "model",
            "elastica",
            "plant model: shooting (each core as made) or a forward model "
            "on the mean-core rod (elastica: with no deviation, the design's own model)",
        )
        phi_desc = ParameterDescriptor(
            description="magnetisation angles, deg (set: overrides the design topic)",
            type=ParameterType.PARAMETER_DOUBLE_ARRAY,
        )
        self._phi_param: list[float] = list(
            self.declare_parameter("phi_deg", Parameter.Type.DOUBLE_ARRAY, phi_desc).value or []
        )
        scene_file = d("scene_file", "", "scene name in config/scenes/ or a scene file ('' = default)")
        self._scene_file = scene_file
        self._scene_name = scene_name = d(
            "scene", "tentacle", "which rod is fabricated: tentacle or single (the specimen)"
        )
        rate_hz = d("rate_hz", 15.0, "frame rate, Hz", (0.1, 120.0))
        self._resolution = d(
            "field_cache_resolution_tesla",
            1e-6,
            "grid of solved fields (shapes between are interpolated), T",
            (1e-9, 1e-3),
        )
        self._deadband = d(
            "render_deadband_tesla",
            0.0,
            "the frame is drawn anew when the field moves more than this (the coil read-back's noise is a few uT), T",
            (0.0, 1e-3),
        )
        self._field: float | FieldVector = d(
            "initial_field_tesla", 0.0, "field until /coil_driver/field arrives, T", (-0.1, 0.1)
        )
        width, height = d("width_px", 1280, "image width", (64, 8192)), d("height_px", 1024, "image height", (64, 8192))
        px_per_m = d("px_per_m", 20000.0, "image scale, px/m", (100.0, 1e7))
        origin_u, origin_v = (
            d("origin_u_px", -1.0, "clamp column (-1: centre)", (-1.0, 8192.0)),
            d("origin_v_px", -1.0, "clamp row (-1: 12% from the top)", (-1.0, 8192.0)),
        )
        self._encoding = d("encoding", "bgr8", "bgr8 or mono8")
        self._look = Appearance(
            background_level=d("background_level", 200.0, "background grey level", (0.0, 255.0)),
            noise_sigma=d("noise_sigma", 2.0, "sensor noise, grey levels", (0.0, 50.0)),
            blur_sigma_px=d("blur_sigma_px", 0.8, "optical blur, px", (0.0, 20.0)),
            lighting_gradient=d("lighting_gradient", 0.10, "brightness change across the view", (0.0, 1.0)),
            vignetting=d("vignetting", 0.10, "darkening at the corners", (0.0, 1.0)),
            distractors=d("distractors", False, "dust specks and a cable in view"),
            square_side_m=d("reference_square_m", 0.005, "side of the calibration square, m", (1e-4, 0.1)),
            colour=self._encoding != "mono8",
        )
        self._working_distance_m = d(
            "working_distance_m", 0.2, "lens to tentacle, m (CameraInfo focal length)", (0.01, 10.0)
        )
        # the reality gap (docs/contract.md: only the plant reads these); the defaults here are the perfect plant,
        # config/sim_camera.yaml holds the lab's plausible real tentacle
        self._fabrication = Fabrication(
            remanence_scale=d("remanence_scale", 1.0, "actual Br / the scene's", (0.01, 10.0)),
            modulus_scale=d("modulus_scale", 1.0, "actual E / the scene's (host and cores)", (0.01, 10.0)),
            twist_rad=math.radians(d("twist_deg", 0.0, "out-of-plane twist of the magnetisation, deg", (0.0, 89.0))),
            field_gain=d("field_gain", 1.0, "actual field / the field the coil driver reports", (0.01, 10.0)),
            angle_sigma_rad=math.radians(
                d("angle_error_deg", 0.0, "1-sigma magnetisation angle error, deg", (0.0, 45.0))
            ),
            segment_length_mean_m=d("segment_length_mean_m", 0.0, "mean core length, m (0: nominal)", (0.0, 0.05)),
            segment_length_sigma_m=d("segment_length_sigma_m", 0.0, "1-sigma core length, m", (0.0, 0.01)),
            # the rig's errors of another form (a compliant clamp, a tip mass); 0 = rigid, none
            clamp_compliance_rad_per_nm=d(
                "clamp_compliance_rad_per_nm",
                0.0,
                "rotation of the clamped end per unit clamp moment, rad/(N m) (0: rigid)",
                (0.0, 1e6),
            ),
            tip_mass_kg=d("tip_mass_kg", 0.0, "point mass at the tip (glue, a marker bead), kg", (0.0, 1e-3)),
        )
        self._rng = np.random.default_rng(d("seed", 0, "seed of fabrication and noise", (0, 2**31 - 1)))
        try:
            self._scene = load_scene(scene_name, scene_file or None)
        except SceneError as exc:
            self.get_logger().error(f"{exc}; using the default scene")
            self._scene = load_scene()
        origin = None if origin_u < 0 or origin_v < 0 else (origin_u, origin_v)
        self._camera = CameraConfig(width, height, px_per_m, origin)
        self._design_note = ""
        self._rendered_field: float | FieldVector | None = None
        self._clean: np.ndarray | None = None
        self._truth: RenderTruth | None = None
        self._result: ForwardResult | None = None
        phi = np.radians(self._phi_param) if self._phi_param else np.zeros(self._scene.n_segments)
        if not self._phi_param:
            self._design_note = "no design received yet (phi = 0)"
        self._set_design(phi)

        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._on_parameters)
        self.create_subscription(TentacleDesign, "/tentacle_design/current_design", self._on_design, LATCHED)
        self.create_subscription(MagneticField, "/coil_driver/field", self._on_field, SENSOR)
        self._image_pub = self.create_publisher(Image, "camera/image_raw", SENSOR)
        self._info_pub = self.create_publisher(CameraInfo, "camera/camera_info", SENSOR)
        self._truth_pub = self.create_publisher(SegmentDeflections, "~/ground_truth", STATE)
        self._shape_pub = self.create_publisher(TentacleShape, "~/shape", STATE)
        self.create_timer(1.0 / rate_hz, self._on_timer)
        self.get_logger().info(
            f"sim_camera: {width}x{height} at {px_per_m / 1e3:.1f} px/mm, {rate_hz} Hz, model {self._model_name}"
        )

    def _set_design(self, phi_rad: np.ndarray) -> None:
        tentacle = fabricate(self._scene, np.asarray(phi_rad, dtype=float), self._fabrication, self._rng)
        self._shapes = ShapeCache(tentacle, self._model_name, self._resolution)
        self._rendered_field = None

    def _check_parameters(self, parameters: list[Parameter[Any]]) -> SetParametersResult:
        """Refuse a scene that does not load, or angles that do not fit it."""
        names = {p.name: p.value for p in parameters}
        try:
            scene = load_scene(names.get("scene", self._scene_name), self._scene_file or None)
        except SceneError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        phi = names.get("phi_deg", self._phi_param)
        if phi and (len(phi) != scene.n_segments or not all(math.isfinite(v) for v in phi)):
            return SetParametersResult(
                successful=False, reason=f"phi_deg needs {scene.n_segments} finite angle(s), got {list(phi)}"
            )
        return SetParametersResult(successful=True)

    def _on_parameters(self, parameters: list[Parameter[Any]]) -> None:
        """A new scene or phi_deg: fabricate the tentacle again (phi_deg [] = follow the design topic)."""
        names = {p.name: p.value for p in parameters}
        if "scene" not in names and "phi_deg" not in names:
            return
        if "scene" in names:
            self._scene_name = names["scene"]
            self._scene = load_scene(self._scene_name, self._scene_file or None)
        if "phi_deg" in names:
            self._phi_param = list(names["phi_deg"] or [])
        phi = np.radians(self._phi_param) if self._phi_param else np.zeros(self._scene.n_segments)
        self._design_note = "" if self._phi_param else "no design received yet (phi = 0)"
        self._clean = None
        self._set_design(phi)
        self.get_logger().info(f"scene {self._scene.name}, phi = {np.degrees(phi).round(1).tolist()} deg")

    def _on_design(self, msg: TentacleDesign) -> None:
        """A new design: fabricate its tentacle (unless phi_deg overrides)."""
        if self._phi_param:
            return
        if len(msg.phi) != self._scene.n_segments or not all(math.isfinite(p) for p in msg.phi):
            self.get_logger().error(
                f"design with {len(msg.phi)} angles ignored: expected {self._scene.n_segments} finite"
            )
            return
        self._design_note = ""
        self._set_design(np.asarray(msg.phi))
        made = self._shapes.tentacle
        self.get_logger().info(
            f"fabricated design phi = {np.degrees(msg.phi).round(1).tolist()} deg as "
            f"{np.degrees(made.phi_rad).round(2).tolist()} deg, cores "
            f"{(np.diff(made.core_bounds_m, axis=1).ravel() * 1e3).round(2).tolist()} mm"
        )

    def _on_field(self, msg: MagneticField) -> None:
        """Follow the coil: the scalar along -y (the one-axis case, exactly as before), or the in-plane
        vector when the field has an x component (a 2- or 3-axis coil)."""
        bx, by = float(msg.magnetic_field.x), float(msg.magnetic_field.y)
        if math.isfinite(bx) and math.isfinite(by):
            self._field = -by if bx == 0.0 else FieldVector.from_components(bx, by)

    def _on_timer(self) -> None:
        """Solve (cached), render (cached per shape), expose and publish one frame."""
        if not self.context.ok():  # shutting down (SIGINT/SIGTERM)
            return
        if self._rendered_field is None or _field_distance(self._field, self._rendered_field) > self._deadband:
            result = self._shapes.solve(self._field)
            if np.all(np.isfinite(result.centreline_m)) or self._clean is None:
                s, xy = smooth_centreline(result.s_m, np.nan_to_num(result.centreline_m))
                self._clean, self._truth = render_clean(
                    self._scene, s, xy, self._camera, self._look, self._rng, self._shapes.tentacle.core_bounds_m
                )
            self._result, self._rendered_field = result, self._field
        if self._clean is None:  # no shape drawn yet: nothing to show
            return
        stamp = self.get_clock().now().to_msg()
        frame = expose(self._clean, self._look, self._rng)
        self._image_pub.publish(image_to_msg(frame, self._encoding if frame.ndim == 3 else "mono8", "camera", stamp))
        cam = self._camera.camera()
        focal = cam.px_per_m * self._working_distance_m
        self._info_pub.publish(
            camera_info_msg(
                self._camera.width_px,
                self._camera.height_px,
                (focal, focal),
                ((self._camera.width_px - 1) / 2, (self._camera.height_px - 1) / 2),
                "camera",
                stamp,
            )
        )
        self._publish_truth(stamp)

    def _publish_truth(self, stamp: Any) -> None:
        r, tentacle, shown = self._result, self._shapes.tentacle, self._rendered_field
        if r is None or shown is None:  # nothing solved yet
            return
        status = r.status if not r.message else f"{r.status}: {r.message}"
        if self._design_note:
            status = f"{status}; {self._design_note}"
        truth = segment_deflections_msg(
            r.dx_m,
            r.dy_m,
            r.valid,
            status,
            "ground_truth",
            x_m=r.poi_xy_m[:, 0],
            y_m=r.poi_xy_m[:, 1],
            confidence=np.ones(len(r.dx_m)),
            tip_dx_m=r.centreline_m[-1, 0],
            tip_dy_m=r.centreline_m[-1, 1] + self._scene.length_m,
        )
        truth.header.stamp = stamp
        self._truth_pub.publish(truth)
        shape = TentacleShape()
        shape.header.stamp, shape.header.frame_id = stamp, "tentacle_base"
        shape.s = to_float_list(r.s_m)
        shape.x, shape.y = to_float_list(r.centreline_m[:, 0]), to_float_list(r.centreline_m[:, 1])
        shape.poi_x, shape.poi_y = to_float_list(r.poi_xy_m[:, 0]), to_float_list(r.poi_xy_m[:, 1])
        shape.field_tesla = (
            -float(shown.components_tesla[1]) if isinstance(shown, FieldVector) else float(shown)
        )  # the component along -y, as the coil reports it
        shape.phi = to_float_list(tentacle.design_phi_rad)  # what was made; how well is the plant's secret
        shape.model, shape.valid = r.model, bool(r.valid)
        self._shape_pub.publish(shape)


def _field_distance(a: float | FieldVector, b: float | FieldVector) -> float:
    """|a - b| of two fields, each a scalar along -y or a vector (in-plane components)."""

    def xy(f: float | FieldVector) -> np.ndarray:
        return np.asarray(f.components_tesla[:2]) if isinstance(f, FieldVector) else np.array([0.0, -float(f)])

    return float(np.linalg.norm(xy(a) - xy(b)))


def main(args: list[str] | None = None) -> None:
    """Run the simulated camera until interrupted."""
    spin_node(SimCameraNode, args)


if __name__ == "__main__":
    main()
