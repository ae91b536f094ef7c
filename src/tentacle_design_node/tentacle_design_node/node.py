"""Node `tentacle_design`: inverse statics as a ROS 2 service (docs/contract.md).

Services ``/tentacle_design/design`` (DesignTentacle: one shape, or several (shape, field) pairs for
one tentacle when ``field_tesla_per_shape`` is given) and ``/tentacle_design/predict`` (PredictShape);
the latest accepted design is latched on ``/tentacle_design/current_design`` (transient local).
The solver (dataset + surrogate) loads in a background thread; until it is ready, requests are
answered with ``success = false`` and the reason, so the node is reachable from its first second.

Concurrent designs are solved in parallel by ``design_workers`` processes, each holding its own solver
(:mod:`tentacle_core.design.pool`; a design is interpreter-bound work that threads would only take
turns on); until they have loaded, and with ``design_workers: 0``, designs run one at a time in this
process. Predicts are answered here, beside the designs, never behind them.

The node spins on rclpy's events executor (``spin_node(events=True)``): its service callbacks are
coroutines that hand each request to a thread of the node (:func:`tentacle_ros.spin.in_thread`), so
the executor's one thread only takes requests and sends answers.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter

from tentacle_core.config import CACHE_DIR
from tentacle_core.physics import InputError, get_model
from tentacle_core.physics.field import FieldVector, as_field
from tentacle_core.scene import SceneError, load_scene
from tentacle_core.values import float_list
from tentacle_design_node.messages import design_message, fill_multishape, fill_single
from tentacle_msgs.msg import TentacleDesign
from tentacle_msgs.srv import DesignTentacle, PredictShape
from tentacle_ros.params import declare
from tentacle_ros.qos import LATCHED
from tentacle_ros.spin import in_thread, spin_node

if TYPE_CHECKING:  # the solver's module loads torch: the node imports it when it builds one
    from tentacle_core.design.inverse import DesignSolver

T = TypeVar("T")
#: request threads: every design waiting on a worker holds one, and predicts must still find one
REQUEST_THREADS = 12


class TentacleDesignNode(Node):
    """Serves designs and predictions; holds the design solver."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tentacle_design", **kwargs)
        self.scene_file = declare(self, "scene_file", "", "scene name in config/scenes/ or a scene file ('' = default)")
        self.default_field = declare(
            self, "default_field_tesla", 0.005, "field for requests that give 0 (T)", (-0.02, 0.02)
        )
        self.max_field = declare(
            self, "max_field_tesla", 0.010, "largest |field| a request may ask for (the coil's limit, T)", (0.0, 0.05)
        )
        self.cache_dir = declare(self, "cache_dir", "", "dataset and surrogate cache ('' = <repo>/cache)")
        self.design_config = declare(self, "design_config_file", "", "solver settings YAML ('' = config/design.yaml)")
        self.method = declare(
            self,
            "method",
            "auto",
            "default design method: auto, surrogate, surrogate+physics, grid, paper_baseline, "
            "fem3d (multi-fidelity), fem3d+verify",
        )
        self.predict_model = declare(self, "predict_model", "surrogate", "model for predict requests that name none")
        self.train_surrogate = declare(
            self,
            "train_surrogate",
            True,
            "train a surrogate for a scene that has none "
            "(minutes); false: such a scene designs by grid + physics (seconds)",
        )
        self.design_workers = declare(
            self,
            "design_workers",
            2,
            "processes that solve designs in parallel (0: one at a time in the node's process)",
            (0, 16),
        )
        self.scene = load_scene("tentacle", self.scene_file or None)
        # what the calibrated model still misses on the lab's trials (analysis/residual.py), for this scene
        self.correction_file = declare(
            self,
            "correction_file",
            "",
            "learned correction of the scene (`tentacle calibrate --correction-out`; '' = none)",
        )
        self.correction = self._read_correction(self.correction_file)
        self.pool: Any = None  # DesignPool once its workers have loaded the solver
        self._in_process_lock = threading.Lock()  # one design at a time on the node's own solver
        self.solver_generation = 0  # a scene change starts a new load; an older one that finishes late is dropped
        self.solver: DesignSolver | None = None
        self.solver_error = ""
        self.loading_status = "starting"

        self.current_design_pub = self.create_publisher(TentacleDesign, "~/current_design", LATCHED)
        # Designs wait on the worker processes in parallel (each worker holds its own solver), each on
        # a request thread; a design must not hold up predict. Reentrant groups: on a Python executor
        # (a test's) a waiting callback of a mutually exclusive group would hold up the next.
        self._threads = cf.ThreadPoolExecutor(REQUEST_THREADS, thread_name_prefix="tentacle_design")
        self.create_service(DesignTentacle, "~/design", self.on_design, callback_group=ReentrantCallbackGroup())
        self.create_service(PredictShape, "~/predict", self.on_predict, callback_group=ReentrantCallbackGroup())
        # scene_file may change at run time (a calibrated scene from `tentacle calibrate --out`)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._on_parameters)
        threading.Thread(target=self._load_solver, args=(0,), daemon=True).start()

    def _read_correction(self, path: str) -> Any:
        """The correction in ``path`` (None for ''); one of another scene is refused with a log line."""
        if not path:
            return None
        from tentacle_core.analysis.residual import CorrectionError, read_correction

        try:
            return read_correction(path, self.scene)
        except CorrectionError as exc:
            self.get_logger().error(f"{exc}; designing without a learned correction")
            return None

    def _check_parameters(self, parameters: list[Parameter[Any]]) -> SetParametersResult:
        """Refuse a scene_file that does not load."""
        for p in parameters:
            if p.name == "scene_file":
                try:
                    load_scene("tentacle", p.value or None)
                except SceneError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_parameters(self, parameters: list[Parameter[Any]]) -> None:
        """A new scene_file (or train_surrogate): load the solver for it; until then designs say "not ready"."""
        names = {p.name: p.value for p in parameters}
        if "train_surrogate" in names:
            self.train_surrogate = bool(names["train_surrogate"])
        if "correction_file" in names and "scene_file" not in names:
            self.correction_file = str(names["correction_file"])
            self.correction = self._read_correction(self.correction_file)
        if "scene_file" not in names:
            return
        self.scene_file = names["scene_file"]
        self.scene = load_scene("tentacle", self.scene_file or None)
        self.correction_file = str(names.get("correction_file", ""))  # a new scene drops an old correction
        self.correction = self._read_correction(self.correction_file)
        self.solver_generation += 1
        self.solver, self.solver_error = None, ""
        self._close_pool()
        self.loading_status = f"loading scene {self.scene.name}"
        self.get_logger().info(f"scene_file = {self.scene_file!r}: loading the design solver for {self.scene.name}")
        threading.Thread(target=self._load_solver, args=(self.solver_generation,), daemon=True).start()

    def _load_solver(self, generation: int) -> None:
        """Load (or build and cache) the dataset and surrogate, logging progress."""
        from tentacle_core.design.inverse import DesignSolver, load_design_config

        cache = Path(self.cache_dir) if self.cache_dir else CACHE_DIR
        t0 = time.perf_counter()

        def progress(text: str) -> None:
            self.loading_status = text
            self.get_logger().info(f"design solver: {text}")

        try:
            config = load_design_config(self.design_config or None)
            solver = DesignSolver.load_or_build(
                self.scene,
                self.default_field,
                cache,
                progress=progress,
                config=config,
                train_surrogate=self.train_surrogate,
            )
            solver.warm_up()  # here too: designs are served here while the workers are not up
            if generation != self.solver_generation:
                return
            self.solver = solver
        except Exception as exc:  # the node keeps serving predict with the physics models
            if generation != self.solver_generation:
                return
            self.solver_error = f"design solver failed to load: {exc}"
            self.get_logger().error(self.solver_error + "\n" + traceback.format_exc())
            return
        self._start_pool(solver, cache, generation)
        self.get_logger().info(f"design solver ready in {time.perf_counter() - t0:.1f} s (cache {cache})")

    def _start_pool(self, solver: Any, cache: Path, generation: int) -> None:
        """Start the design workers on the loaded solver's cache; on failure designs stay in-process."""
        from tentacle_core.design.pool import DesignPool, DesignPoolError

        if self.design_workers < 1:
            return
        t0 = time.perf_counter()
        try:
            pool = DesignPool(solver, cache, int(self.design_workers))
        except (DesignPoolError, OSError) as exc:
            self.get_logger().warning(f"design workers not started ({exc}); designs run one at a time here")
            return
        if generation != self.solver_generation:  # the scene changed while they loaded
            pool.close()
            return
        self.pool = pool
        self.get_logger().info(
            f"{pool.workers} design workers ready in {time.perf_counter() - t0:.1f} s: designs solved in parallel"
        )

    def _close_pool(self) -> None:
        pool, self.pool = self.pool, None
        if pool is not None:
            pool.close()

    def _design(self, function: Callable[..., T], *args: Any) -> T:
        """``function(solver, *args)`` on a design worker, or here (one at a time) while none is up.

        A worker that dies is reported in the log; the request is then solved here and the workers are
        restarted in the background.
        """
        from tentacle_core.design.pool import DesignPoolClosed, DesignPoolError

        pool, solver, generation = self.pool, self.solver, self.solver_generation
        if pool is not None:
            try:
                return pool.run(function, *args)
            except DesignPoolClosed:
                raise
            except DesignPoolError as exc:
                self.get_logger().error(f"{exc}; restarting the design workers")
                if self.pool is pool:
                    self._close_pool()
                    cache = Path(self.cache_dir) if self.cache_dir else CACHE_DIR
                    threading.Thread(target=self._start_pool, args=(solver, cache, generation), daemon=True).start()
        if solver is None:
            raise RuntimeError(f"design solver not ready ({self.loading_status})")
        with self._in_process_lock:
            return function(solver, *args)

    def destroy_node(self) -> None:
        """Stop the design workers with the node."""
        self._close_pool()
        self._threads.shutdown(wait=False, cancel_futures=True)
        super().destroy_node()

    def _field(self, requested: float) -> float:
        field = self.default_field if requested == 0.0 else requested
        if not math.isfinite(field):
            raise InputError("field_tesla must be finite (got NaN or inf)")
        if abs(field) > self.max_field:
            raise InputError(
                f"field {field * 1e3:+.2f} mT is outside the configured range ±{self.max_field * 1e3:.1f} mT"
            )
        return field

    async def on_design(
        self, request: DesignTentacle.Request, response: DesignTentacle.Response
    ) -> DesignTentacle.Response:
        """Inverse statics for one request (solved on a thread of the node: the executor goes on)."""
        return await in_thread(self, self._threads, self._answer_design, request, response)

    async def on_predict(self, request: PredictShape.Request, response: PredictShape.Response) -> PredictShape.Response:
        """Forward statics of one design (on a thread of the node: a physics model may take seconds)."""
        return await in_thread(self, self._threads, self._answer_predict, request, response)

    def _answer_design(
        self, request: DesignTentacle.Request, response: DesignTentacle.Response
    ) -> DesignTentacle.Response:
        """Inverse statics for one request."""
        t0 = time.perf_counter()
        if self.solver is None:
            response.success = False
            response.message = self.solver_error or f"design solver not ready yet ({self.loading_status})"
            return response
        try:
            field = self._field(request.field_tesla)
            angle = as_field(FieldVector(field, request.field_angle_rad)).angle_rad
            method = request.method or self.method
            robust = not request.no_robust  # the least sensitive design unless the nearest is asked for
            from tentacle_core.design.fidelity import FIDELITY_METHODS, design_at_fem3d  # with the solver: lazy
            from tentacle_core.design.multishape import design_one_shape
            from tentacle_core.design.pool import design_multishape

            if len(request.field_tesla_per_shape):
                if request.method and request.method not in ("auto", "surrogate+physics", "grid+physics"):
                    raise InputError(
                        f"method {request.method!r} designs one shape: a multi-shape request takes "
                        "'' or 'auto' (surrogate+physics where a surrogate exists, else grid+physics)"
                    )
                fields = self._shape_fields(request)
                field, angle = fields[0].tesla, fields[0].angle_rad
                fill_multishape(
                    response, self._design(design_multishape, float_list(request.desired_dx), fields, robust)
                )
            elif method in FIDELITY_METHODS:  # designed on the multi-fidelity model, fem3d verification optional
                if angle:
                    raise InputError(f"method {method} designs for a one-axis field: field_angle_rad must be 0")
                fill_single(
                    response,
                    self._design(design_at_fem3d, float_list(request.desired_dx), field, method == "fem3d+verify"),
                )
            elif self.correction is not None and not angle:  # model + learned correction meets the request
                from tentacle_core.analysis.residual import design_with_correction

                result, note = design_with_correction(
                    lambda d: self._design(design_one_shape, d, FieldVector(field, 0.0), method, robust),
                    lambda r: r.phi_rad,
                    float_list(request.desired_dx),
                    field,
                    self.correction,
                )
                result.message = f"{result.message}; {note}" if result.message else note
                fill_single(response, result)
            else:
                fill_single(
                    response,
                    self._design(
                        design_one_shape, float_list(request.desired_dx), FieldVector(field, angle), method, robust
                    ),
                )
        except ValueError as exc:  # DesignRequestError and InputError are ValueErrors
            response.success = False
            response.message = str(exc)
            return response
        except Exception as exc:  # a solver bug must not take the service down
            self.get_logger().error(traceback.format_exc())
            response.success = False
            response.message = f"design failed: {exc}"
            return response
        response.success = True
        response.solve_time_s = time.perf_counter() - t0
        if request.publish:
            self.current_design_pub.publish(
                design_message(request, response, field, angle, self.get_clock().now().to_msg())
            )
        return response

    def _shape_fields(self, request: DesignTentacle.Request) -> list[FieldVector]:
        """The field of each pair of a multi-shape request, each within the coil's range."""
        strengths = float_list(request.field_tesla_per_shape)
        angles = float_list(request.field_angle_rad_per_shape) or [0.0] * len(strengths)
        if len(angles) != len(strengths):
            raise InputError(
                f"field_angle_rad_per_shape has {len(angles)} entries for {len(strengths)} "
                "shapes: give one per shape or none"
            )
        fields = [as_field(FieldVector(b, a)) for b, a in zip(strengths, angles)]
        for j, f in enumerate(fields):
            if abs(f.tesla) > self.max_field:
                raise InputError(
                    f"shape {j + 1}: field {f.tesla * 1e3:+.2f} mT is outside the configured range "
                    f"±{self.max_field * 1e3:.1f} mT"
                )
        return fields

    def _answer_predict(self, request: PredictShape.Request, response: PredictShape.Response) -> PredictShape.Response:
        """Forward statics of one design, by the surrogate or a named physics model."""
        t0 = time.perf_counter()
        model = request.model or self.predict_model
        try:
            strength = 0.0 if request.use_zero_field else self._field(request.field_tesla)
            field = as_field(FieldVector(strength, request.field_angle_rad))
            phi = np.asarray(float_list(request.phi), dtype=float)
            if model == "surrogate":
                if self.solver is None:
                    raise InputError(self.solver_error or f"surrogate not ready yet ({self.loading_status})")
                # the one-axis surrogate serves every angle through phi - alpha (physics/field.py)
                dx, dy = self.solver.predict(float_list(field.equivalent_phi(phi)), field.tesla)
                response.converged = response.stable = True
            else:
                if model == "auto":
                    from tentacle_core.physics.auto import predict

                    result, _reason = predict(self.scene, phi, field)
                else:
                    result = get_model(model).solve(self.scene, phi, field)
                if not result.valid:
                    raise InputError(f"{result.model}: {result.status} {result.message}".strip())
                dx, dy, model = result.dx_m, result.dy_m, result.model
                response.centreline_x = float_list(result.centreline_m[:, 0])
                response.centreline_y = float_list(result.centreline_m[:, 1])
                response.converged, response.stable = bool(result.converged), bool(result.stable)
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            return response
        response.success = True
        response.dx, response.dy = float_list(dx), float_list(dy)
        response.model = model
        response.solve_time_s = time.perf_counter() - t0
        return response


def main(args: list[str] | None = None) -> None:
    """Console script ``tentacle_design_node``: serve designs until SIGINT/SIGTERM."""
    from threadpoolctl import threadpool_limits

    # one BLAS thread: the parallelism is across requests (design workers, executor threads), and BLAS
    # threads spinning against each other on small matrices only slow a busy machine down
    threadpool_limits(limits=1)
    spin_node(TentacleDesignNode, args, events=True, on_shutdown=lambda node: node._close_pool())


if __name__ == "__main__":
    main()
