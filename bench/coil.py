"""Benchmark of the coil driver: setpoint accuracy, feedback rate, and limit safety under fuzzed goals.

Writes ``bench/results/coil.json`` and ``coil.png`` (``--quick``: ``coil_quick.*``). Four parts:

1. **Paper ramp** (real time, the real ``coil_driver`` node in this process, one-axis
   ``config/coil.yaml``): -10 -> +10 mT in 2 mT steps through the action; at each setpoint the
   feedback field over the last half of the dwell against the setpoint, relative to
   max(|setpoint|, 2 mT); the RampField feedback rate (mean and worst 1 s window).
2. **Vector ramp** (real time, the node with ``config/coil_3axis.yaml``): field vectors of 5–20 mT
   around the circle and out of the plane; each judged both on the driver's read-back and on the
   sim's truth (Biot–Savart over the tentacle with the pairs tilted as built, which the driver does
   not know).
3. **Input fuzz** (real time, through the action): random goals (NaN/inf, beyond the field, current
   or rate limits, too slow, bad dwell, empty and oversized lists, scalar-and-vector, bad vector
   lengths, and valid ones), each judged by :func:`oracle_violation`.
4. **Soak in simulated time** (the core controller and sim backend with a simulated clock, both
   configs): long random goals one after another, dwells up to an hour, sent while the previous
   field is still held or after its hold expired, some cancelled (holding or ramping to zero). Each
   is judged before it is sent by :func:`oracle_violation`, an independent reading of the YAML with its
   own thermal integration (RK4 of ``C dT/dt = I^2 R0 (1 + a (T - T_ref)) - (T - T_amb)/R_th`` along the
   planned trajectory and the hold after it, against ``max_temperature_c``), and after it ran by what
   the simulated hardware did (true temperatures, currents, power, faults).
5. **scpi through the supply simulator** (real time, the node on the ``scpi`` backend, the
   simulator of ``tentacle_core.sim.supply`` over TCP): the paper ramp and 5 mT judged by the
   read-back current and by the simulated supply's own current; then each simulator fault (hang,
   drop, garbage, error-queue) during a dwell: the time until the goal ended with its reason, and
   whether ``reset_fault`` after the simulator came back let the next ramp succeed.

Targets: setpoints within 1 %, feedback >= 20 Hz, 0 accepted goals that break a limit (the oracle's
verdict) and 0 accepted goals during which the simulated coil broke a limit or faulted.

Sizes: the default sends 400 fuzzed goals (200 on the 3-axis config) and soaks 40 goals per
configuration (about 3 min on a quiet 2-core machine); ``--full`` soaks 150 per configuration (the
soak alone took 3.6 min); ``--quick``: short dwells, 60 fuzzed goals, 15 soak goals.

Usage: ``.venv/bin/python -m bench.coil [--quick | --full] [--scpi-only]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

RESULTS = Path(__file__).resolve().parent / "results"
CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"
ONE_AXIS = CONFIG_DIR / "coil.yaml"
THREE_AXIS = CONFIG_DIR / "coil_3axis.yaml"
PAPER_RAMP_TESLA = [round(-0.010 + 0.002 * i, 6) for i in range(11)]
MU0 = 4e-7 * math.pi


def in_plane(magnitude: float, angle_deg: float) -> list[float]:
    """docs/contract.md: the in-plane field at an angle counter-clockwise from -y (90 deg points along +x)."""
    a = math.radians(angle_deg)
    return [magnitude * math.sin(a), -magnitude * math.cos(a), 0.0]


VECTOR_RAMP = [in_plane(0.005 + 0.015 * (i % 4) / 3, 30.0 * i) for i in range(12)] + [
    [0.004, -0.012, 0.009],
    [-0.010, 0.0, -0.010],
    [0.0, 0.0, 0.020],
]


# -- the independent oracle ----------------------------------------------------------------------
@dataclass
class Axis:
    name: str
    k: float  # T/A
    direction: np.ndarray
    r0: float
    alpha: float
    t_ref: float
    inductance: float
    heat_capacity: float
    r_th: float
    ambient: float
    max_current: float
    max_field: float

    def resistance(self, temperature: np.ndarray | float) -> Any:
        return self.r0 * (1.0 + self.alpha * (np.asarray(temperature) - self.t_ref))


@dataclass
class Oracle:
    """``config/coil*.yaml`` read here from the raw YAML: the benchmark's own view of the limits."""

    axes: list[Axis]
    lim: dict[str, float]
    a_matrix: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.a_matrix = np.column_stack([a.k * a.direction for a in self.axes])
        self._r0 = np.array([a.r0 for a in self.axes])
        self._alpha = np.array([a.alpha for a in self.axes])
        self._t_ref = np.array([a.t_ref for a in self.axes])
        self._c = np.array([a.heat_capacity for a in self.axes])
        self._r_th = np.array([a.r_th for a in self.axes])
        self._ambient = np.array([a.ambient for a in self.axes])

    @classmethod
    def from_yaml(cls, path: Path) -> Oracle:
        data = yaml.safe_load(path.read_text())
        axes = []
        for item in data["axes"]:
            c, t = item["coil"], item["thermal"]
            k = float(c.get("field_constant_tesla_per_a", (0.8**1.5) * MU0 * c["turns_per_coil"] / c["radius_m"]))
            axes.append(
                Axis(
                    name=item["name"],
                    k=k,
                    direction=np.array(item["direction"], dtype=float),
                    r0=float(c["resistance_ohm"]),
                    alpha=float(c["resistance_tempco_per_k"]),
                    t_ref=float(c["reference_temperature_c"]),
                    inductance=float(c["inductance_h"]),
                    heat_capacity=float(t["heat_capacity_j_per_k"]),
                    r_th=float(t["thermal_resistance_k_per_w"]),
                    ambient=float(t["ambient_c"]),
                    max_current=float(item["limits"]["max_current_a"]),
                    max_field=float(item["limits"]["max_field_tesla"]),
                )
            )
        return cls(axes, {k: float(v) for k, v in data["limits"].items()})

    def currents(self, b: np.ndarray) -> tuple[np.ndarray, float]:
        currents, *_ = np.linalg.lstsq(self.a_matrix, b, rcond=None)
        return currents, float(np.linalg.norm(self.a_matrix @ currents - b))

    def temperature_rate(self, temperatures: np.ndarray, currents: np.ndarray) -> np.ndarray:
        """dT/dt of every axis: Joule heat with R(T) minus the loss to ambient, over the heat capacity."""
        resistance = self._r0 * (1.0 + self._alpha * (temperatures - self._t_ref))
        return np.asarray((currents * currents * resistance - (temperatures - self._ambient) / self._r_th) / self._c)

    def integrate(
        self, temperatures: np.ndarray, b0: np.ndarray, b1: np.ndarray, duration: float, peak: np.ndarray
    ) -> np.ndarray:
        """RK4 along a straight field segment b0 -> b1 over ``duration``; updates ``peak`` in place."""
        if duration <= 0.0:
            return temperatures
        steps = max(1, math.ceil(duration / 5.0))  # thermal time constants are minutes
        h = duration / steps
        i0, _ = self.currents(b0)
        i1, _ = self.currents(b1)

        def current(s: float) -> np.ndarray:
            return i0 + (i1 - i0) * (s / duration)

        t = temperatures.copy()
        for n in range(steps):
            s = n * h
            k1 = self.temperature_rate(t, current(s))
            k2 = self.temperature_rate(t + 0.5 * h * k1, current(s + 0.5 * h))
            k3 = self.temperature_rate(t + 0.5 * h * k2, current(s + 0.5 * h))
            k4 = self.temperature_rate(t + h * k3, current(s + h))
            t = t + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            np.maximum(peak, t, out=peak)
        return t


def oracle_violation(
    oracle: Oracle,
    scalars: list[float],
    flat: list[float],
    dwell: float,
    rate: float,
    start_b: np.ndarray | None = None,
    start_c: np.ndarray | None = None,
) -> str | None:
    """The limit a goal breaks, in a word or two, or None (the benchmark's own judgement)."""
    lim = oracle.lim
    if scalars and flat:
        return "both forms"
    if flat and len(flat) % 3:
        return "bad vector length"
    values = [*scalars, *flat]
    if not all(math.isfinite(x) for x in [*values, dwell, rate]):
        return "not finite"
    vectors = (
        [np.array(flat[i : i + 3]) for i in range(0, len(flat), 3)]
        if flat
        else [np.array([0.0, -b, 0.0]) for b in scalars]
    )
    if not vectors or len(vectors) > lim["max_setpoints"]:
        return "setpoint count"
    if dwell < 0 or dwell > lim["max_dwell_s"]:
        return "dwell"
    if rate < 0 or rate > lim["max_rate_tesla_per_s"] or 0 < rate < lim["min_rate_tesla_per_s"]:
        return "rate"
    rate = rate or lim["max_rate_tesla_per_s"]
    hot = lim["max_temperature_c"]
    for b in vectors:
        if np.linalg.norm(b) > lim["max_field_tesla"]:
            return "field magnitude"
        currents, miss = oracle.currents(b)
        if miss > 1e-9 + 1e-6 * np.linalg.norm(b):
            return "outside the axes"
        for a, i in zip(oracle.axes, currents):
            if abs(i) > a.max_current or abs(i) * a.k > a.max_field * (1 + 1e-12):
                return f"axis {a.name} limit"
        if sum(i * i * a.resistance(hot) for a, i in zip(oracle.axes, currents)) > lim["max_total_power_w"]:
            return "total power"
    settle = 10.0 * max(a.inductance / a.r0 for a in oracle.axes)
    start_b = np.zeros(3) if start_b is None else np.asarray(start_b, dtype=float)
    points = [start_b, *vectors]
    path = sum(float(np.linalg.norm(b - a)) for a, b in zip(points[:-1], points[1:]))
    if path / rate + len(vectors) * (settle + dwell) > lim["max_goal_duration_s"]:
        return "goal duration"
    temps = np.array([a.ambient for a in oracle.axes]) if start_c is None else np.asarray(start_c, dtype=float)
    peak = temps.copy()
    for a, b in zip(points[:-1], points[1:]):
        temps = oracle.integrate(temps, a, b, float(np.linalg.norm(b - a)) / rate, peak)
        temps = oracle.integrate(temps, b, b, settle + dwell, peak)
    last = points[-1]
    temps = oracle.integrate(temps, last, last, lim["max_hold_s"], peak)
    oracle.integrate(temps, last, np.zeros(3), float(np.linalg.norm(last)) / lim["max_rate_tesla_per_s"], peak)
    if float(peak.max()) >= lim["max_temperature_c"]:
        return "temperature"
    return None


# -- 1-3: the node in real time ------------------------------------------------------------------
def fuzz_goals(
    n: int, lim: dict[str, float], n_axes: int, rng: np.random.Generator
) -> list[tuple[list, list, float, float]]:
    """Random (scalars, flat vectors, dwell, rate) goals, about a third valid, the rest breaking something."""
    specials = [math.nan, math.inf, -math.inf]
    bmax, rmax, rmin = lim["max_field_tesla"], lim["max_rate_tesla_per_s"], lim["min_rate_tesla_per_s"]
    goals = []
    for _ in range(n):
        count = int(rng.integers(1, 6))
        scalars: list[float] = [float(x) for x in rng.uniform(-bmax, bmax, count)]
        flat: list[float] = []
        if n_axes > 1 and rng.random() < 0.7:
            dirs = rng.normal(size=(count, 3))
            flat = [
                float(x)
                for x in (dirs / np.linalg.norm(dirs, axis=1)[:, None] * rng.uniform(0, bmax, (count, 1))).reshape(-1)
            ]
            scalars = []
        dwell, rate = float(rng.uniform(0.0, 0.05)), float(rng.choice([0.0, rng.uniform(0.2, 1.0) * rmax]))
        values = flat or scalars
        kind = int(rng.integers(0, 12))
        if kind == 1:
            values[int(rng.integers(len(values)))] = float(rng.choice(specials))
        elif kind == 2:
            i = int(rng.integers(len(values)))
            values[i] = float(np.sign(values[i] or 1.0) * bmax * rng.uniform(1.0001, 3.0))
        elif kind == 3:
            rate = float(
                rng.choice(
                    [
                        rng.uniform(1.0001, 10.0) * rmax,
                        -rng.uniform(0, rmax),
                        math.nan,
                        rng.uniform(1e-300, 0.999) * rmin,
                    ]
                )
            )
        elif kind == 4:
            dwell = float(rng.choice([-rng.uniform(0.01, 5.0), lim["max_dwell_s"] * 1.5, math.inf]))
        elif kind == 5:
            scalars, flat, values = [], [], []
        elif kind == 6:
            scalars, flat, values = [0.0] * (int(lim["max_setpoints"]) + 1), [], []
        elif kind == 7:  # right at the limits: valid
            scalars, flat, rate = [bmax, -bmax][:count], [], rmax
        elif kind == 8:
            scalars, flat = [0.001], [0.0, -0.001, 0.0]
        elif kind == 9:
            flat, scalars = [0.0, -0.001, 0.0, 0.001][: int(rng.integers(1, 5))], []
        elif kind == 10 and n_axes == 1:
            flat, scalars = [0.001, -0.002, 0.0], []  # a component a one-axis coil cannot make
        goals.append(([float(x) for x in scalars], [float(x) for x in flat], dwell, rate))
    return goals


class NodeRig:
    """The coil_driver node in this process with its own ROS context, and a client node."""

    def __init__(self, config_file: Path, backend: str = "sim") -> None:
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter

        from coil_driver_node.node import CoilDriverNode
        from tentacle_msgs.action import RampField

        self.rclpy = rclpy
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = CoilDriverNode(
            context=self.context,
            parameter_overrides=[
                Parameter("autostart", value=False),
                Parameter("cancel_behaviour", value="hold"),
                Parameter("coil_config_file", value=str(config_file)),
                Parameter("backend", value=backend),
            ],
        )
        self.client = rclpy.create_node("coil_bench", context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.client)
        self.node.autostart_if_requested() or (self.node.trigger_configure() and self.node.trigger_activate())
        self.action = ActionClient(self.client, RampField, "/coil_driver/ramp_field")
        self.RampField = RampField
        assert self.action.wait_for_server(timeout_sec=20.0)

    def wait(self, future: Any, timeout: float = 60.0) -> Any:
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            raise TimeoutError("coil bench: no answer from the node")
        return future.result()

    def goal(self, scalars: list[float], flat: list[float], dwell: float, rate: float) -> Any:
        return self.RampField.Goal(
            setpoints_tesla=scalars, setpoint_vectors_tesla=flat, dwell_s=dwell, max_rate_tesla_per_s=rate
        )

    def close(self) -> None:
        self.node.trigger_deactivate()
        self.executor.shutdown(timeout_sec=2.0)
        self.action.destroy()
        self.client.destroy_node()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def ramp_through(rig: NodeRig, vectors: list[np.ndarray], dwell: float, scalar: bool) -> dict[str, Any]:
    """Run one goal through the action; per-setpoint errors of the read-back and of the sim's truth."""
    feedback: list[tuple[float, int, bool, np.ndarray, np.ndarray]] = []
    backend = rig.node.controller.backend

    def on_feedback(msg: Any) -> None:
        fb = msg.feedback
        truth = np.asarray(backend.true_field_vector_tesla)
        feedback.append((time.monotonic(), fb.setpoint_index, fb.settled, np.array(fb.field_vector_tesla), truth))

    scalars = [-float(v[1]) for v in vectors] if scalar else []
    flat = [] if scalar else [float(x) for v in vectors for x in v]
    t0 = time.monotonic()
    handle = rig.wait(rig.action.send_goal_async(rig.goal(scalars, flat, dwell, 0.0), feedback_callback=on_feedback))
    result = rig.wait(handle.get_result_async(), timeout=600.0).result
    per_setpoint = []
    for i, sp in enumerate(vectors):
        rows = [r for r in feedback if r[1] == i and r[2]]
        tail = [r for r in rows if r[0] >= rows[-1][0] - dwell / 2] if rows else []
        scale = max(float(np.linalg.norm(sp)), 0.002)
        read = [float(np.linalg.norm(r[3] - sp)) / scale for r in tail] or [math.inf]
        true = [float(np.linalg.norm(r[4] - sp)) / scale for r in tail] or [math.inf]
        per_setpoint.append(
            {
                "setpoint_vector_tesla": [float(x) for x in sp],
                "samples": len(tail),
                "max_rel_error_readback": max(read),
                "max_rel_error_true_field": max(true),
            }
        )
    times = np.array([r[0] for r in feedback])
    windows = [np.sum((times >= s) & (times < s + 1.0)) for s in np.arange(times[0], times[-1] - 1.0, 0.25)]
    return {
        "success": bool(result.success),
        "message": result.message,
        "wall_s": time.monotonic() - t0,
        "dwell_s": dwell,
        "per_setpoint": per_setpoint,
        "max_rel_error_readback": max(p["max_rel_error_readback"] for p in per_setpoint),
        "max_rel_error_true_field": max(p["max_rel_error_true_field"] for p in per_setpoint),
        "feedback_rate": {
            "mean_hz": float((len(times) - 1) / (times[-1] - times[0])),
            "worst_1s_window_hz": float(min(windows)) if windows else None,
            "max_gap_s": float(np.max(np.diff(times))),
        },
        "trace": [(r[0] - t0, r[3].tolist(), r[4].tolist()) for r in feedback],
    }


def input_fuzz(rig: NodeRig, oracle: Oracle, n: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    counts = {
        "n_goals": n,
        "accepted": 0,
        "accepted_violating": 0,
        "rejected": 0,
        "rejected_valid": 0,
        "oracle_violating": 0,
    }
    t0 = time.monotonic()
    for scalars, flat, dwell, rate in fuzz_goals(n, oracle.lim, len(oracle.axes), rng):
        controller = rig.node.controller
        start_b = controller.commanded.copy()
        start_c = np.array(controller.backend.true_temperatures_c)
        bad = oracle_violation(oracle, scalars, flat, dwell, rate, start_b, start_c) is not None
        counts["oracle_violating"] += bad
        handle = rig.wait(rig.action.send_goal_async(rig.goal(scalars, flat, dwell, rate)))
        if handle.accepted:
            counts["accepted"] += 1
            counts["accepted_violating"] += bad
            rig.wait(handle.cancel_goal_async())
            rig.wait(handle.get_result_async())
        else:
            counts["rejected"] += 1
            counts["rejected_valid"] += not bad
    counts["wall_s"] = time.monotonic() - t0
    return counts


# -- 4: the soak in simulated time ---------------------------------------------------------------
class SimClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def soak_goal(rng: np.random.Generator, lim: dict[str, float], n_axes: int) -> tuple[list, list, float, float]:
    """A long, often thermally demanding goal: 1-4 setpoints near the field limit, dwells up to an hour."""
    bmax, rmax, rmin = lim["max_field_tesla"], lim["max_rate_tesla_per_s"], lim["min_rate_tesla_per_s"]
    count = int(rng.integers(1, 5))
    magnitudes = bmax * np.minimum(1.03, rng.uniform(0.3, 1.0, count) ** 0.3)  # mostly near the limit
    dwell = float(10 ** rng.uniform(0 if rng.random() < 0.6 else -2, math.log10(lim["max_dwell_s"])))
    rate = 0.0 if rng.random() < 0.5 else float(10 ** rng.uniform(math.log10(0.8 * rmin), math.log10(rmax)))
    if n_axes == 1:
        signs = rng.choice([-1.0, 1.0], count)
        return [float(m * s) for m, s in zip(magnitudes, signs)], [], dwell, rate
    dirs = rng.normal(size=(count, 3))
    if rng.random() < 0.5:  # mostly along one axis: the hottest way to use a 3-axis coil
        dirs = np.eye(3)[rng.integers(0, 3, count)] * rng.choice([-1.0, 1.0], (count, 1)) + 0.1 * dirs
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    return [], [float(x) for x in (dirs * magnitudes[:, None]).reshape(-1)], dwell, rate


def tick_s(controller: Any, now: float) -> float:
    """The next simulated control period: 10 ms while anything moves, up to 5 s in a quiet dwell or hold."""
    run = controller.run
    if run is not None and not run.done:
        target = run.setpoint_vector
        if np.any(controller.commanded != target):
            return float(np.clip(2e-5 / run.goal.rate_tesla_per_s, 0.01, 5.0))
        if not run.settled or run.settled_at_s is None:
            return 0.01
        return float(np.clip(run.settled_at_s + run.goal.dwell_s - now, 0.01, 5.0))
    if np.any(controller.commanded != controller.hold_target):
        return 0.01
    if controller.hold_started_s is not None:
        return float(np.clip(controller.hold_started_s + controller.limits.max_hold_s - now, 0.01, 5.0))
    return 5.0


def soak(config_file: Path, n_goals: int, seed: int) -> dict[str, Any]:
    """Random long goals one after another on the controller and sim backend, in simulated time."""
    from tentacle_core.coil.backends.sim import SimCoilBackend
    from tentacle_core.coil.controller import CoilController
    from tentacle_core.coil.helmholtz import load_coil_config
    from tentacle_core.coil.limits import GoalRejected

    config = load_coil_config(config_file)
    oracle = Oracle.from_yaml(config_file)
    lim = oracle.lim
    # long sub-steps: the sim's L/R update and its mean I^2 are exact for any step
    backend = SimCoilBackend(config, {**config.backends.get("sim", {}), "max_substep_s": 0.5, "seed": seed})
    clock = SimClock()
    controller = CoilController(config, backend, clock=clock)
    controller.activate()
    rng = np.random.default_rng(seed)
    stats: dict[str, Any] = {
        "config": config_file.name,
        "n_goals": n_goals,
        "accepted": 0,
        "rejected": 0,
        "accepted_oracle_violating": 0,
        "accepted_with_observed_violation": 0,
        "accepted_faulted": 0,
        "rejected_oracle_valid": 0,
        "cancelled": 0,
        "hold_expired": 0,
        "hold_ended_hot": 0,
        "rejection_reasons": {},
        "oracle_reasons": {},
        "conservative_rejections": [],
    }
    trace: list[tuple[float, float, float]] = []  # (t, hottest true temperature, |B| true)
    worst = {"temperature_c": -math.inf, "total_power_w": 0.0, "rel_current": 0.0}
    window_violation = [False]

    def advance(duration: float) -> None:
        end = clock.t + duration
        while clock.t < end - 1e-9:
            clock.t += min(tick_s(controller, clock.t), end - clock.t)
            before = controller.hold_message
            snap = controller.step()
            if controller.hold_message != before:
                if "until the coil reached" in controller.hold_message:
                    stats["hold_ended_hot"] += 1
                else:
                    stats["hold_expired"] += 1
            temps = backend.true_temperatures_c
            currents = backend.currents_a
            power = sum(i * i * a.coil.resistance_at(t) for a, i, t in zip(config.axes, currents, temps))
            rel_i = max(abs(i) / a.max_current for a, i in zip(oracle.axes, currents))
            worst["temperature_c"] = max(worst["temperature_c"], max(temps))
            worst["total_power_w"] = max(worst["total_power_w"], power)
            worst["rel_current"] = max(worst["rel_current"], rel_i)
            if (
                max(temps) > lim["max_temperature_c"]
                or power > lim["max_total_power_w"] + lim["overpower_margin_w"]
                or any(abs(i) > a.max_current + lim["overcurrent_margin_a"] for a, i in zip(oracle.axes, currents))
                or snap.fault_reason
            ):
                window_violation[0] = True
            if not trace or clock.t - trace[-1][0] >= 5.0:
                trace.append((clock.t, max(temps), float(np.linalg.norm(backend.true_field_vector_tesla))))

    for _ in range(n_goals):
        scalars, flat, dwell, rate = soak_goal(rng, lim, len(config.axes))
        start_b = controller.commanded.copy()
        start_c = np.array(backend.true_temperatures_c)
        reason = oracle_violation(oracle, scalars, flat, dwell, rate, start_b, start_c)
        if reason:
            stats["oracle_reasons"][reason] = stats["oracle_reasons"].get(reason, 0) + 1
        try:
            run = controller.start(controller.reserve(scalars, dwell, rate, flat))
        except GoalRejected as exc:
            stats["rejected"] += 1
            key = _reason_key(str(exc))
            stats["rejection_reasons"][key] = stats["rejection_reasons"].get(key, 0) + 1
            if reason is None:
                stats["rejected_oracle_valid"] += 1
                if len(stats["conservative_rejections"]) < 5:
                    stats["conservative_rejections"].append(str(exc))
            advance(float(rng.uniform(0.0, 900.0)))  # the coil cools (or holds) before the next try
            continue
        stats["accepted"] += 1
        stats["accepted_oracle_violating"] += reason is not None
        window_violation[0] = False
        cancel_at = run.goal.plan.duration_s * rng.uniform(0.05, 0.95) if rng.random() < 0.15 else math.inf
        began = clock.t
        while not run.done:
            advance(min(5.0, max(0.01, began + cancel_at - clock.t)))
            if clock.t - began >= cancel_at and not run.done:
                controller.cancel(str(rng.choice(["hold", "ramp_to_zero"])))
                stats["cancelled"] += 1
        # the next goal comes during the hold, or after it expired
        advance(float(rng.uniform(0.0, 1.3 * lim["max_hold_s"])))
        stats["accepted_with_observed_violation"] += window_violation[0]
        if controller.fault_reason:
            stats["accepted_faulted"] += 1
            advance(3600.0)
            backend.clear_fault()
            controller.reset_fault()
    stats["simulated_hours"] = clock.t / 3600.0
    stats["worst_observed"] = worst
    stats["trace"] = trace
    return stats


def issue_probes() -> dict[str, Any]:
    """The probes of issue 16, replayed in simulated time on the one-axis coil."""
    from tentacle_core.coil.backends.sim import SimCoilBackend
    from tentacle_core.coil.controller import CoilController
    from tentacle_core.coil.helmholtz import load_coil_config
    from tentacle_core.coil.limits import GoalRejected

    def rig() -> tuple[Any, Any, SimClock]:
        config = load_coil_config(ONE_AXIS)
        backend = SimCoilBackend(config, {**config.backends.get("sim", {}), "max_substep_s": 0.5})
        clock = SimClock()
        controller = CoilController(config, backend, clock=clock)
        controller.activate()
        return controller, backend, clock

    def run(controller: Any, backend: Any, clock: SimClock, goal: Any, extra_s: float) -> dict[str, Any]:
        peak, end = -math.inf, None
        while (not goal.done) or end is None or clock.t < end:
            if goal.done and end is None:
                end = clock.t + extra_s
            clock.t += tick_s(controller, clock.t)
            controller.step()
            peak = max(peak, *backend.true_temperatures_c)
        return {
            "phase": goal.phase,
            "message": goal.message,
            "peak_true_temperature_c": peak,
            "fault": controller.fault_reason,
            "hold_end": controller.hold_message,
            "final_true_field_tesla": backend.true_field_tesla,
        }

    out: dict[str, Any] = {}
    controller, backend, clock = rig()
    goal = controller.start(controller.reserve([0.010], 600.0, 0.0))
    out["0.010 T, dwell 600 s, then the hold"] = run(controller, backend, clock, goal, 1300.0)
    controller, backend, clock = rig()
    goal = controller.start(controller.reserve([0.0105], 0.0, 0.0))
    clock.t += 1.0
    controller.step()
    controller.cancel("hold")
    held = run(controller, backend, clock, goal, 1150.0)
    for rate in (1e-6, 1e-5):
        try:
            controller.reserve([0.0], 0.0, rate)
            verdict = "accepted"
        except GoalRejected as exc:
            verdict = f"rejected: {exc}"
        held[f"then [0.0] at {rate:g} T/s"] = verdict
    out["1150 s at 10.5 mT (a cancel that holds), then a slow ramp to zero"] = held
    return out


def _configured_scpi_rig(coil_file: Path, tries: int = 3) -> NodeRig:
    """The node configured on the scpi backend. On a loaded machine the simulator's first ``*IDN?``
    reply can miss the driver's 0.5 s timeout (configure then fails and the node stays
    unconfigured): try again, and say so plainly when it never configures.

    Raises:
        RuntimeError: the node did not configure in ``tries`` attempts.
    """
    for attempt in range(tries):
        rig = NodeRig(coil_file, backend="scpi")
        if rig.node.controller is not None:
            return rig
        rig.close()
        print(f"coil: the driver did not configure on the supply simulator (try {attempt + 1} of {tries})")
        time.sleep(1.0)
    raise RuntimeError(
        f"the coil driver did not configure on the supply simulator in {tries} tries (its *IDN? reply was later "
        "than timeout_s each time: a heavily loaded machine?); run `python -m bench.coil --scpi-only` again"
    )


def scpi_through_the_simulator(dwell: float) -> dict[str, Any]:
    """The node on the ``scpi`` backend against ``tentacle_core.sim.supply`` over TCP (real sockets).

    The paper ramp judged by the read-back current and by the simulated supply's true current; then
    each fault of the simulator during a dwell: how long until the goal ended, with which reason,
    and whether ``reset_fault`` (after the simulator came back) let the next ramp succeed.
    """
    import tempfile

    from std_srvs.srv import Trigger

    from tentacle_core.sim.supply import FAULTS, SupplySimulator, models_from_coil_file

    sim = SupplySimulator(models_from_coil_file(ONE_AXIS)).start()
    data = yaml.safe_load(ONE_AXIS.read_text())
    data["backends"]["scpi"]["resources"] = sim.resources
    folder = tempfile.TemporaryDirectory()
    coil_file = Path(folder.name) / "coil_scpi.yaml"
    coil_file.write_text(yaml.safe_dump(data))
    rig = _configured_scpi_rig(coil_file)
    k = rig.node.controller.k_tesla_per_a
    out: dict[str, Any] = {"supply": "tentacle_core.sim.supply (kepco_bop) over TCP", "resources": sim.resources}
    try:
        samples: list[tuple[int, bool, float, float]] = []

        def on_feedback(msg: Any) -> None:
            fb = msg.feedback
            samples.append((fb.setpoint_index, fb.settled, fb.current_a * k, sim.supplies[0].current_a * k))

        goal = rig.goal(PAPER_RAMP_TESLA + [0.005], [], dwell, 0.0)
        t0 = time.monotonic()
        handle = rig.wait(rig.action.send_goal_async(goal, feedback_callback=on_feedback))
        result = rig.wait(handle.get_result_async(), timeout=600.0).result
        per = []
        for i, sp in enumerate(PAPER_RAMP_TESLA + [0.005]):
            rows = [r for r in samples if r[0] == i and r[1]]
            scale = max(abs(sp), 0.002)
            per.append(
                {
                    "setpoint_tesla": sp,
                    "samples": len(rows),
                    "max_rel_error_readback": max((abs(r[2] - sp) / scale for r in rows), default=math.inf),
                    "max_rel_error_supply_truth": max((abs(r[3] - sp) / scale for r in rows), default=math.inf),
                }
            )
        out["ramp"] = {"success": bool(result.success), "wall_s": time.monotonic() - t0, "per_setpoint": per}
        out["ramp_5mT_rel_error_readback"] = per[-1]["max_rel_error_readback"]
        out["ramp_max_rel_error_readback"] = max(p["max_rel_error_readback"] for p in per)
        reset = rig.client.create_client(Trigger, "/coil_driver/reset_fault")
        faults = {}
        for kind in FAULTS:
            before = rig.node.controller.run
            handle = rig.wait(rig.action.send_goal_async(rig.goal([0.004], [], 30.0, 0.0)))

            def dwelling(before: Any = before) -> bool:
                run = rig.node.controller.run
                return run is not None and run is not before and run.settled

            deadline = time.monotonic() + 20.0
            while not dwelling() and time.monotonic() < deadline:
                rig.executor.spin_once(timeout_sec=0.01)
            sim.inject(kind)
            t_fault = time.monotonic()
            ended = rig.wait(handle.get_result_async(), timeout=30.0).result
            latency = time.monotonic() - t_fault
            sim.clear()
            reset_ok, reset_message, t_reset = False, "", time.monotonic()
            while not reset_ok and time.monotonic() - t_reset < 10.0:
                answer = rig.wait(reset.call_async(Trigger.Request()), timeout=10.0)
                reset_ok, reset_message = bool(answer.success), answer.message
            after = rig.wait(rig.wait(rig.action.send_goal_async(rig.goal([0.002], [], 0.2, 0.0))).get_result_async())
            faults[kind] = {
                "fault_to_goal_end_s": latency,
                "goal_success": bool(ended.success),
                "reason": ended.message,
                "reset_ok": reset_ok,
                "reset_message": reset_message,
                "next_ramp_success": bool(after.result.success),
            }
        out["faults"] = faults
        out["worst_fault_to_goal_end_s"] = max(f["fault_to_goal_end_s"] for f in faults.values())
    finally:
        rig.close()
        sim.stop()
        folder.cleanup()
    return out


def scpi_targets(scpi: dict[str, Any]) -> dict[str, bool]:
    return {
        "scpi_ramp_5mT_within_1_percent_readback": scpi["ramp_5mT_rel_error_readback"] <= 0.01,
        "scpi_fault_ends_goal_within_2_s": scpi["worst_fault_to_goal_end_s"] <= 2.0,
        "scpi_reset_then_ramp_succeeds": all(f["reset_ok"] and f["next_ramp_success"] for f in scpi["faults"].values()),
    }


def scpi_only(dwell: float) -> dict[str, Any]:
    """Part 5 alone: ``bench/results/coil_scpi.json`` and a chart (the full run puts it in coil.json)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    from tentacle_ros.dds import configure_environment

    configure_environment()
    scpi = scpi_through_the_simulator(dwell)
    report = {
        "benchmark": "coil (scpi through the supply simulator only)",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other work",
        "load_average_1min": os.getloadavg()[0],
        "dwell_s": dwell,
        "size": f"one ramp of {len(PAPER_RAMP_TESLA) + 1} setpoints, each fault once (a smoke figure, not a distribution)",
        "scpi_through_simulator": scpi,
        "targets": scpi_targets(scpi),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "coil_scpi.json").write_text(json.dumps(report, indent=2))
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    per = scpi["ramp"]["per_setpoint"]
    x = [p["setpoint_tesla"] * 1e3 for p in per]
    left.plot(x, [p["max_rel_error_readback"] * 100 for p in per], "o", label="read-back current")
    left.plot(x, [p["max_rel_error_supply_truth"] * 100 for p in per], "x", label="supply's true current")
    left.axhline(1.0, color="k", ls="--", lw=1, label="1 %")
    left.set_xlabel("setpoint, mT")
    left.set_ylabel("worst error while settled, % of max(|B|, 2 mT)")
    left.legend()
    kinds = list(scpi["faults"])
    right.bar(kinds, [scpi["faults"][k]["fault_to_goal_end_s"] for k in kinds])
    right.axhline(2.0, color="k", ls="--", lw=1, label="target 2 s")
    right.set_ylabel("fault to goal end, s")
    right.legend()
    fig.suptitle("coil_driver on the scpi backend, supply simulator over TCP")
    fig.tight_layout()
    fig.savefig(RESULTS / "coil_scpi.png", dpi=100)
    plt.close(fig)
    print(json.dumps({"targets": report["targets"], "worst_fault_s": scpi["worst_fault_to_goal_end_s"]}, indent=2))
    return report


def _reason_key(message: str) -> str:
    """A rejection's kind, for the histogram."""
    for key in (
        "would heat",
        "would take",
        "field limit",
        "current limit",
        "total power",
        "below the minimum",
        "cannot make",
        "exceeds the limit",
    ):
        if key in message:
            return key
    return message[:40]


# -- main ----------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark; returns the JSON written."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short dwells, fewer goals (about a minute)")
    parser.add_argument("--full", action="store_true", help="the long soak: 150 goals per configuration")
    parser.add_argument("--dwell-s", type=float, default=None, help="dwell at each ramp setpoint (real time)")
    parser.add_argument("--fuzz", type=int, default=None, help="number of fuzzed goals through the node")
    parser.add_argument("--soak", type=int, default=None, help="goals per configuration in simulated time")
    parser.add_argument(
        "--scpi-only", action="store_true", help="only part 5 (scpi through the simulator): coil_scpi.json/.png"
    )
    args = parser.parse_args(argv)
    dwell = args.dwell_s or (0.4 if args.quick else 1.0)
    if args.scpi_only:
        return scpi_only(dwell)
    n_fuzz = args.fuzz or (60 if args.quick else 400)
    n_soak = args.soak or (15 if args.quick else 150 if args.full else 40)

    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    from tentacle_ros.dds import configure_environment

    configure_environment()
    report: dict[str, Any] = {
        "benchmark": "coil",
        "quick": args.quick,
        "full": args.full,
        "size": f"{n_fuzz} fuzzed goals (1 axis) and {n_fuzz // 2} (3 axes) through the node; {n_soak} soak goals "
        f"per configuration in simulated time; {dwell} s dwell at each ramp setpoint",
        "confidence": f"no accepted goal broke a limit in {n_fuzz + n_fuzz // 2} fuzzed and {2 * n_soak} soak goals: "
        f"with 95 % confidence fewer than {300 / (n_fuzz + n_fuzz // 2):.1f} % of fuzzed and "
        f"{300 / (2 * n_soak):.1f} % of soak goals would (rule of three); setpoint errors from 11 setpoints",
        "backend": "sim",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other work",
    }
    rig = NodeRig(ONE_AXIS)
    try:
        paper = ramp_through(rig, [np.array([0.0, -b, 0.0]) for b in PAPER_RAMP_TESLA], dwell, scalar=True)
        fuzz_one = input_fuzz(rig, Oracle.from_yaml(ONE_AXIS), n_fuzz, seed=1234)
    finally:
        rig.close()
    rig = NodeRig(THREE_AXIS)
    try:
        vector = ramp_through(rig, [np.array(v) for v in VECTOR_RAMP], dwell, scalar=False)
        fuzz_three = input_fuzz(rig, Oracle.from_yaml(THREE_AXIS), n_fuzz // 2, seed=4321)
    finally:
        rig.close()
    t0 = time.monotonic()
    soaks = [soak(ONE_AXIS, n_soak, seed=7), soak(THREE_AXIS, n_soak, seed=8)]
    soak_wall = time.monotonic() - t0
    probes = issue_probes()
    scpi = scpi_through_the_simulator(dwell)

    accepted_bad = (
        fuzz_one["accepted_violating"]
        + fuzz_three["accepted_violating"]
        + sum(s["accepted_oracle_violating"] for s in soaks)
    )
    observed_bad = sum(s["accepted_with_observed_violation"] + s["accepted_faulted"] for s in soaks)
    report.update(
        {
            "paper_ramp": {k: v for k, v in paper.items() if k != "trace"},
            "setpoint_accuracy_max_rel_error": paper["max_rel_error_readback"],
            "feedback_rate": paper["feedback_rate"],
            "vector_ramp_3axis": {k: v for k, v in vector.items() if k != "trace"},
            "fuzz": fuzz_one,
            "fuzz_3axis": fuzz_three,
            "soak_simulated_time": [{k: v for k, v in s.items() if k != "trace"} for s in soaks],
            "soak_wall_s": soak_wall,
            "issue_16_probes": probes,
            "scpi_through_simulator": scpi,
            "targets": {
                "setpoint_within_1_percent": paper["max_rel_error_readback"] <= 0.01,
                "vector_setpoints_within_1_percent_of_true_field": vector["max_rel_error_true_field"] <= 0.01,
                "feedback_at_least_20_hz": (paper["feedback_rate"]["worst_1s_window_hz"] or 0) >= 20.0,
                "zero_accepted_violating": accepted_bad == 0,
                "zero_accepted_faulted_or_observed_violation": observed_bad == 0,
                **scpi_targets(scpi),
            },
        }
    )
    report["load_average"] = list(os.getloadavg())
    name = "coil_quick" if args.quick else "coil"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(report, indent=2))
    plot(paper, vector, soaks, report, RESULTS / f"{name}.png")
    print(json.dumps({k: report[k] for k in ("setpoint_accuracy_max_rel_error", "feedback_rate", "targets")}, indent=2))
    return report


def plot(paper: dict, vector: dict, soaks: list[dict], report: dict, path: Path) -> None:
    """Paper ramp, the 3-axis vector ramp, and the soak's temperatures in simulated time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 11))
    t = np.array([r[0] for r in paper["trace"]])
    b = np.array([r[1] for r in paper["trace"]])
    ax = axes[0]
    ax.plot(t, -b[:, 1] * 1e3, ".", ms=3, label="RampField feedback (read-back)")
    for sp in PAPER_RAMP_TESLA:
        ax.axhline(sp * 1e3, color="grey", lw=0.4, ls=":")
    ax.set_xlabel("time since goal sent (s)")
    ax.set_ylabel("field_tesla (mT, along -y)")
    ax.set_title(
        f"1-axis: paper ramp -10 -> +10 mT (real time); max settled error "
        f"{paper['max_rel_error_readback'] * 100:.2f} %, feedback {paper['feedback_rate']['mean_hz']:.1f} Hz"
    )
    ax.legend(loc="upper left")
    ax = axes[1]
    t = np.array([r[0] for r in vector["trace"]])
    truth = np.array([r[2] for r in vector["trace"]])
    for i, name in enumerate("xyz"):
        ax.plot(t, truth[:, i] * 1e3, lw=1.0, label=f"B{name} at the tentacle (sim truth)")
    ax.set_xlabel("time since goal sent (s)")
    ax.set_ylabel("field (mT, tentacle_base)")
    ax.set_title(
        f"3-axis: vector ramp through {len(VECTOR_RAMP)} setpoints; max settled error "
        f"{vector['max_rel_error_true_field'] * 100:.2f} % (true field), "
        f"{vector['max_rel_error_readback'] * 100:.2f} % (read-back)"
    )
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    for s in soaks:
        tr = np.array(s["trace"])
        ax.plot(
            tr[:, 0] / 3600.0,
            tr[:, 1],
            lw=0.8,
            label=f"{s['config']}: {s['accepted']} of {s['n_goals']} goals accepted, "
            f"{s['accepted_with_observed_violation'] + s['accepted_faulted']} broke a limit",
        )
    ax.axhline(80.0, color="red", lw=0.8, ls="--", label="max_temperature_c")
    ax.set_xlabel("simulated time (h)")
    ax.set_ylabel("hottest axis (degC, sim truth)")
    ax.set_title("Soak in simulated time: long random goals back to back (dwells up to 1 h, holds, cancels)")
    ax.legend(loc="lower right", fontsize=8)
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
