"""The Foxglove layout shipped as ``config/foxglove_layout.json``, built with the SDK's layout types.

Left: the vision's debug image (the segmentation drawn on the frame) with the raw camera in a second
tab, and the shape panel (``/viewer/scene``: designed, requested, measured and the plant's shape,
looking at the tentacle's plane). Right: requested / predicted / measured dx of each segment against
time (``/viewer/deflections``), the field, the coil's temperature, and the trial's events.

The panels are built with the SDK's layout types (``foxglove.layouts``: their configs are the
app's own panel configs); the file holds them in the form the Foxglove app exports and imports
(*Layouts* -> *Import from file*): ``configById`` plus a binary ``layout`` tree, tabs as a ``Tab``
panel. ``python -m tentacle_lab.viewer_layout`` rewrites the file (a test checks it is up to date).
"""

from __future__ import annotations

import itertools
import json
import sys
from typing import Any, Literal

import foxglove.layouts as fl

from tentacle_lab.viewer import LAYOUT_FILE
from tentacle_lab.viewer_scene import DEFLECTIONS_TOPIC, FRAME_ID, SCENE_TOPIC

SEGMENT_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c")
N_SEGMENTS = 3  # the shipped scene's; a lab with more segments adds series in Foxglove


def _dx_plot() -> fl.PlotPanel:
    """Per segment: requested (dotted), predicted by the physics (dashed), measured (solid), in m."""
    series = []
    rows: tuple[tuple[str, Literal["solid", "dashed", "dotted"], str], ...] = (
        ("requested_dx_m", "dotted", "requested"),
        ("verified_dx_m", "dashed", "predicted"),
        ("measured_dx_m", "solid", "measured"),
    )
    for k in range(N_SEGMENTS):
        colour = SEGMENT_COLOURS[k % len(SEGMENT_COLOURS)]
        for field, style, label in rows:
            series.append(
                fl.PlotSeries(
                    enabled=True,
                    value=f"{DEFLECTIONS_TOPIC}.{field}[{k}]",
                    label=f"{label} dx{k + 1}",
                    color=colour,
                    line_style=style,
                    timestamp_method="receiveTime",
                )
            )
    return fl.PlotPanel(
        title="dx per segment (m): requested, predicted, measured",
        config=fl.PlotConfig(paths=series, show_legend=True, y_axis_label="m", following_view_width=30.0),
    )


def _field_plot() -> fl.PlotPanel:
    return fl.PlotPanel(
        title="field (T)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    enabled=True, value="/coil_driver/state.field_tesla", label="field", timestamp_method="receiveTime"
                ),
                fl.PlotSeries(
                    enabled=True,
                    value="/coil_driver/state.setpoint_tesla",
                    label="setpoint",
                    line_style="dashed",
                    timestamp_method="receiveTime",
                ),
            ],
            show_legend=True,
            y_axis_label="T",
            following_view_width=30.0,
        ),
    )


def _temperature_plot() -> fl.PlotPanel:
    return fl.PlotPanel(
        title="coil temperature (°C)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(
                    enabled=True,
                    value="/coil_driver/state.temperature_c",
                    label="coil",
                    color="#d62728",
                    timestamp_method="receiveTime",
                ),
            ],
            y_axis_label="°C",
            following_view_width=120.0,
        ),
    )


def _image(topic: str, title: str) -> fl.ImagePanel:
    return fl.ImagePanel(title=title, config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=topic)))


def _shape_panel() -> fl.ThreeDeePanel:
    """The tentacle's plane seen from +z (the camera's side), 2D view, centred on the rod's reach."""
    return fl.ThreeDeePanel(
        title="shape: designed (blue), requested (red), measured (green), plant (grey)",
        config=fl.ThreeDeeConfig(
            follow_tf=FRAME_ID,
            topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
            camera_state=fl.ThreeDeeCameraState(
                perspective=False, distance=0.12, phi=0.0, theta_offset=0.0, target=(0.0, -0.021, 0.0)
            ),
        ),
    )


def build_layout() -> fl.Layout:
    """The lab's layout."""
    left = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                proportion=3,
                content=fl.TabContainer(
                    tabs=[
                        fl.TabItem(title="vision", content=_image("/vision/debug_image", "segmentation on the frame")),
                        fl.TabItem(title="camera", content=_image("/camera/image_raw", "camera")),
                    ]
                ),
            ),
            fl.SplitItem(proportion=2, content=_shape_panel()),
        ],
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=3, content=_dx_plot()),
            fl.SplitItem(proportion=1, content=_field_plot()),
            fl.SplitItem(proportion=1, content=_temperature_plot()),
            fl.SplitItem(
                proportion=1,
                content=fl.RawMessagesPanel(
                    title="trial events", config=fl.RawMessagesConfig(topic_path="/trial/events")
                ),
            ),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row", items=[fl.SplitItem(proportion=1, content=left), fl.SplitItem(proportion=1, content=right)]
        )
    )


#: the app's panel type names where they differ from the SDK's
APP_PANEL_TYPES = {"ThreeDee": "3D"}


def app_layout(tree: dict[str, Any]) -> dict[str, Any]:
    """The SDK's layout tree (``Layout.to_json``) in the app's import form.

    Raises:
        ValueError: a container the app's form cannot hold (a stack).
    """
    config_by_id: dict[str, Any] = {}
    counter = itertools.count(1)

    def node(item: dict[str, Any]) -> Any:
        kind = item["type"]
        if kind == "panel":
            panel_id = f"{APP_PANEL_TYPES.get(item['panelType'], item['panelType'])}!tentacle{next(counter)}"
            config = dict(item.get("config") or {})
            if item.get("title"):
                config["foxglovePanelTitle"] = item["title"]
            config_by_id[panel_id] = config
            return panel_id
        if kind == "split":
            return split(item["direction"], item["items"])
        if kind == "tabs":
            tab_id = f"Tab!tentacle{next(counter)}"
            config_by_id[tab_id] = {
                "activeTabIdx": item.get("selectedTabIndex", 0),
                "tabs": [{"title": t["title"], "layout": node(t["content"])} for t in item["tabs"]],
            }
            return tab_id
        raise ValueError(f"layout container '{kind}' has no form in the app's layout file")

    def split(direction: str, items: list[dict[str, Any]]) -> Any:
        if len(items) == 1:
            return node(items[0]["content"])
        first, rest = items[0], items[1:]
        share = 100.0 * first["proportion"] / sum(i["proportion"] for i in items)
        return {
            "first": node(first["content"]),
            "second": split(direction, rest),
            "direction": direction,
            "splitPercentage": round(share, 3),
        }

    root = node(tree["content"])
    return {
        "configById": config_by_id,
        "globalVariables": tree.get("variables") or {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": root,
    }


def layout_json() -> str:
    """The layout as the shipped file holds it (indented, one trailing newline)."""
    return json.dumps(app_layout(json.loads(build_layout().to_json())), indent=2) + "\n"


def main() -> int:
    LAYOUT_FILE.write_text(layout_json())
    print(f"wrote {LAYOUT_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
