"""What the viewer derives from the lab's messages: the shape scene and the deflection overview.

Both are built from the serialized CDR bytes the bridge (or a replay) forwards, decoded with the
core's typestore, so the live bridge and ``tentacle replay --view`` draw the same pictures.

- ``/viewer/scene`` (``foxglove.SceneUpdate``, frame ``tentacle_base``, metres): the *designed* shape
  (the elastica's centreline of the latched design at its field, with its core markers), the
  *requested* points (the design's desired dx at the designed cores' height), the *measured* shape
  (the vision's core centroids and tip, joined from the clamp) and the simulated plant's true
  centreline (``/sim_camera/shape``). Each message carries only the entity that changed.
- ``/viewer/deflections`` (JSON, SI): on every ``/vision/deflections``, the measured dx per segment
  beside the design's requested and verified (physics-predicted) dx, so one plot shows all three.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from foxglove import Channel, Context
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import (
    Color,
    LinePrimitive,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from tentacle_core.bags import typestore
from tentacle_core.scene import Scene, load_scene

SCENE_TOPIC = "/viewer/scene"
DEFLECTIONS_TOPIC = "/viewer/deflections"
FRAME_ID = "tentacle_base"

DESIGN_TOPICS = ("/trial/design", "/tentacle_design/current_design")
SHAPE_TOPIC = "/sim_camera/shape"
MEASURED_TOPIC = "/vision/deflections"

#: entity id -> colour (r, g, b, a)
COLOURS = {
    "designed": (0.12, 0.47, 0.71, 1.0),
    "requested": (0.84, 0.15, 0.16, 1.0),
    "measured": (0.17, 0.63, 0.17, 1.0),
    "plant": (0.5, 0.5, 0.5, 0.6),
}
CORE_MARKER_M = 0.0015  # the core's diameter: markers as large as the cores they stand for
LINE_WIDTH_PX = 3.0

DEFLECTIONS_SCHEMA = {
    "type": "object",
    "title": "tentacle_lab.viewer/Deflections",
    "properties": {
        "measured_dx_m": {"type": "array", "items": {"type": "number"}},
        "requested_dx_m": {"type": "array", "items": {"type": "number"}},
        "verified_dx_m": {"type": "array", "items": {"type": "number"}},
        "tip_dx_m": {"type": "number"},
        "valid": {"type": "boolean"},
        "status": {"type": "string"},
        "design_topic": {"type": "string"},
    },
}


def _finite(values: Sequence[float]) -> list[float | None]:
    """JSON has no NaN: an unmeasured number becomes null (a gap in the plot)."""
    return [float(v) if math.isfinite(v) else None for v in values]


def _timestamp(log_time_ns: int) -> Timestamp:
    return Timestamp(sec=log_time_ns // 1_000_000_000, nsec=log_time_ns % 1_000_000_000)


def _entity(name: str, log_time_ns: int, line_xy: np.ndarray | None, markers_xy: np.ndarray) -> SceneEntity:
    """One shape: a line strip (optional) and a sphere per core, all in the tentacle's plane (z = 0)."""
    r, g, b, a = COLOURS[name]
    colour = Color(r=r, g=g, b=b, a=a)
    lines = []
    if line_xy is not None and len(line_xy) >= 2:
        lines.append(
            LinePrimitive(
                thickness=LINE_WIDTH_PX,
                scale_invariant=True,
                color=colour,
                points=[Point3(x=float(x), y=float(y), z=0.0) for x, y in line_xy],
            )
        )
    spheres = [
        SpherePrimitive(
            pose=Pose(
                position=Vector3(x=float(x), y=float(y), z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
            ),
            size=Vector3(x=CORE_MARKER_M, y=CORE_MARKER_M, z=CORE_MARKER_M),
            color=colour,
        )
        for x, y in markers_xy
        if math.isfinite(x) and math.isfinite(y)
    ]
    return SceneEntity(
        timestamp=_timestamp(log_time_ns), frame_id=FRAME_ID, id=name, frame_locked=True, lines=lines, spheres=spheres
    )


class DerivedViews:
    """Keeps the latest design and measurement and logs the scene and overview channels.

    Args:
        context: the Foxglove context the channels belong to.
        scene: the tentacle the designed shape is solved for (default ``config/scene.yaml``).
    """

    def __init__(self, context: Context, scene: Scene | None = None) -> None:
        self.scene = scene or load_scene()
        self.scene_channel = SceneUpdateChannel(SCENE_TOPIC, context=context)
        self.deflections_channel = Channel(DEFLECTIONS_TOPIC, schema=DEFLECTIONS_SCHEMA, context=context)
        self.design: Any = None
        self.design_topic = ""
        self._designed: SceneEntity | None = None
        self._requested: SceneEntity | None = None
        self.errors: list[str] = []  # why a message could not be drawn (the bridge logs them)

    # -- input --------------------------------------------------------------------------------
    def handle(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Update the views from one forwarded message (ignores topics they do not use)."""
        if topic in DESIGN_TOPICS:
            self._on_design(topic, typestore().deserialize_cdr(data, "tentacle_msgs/msg/TentacleDesign"), log_time_ns)
        elif topic == SHAPE_TOPIC and self.scene_channel.has_sinks():
            shape = typestore().deserialize_cdr(data, "tentacle_msgs/msg/TentacleShape")
            line = np.column_stack([shape.x, shape.y]) if len(shape.x) else None
            self._log_scene(
                [_entity("plant", log_time_ns, line, np.column_stack([shape.poi_x, shape.poi_y]))], log_time_ns
            )
        elif topic == MEASURED_TOPIC:
            self._on_measured(typestore().deserialize_cdr(data, "tentacle_msgs/msg/SegmentDeflections"), log_time_ns)

    def refresh(self, log_time_ns: int) -> None:
        """Log the design's entities again, for viewers that connected after the design came."""
        entities = [e for e in (self._designed, self._requested) if e is not None]
        if entities:
            self._log_scene(entities, log_time_ns)

    # -- the pieces ---------------------------------------------------------------------------
    def _on_design(self, topic: str, design: Any, log_time_ns: int) -> None:
        from tentacle_core.physics import InputError, get_model

        self.design, self.design_topic = design, topic
        phi = np.asarray(design.phi, dtype=float)
        if phi.size != self.scene.n_segments:
            self.errors.append(f"{topic}: {phi.size} angles, the scene has {self.scene.n_segments} segments")
            return
        try:
            result = get_model("elastica").solve(self.scene, phi, float(design.field_tesla))
        except InputError as exc:
            self.errors.append(f"{topic}: cannot solve the designed shape ({exc})")
            return
        if not result.valid:
            self.errors.append(f"{topic}: designed shape not drawn ({result.status}: {result.message})")
            self._designed = None
        else:
            self._designed = _entity("designed", log_time_ns, result.centreline_m, result.poi_xy_m)
        desired = np.asarray(design.desired_dx, dtype=float)
        if desired.size == result.poi_xy_m.shape[0]:
            # a request fixes dx only; draw it at the height of the designed cores
            heights = result.poi_xy_m[:, 1] if result.valid else -self.scene.segment_bounds_m().mean(axis=1)
            self._requested = _entity("requested", log_time_ns, None, np.column_stack([desired, heights]))
        self.refresh(log_time_ns)

    def _on_measured(self, measured: Any, log_time_ns: int) -> None:
        if self.scene_channel.has_sinks() and measured.valid and len(measured.x) == len(measured.y) > 0:
            points = np.column_stack([measured.x, measured.y])
            line = [(0.0, 0.0), *points.tolist()]
            if math.isfinite(measured.tip_dx) and math.isfinite(measured.tip_dy):
                line.append((measured.tip_dx, -self.scene.length_m + measured.tip_dy))
            self._log_scene([_entity("measured", log_time_ns, np.asarray(line), points)], log_time_ns)
        if self.deflections_channel.has_sinks():
            design = self.design
            self.deflections_channel.log(
                {
                    "measured_dx_m": _finite(measured.dx),
                    "requested_dx_m": _finite(design.desired_dx) if design is not None else [],
                    "verified_dx_m": _finite(design.verified_dx) if design is not None else [],
                    "tip_dx_m": measured.tip_dx if math.isfinite(measured.tip_dx) else None,
                    "valid": bool(measured.valid),
                    "status": str(measured.status),
                    "design_topic": self.design_topic,
                },
                log_time=log_time_ns,
            )

    def _log_scene(self, entities: list[SceneEntity], log_time_ns: int) -> None:
        self.scene_channel.log(SceneUpdate(entities=entities), log_time=log_time_ns)
