"""Test helper (not a test module): trial bags with known numbers, written through tentacle_core.bags."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core import bags as bagio

NS = 1_000_000_000


# frames in the measurement window of the last setpoint (mm); their per-segment medians:
FRAMES_A = [[2.2, 5.8, 5.1], [2.3, 5.9, 5.0], [2.1, 5.7, 5.2]]  # median (2.2, 5.8, 5.1)
FRAMES_B = [[-1.1, -1.9, 1.2], [-1.0, -2.0, 1.3], [-1.2, -1.8, 1.1]]  # median (-1.1, -1.9, 1.2)


def _header(ts: Any, t_s: float, frame: str = "tentacle_base") -> Any:
    stamp = int(round(t_s * NS))
    return ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS), frame_id=frame
    )


def deflection(
    ts: Any,
    t_s: float,
    dx_m: Sequence[float],
    valid: bool = True,
    source: str = "vision",
    tip_dx_m: float = float("nan"),
) -> Any:
    """A SegmentDeflections message stamped t_s."""
    n = len(dx_m)
    ys = -np.array([0.007, 0.021, 0.035][:n]) if n <= 3 else -np.linspace(0.0, 0.04, n)
    return ts.types["tentacle_msgs/msg/SegmentDeflections"](
        header=_header(ts, t_s),
        dx=np.asarray(dx_m, float),
        dy=np.zeros(n),
        confidence=np.ones(n),
        x=np.asarray(dx_m, float),
        y=ys,
        tip_dx=tip_dx_m,
        tip_dy=0.0,
        valid=valid,
        status="ok" if valid else "tentacle not found",
        source=source,
    )


def event(
    ts: Any,
    t_s: float,
    name: str,
    trial_id: str,
    scenario: str,
    index: int = 0,
    field_tesla: float = 0.0,
    detail: dict | None = None,
) -> Any:
    """A TrialEvent message stamped t_s."""
    return ts.types["tentacle_msgs/msg/TrialEvent"](
        header=_header(ts, t_s),
        trial_id=trial_id,
        event=name,
        scenario=scenario,
        setpoint_index=index,
        field_tesla=field_tesla,
        detail_json=json.dumps(detail or {}),
    )


def shape_trial_bag(
    path: Path,
    scenario: str,
    requested_mm: Sequence[float],
    verified_mm: Sequence[float],
    window_frames_mm: Sequence[Sequence[float]],
    field_tesla: float = 0.005,
    rng_seed: int = 0,
    storage: str = "mcap",
) -> Path:
    """A two-setpoint trial (0 then ``field_tesla``); the frames of the last window are given.

    Outliers that the analysis must ignore are added: frames in the transient before "settled",
    an invalid frame inside the window, and ground-truth frames. Receive times (log times) are
    jittered and out of stamp order, so only the stamps can give the right answer.
    """
    ts = bagio.typestore()
    rng = np.random.default_rng(rng_seed)
    trial_id = f"trial_{scenario}"
    req = np.asarray(requested_mm) * 1e-3
    phi = np.deg2rad([90.0, 90.0, 90.0])
    msgs: list[tuple[float, str, Any]] = []
    start = {
        "scenario": scenario,
        "requested_dx_m": req.tolist(),
        "field_tesla": field_tesla,
        "phi_rad": phi.tolist(),
        "git_commit": "test",
    }
    msgs.append((1.0, "/trial/events", event(ts, 1.0, "start", trial_id, scenario, detail=start)))
    design = ts.types["tentacle_msgs/msg/TentacleDesign"](
        header=_header(ts, 1.1),
        phi=phi,
        grid_phi=phi,
        field_tesla=field_tesla,
        desired_dx=req,
        predicted_dx=req,
        verified_dx=np.asarray(verified_mm) * 1e-3,
        verified_by="elastica",
        feasible=True,
        stable=True,
        method="test",
        field_angle_rad=0.0,
        field_tesla_per_shape=np.zeros(0),
        field_angle_rad_per_shape=np.zeros(0),
        desired_dx_per_shape=np.zeros(0),
        verified_dx_per_shape=np.zeros(0),
    )
    msgs.append((1.1, "/trial/design", design))
    msgs.append((1.2, "/trial/events", event(ts, 1.2, "design", trial_id, scenario)))
    for index, (b, t0) in enumerate(((0.0, 2.0), (field_tesla, 4.0))):
        msgs.append((t0, "/trial/events", event(ts, t0, "setpoint", trial_id, scenario, index, b)))
        msgs.append((t0 + 0.2, "/vision/deflections", deflection(ts, t0 + 0.2, [0.05, -0.05, 0.05])))  # transient
        msgs.append((t0 + 0.5, "/trial/events", event(ts, t0 + 0.5, "settled", trial_id, scenario, index, b)))
        frames = [[0.0, 0.0, 0.0]] * 3 if index == 0 else [np.asarray(f) * 1e-3 for f in window_frames_mm]
        for k, f in enumerate(frames):
            t = t0 + 0.6 + 0.1 * k
            msgs.append((t, "/vision/deflections", deflection(ts, t, f)))
            msgs.append((t, "/sim_camera/ground_truth", deflection(ts, t, np.asarray(f) * 0.9, source="ground_truth")))
        t = t0 + 0.6 + 0.1 * len(frames)
        msgs.append((t, "/vision/deflections", deflection(ts, t, [1.0, 1.0, 1.0], valid=False)))
    msgs.append((6.0, "/trial/events", event(ts, 6.0, "end", trial_id, scenario)))
    msgs.append((6.05, "/vision/deflections", deflection(ts, 6.05, [0.05, 0.05, 0.05])))  # after the end
    jitter = rng.uniform(0.0, 0.3, len(msgs))
    types = {t: m for t, (m, _) in bagio.TRIAL_TOPICS.items()}
    rows = [(topic, types[topic], int((t + j) * NS), msg) for (t, topic, msg), j in zip(msgs, jitter)]
    rows.sort(key=lambda r: r[2])
    qos = {t: k for t, (_, k) in bagio.TRIAL_TOPICS.items()}
    return bagio.write_bag(path, rows, storage=storage, qos=qos, custom_data={"trial_id": trial_id}, chunk_bytes=1024)


def single_trial_bag(path: Path, fields_tesla: Sequence[float], tip_mm: Sequence[float]) -> Path:
    """A single-segment ramp: one setpoint per field, three frames each with the given tip dx."""
    ts = bagio.typestore()
    rows = []
    trial_id = "trial_single"
    t = 1.0
    rows.append(("/trial/events", event(ts, t, "start", trial_id, "single-ramp", detail={"scenario": "single-ramp"})))
    for i, (b, tip) in enumerate(zip(fields_tesla, tip_mm)):
        rows.append(("/trial/events", event(ts, t + 1.0, "setpoint", trial_id, "single-ramp", i, b)))
        rows.append(("/trial/events", event(ts, t + 1.5, "settled", trial_id, "single-ramp", i, b)))
        for k in range(3):
            rows.append(
                (
                    "/vision/deflections",
                    deflection(ts, t + 1.6 + 0.1 * k, [tip * 5e-4], tip_dx_m=(tip + 0.01 * (k - 1)) * 1e-3),
                )
            )
        t += 1.0
    rows.append(("/trial/events", event(ts, t + 1.0, "end", trial_id, "single-ramp")))
    types = {tp: m for tp, (m, _) in bagio.TRIAL_TOPICS.items()}
    out = [(tp, types[tp], 1_000 + i, msg) for i, (tp, msg) in enumerate(rows)]
    return bagio.write_bag(path, out)


def multishape_trial_bag(
    path: Path,
    shapes: Sequence[tuple[Sequence[float], float, float]],
    verified_mm: Sequence[Sequence[float]],
    frames_mm: Sequence[Sequence[Sequence[float]]],
) -> Path:
    """A multi-shape trial: setpoint j is shape j's field ((requested mm, field T, angle rad) each);
    ``frames_mm[j]`` are the frames in its settled window (a transient frame before each)."""
    ts = bagio.typestore()
    trial_id, scenario = "trial_multishape", "multishape"
    phi = np.deg2rad([60.0, 120.0, 200.0])
    specs = [
        {"requested_dx_m": (np.asarray(r) * 1e-3).tolist(), "field_tesla": b, "field_angle_rad": a}
        for r, b, a in shapes
    ]
    start = {
        "scenario": scenario,
        "requested_dx_m": specs[0]["requested_dx_m"],
        "field_tesla": shapes[0][1],
        "phi_rad": phi.tolist(),
        "shapes": specs,
    }
    rows = [(1.0, "/trial/events", event(ts, 1.0, "start", trial_id, scenario, detail=start))]
    flat = np.concatenate([np.asarray(v) * 1e-3 for v in verified_mm])
    k = len(phi)
    design = ts.types["tentacle_msgs/msg/TentacleDesign"](
        header=_header(ts, 1.1),
        phi=phi,
        grid_phi=phi,
        field_tesla=shapes[0][1],
        desired_dx=np.asarray(specs[0]["requested_dx_m"]),
        predicted_dx=flat[:k],
        verified_dx=flat[:k],
        verified_by="elastica",
        feasible=True,
        stable=True,
        method="test",
        field_angle_rad=shapes[0][2],
        field_tesla_per_shape=np.array([b for _, b, _ in shapes]),
        field_angle_rad_per_shape=np.array([a for _, _, a in shapes]),
        desired_dx_per_shape=np.concatenate([np.asarray(s["requested_dx_m"]) for s in specs]),
        verified_dx_per_shape=flat,
    )
    rows.append((1.1, "/trial/design", design))
    t0 = 2.0
    for j, ((_, b, a), frames) in enumerate(zip(shapes, frames_mm)):
        reported = b * math.cos(a)  # the coil reports the component along -y
        rows.append((t0, "/trial/events", event(ts, t0, "setpoint", trial_id, scenario, j, b)))
        rows.append((t0 + 0.2, "/vision/deflections", deflection(ts, t0 + 0.2, [9e-3, 9e-3, 9e-3])))  # transient
        rows.append((t0 + 0.5, "/trial/events", event(ts, t0 + 0.5, "settled", trial_id, scenario, j, reported)))
        for i, f in enumerate(frames):
            rows.append(
                (t0 + 0.6 + 0.1 * i, "/vision/deflections", deflection(ts, t0 + 0.6 + 0.1 * i, np.asarray(f) * 1e-3))
            )
        t0 += 2.0
    rows.append((t0, "/trial/events", event(ts, t0, "end", trial_id, scenario)))
    types = {t: m for t, (m, _) in bagio.TRIAL_TOPICS.items()}
    out = [(topic, types[topic], int(t * NS), msg) for t, topic, msg in rows]
    return bagio.write_bag(path, out)


# -- bags whose deflections come from the simulated plant (calibration tests) ---------------------
def _message(ts, name, **values):
    """A message of ``name`` with ``values``; fields the caller does not give get empty defaults."""
    cls = ts.types[name]
    for f in dataclasses.fields(cls):
        if f.name not in values and f.name != "__msgtype__":
            kind = str(f.type)
            values[f.name] = (
                ""
                if "str" in kind
                else False
                if "bool" in kind
                else np.zeros(0)
                if "ndarray" in kind or "list" in kind.lower()
                else 0.0
            )
    return cls(**values)


def plant_trial_bag(
    path, trial_id, phi_rad, solver, fields=(0.005, 0.002, 0.008, -0.003, -0.006), noise_m=3e-6, rng=None
):
    """A trial bag whose settled windows hold the plant's deflections (plus camera-like noise)."""
    ts = bagio.typestore()
    rng = rng or np.random.default_rng(0)
    rows = [
        (
            "/trial/events",
            event(
                ts,
                1.0,
                "start",
                trial_id,
                "custom",
                detail={"scene": "tentacle", "requested_dx_m": [1e-3, 2e-3, 3e-3], "field_tesla": fields[0]},
            ),
        )
    ]
    rows.append(
        (
            "/trial/design",
            _message(
                ts,
                "tentacle_msgs/msg/TentacleDesign",
                header=_header(ts, 1.1),
                phi=np.asarray(phi_rad),
                grid_phi=np.asarray(phi_rad),
                field_tesla=fields[0],
                desired_dx=np.array([1e-3, 2e-3, 3e-3]),
                predicted_dx=np.zeros(3),
                verified_dx=np.zeros(3),
                verified_by="elastica",
                feasible=True,
                stable=True,
                method="test",
            ),
        )
    )
    t = 2.0
    for index, b in enumerate(fields):
        truth = solver.solve(b)
        rows.append(("/trial/events", event(ts, t, "setpoint", trial_id, "custom", index, b)))
        rows.append(("/trial/events", event(ts, t + 0.5, "settled", trial_id, "custom", index, b)))
        for k in range(3):
            dx = truth.dx_m + rng.normal(0.0, noise_m, 3)
            dy = truth.dy_m + rng.normal(0.0, noise_m, 3)
            rows.append(
                (
                    "/vision/deflections",
                    _message(
                        ts,
                        "tentacle_msgs/msg/SegmentDeflections",
                        header=_header(ts, t + 0.6 + 0.1 * k),
                        dx=dx,
                        dy=dy,
                        confidence=np.ones(3),
                        x=dx,
                        y=dy - np.array([0.007, 0.021, 0.035]),
                        tip_dx=float("nan"),
                        tip_dy=0.0,
                        valid=True,
                        status="ok",
                        source="vision",
                    ),
                )
            )
        t += 1.0
    rows.append(("/trial/events", event(ts, t, "end", trial_id, "custom")))
    types = {tp: m for tp, (m, _) in bagio.TRIAL_TOPICS.items()}
    return bagio.write_bag(path, [(tp, types[tp], i + 1000, msg) for i, (tp, msg) in enumerate(rows)])


def image(ts: Any, i: int, height: int = 120, width: int = 160) -> Any:
    """A small mono8 frame stamped i s, every pixel i % 256."""
    data = np.full(height * width, i % 256, dtype=np.uint8)
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, float(i), "camera"),
        height=height,
        width=width,
        encoding="mono8",
        is_bigendian=0,
        step=width,
        data=data,
    )


def fill_bag(writer: bagio.BagWriter, n: int) -> None:
    """n rounds of (setpoint event, deflection, frame) at i s, i s + 1 ns, i s + 2 ns."""
    ts = bagio.typestore()
    writer.add_topic("/trial/events", "tentacle_msgs/msg/TrialEvent", "reliable")
    writer.add_topic("/vision/deflections", "tentacle_msgs/msg/SegmentDeflections", "reliable")
    writer.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", "sensor")
    for i in range(n):
        writer.write_message("/trial/events", i * NS, event(ts, i, "setpoint", "t", "A", index=i))
        writer.write_message("/vision/deflections", i * NS + 1, deflection(ts, i, [i * 1e-3, 0.0, -i * 1e-3]))
        writer.write_message("/camera/image_raw", i * NS + 2, image(ts, i))
