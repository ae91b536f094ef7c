"""The ``coil_driver`` lifecycle node: ROS wiring around :class:`~coil_driver_node.controller.CoilController`.

Interfaces (docs/contract.md): action ``/coil_driver/ramp_field`` (RampField, scalar or vector setpoints),
topics ``/coil_driver/field`` (sensor_msgs/MagneticField, T, the field vector in ``frame_id``; a
one-axis coil makes (0, -field_tesla, 0)), ``/coil_driver/state`` (CoilState), ``/diagnostics``;
service ``/coil_driver/reset_fault`` (std_srvs/Trigger). The coil's axes and every limit come from
the coil file (``coil_config_file``).

Goals are validated in the goal callback (limits.py), so no goal that breaks a limit is ever accepted;
the reason of a rejection is logged and reported on /diagnostics (``last_rejection``). One goal at a
time: a second goal is REJECTED while one runs (cancel the first). Cancel either holds the field or
ramps it to zero (parameter ``cancel_behaviour``). Deactivate, shutdown, SIGINT/SIGTERM and node
destruction ramp the field to zero. A held field (after success or a cancel that holds) is ramped
to zero after ``max_hold_s`` of the coil file: the result message says so, and /diagnostics shows
``hold_remaining_s`` and ``last_hold_end``. Topics are published from configure on (also while inactive: the
coil's real field is 0 T then, and readers should see it).
"""

from __future__ import annotations

import time
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.action.server import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import MagneticField
from std_srvs.srv import Trigger

from coil_driver_node.messages import diagnostic_statuses, field_message, state_message
from tentacle_core.coil.backends import BackendError, create_backend
from tentacle_core.coil.controller import CANCELLED, SUCCEEDED, CoilController
from tentacle_core.coil.helmholtz import field_uniformity, load_coil_config
from tentacle_core.coil.limits import CoilLimits, GoalRejected, RampGoal
from tentacle_msgs.action import RampField
from tentacle_msgs.msg import CoilState
from tentacle_ros.diagnostics import DiagnosticsPublisher
from tentacle_ros.spin import spin_node

CANCEL_BEHAVIOURS = ("ramp_to_zero", "hold")
PARAMETERS: dict[str, tuple[Any, str, tuple[float, float] | None]] = {
    "autostart": (True, "configure and activate at start (main only)", None),
    "backend": ("sim", "sim, scpi (supplies over VISA: backends.scpi in the coil file) or 'module:Class'", None),
    "coil_config_file": ("", "coil, supply and limits YAML; empty: config/coil.yaml", None),
    "frame_id": ("tentacle_base", "frame of /coil_driver/field", None),
    "cancel_behaviour": ("ramp_to_zero", "on cancel: 'ramp_to_zero' or 'hold'", None),
    "control_rate_hz": (100.0, "control loop rate", (10.0, 1000.0)),
    "field_rate_hz": (50.0, "rate of /coil_driver/field", (1.0, 1000.0)),
    "state_rate_hz": (10.0, "rate of /coil_driver/state", (0.5, 200.0)),
    "diagnostics_rate_hz": (1.0, "rate of /diagnostics", (0.1, 10.0)),
    "feedback_rate_hz": (30.0, "RampField feedback rate", (20.0, 200.0)),
    "settle_tolerance_rel": (0.005, "settled when |B - B_set| <= max(rel |B_set|, abs)", (0.0, 0.05)),
    "settle_tolerance_abs_tesla": (1e-5, "absolute settling tolerance, T", (1e-7, 1e-3)),
    "settle_timeout_s": (2.0, "abort a goal whose setpoint is not reached in this time", (0.05, 60.0)),
    "shutdown_ramp_timeout_s": (5.0, "longest ramp to zero on deactivate/shutdown", (0.1, 60.0)),
}


class CoilDriverNode(LifecycleNode):
    """Lifecycle node driving the Helmholtz pair through a backend."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("coil_driver", **kwargs)
        for name, (default, text, bounds) in PARAMETERS.items():
            desc = ParameterDescriptor(description=text)
            if bounds is not None:
                desc.floating_point_range = [FloatingPointRange(from_value=bounds[0], to_value=bounds[1])]
            self.declare_parameter(name, default, desc)
        self.controller: CoilController | None = None
        self._timers: list[Any] = []
        self._pubs: list[Any] = []
        self._reserved_goal: RampGoal | None = None
        self.last_rejection = ""
        self.last_hold_message = ""
        self.uniformity: list[dict[str, float]] = []
        self._group = ReentrantCallbackGroup()
        self._action = ActionServer(
            self,
            RampField,
            "~/ramp_field",
            execute_callback=self._execute,
            goal_callback=self._on_goal,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=self._group,
        )
        self.create_service(Trigger, "~/reset_fault", self._on_reset, callback_group=self._group)
        self.add_on_set_parameters_callback(self._check_parameters)

    def _check_parameters(self, params: list[Any]) -> SetParametersResult:
        """Refuse a cancel_behaviour other than 'ramp_to_zero' or 'hold'."""
        for param in params:
            if param.name == "cancel_behaviour" and param.value not in CANCEL_BEHAVIOURS:
                return SetParametersResult(
                    successful=False, reason=f"cancel_behaviour must be one of {CANCEL_BEHAVIOURS}"
                )
        return SetParametersResult(successful=True)

    def p(self, name: str) -> Any:
        """The value of a declared parameter."""
        return self.get_parameter(name).value

    @property
    def lifecycle_label(self) -> str:
        return self._state_machine.current_state[1]

    # -- lifecycle --------------------------------------------------------------------------------
    def on_configure(self, state: Any) -> TransitionCallbackReturn:
        """Load the coil, create the backend and controller, start publishing."""
        try:
            config = load_coil_config(self.p("coil_config_file") or None)
            backend = create_backend(self.p("backend"), config)
            self.controller = CoilController(
                config,
                backend,
                CoilLimits.from_config(config),
                self.p("settle_tolerance_rel"),
                self.p("settle_tolerance_abs_tesla"),
                self.p("settle_timeout_s"),
            )
            self.controller.step()
        except (ValueError, LookupError, BackendError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self.controller = None
            return TransitionCallbackReturn.FAILURE
        uniformity = field_uniformity(config)
        self.uniformity = [u.as_dict() for u in uniformity]
        for axis, u in zip(config.axes, uniformity):
            self.get_logger().info(
                f"backend '{backend.name}', axis {axis.name} ({axis.coil.name}): "
                f"k = {axis.field_constant_tesla_per_a * 1e3:.4f} mT/A along {list(axis.direction)}; "
                f"field non-uniformity over the tentacle {u.region_max_rel_deviation * 100:.3f} %"
            )
        self.diag = DiagnosticsPublisher(self, hardware_id=f"coil_{backend.name}")
        self.field_pub = self.create_publisher(MagneticField, "~/field", 10)
        self.state_pub = self.create_publisher(CoilState, "~/state", 10)
        self._pubs = [self.field_pub, self.state_pub, self.diag.publisher]
        control = MutuallyExclusiveCallbackGroup()
        self._timers = [
            self.create_timer(1.0 / self.p("control_rate_hz"), self._on_control, callback_group=control),
            self.create_timer(1.0 / self.p("field_rate_hz"), self._publish_field),
            self.create_timer(1.0 / self.p("state_rate_hz"), self._publish_state),
            # a group of its own: behind the 50 Hz field timer (slow when a supply link is slow) it starved
            self.create_timer(
                1.0 / self.p("diagnostics_rate_hz"),
                self._publish_diagnostics,
                callback_group=MutuallyExclusiveCallbackGroup(),
            ),
        ]
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: Any) -> TransitionCallbackReturn:
        """Switch the output on at 0 T and accept goals."""
        if self.controller is None:
            self.get_logger().error("activate failed: the driver is not configured")
            return TransitionCallbackReturn.FAILURE
        try:
            self.controller.activate()
        except BackendError as exc:
            self.get_logger().error(f"activate failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: Any) -> TransitionCallbackReturn:
        """Abort any goal and ramp the field to zero."""
        self._ramp_down("deactivated")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: Any) -> TransitionCallbackReturn:
        """Stop publishing and release the backend."""
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: Any) -> TransitionCallbackReturn:
        """Ramp to zero and release the backend."""
        self._ramp_down("shutting down")
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: Any) -> TransitionCallbackReturn:
        """Leave the coil safe after a failed transition."""
        self._ramp_down("lifecycle error")
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _ramp_down(self, reason: str) -> None:
        if self.controller is None:
            return
        if self.controller.ramp_to_zero(self.p("shutdown_ramp_timeout_s"), reason=reason):
            self.get_logger().info(f"{reason}: field ramped to zero, output off")
        else:
            self.get_logger().error(f"{reason}: field did not reach zero ({self.controller.fault_reason})")

    def _release(self) -> None:
        for timer in self._timers:
            self.destroy_timer(timer)
        for pub in self._pubs:
            self.destroy_publisher(pub)
        self._timers, self._pubs = [], []
        if self.controller is not None:
            self.controller.backend.close()
            self.controller = None

    def destroy_node(self) -> None:
        """Ramp to zero before the node goes away, and take the action server with it: rclpy's
        destroy_node leaves action servers to the garbage collector, and until it runs the server's
        readers and writers stay on the domain (a client there counts a server that never answers)."""
        self._ramp_down("node destroyed")
        self._release()
        self._action.destroy()
        super().destroy_node()

    # -- action -----------------------------------------------------------------------------------
    def _on_goal(self, request: RampField.Goal) -> GoalResponse:
        """Validate a goal against every limit before accepting it."""
        try:
            if self.controller is None:
                raise GoalRejected("coil_driver is not configured: configure and activate it first")
            self._reserved_goal = self.controller.reserve(
                list(request.setpoints_tesla),
                request.dwell_s,
                request.max_rate_tesla_per_s,
                list(request.setpoint_vectors_tesla),
            )
        except GoalRejected as exc:
            self.last_rejection = str(exc)
            self.get_logger().warning(f"RampField goal rejected: {exc}")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _execute(self, goal_handle: Any) -> RampField.Result:
        """Run an accepted goal, publishing feedback at feedback_rate_hz."""
        controller, behaviour = self.controller, self.p("cancel_behaviour")
        result = RampField.Result()
        try:
            if controller is None or self._reserved_goal is None:
                raise GoalRejected("coil_driver is not configured, or no goal was reserved")
            run = controller.start(self._reserved_goal)
        except (GoalRejected, AttributeError) as exc:
            goal_handle.abort()
            result.message = f"not started: {exc}"
            return result
        period, next_s = 1.0 / self.p("feedback_rate_hz"), time.monotonic()
        deadline = None
        while rclpy.ok(context=self.context):
            if goal_handle.is_cancel_requested and not run.done:
                controller.cancel(behaviour)
                deadline = time.monotonic() + self.p("shutdown_ramp_timeout_s")
            snap = controller.snapshot()
            goal_handle.publish_feedback(
                RampField.Feedback(
                    field_tesla=snap.field_tesla,
                    setpoint_index=run.index,
                    setpoint_tesla=run.setpoint_tesla,
                    settled=run.settled,
                    current_a=snap.current_a,
                    field_vector_tesla=[float(v) for v in snap.field_vector_tesla],
                    setpoint_vector_tesla=[float(v) for v in run.setpoint_vector],
                    axis_current_a=list(snap.currents_a),
                )
            )
            if run.done and (run.phase != CANCELLED or controller.at_rest() or time.monotonic() > (deadline or 0.0)):
                break
            next_s += period
            time.sleep(max(0.0, next_s - time.monotonic()))
        final = controller.snapshot()
        result.final_field_tesla = final.field_tesla
        result.final_field_vector_tesla = [float(v) for v in final.field_vector_tesla]
        result.hold_limit_s = run.goal.hold_limit_s
        result.success = run.phase == SUCCEEDED
        result.message = run.message or "interrupted by shutdown"
        if run.phase == CANCELLED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif result.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result

    # -- service and publishers -------------------------------------------------------------------
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Clear a latched fault if its cause is gone (a lost supply link is re-opened and re-initialised)."""
        if self.controller is None:
            response.success, response.message = False, "coil_driver is not configured"
        else:
            response.success, response.message = self.controller.reset_fault()
        return response

    def _on_control(self) -> None:
        """One control tick."""
        if self.controller is not None:
            was = self.controller.fault_reason
            snap = self.controller.step()
            if snap.fault_reason and not was:
                self.get_logger().error(f"FAULT: {snap.fault_reason}; ramping to zero")
            if snap.hold_message != self.last_hold_message:
                self.last_hold_message = snap.hold_message
                self.get_logger().info(snap.hold_message)

    def _publish_field(self) -> None:
        """Publish the measured field as sensor_msgs/MagneticField."""
        if self.controller is not None:
            self.field_pub.publish(field_message(self.controller.snapshot(), self.p("frame_id"), self._stamp()))

    def _publish_state(self) -> None:
        """Publish CoilState."""
        if self.controller is not None:
            self.state_pub.publish(
                state_message(
                    self.controller.snapshot(),
                    self.p("frame_id"),
                    self._stamp(),
                    self.lifecycle_label,
                    self.controller.backend.name,
                    self.controller.config.axis_names,
                )
            )

    def _publish_diagnostics(self) -> None:
        """Publish the coil's health and the field uniformity."""
        if self.controller is not None:
            controller = self.controller
            self.diag.publish(
                diagnostic_statuses(
                    controller.snapshot(),
                    self.lifecycle_label,
                    controller.backend.name,
                    self.last_rejection,
                    self.uniformity,
                    controller.config.axis_names,
                    controller.limits.max_hold_s,
                    controller.backend.axis_fault_reasons,
                )
            )

    def _stamp(self) -> Any:
        return self.get_clock().now().to_msg()

    def autostart_if_requested(self) -> bool:
        """Configure and activate when the ``autostart`` parameter says so; True if active."""
        if not self.p("autostart"):
            return False
        return (
            self.trigger_configure() == TransitionCallbackReturn.SUCCESS
            and self.trigger_activate() == TransitionCallbackReturn.SUCCESS
        )


def _shut_down(node: CoilDriverNode) -> None:
    if node.lifecycle_label in ("inactive", "active"):
        node.trigger_shutdown()  # ramps to zero, aborts a running goal


def main(args: list[str] | None = None) -> None:
    """Console script ``coil_driver_node``: spin until SIGINT/SIGTERM, then ramp to zero."""
    spin_node(
        CoilDriverNode, args, num_threads=4, on_start=CoilDriverNode.autostart_if_requested, on_shutdown=_shut_down
    )


if __name__ == "__main__":
    main()
