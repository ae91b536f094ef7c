"""Design requests served in parallel: worker processes, each holding its own design solver.

A design is a few tens of milliseconds of small numpy and Python work (grid screen, surrogate
Levenberg-Marquardt, physics LM on the batched elastica); threads of one process would take turns on
the interpreter lock, so concurrent requests would queue behind each other. A :class:`DesignPool`
starts ``workers`` processes (spawned, so a process with DDS threads is never forked); each loads
the solver from the cache the serving process has already built (seconds, never a training run) and
answers one request at a time, so ``workers`` requests are solved at once. One BLAS thread per
worker: the workers are the parallelism, and BLAS threads spinning against each other on a busy
machine cost more than they give on 3x3 problems.

A request is a module-level function called as ``function(solver, *args)`` in a worker (it and its
arguments must pickle); :func:`design_multishape` is the multi-shape designer in that form. The
pool never answers for another scene: a serving process that changes scene closes it and starts a
new one.

Requests wait in one queue and the lowest-numbered free worker takes the next one. Single-shape
designs (:func:`~tentacle_core.design.multishape.design_one_shape`) are gathered: a worker that takes
one takes every single-shape request waiting with it (up to ``max_batch``) and solves them together
(:meth:`~tentacle_core.design.inverse.DesignSolver.design_many`: one batched surrogate and elastica
call per step for all their candidates, each request answered as it would be alone); any other call
goes alone. A request that finds a worker free goes at once, so one client waits for nothing. Each
worker is a process of its own, and the lowest-numbered free one is taken so that a lone client's
requests all go to the same process: two processes taking turns each find their caches cold, which
on the 2-core machine cost a third more CPU per design (19.7 against 14.7 ms).
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from tentacle_core.design.inverse import DesignResult, DesignSolver
from tentacle_core.physics.field import FieldVector
from tentacle_core.scene import Scene

T = TypeVar("T")
#: at most this many gathered single-shape requests in one batch (eight clients on two workers: four)
MAX_BATCH = 8

#: what a worker process holds: its solver (one per process) and the multi-shape designer on it
_WORKER: dict[str, Any] = {}
_MULTISHAPE_LOCK = threading.Lock()


class DesignPoolError(RuntimeError):
    """The worker processes could not start or load the solver, or one died; the message says which."""


class DesignPoolClosed(DesignPoolError):
    """The pool was closed (a scene change) while a request waited: the request was not solved."""


def _limit_threads() -> None:
    """One BLAS and one torch thread in this process."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # the solver runs without torch where no surrogate is loaded
        pass


def _start_worker(scene: Scene, field_tesla: float, cache_dir: str, config: dict[str, Any]) -> None:
    """Worker initialiser: load the solver from the cache (never train: the server has cached it) and
    warm it up (one design: the first request finds the compiled kernels loaded)."""
    _limit_threads()
    solver = DesignSolver.load_or_build(scene, field_tesla, Path(cache_dir), config=config, train_surrogate=False)
    solver.warm_up()
    _WORKER["solver"] = solver


def _describe(_solver: DesignSolver) -> dict[str, Any]:
    """What a worker loaded: its process id and whether it has a surrogate."""
    return {"pid": os.getpid(), "surrogate": _has_surrogate(_solver)}


def _has_surrogate(solver: DesignSolver) -> bool:
    return any(level.surrogate is not None for level in solver.levels.values())


def _call(function: Callable[..., T], args: tuple[Any, ...]) -> T:
    """Run one request in a worker."""
    return function(_WORKER["solver"], *args)


def _design_one_shape_batch(solver: DesignSolver, items: list[tuple[Any, ...]]) -> list[Any]:
    """Gathered single-shape requests in a worker: each one's result or its DesignRequestError."""
    from tentacle_core.design.multishape import design_one_shape_many

    return list(design_one_shape_many(solver, items))


#: a waiting request: (single-shape item or None, (function, args) or None, the caller's future)
_Queued = tuple[tuple[Any, ...] | None, tuple[Callable[..., Any], tuple[Any, ...]] | None, cf.Future[Any]]


class _Dispatcher:
    """The queue of requests and the workers' executors (one process each); see the module docstring."""

    def __init__(self, executors: list[cf.ProcessPoolExecutor], max_batch: int) -> None:
        self._executors = executors
        self._free = [True] * len(executors)
        self._max_batch = max_batch
        self._queue: list[_Queued] = []
        self._cv = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._dispatch, name="design-dispatcher", daemon=True)
        self._thread.start()

    def submit_design(self, item: tuple[Any, ...]) -> cf.Future[Any]:
        """A single-shape design (``design_one_shape``'s arguments after the solver): gathered."""
        return self._put(item, None)

    def submit_call(self, function: Callable[..., Any], args: tuple[Any, ...]) -> cf.Future[Any]:
        """``function(solver, *args)`` alone in the next free worker."""
        return self._put(None, (function, args))

    def _put(
        self, item: tuple[Any, ...] | None, call: tuple[Callable[..., Any], tuple[Any, ...]] | None
    ) -> cf.Future[Any]:
        future: cf.Future[Any] = cf.Future()
        with self._cv:
            if self._closed:
                raise RuntimeError("the design pool is closed")
            self._queue.append((item, call, future))
            self._cv.notify_all()
        return future

    def _dispatch(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._closed or (bool(self._queue) and any(self._free)))
                if self._closed:
                    return
                worker = self._free.index(True)
                self._free[worker] = False
                if self._queue[0][0] is not None:  # gather every single-shape design waiting
                    taken: list[_Queued] = []
                    rest: list[_Queued] = []
                    for q in self._queue:
                        (taken if q[0] is not None and len(taken) < self._max_batch else rest).append(q)
                    self._queue = rest
                else:
                    taken, self._queue = self._queue[:1], self._queue[1:]
            futures = [f for _, _, f in taken]
            try:
                if taken[0][0] is not None:
                    items = [item for item, _, _ in taken]
                    done = self._executors[worker].submit(_call, _design_one_shape_batch, (items,))
                else:
                    function, args = taken[0][1]  # type: ignore[misc]
                    done = self._executors[worker].submit(_call, function, args)
            except (RuntimeError, cf.process.BrokenProcessPool) as exc:  # shut down, or its process died
                self._release(worker, futures, exc)
                continue
            batched = taken[0][0] is not None
            done.add_done_callback(
                lambda f, w=worker, fs=futures, b=batched: self._finished(f, w, fs, b)  # type: ignore[misc]
            )

    def _finished(self, done: cf.Future[Any], worker: int, futures: list[cf.Future[Any]], batched: bool) -> None:
        try:
            result = done.result()
        except BaseException as exc:  # the worker died, the pool was closed, or (a call) the call raised
            self._release(worker, futures, exc)
            return
        self._release(worker, [])
        for future, one in zip(futures, result if batched else [result]):
            if batched and isinstance(one, BaseException):
                future.set_exception(one)
            else:
                future.set_result(one)

    def _release(self, worker: int, futures: list[cf.Future[Any]], exc: BaseException | None = None) -> None:
        with self._cv:
            self._free[worker] = True
            self._cv.notify_all()
        for future in futures:
            if exc is not None:
                future.set_exception(exc)

    def close(self) -> None:
        """Stop dispatching; requests still queued are cancelled."""
        with self._cv:
            self._closed = True
            queued, self._queue = self._queue, []
            self._cv.notify_all()
        for _, _, future in queued:
            future.cancel()


def design_multishape(
    solver: DesignSolver, desired_dx_m: Sequence[Sequence[float]], fields: Sequence[FieldVector], robust: bool = True
) -> Any:
    """A multi-shape design on ``solver`` (its designer made once per solver and kept); ``robust``
    False returns the nearest solution instead of the least sensitive one.

    Returns:
        The :class:`~tentacle_core.design.multishape.MultiShapeDesigner` result.
    """
    from tentacle_core.design.multishape import MultiShapeDesigner

    with _MULTISHAPE_LOCK:
        designer = _WORKER.get("multishape")
        if designer is None or designer.solver is not solver:
            designer = MultiShapeDesigner(solver)
            _WORKER["multishape"] = designer
    return designer.design(desired_dx_m, fields, robust=robust)


class DesignPool:
    """``workers`` processes answering design requests for one scene at one design field."""

    def __init__(
        self,
        solver: DesignSolver,
        cache_dir: Path,
        workers: int,
        start_timeout_s: float = 300.0,
        max_batch: int = MAX_BATCH,
    ) -> None:
        """Start the workers and wait until each has loaded the solver.

        Args:
            solver: the serving process's solver (already loaded, its cache written): the workers
                load the same scene, field and settings from ``cache_dir``.
            cache_dir: the solver's cache.
            workers: number of processes (>= 1).
            start_timeout_s: how long the workers may take to load.
            max_batch: at most this many single-shape requests are solved together.

        Raises:
            ValueError: ``workers`` < 1.
            DesignPoolError: a worker failed to start or load, or loaded another solver (no surrogate
                where the server has one).
        """
        import multiprocessing as mp

        if workers < 1:
            raise ValueError(f"a design pool needs at least one worker, got {workers}")
        self.workers = workers
        self._closed = False
        # one executor of one process per worker: the dispatcher chooses which worker takes a request
        self._executors = [
            cf.ProcessPoolExecutor(
                1,
                mp_context=mp.get_context("spawn"),
                initializer=_start_worker,
                initargs=(solver.scene, solver.field_tesla, str(cache_dir), solver.config),
            )
            for _ in range(workers)
        ]
        self._dispatcher: _Dispatcher | None = None
        try:
            self._check_workers(solver, start_timeout_s)
        except BaseException:
            self.close()
            raise
        self._dispatcher = _Dispatcher(self._executors, max(1, int(max_batch)))

    def _check_workers(self, solver: DesignSolver, timeout_s: float) -> None:
        probes = [executor.submit(_call, _describe, ()) for executor in self._executors]  # each starts its process
        try:
            loaded = [p.result(timeout=timeout_s) for p in probes]
        except cf.TimeoutError as exc:
            raise DesignPoolError(f"design workers did not load the solver within {timeout_s:.0f} s") from exc
        except cf.process.BrokenProcessPool as exc:
            raise DesignPoolError(f"a design worker failed to start: {exc}") from exc
        expected = _has_surrogate(solver)
        if any(w["surrogate"] != expected for w in loaded):
            raise DesignPoolError(
                "a design worker loaded a solver without the server's surrogate (is the cache folder "
                "writable?); serving designs in the server process instead"
            )

    def run(self, function: Callable[..., T], *args: Any) -> T:
        """``function(solver, *args)`` in a free worker; its result (or its exception, re-raised here).
        Single-shape designs (``design_one_shape``) are gathered with the others waiting (module docstring).

        Raises:
            DesignPoolError: the worker died (the pool is then broken; start another).
            DesignPoolClosed: the pool was closed before the request was solved.
        """
        from tentacle_core.design.multishape import design_one_shape

        try:
            if self._dispatcher is None:
                raise RuntimeError("the design pool is closed")
            if function is design_one_shape:
                return self._dispatcher.submit_design(tuple(args)).result()
            return self._dispatcher.submit_call(function, args).result()
        except (cf.CancelledError, cf.process.BrokenProcessPool, RuntimeError) as exc:
            # submit after shutdown is a RuntimeError; a worker stopped by close() breaks the pool
            if self._closed:
                raise DesignPoolClosed(
                    "the design workers were stopped (the scene changed) while this request waited: send it again"
                ) from exc
            if isinstance(exc, cf.process.BrokenProcessPool):
                raise DesignPoolError(f"a design worker died: {exc}") from exc
            raise

    def close(self) -> None:
        """Stop the workers now: queued requests are cancelled, one in progress is abandoned (a worker
        holds nothing that must be saved: the caches it writes are written atomically)."""
        self._closed = True
        if getattr(self, "_dispatcher", None) is not None:
            self._dispatcher.close()  # type: ignore[union-attr]
        for executor in getattr(self, "_executors", []):
            # the executor's own process: shutdown(wait=False) would leave a long solve running on
            processes = list(getattr(executor, "_processes", {}).values())
            executor.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                if process.is_alive():
                    process.terminate()


__all__ = ["DesignPool", "DesignPoolClosed", "DesignPoolError", "DesignResult", "design_multishape"]
