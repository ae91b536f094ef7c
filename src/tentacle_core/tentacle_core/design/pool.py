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

Single-shape designs (:func:`~tentacle_core.design.multishape.design_one_shape`) are gathered: the
requests that arrive while every worker is busy wait in one queue, and the next worker to come free
takes all of them (up to ``max_batch``) and solves them together
(:meth:`~tentacle_core.design.inverse.DesignSolver.design_many`: one batched surrogate and elastica
call per step for all their candidates, each request answered as it would be alone). A request that
finds a worker free goes at once, so one client waits for nothing. On two cores four clients would
otherwise queue two deep behind each other; gathered, two requests cost about 1.3 times one.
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
    """Worker initialiser: load the solver from the cache (never train: the server has cached it)."""
    _limit_threads()
    _WORKER["solver"] = DesignSolver.load_or_build(
        scene, field_tesla, Path(cache_dir), config=config, train_surrogate=False
    )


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


class _Gatherer:
    """Single-shape requests queued while every worker is busy, sent as one batch to the next free one."""

    def __init__(self, executor: cf.ProcessPoolExecutor, workers: int, max_batch: int) -> None:
        self._executor = executor
        self._free = workers
        self._max_batch = max_batch
        self._queue: list[tuple[tuple[Any, ...], cf.Future[Any]]] = []
        self._cv = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._dispatch, name="design-gatherer", daemon=True)
        self._thread.start()

    def submit(self, item: tuple[Any, ...]) -> cf.Future[Any]:
        future: cf.Future[Any] = cf.Future()
        with self._cv:
            if self._closed:
                raise RuntimeError("the design pool is closed")
            self._queue.append((item, future))
            self._cv.notify_all()
        return future

    def _dispatch(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._closed or (self._queue and self._free > 0))
                if self._closed:
                    return
                batch, self._queue = self._queue[: self._max_batch], self._queue[self._max_batch :]
                self._free -= 1
            try:
                done = self._executor.submit(_call, _design_one_shape_batch, ([item for item, _ in batch],))
            except RuntimeError as exc:  # the executor was shut down
                self._release(batch, exc)
                continue
            done.add_done_callback(lambda f, batch=batch: self._finished(f, batch))  # type: ignore[misc]

    def _finished(self, done: cf.Future[Any], batch: list[tuple[tuple[Any, ...], cf.Future[Any]]]) -> None:
        try:
            results = done.result()
        except BaseException as exc:  # the worker died or the pool was closed: every request of the batch
            self._release(batch, exc)
            return
        self._release([])
        for (_, future), result in zip(batch, results):
            if isinstance(result, BaseException):
                future.set_exception(result)
            else:
                future.set_result(result)

    def _release(self, batch: list[tuple[tuple[Any, ...], cf.Future[Any]]], exc: BaseException | None = None) -> None:
        with self._cv:
            self._free += 1
            self._cv.notify_all()
        for _, future in batch:
            if exc is not None:
                future.set_exception(exc)

    def close(self) -> None:
        """Stop dispatching; requests still queued are cancelled."""
        with self._cv:
            self._closed = True
            queued, self._queue = self._queue, []
            self._cv.notify_all()
        for _, future in queued:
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
        self._executor = cf.ProcessPoolExecutor(
            workers,
            mp_context=mp.get_context("spawn"),
            initializer=_start_worker,
            initargs=(solver.scene, solver.field_tesla, str(cache_dir), solver.config),
        )
        self._gatherer: _Gatherer | None = None
        try:
            self._check_workers(solver, start_timeout_s)
        except BaseException:
            self.close()
            raise
        self._gatherer = _Gatherer(self._executor, workers, max(1, int(max_batch)))

    def _check_workers(self, solver: DesignSolver, timeout_s: float) -> None:
        # one probe per worker: each submit with no idle worker starts a process
        probes = [self._executor.submit(_call, _describe, ()) for _ in range(self.workers)]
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
            if function is design_one_shape and self._gatherer is not None:
                return self._gatherer.submit(tuple(args)).result()
            return self._executor.submit(_call, function, args).result()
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
        if getattr(self, "_gatherer", None) is not None:
            self._gatherer.close()  # type: ignore[union-attr]
        # the executor's own processes: shutdown(wait=False) would leave a long solve running on
        processes = list(getattr(self._executor, "_processes", {}).values())
        self._executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            if process.is_alive():
                process.terminate()


__all__ = ["DesignPool", "DesignPoolClosed", "DesignPoolError", "DesignResult", "design_multishape"]
