"""`tentacle trial`: one recorded trial on the running lab (simulated or real).

A tentacle trial requests a design, has the plant "fabricate" it (the simulated plant follows the
latched design; a real lab fabricates by hand and starts the trial after), takes the vision
reference frame at zero field, ramps the field to the design field, waits until the measurement
settles, and ramps back to zero. The single-segment trial ramps −10…+10 mT in 2 mT steps (docs/contract.md).
A multi-shape trial (``--dx-mm … --field-mt … --dx-mm … --field-mt …``) requests ONE design for all
its (shape, field) pairs and visits their fields in order, recording the settled shape at each.
A recorder process writes every trial topic into ``runs/<trial_id>`` (rosbag2, MCAP by default);
the trial's milestones go to ``/trial/events`` so the bag explains itself.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tentacle_core.config import DATA_DIR, RUNS_DIR

if TYPE_CHECKING:
    from tentacle_lab.watch import LabWatch

#: the paper's scenarios: requested dx (m) at +5 mT (docs/contract.md)
SCENARIOS_M = {"A": (2e-3, 6e-3, 5e-3), "B": (-1e-3, -2e-3, 1e-3), "C": (1e-3, 0.0, -5e-3)}
SINGLE_RAMP_TESLA = tuple(round(-0.010 + 0.002 * i, 6) for i in range(11))
SINGLE_PHI_DEG = 90.0
#: a setpoint's measurement window stays open until it holds this many valid frames (or the timeout, s)
WINDOW_MIN_FRAMES, WINDOW_TIMEOUT_S = 3, 10.0
#: the identification ramp recorded after the design field (`--identify`): levels of both signs within
#: the coil's limit, one weak (near-linear) and one strong (nonlinear) each way, so that a single bag
#: separates moment from modulus (bench/campaign.py measures the standard errors per number of levels);
#: on three tentacles or more it also identifies the clamp's compliance and a tip mass (analysis/calibrate.py)
IDENTIFICATION_TESLA = (0.002, 0.008, -0.003, -0.006)
#: a trim never asks for more than this (the design solver's coil limit, config/design.yaml)
TRIM_LIMIT_TESLA = 0.010


#: trial events the operator is told about as they happen (setpoint index from 1, field in mT)
PHASES = {
    "start": "phase: start (field to zero, plant and vision set up)",
    "reference": "phase: reference frame taken at zero field",
    "setpoint": "phase: setpoint {index}, ramping to {mt:+.2f} mT",
    "end": "phase: end (field back to zero)",
}


class TrialError(RuntimeError):
    """The trial could not go on; the message says at which step and why."""


RAMP_ACTION = "/coil_driver/ramp_field"


@dataclass
class TrialPlan:
    """What a trial does."""

    scenario: str  # "A", "B", "C", "single-ramp" or "custom"
    desired_dx_m: tuple[float, ...] = ()
    field_tesla: float = 0.005
    setpoints_tesla: tuple[float, ...] = ()
    dwell_s: float = 0.5
    settle_timeout_s: float = 15.0
    settle_tolerance_m: float = 2e-5
    record_camera_every: int = 1
    metadata: dict[str, Any] = field(default_factory=dict)
    scene: str = "tentacle"  # what the plant fabricates and vision measures: a config/scenes/ name or a file
    trim: bool = False  # after the setpoints, trim the field to the request from the vision's deflections
    #: multi-shape trials: (desired dx (m), field strength (T), field angle (rad)) per shape, visited in order
    shapes: tuple[tuple[tuple[float, ...], float, float], ...] = ()

    @property
    def is_multishape(self) -> bool:
        return bool(self.shapes)

    @classmethod
    def multishape(cls, shapes: list[tuple[tuple[float, ...], float, float]], **kwargs: Any) -> TrialPlan:
        """A trial of one design through several (shape, field) pairs; setpoint j is shape j's field."""
        if len(shapes) < 2:
            raise TrialError("a multi-shape trial needs at least two (shape, field) pairs")
        return cls(
            "multishape",
            tuple(shapes[0][0]),
            shapes[0][1],
            tuple(b for _, b, _ in shapes),
            shapes=tuple((tuple(d), float(b), float(a)) for d, b, a in shapes),
            **kwargs,
        )

    def setpoint_angle_rad(self, index: int) -> float:
        """The field angle of setpoint ``index`` (0 outside a multi-shape trial's shapes)."""
        return self.shapes[index][2] if index < len(self.shapes) else 0.0

    @property
    def is_single(self) -> bool:
        return self.scenario == "single-ramp"

    @classmethod
    def from_scenario(
        cls, scenario: str, field_tesla: float = 0.005, identify: bool = False, **kwargs: Any
    ) -> TrialPlan:
        if scenario == "single-ramp":
            return cls(scenario, (), SINGLE_RAMP_TESLA[-1], SINGLE_RAMP_TESLA, **kwargs)
        if scenario not in SCENARIOS_M:
            raise TrialError(f"unknown scenario '{scenario}': expected A, B, C or single-ramp")
        return cls(scenario, SCENARIOS_M[scenario], field_tesla, setpoints_for(field_tesla, identify), **kwargs)


def setpoints_for(field_tesla: float, identify: bool) -> tuple[float, ...]:
    """The design field, then (``identify``) the identification ramp."""
    return (field_tesla,) + (IDENTIFICATION_TESLA if identify else ())


def git_commit() -> str:
    try:
        return (
            subprocess.run(
                ["git", "-C", str(DATA_DIR), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
            ).stdout.strip()
            or "unknown"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class TrialRunner:
    """Drives one trial through the lab's services and actions; see the module docstring."""

    def __init__(
        self, session: Any, plan: TrialPlan, trial_id: str, log: Any = print, watch: LabWatch | None = None
    ) -> None:
        from tentacle_msgs.msg import SegmentDeflections, TentacleDesign, TentacleShape, TrialEvent
        from tentacle_ros.qos import LATCHED, RELIABLE, SENSOR

        self.session, self.plan, self.trial_id, self.log, self.watch = session, plan, trial_id, log, watch
        #: where the trial is, for a reason ("at setpoint 4/11"); the goal running on the coil, if any
        self.where = "at the start"
        self.active_goal: Any = None
        self._ramp_client: Any = None
        node = session.node
        self.events = node.create_publisher(TrialEvent, "/trial/events", RELIABLE)
        self.design_pub = node.create_publisher(TentacleDesign, "/trial/design", LATCHED)
        self.measurements: list[Any] = []
        self.shape: Any = None
        node.create_subscription(SegmentDeflections, "/vision/deflections", self.measurements.append, 50)
        node.create_subscription(TentacleShape, "/sim_camera/shape", lambda m: setattr(self, "shape", m), SENSOR)

    # -- helpers ----------------------------------------------------------------------------------
    def event(self, name: str, setpoint_index: int = 0, field_tesla: float = 0.0, **detail: Any) -> None:
        from tentacle_msgs.msg import TrialEvent

        msg = TrialEvent(
            trial_id=self.trial_id,
            event=name,
            scenario=self.plan.scenario,
            setpoint_index=setpoint_index,
            field_tesla=float(field_tesla),
            detail_json=json.dumps(detail, default=float),
        )
        msg.header.stamp = self.session.node.get_clock().now().to_msg()
        self.events.publish(msg)
        if name in PHASES:  # the operator sees where the trial is (the viewer shows /trial/events too)
            self.log(f"  {self.plan.scenario}: {PHASES[name].format(index=setpoint_index + 1, mt=field_tesla * 1e3)}")
        self.session.spin_for(0.05)

    def latest_measurement(self) -> str:
        """The vision's latest deflections in words (mm), or why there is no number."""
        if not self.measurements:
            return "no measurement yet"
        m = self.measurements[-1]
        if not m.valid:
            return f"invalid ({m.status})"
        return "dx = " + ", ".join(f"{v * 1e3:+.3f}" for v in m.dx) + " mm"

    def set_parameters(self, node_name: str, **values: Any) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        def typed(name: str, value: Any) -> Parameter[Any]:
            if isinstance(value, (list, tuple)):  # an empty list must still be a double array
                return Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])
            return Parameter(name, value=value)

        params = [typed(k, v).to_parameter_msg() for k, v in values.items()]
        with self.busy():
            response = self.session.call(
                SetParameters, f"/{node_name}/set_parameters", SetParameters.Request(parameters=params)
            )
        for (name, _), result in zip(values.items(), response.results):
            if not result.successful:
                raise TrialError(f"{node_name}: parameter {name} refused: {result.reason}")

    def trigger(self, service: str) -> str:
        from std_srvs.srv import Trigger

        with self.busy():
            response = self.session.call(Trigger, service, Trigger.Request())
        if not response.success:
            raise TrialError(f"{service}: {response.message or 'refused without a reason'}")
        return str(response.message)

    def ramp(
        self,
        setpoints: tuple[float, ...],
        dwell_s: float,
        angles_rad: tuple[float, ...] = (),
        server_timeout_s: float = 30.0,
        result_timeout_s: float | None = None,
        explain_rejection: bool = True,
        answer_timeout_s: float = 10.0,
    ) -> Any:
        """Send a RampField goal and wait for its result (vector setpoints where a field has an angle).

        Raises:
            TrialError: the goal was rejected, aborted, canceled or lost; the message gives the driver's
                reason, or the goal's status and how many coil drivers answer when there is none.
        """
        from action_msgs.msg import GoalStatus

        from tentacle_core.physics.field import FieldVector
        from tentacle_msgs.action import RampField
        from tentacle_ros.client import goal_status_name

        if self._ramp_client is None:  # one client for the trial: each new one must be discovered again
            self._ramp_client = self.session.action_client(RampField, RAMP_ACTION, timeout_s=server_timeout_s)
        elif not self._ramp_client.server_is_ready():
            self.session.wait_action_ready(
                self._ramp_client, RAMP_ACTION, server_timeout_s, f"action {RAMP_ACTION} (is the coil driver up?)"
            )
        client = self._ramp_client
        goal = RampField.Goal(setpoints_tesla=[float(b) for b in setpoints], dwell_s=float(dwell_s))
        if any(angles_rad):  # a scalar goal keeps working on a one-axis coil; a vector needs the axes
            goal.setpoints_tesla = []
            goal.setpoint_vectors_tesla = [
                float(c) for b, a in zip(setpoints, angles_rad) for c in FieldVector(b, a).components_tesla
            ]
        what = f"the ramp to {', '.join(f'{b * 1e3:+.2f}' for b in setpoints)} mT"
        handle = self.session.wait_for(
            client.send_goal_async(goal), answer_timeout_s, f"{what}: the coil driver's answer"
        )
        if not handle.accepted:
            why = self.rejection_reason() if explain_rejection else "see /diagnostics last_rejection"
            raise TrialError(f"coil driver rejected {what}: {why}{self.servers_note()}")
        self.active_goal = handle
        patience_s = 60.0 + 10 * len(setpoints) if result_timeout_s is None else result_timeout_s
        # on a loss or timeout the goal stays the active one: fail() cancels it (the driver ramps down)
        response = self.session.wait_for(handle.get_result_async(), patience_s, f"{what}: result")
        self.active_goal = None
        result = response.result
        if response.status == GoalStatus.STATUS_SUCCEEDED and result.success:
            return result
        status = goal_status_name(response.status)
        if response.status == GoalStatus.STATUS_UNKNOWN:
            reason = "the coil driver that answered does not know the goal (status unknown)"
        else:
            reason = f"{result.message or 'no reason given'} (goal {status})"
        raise TrialError(f"ramp failed: {what}: {reason}{self.servers_note()}")

    def rejection_reason(self) -> str:
        """Why the coil driver refused the last goal (its /diagnostics ``last_rejection``), or what is known."""
        if self.watch is None:
            return "no reason received (watch /diagnostics: last_rejection)"
        before = dict(self.watch.coil_diagnostics)
        end = time.monotonic() + 2.5  # the driver's diagnostics come at 1 Hz
        while time.monotonic() < end and self.watch.coil_diagnostics == before:
            self.session.executor.spin_once(timeout_sec=0.05)
        reason = self.watch.coil_diagnostics.get("last_rejection", "")
        return reason or "no reason on the coil driver's /diagnostics (last_rejection is empty)"

    def servers_note(self) -> str:
        """A note when more than one coil driver serves the ramp action (another lab on this ROS domain)."""
        nodes = sorted(
            {
                f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                for info in self.session.node.get_publishers_info_by_topic(RAMP_ACTION + "/_action/status")
            }
        )
        count = len(self.session.node.get_publishers_info_by_topic(RAMP_ACTION + "/_action/status"))
        if count <= 1:
            return ""
        return (
            f"; {count} action servers of {RAMP_ACTION} are visible ({', '.join(nodes)}) on ROS domain "
            f"{os.environ.get('ROS_DOMAIN_ID', '0')}: a second lab on this domain, or a restarted driver "
            "whose old process has not left the graph yet"
        )

    def busy(self) -> contextlib.AbstractContextManager[None]:
        """While the trial waits on a call, a silent stream is no loss (the called node is computing)."""
        return self.watch.busy() if self.watch is not None else contextlib.nullcontext()

    # -- failing safely ---------------------------------------------------------------------------
    def fail(self, exc: BaseException) -> TrialError:
        """After ``exc``: the field to zero, the cause recorded as an "error" event; the error to raise.

        The reason is one line naming the node and where the trial was ("vision lost at setpoint 4/11
        (...)"), or the exception's own reason (never empty), plus whether the field reached zero.
        """
        from tentacle_lab.watch import LabLost
        from tentacle_ros.client import reason_of

        self.session.guard = None  # the trial is over: waits from here on must not raise the loss again
        if isinstance(exc, LabLost):
            reason, loss = str(exc), exc.loss
            detail: dict[str, Any] = {"node": loss.node, "cause": loss.cause, "what": loss.detail}
        elif isinstance(exc, KeyboardInterrupt):
            reason, detail = f"interrupted by the operator {self.where}", {"cause": "interrupted"}
        elif isinstance(exc, SystemExit):
            reason, detail = f"stopped by a signal {self.where}", {"cause": "signal"}
        else:
            reason, detail = reason_of(exc), {"cause": type(exc).__name__}
        noticed = time.monotonic()
        self.log(f"  {self.plan.scenario}: {reason}: the field goes to zero, the bag is closed")
        driver_lost = isinstance(exc, LabLost) and exc.loss.node == "coil_driver"
        zero_s, how = self.stop_field(driver_lost=driver_lost)
        field_note = (
            f"field at zero {zero_s:.1f} s after the trial noticed"
            if zero_s is not None
            else f"FIELD NOT CONFIRMED AT ZERO: {how}"
        )
        self.event("error", reason=reason, where=self.where, field_zero_after_s=zero_s, field_note=field_note, **detail)
        self.log(f"  {self.plan.scenario}: stopped: {reason}; {field_note} ({time.monotonic() - noticed:.1f} s)")
        return TrialError(f"{reason}; {field_note}")

    def stop_field(self, within_s: float = 2.0, driver_lost: bool = False) -> tuple[float | None, str]:
        """Cancel a running goal and ramp the coil to zero; (seconds until the coil read zero, or None; why not).

        The coil's own state confirms the zero, not a goal's result; the trial does not wait long for a
        driver that is gone (``driver_lost``: nobody to ask; a restarted driver starts at zero, and its
        first state is awaited a little longer).
        """
        from tentacle_ros.client import reason_of

        t0 = time.monotonic()
        if driver_lost:
            self.active_goal = None
            zero_s = self.wait_field_zero(t0, t0 + 3.0 * within_s)
            if zero_s is not None:
                return zero_s, ""
            return None, (
                "the coil driver is gone; the lab restarts it at zero field, but a supply left without its "
                "driver may hold its last current: check it"
            )
        problems = []
        if self.active_goal is not None:  # the driver ramps to zero on cancel (cancel_behaviour)
            try:
                self.session.wait_for(self.active_goal.cancel_goal_async(), 1.0, "the cancel of the running ramp")
            except (TimeoutError, RuntimeError) as exc:
                problems.append(reason_of(exc))
            self.active_goal = None
            zero_s = self.wait_field_zero(t0, t0 + within_s)
            if zero_s is not None:
                return zero_s, ""
        try:
            self.ramp(
                (0.0,),
                0.05,
                server_timeout_s=1.5,
                result_timeout_s=within_s,
                answer_timeout_s=within_s,
                explain_rejection=False,
            )
        except (TrialError, TimeoutError) as exc:
            problems.append(reason_of(exc))
        zero_s = self.wait_field_zero(t0, time.monotonic() + 1.0)
        if zero_s is not None:
            return zero_s, ""
        if self.watch is None:
            return (None, "; ".join(problems)) if problems else (time.monotonic() - t0, "")
        seen = self.watch.coil_state_at is not None and self.watch.coil_state_at > t0
        state = f"|B| = {self.watch.field_magnitude_tesla() * 1e3:.3f} mT" if seen else "no coil state since"
        return None, f"{state} ({'; '.join(problems) or 'the driver did not report zero'})"

    def wait_field_zero(self, since: float, until: float) -> float | None:
        """Seconds from ``since`` to the first coil state after it that reads zero (None by ``until``)."""
        from tentacle_lab.watch import ZERO_FIELD_TESLA

        watch = self.watch
        if watch is None:
            return None
        while True:
            at = watch.coil_state_at
            if at is not None and at > since and watch.field_magnitude_tesla() <= ZERO_FIELD_TESLA:
                return at - since
            if time.monotonic() >= until:
                return None
            self.session.executor.spin_once(timeout_sec=0.05)

    def hold_window(self, min_frames: int, timeout_s: float) -> None:
        """Keep a setpoint's measurement window open at least 0.5 s and until ``min_frames`` valid frames
        stamped inside it arrived (a loaded machine's vision may give one frame a second), or ``timeout_s``."""
        opened, start = time.time(), len(self.measurements)
        self.session.spin_for(0.5)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            inside = [m for m in self.measurements[start:] if m.valid and _stamp(m) >= opened]
            if len(inside) >= min_frames:
                return
            self.session.spin_for(0.1)

    def wait_settled(self, since: float) -> tuple[bool, np.ndarray | None]:
        """Wait until the last five valid measurements agree within the tolerance."""
        end = time.monotonic() + self.plan.settle_timeout_s
        next_report = time.monotonic() + 1.0
        while time.monotonic() < end:
            self.session.spin_for(0.1)
            if time.monotonic() >= next_report:
                next_report += 1.0
                self.log(f"  {self.plan.scenario}: settling, latest {self.latest_measurement()}")
            recent = [np.asarray(m.dx) for m in self.measurements[-5:] if m.valid]
            stamps_ok = all(_stamp(m) >= since for m in self.measurements[-5:])
            if (
                len(recent) == 5
                and stamps_ok
                and np.ptp(np.stack(recent), axis=0).max() <= self.plan.settle_tolerance_m
            ):
                return True, np.median(np.stack(recent), axis=0)
        return False, None

    # -- the trial --------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        plan = self.plan
        scene = "single" if plan.is_single else plan.scene
        shapes = [{"requested_dx_m": list(d), "field_tesla": b, "field_angle_rad": a} for d, b, a in plan.shapes]
        extra: dict[str, Any] = {"shapes": shapes} if shapes else {}
        self.event(
            "start",
            **plan.metadata,
            scene=scene,
            requested_dx_m=list(plan.desired_dx_m),
            field_tesla=plan.field_tesla,
            setpoints_tesla=list(plan.setpoints_tesla),
            git_commit=git_commit(),
            trial_id=self.trial_id,
            **extra,
        )
        self.ramp((0.0,), 0.2)
        summary: dict[str, Any] = {"trial_id": self.trial_id, "scenario": plan.scenario, "scene": scene}
        self.where = "while setting up the plant and vision"
        if plan.is_single:
            self.set_parameters("sim_camera", scene="single", phi_deg=[SINGLE_PHI_DEG])
            self.set_parameters("vision", scene="single")
            expected_phi = [math.radians(SINGLE_PHI_DEG)]
        else:
            # phi_deg first: the service sets one parameter after the other, and the single specimen's
            # one angle would not fit the tentacle's scene
            self.set_parameters("sim_camera", phi_deg=[], scene=scene)
            self.set_parameters("vision", scene=scene)
            self.where = "while designing"
            expected_phi = self.design(summary)
        self.where = "waiting for the plant to take the design"
        self.wait_for_fabrication(expected_phi)
        self.session.spin_for(0.5)
        self.where = "taking the reference frame"
        self.trigger("/vision/capture_reference")
        self.event("reference")
        measured = []
        for index, setpoint in enumerate(plan.setpoints_tesla):
            self.where = f"at setpoint {index + 1}/{len(plan.setpoints_tesla)}"
            self.event("setpoint", index, setpoint)
            t_sent = time.time()
            result = self.ramp((setpoint,), plan.dwell_s, (plan.setpoint_angle_rad(index),))
            settled, dx = self.wait_settled(t_sent)
            self.event(
                "settled", index, result.final_field_tesla, settled=settled, dx_m=None if dx is None else dx.tolist()
            )
            self.hold_window(WINDOW_MIN_FRAMES, WINDOW_TIMEOUT_S)  # the measurement window the analysis reads
            measured.append(None if dx is None else dx.tolist())
            self.log(
                f"  {plan.scenario}: setpoint {index + 1}/{len(plan.setpoints_tesla)} "
                f"{setpoint * 1e3:+.1f} mT: "
                + ("settled" if settled else "NOT settled")
                + ("" if dx is None else f", dx = {', '.join(f'{v * 1e3:+.3f}' for v in dx)} mm")
            )
        if plan.trim and not plan.is_single:
            self.where = "while trimming the field"
            summary["trim"] = self.trim(measured[0], len(plan.setpoints_tesla))
        self.where = "at the end"
        self.event("end")  # the last measurement window closes here; the return to zero is housekeeping
        self.ramp((0.0,), 0.2)
        summary["measured_dx_m"] = measured
        return summary

    def trim(self, start_dx: list[float] | None, first_index: int) -> dict[str, Any]:
        """Closed-loop field trim (tentacle_core.analysis.trim); every step is a recorded setpoint."""
        from dataclasses import asdict

        from tentacle_core.analysis.trim import trim_field

        if start_dx is None:
            raise TrialError("trim: no settled measurement at the design field to start from")
        t0 = time.monotonic()
        index = [first_index]

        def measure(field_tesla: float) -> np.ndarray | None:
            self.event("setpoint", index[0], field_tesla, trim=True)
            t_sent = time.time()
            result = self.ramp((field_tesla,), 0.1)
            settled, dx = self.wait_settled(t_sent)
            self.event(
                "settled",
                index[0],
                result.final_field_tesla,
                settled=settled,
                trim=True,
                dx_m=None if dx is None else dx.tolist(),
            )
            self.session.spin_for(0.2)
            self.log(
                f"  trim step {index[0] - first_index + 1}: {field_tesla * 1e3:+.3f} mT"
                + ("" if dx is None else f", dx = {', '.join(f'{v * 1e3:+.3f}' for v in dx)} mm")
            )
            index[0] += 1
            return dx

        result = trim_field(measure, self.plan.desired_dx_m, self.plan.field_tesla, start_dx, TRIM_LIMIT_TESLA)
        out = {**asdict(result), "duration_s": time.monotonic() - t0}
        self.event("trim", 0, result.best_field_tesla, **{k: v for k, v in out.items() if k != "steps"})
        self.log(
            f"  trim: raw MAPE {100 * (result.start_raw_mape or 0):.1f} % -> {100 * (result.best_raw_mape or 0):.1f} % "
            f"at {result.best_field_tesla * 1e3:+.3f} mT ({result.reason}, {out['duration_s']:.1f} s)"
        )
        return out

    def design(self, summary: dict[str, Any]) -> list[float]:
        from tentacle_lab.design_client import out_of_reach_line, request_design
        from tentacle_msgs.msg import TentacleDesign

        shapes = self.plan.shapes
        if shapes:  # one design for every (shape, field) pair
            response = request_design(
                self.session,
                [v for d, _, _ in shapes for v in d],
                publish=True,
                field_tesla_per_shape=[b for _, b, _ in shapes],
                field_angle_rad_per_shape=[a for _, _, a in shapes],
            )
        else:
            response = request_design(self.session, list(self.plan.desired_dx_m), self.plan.field_tesla, publish=True)
        if not response.success:  # the "error" event is recorded where the trial fails (fail())
            raise TrialError(f"design failed: {response.message or 'the design service gave no reason'}")
        k = len(response.phi)
        msg = TentacleDesign(
            phi=response.phi,
            grid_phi=response.grid_phi,
            field_tesla=self.plan.field_tesla,
            desired_dx=list(self.plan.desired_dx_m),
            predicted_dx=response.predicted_dx[:k],
            verified_dx=response.verified_dx[:k],
            verified_by=response.verified_by,
            feasible=response.feasible,
            stable=response.stable,
            method=response.method_used,
        )
        if shapes:
            msg.field_angle_rad = shapes[0][2]
            msg.field_tesla_per_shape = [b for _, b, _ in shapes]
            msg.field_angle_rad_per_shape = [a for _, _, a in shapes]
            msg.desired_dx_per_shape = [v for d, _, _ in shapes for v in d]
            msg.verified_dx_per_shape = list(response.verified_dx)
        msg.header.stamp = self.session.node.get_clock().now().to_msg()
        self.design_pub.publish(msg)
        self.event(
            "design",
            phi_rad=list(response.phi),
            verified_dx_m=list(response.verified_dx),
            feasible=response.feasible,
            error_mape=response.error_mape,
            scale=response.scale,
            min_field_tesla=response.min_field_tesla,
            message=response.message,
            error_mape_per_shape=list(response.error_mape_per_shape),
            limiting_shape=response.limiting_shape,
            path_stable=response.path_stable,
            path_message=response.path_message,
        )
        summary.update(
            phi_deg=[math.degrees(p) for p in response.phi],
            feasible=response.feasible,
            verified_dx_m=list(response.verified_dx),
        )
        self.log(
            f"  {self.plan.scenario}: design phi = {', '.join(f'{math.degrees(p):.1f}' for p in response.phi)} deg, "
            f"feasible = {response.feasible}, verified error {response.error_mape * 100:.1f} % MAPE"
        )
        if not shapes and not response.feasible:  # why, and what the trial makes instead
            reach = out_of_reach_line(list(self.plan.desired_dx_m), self.plan.field_tesla, response)
            self.log(f"  {self.plan.scenario}: {reach}")
        return list(response.phi)

    def wait_for_fabrication(self, phi: list[float]) -> None:
        """Wait until the plant's shape carries the design (a real lab has no /sim_camera: skip)."""
        if not self.session.node.count_publishers("/sim_camera/shape"):
            return
        self.session.wait_until(
            lambda: self.shape is not None
            and len(self.shape.phi) == len(phi)
            and np.allclose(self.shape.phi, phi, atol=1e-6),
            20.0,
            "the simulated plant taking the design",
        )


def _stamp(msg: Any) -> float:
    return float(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)


def _recorder_subscribed(node: Any, topic: str) -> bool:
    """Whether the recorder node (named ``recorder``) has a subscription on ``topic``."""
    return any(info.node_name == "recorder" for info in node.get_subscriptions_info_by_topic(topic))


def start_recorder(bag: Path, trial_id: str, camera_every: int) -> subprocess.Popen[bytes]:
    """The recorder as a child process that ends with this one, however this one ends.

    It runs in its own process group (a Ctrl-C in the terminal reaches the trial, which ramps the
    field down and then stops the recorder) and gets SIGINT when the trial's process dies, even by
    SIGKILL, so it closes its bag.
    """
    from tentacle_lab.launcher import die_with_parent

    exe = str(Path(sys.executable).parent / "tentacle")
    return subprocess.Popen(
        [exe, "record", "-o", str(bag), "--camera-every", str(camera_every), "-p", f"trial_id:={trial_id}"],
        stdin=subprocess.DEVNULL,
        preexec_fn=die_with_parent(signal.SIGINT),
    )


#: after SIGINT the recorder is given this long without its bag growing before it is sent SIGTERM
RECORDER_STALL_S = 20.0
#: and never longer than this in all (a recorder that keeps writing but never ends)
RECORDER_CLOSE_MAX_S = 180.0


def _bag_progress(bag: Path) -> tuple[int, float]:
    """Total size and latest change of the files in ``bag`` (the recorder's progress while it closes)."""
    size, latest = 0, 0.0
    try:
        for f in bag.iterdir():
            st = f.stat()
            size, latest = size + st.st_size, max(latest, st.st_mtime)
    except OSError:
        pass
    return size, latest


def stop_recorder(process: subprocess.Popen[bytes], bag: Path | None = None) -> bool:
    """SIGINT (the recorder writes what it holds and closes its bag), then SIGTERM, then SIGKILL.

    The recorder is waited for as long as its bag keeps growing (its writer thread still writes the
    frames it holds, slowly on a loaded machine) and sent SIGTERM once the bag has not changed for
    ``RECORDER_STALL_S``. A recorder that had to be stopped so left a bag without its summary once
    (the trial then said nothing of it and exited 0); the caller now hears of it.

    Returns:
        True when the recorder ended by itself after SIGINT (its bag is closed).
    """
    if process.poll() is not None:
        return process.returncode == 0
    process.send_signal(signal.SIGINT)
    end = time.monotonic() + RECORDER_CLOSE_MAX_S
    last, changed = _bag_progress(bag) if bag is not None else (0, 0.0), time.monotonic()
    while time.monotonic() < end:
        try:
            process.wait(timeout=0.5)
            return process.returncode == 0
        except subprocess.TimeoutExpired:
            pass
        now = _bag_progress(bag) if bag is not None else last
        if now != last:
            last, changed = now, time.monotonic()
        elif time.monotonic() - changed > RECORDER_STALL_S:
            break
    for sig in (signal.SIGTERM, signal.SIGKILL):
        process.send_signal(sig)
        try:
            process.wait(timeout=5.0)
            break
        except subprocess.TimeoutExpired:
            continue
    return False


def wait_for_the_lab(session: Any, watch: LabWatch, timeout_s: float) -> None:
    """Wait until every watched stream has delivered once; a missing one is named.

    Raises:
        TrialError: a stream sent nothing within ``timeout_s``.
    """
    from tentacle_ros.dds import lab_description

    try:
        session.wait_until(lambda: not watch.missing_streams(), timeout_s, "the lab's streams")
    except TimeoutError:
        raise TrialError(
            f"no message on {', '.join(watch.missing_streams())} within {timeout_s:.0f} s: is the lab up "
            f"(`tentacle up`)? this trial talks to {lab_description()}"
        ) from None


def run_trial(
    plan: TrialPlan, runs_dir: Path = RUNS_DIR, log: Any = print, lab_file: Path | None = None
) -> tuple[Path, dict[str, Any]]:
    """Record one trial into ``runs_dir/<trial_id>``; returns the bag path and a summary.

    While it runs the trial watches its lab (:mod:`tentacle_lab.watch`); a loss, an error, Ctrl-C or
    SIGTERM ramps the field to zero, records an "error" event with the reason and closes the bag.

    Raises:
        TrialError: the trial did not complete; the message says why (one line, never empty).
    """
    from tentacle_lab.watch import LabWatch, load_watch_settings
    from tentacle_ros.client import RosSession

    try:
        settings = load_watch_settings(lab_file)
    except ValueError as exc:
        raise TrialError(str(exc)) from exc
    trial_id = f"{plan.scenario}_{time.strftime('%Y%m%d_%H%M%S')}_{os.getpid() % 10000}"
    bag = runs_dir / trial_id
    runs_dir.mkdir(parents=True, exist_ok=True)
    recorder = start_recorder(bag, trial_id, plan.record_camera_every)
    try:
        with RosSession("tentacle_trial_" + "".join(c if c.isalnum() else "_" for c in trial_id)) as session:
            # the recorder itself, not any subscriber: the live view subscribes to every topic too
            session.wait_until(
                lambda: _recorder_subscribed(session.node, "/trial/events") or recorder.poll() is not None,
                30.0,
                "the recorder subscribing",
            )
            if recorder.poll() is not None:
                raise TrialError(f"the recorder exited with code {recorder.returncode}")
            watch = LabWatch(
                session.node, settings, recorder=recorder, drain=lambda: session.executor.spin_once(timeout_sec=0.0)
            )
            runner = TrialRunner(session, plan, trial_id, log, watch)
            watch.where = lambda: runner.where
            # the events are not latched: every subscriber must have matched our publishers before
            # "start" (a discovered subscriber is not yet a matched one; on a loaded machine with the
            # viewer up the start and design events were lost)
            try:
                session.wait_until(
                    lambda: all(
                        publisher.get_subscription_count() >= len(session.node.get_subscriptions_info_by_topic(topic))
                        for publisher, topic in ((runner.events, "/trial/events"), (runner.design_pub, "/trial/design"))
                    ),
                    10.0,
                    "every subscriber matching the trial's publishers",
                )
            except TimeoutError as exc:  # a subscriber with incompatible QoS never matches: go on
                log(f"  warning: {exc}")
            wait_for_the_lab(session, watch, settings.first_message_timeout_s)
            watch.arm()
            session.guard = watch.raise_if_lost
            session.spin_for(0.5)
            try:
                summary = runner.run()
            except (KeyboardInterrupt, SystemExit) as exc:
                runner.fail(exc)
                raise
            except Exception as exc:
                raise runner.fail(exc) from exc
            finally:
                session.guard = None
            session.spin_for(0.3)
    finally:
        closed = stop_recorder(recorder, bag)
    if not closed:  # the trial ran, but its bag lacks the summary: say so rather than report a bag that is not one
        raise TrialError(
            f"the recorder did not close {bag} (exit code {recorder.returncode}); `tentacle bag repair {bag}` "
            "writes a closed copy of what it holds"
        )
    return bag, summary


def _sigterm_to_exit(signum: int, _frame: Any) -> None:
    """SIGTERM ends the trial like Ctrl-C: field to zero, bag closed (Python's default would skip both)."""
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tentacle trial", description=__doc__.splitlines()[0])
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--scenario", choices=["A", "B", "C", "single-ramp"])
    what.add_argument(
        "--dx-mm",
        nargs="+",
        type=float,
        action="append",
        help="a custom request: dx per segment, mm (repeat, each with its --field-mt: a multi-shape "
        "trial of one design through the fields in order)",
    )
    parser.add_argument(
        "--field-mt",
        type=float,
        action="append",
        default=[],
        help="design field, mT (default 5; one per --dx-mm for a multi-shape trial)",
    )
    parser.add_argument(
        "--field-angle-deg",
        type=float,
        action="append",
        default=[],
        help="multi-shape trial: each field's angle, degrees counter-clockwise from -y (needs a "
        "2- or 3-axis coil; default 0)",
    )
    parser.add_argument("--camera-every", type=int, default=1, help="record every N-th frame (0: none)")
    parser.add_argument("--runs-dir", default=str(RUNS_DIR))
    parser.add_argument(
        "--scene",
        default="tentacle",
        metavar="NAME|FILE",
        help="the tentacle the plant fabricates and vision measures (config/scenes/ name or file)",
    )
    parser.add_argument(
        "--identify",
        action="store_true",
        help="also record the identification ramp (+2, +8, -3, -6 mT) for `tentacle calibrate` (one bag: moment "
        "and modulus; three bags or more: also the clamp's compliance and a tip mass)",
    )
    parser.add_argument(
        "--trim",
        action="store_true",
        help="then trim the field (within the coil's limit) to the request from the vision's deflections",
    )
    args = parser.parse_args(argv)
    numbers = [v for shape in args.dx_mm or [] for v in shape] + args.field_mt + args.field_angle_deg
    if not all(math.isfinite(v) for v in numbers):
        parser.error("--dx-mm, --field-mt and --field-angle-deg take finite numbers (no nan or inf)")
    n_shapes = len(args.dx_mm or [])
    if n_shapes > 1:
        if len(args.field_mt) != n_shapes or len(args.field_angle_deg) not in (0, n_shapes):
            parser.error(
                f"{n_shapes} shapes need {n_shapes} --field-mt (and --field-angle-deg once per shape or never)"
            )
        if args.identify or args.trim:
            parser.error("--identify and --trim are for single-shape trials")
    elif len(args.field_mt) > 1 or args.field_angle_deg:
        parser.error("several --field-mt or a --field-angle-deg need several --dx-mm (a multi-shape trial)")
    field_tesla = (args.field_mt[0] if args.field_mt else 5.0) * 1e-3
    if n_shapes > 1:
        angles = args.field_angle_deg or [0.0] * n_shapes
        plan = TrialPlan.multishape(
            [
                (tuple(v * 1e-3 for v in d), b * 1e-3, math.radians(a))
                for d, b, a in zip(args.dx_mm, args.field_mt, angles)
            ],
            record_camera_every=args.camera_every,
            scene=args.scene,
        )
    elif args.scenario:
        plan = TrialPlan.from_scenario(
            args.scenario,
            field_tesla,
            identify=args.identify,
            record_camera_every=args.camera_every,
            scene=args.scene,
            trim=args.trim,
        )
    else:
        plan = TrialPlan(
            "custom",
            tuple(v * 1e-3 for v in args.dx_mm[0]),
            field_tesla,
            setpoints_for(field_tesla, args.identify),
            record_camera_every=args.camera_every,
            scene=args.scene,
            trim=args.trim,
        )
    from tentacle_ros.client import reason_of

    signal.signal(signal.SIGTERM, _sigterm_to_exit)
    try:
        bag, summary = run_trial(plan, Path(args.runs_dir))
    except (TrialError, TimeoutError) as exc:
        print(f"tentacle trial: {reason_of(exc)}", file=sys.stderr)
        return _finished(1)
    print(f"trial {summary['trial_id']} recorded in {bag}")
    return _finished(0)


def _finished(code: int) -> int:
    """``code``; the `tentacle trial` process itself ends here (:func:`exit_command_now`)."""
    from tentacle_lab.command_exit import exit_command_now

    return exit_command_now("trial", code)
