"""The sweep ("virtual motor babble"): every design of a set solved forward at one field, into a dataset file.

The sweep of docs/contract.md samples each magnetisation angle phi_k on a 15 degree grid (24 values, 24^3 =
13,824 designs for three segments) and solves each design with a forward model (default
``elastica``). The result is a versioned ``.npz`` file whose ``header`` entry is a JSON document
(format version, model, field, scene fingerprint, grid step, creation time, wall time).

Parallelism: the designs are cut into chunks; each chunk is solved by one worker (one
``solve_batch`` call) and written to ``<out>.parts/chunk_NNNNN.npz`` as soon as it finishes, so an
interrupted run resumes by skipping the chunks already on disk. The default engine is a local
``concurrent.futures`` process pool. ``engine="dask"`` sends the same chunks to a Dask
distributed cluster: a ``LocalCluster`` of ``workers`` single-threaded processes on this machine by
default, or the cluster whose scheduler is at ``dask_address``. A lab points a babble at its machines
by starting ``dask scheduler`` on one of them and ``dask worker tcp://<scheduler-host>:8786
--nthreads 1`` on each (every worker needs this repository installed, the same ``.venv``), then
passing ``--engine dask --dask-address tcp://<scheduler-host>:8786``; the chunks still land in
``<out>.parts/`` on the machine that runs the command, so a run cut short resumes there. Dask was chosen over Ray because it is pure Python and pip-installable on every
platform we run on, its ``Client.submit``/``as_completed`` API mirrors ``concurrent.futures`` (one code
path for both engines), and a local cluster needs no daemon; Ray's actor model brings nothing for
stateless chunk jobs and its wheels lag new Python releases. Dask is a requirement
(``dask[distributed]``), imported only when that engine runs.

Command line::

    python -m tentacle_core.physics.sweep --field-mt 5 --out cache/babble_5mT.npz
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.physics import get_model
from tentacle_core.physics.base import ForwardModel
from tentacle_core.physics.dataset import FORMAT_VERSION, BabbleDataset, BabbleError, grid_designs
from tentacle_core.progress import Progress
from tentacle_core.scene import Scene, load_scene

#: engine "auto" starts a process pool only when the remaining chunks would take longer than this
AUTO_POOL_THRESHOLD_S = 10.0

ProgressArg = bool | Callable[[int, int], None] | None


# -- workers --------------------------------------------------------------------------------------
def _model_name(model: str | ForwardModel) -> str:
    return model if isinstance(model, str) else str(getattr(model, "name", type(model).__name__))


def solve_chunk(
    model: str | ForwardModel, scene: Scene, phi_rad: np.ndarray, field_tesla: float, options: dict[str, Any]
) -> dict[str, np.ndarray]:
    """Solve one chunk of designs (runs in a worker process); plain arrays out."""
    forward = get_model(model) if isinstance(model, str) else model
    result = forward.solve_batch(scene, phi_rad, field_tesla, **options)
    return {
        "phi_rad": np.asarray(phi_rad, dtype=float),
        "dx_m": np.asarray(result.dx_m, dtype=float),
        "dy_m": np.asarray(result.dy_m, dtype=float),
        "converged": np.asarray(result.converged, dtype=bool),
        "stable": np.asarray(result.stable, dtype=bool),
    }


def _limit_worker_threads() -> None:
    """One BLAS/torch thread per worker process: the pool itself provides the parallelism."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


def _parts_dir(out_path: Path) -> Path:
    return out_path.with_name(out_path.name + ".parts")


def _chunk_header(
    scene: Scene, field_tesla: float, model: str, step_deg: float, chunk_size: int, options: dict[str, Any]
) -> dict[str, Any]:
    """What every chunk of a run carries: the physics and options it was solved with."""
    return {
        "format_version": FORMAT_VERSION,
        "model": model,
        "model_options": {k: options[k] for k in sorted(options)},
        "field_tesla": float(field_tesla),
        "scene_fingerprint": scene.fingerprint(),
        "step_deg": float(step_deg),
        "chunk_size": int(chunk_size),
    }


def _designs_digest(designs: np.ndarray) -> str:
    """A chunk's own designs, hashed: a chunk of another design list is never taken for this one, while
    a longer list that starts with the same designs reuses every chunk already solved."""
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(designs, dtype=float).tobytes()).hexdigest()[:16]


def _load_chunk(path: Path, expected: dict[str, Any]) -> dict[str, np.ndarray] | None:
    """A finished chunk, or None when it is missing, corrupt or of another run."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if json.loads(str(data["header"])) != expected:
                return None
            return {k: np.asarray(data[k]) for k in ("phi_rad", "dx_m", "dy_m", "converged", "stable")}
    except (OSError, KeyError, ValueError):
        return None


def _save_chunk(path: Path, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    payload: dict[str, Any] = {"header": np.array(json.dumps(header, sort_keys=True)), **arrays}
    np.savez(tmp, **payload)
    os.replace(tmp, path)


def run_babble(
    scene: Scene,
    field_tesla: float,
    out_path: str | Path,
    model: str | ForwardModel = "elastica",
    step_deg: float = 15.0,
    chunk_size: int = 576,
    workers: int | None = None,
    engine: str = "local",
    dask_address: str | None = None,
    progress: ProgressArg = True,
    max_chunks: int | None = None,
    phi_rad: np.ndarray | None = None,
    model_options: dict[str, Any] | None = None,
    dask_processes: bool = True,
    header_extra: dict[str, Any] | None = None,
) -> BabbleDataset | None:
    """Solve every grid design at ``field_tesla`` and write the dataset to ``out_path``.

    Args:
        scene: the tentacle.
        field_tesla: signed field (along -y: positive points from clamp to tip).
        out_path: the ``.npz`` to write; chunks go to ``<out_path>.parts/`` until the end.
        model: a model name (``get_model``) or a model object (must pickle for process pools).
        step_deg: grid step of each angle.
        chunk_size: designs per chunk (one ``solve_batch`` call, one resumable file).
        workers: local pool size, or the workers of the Dask ``LocalCluster`` (``None`` or 0:
            ``os.cpu_count()``; ignored with ``dask_address``).
        engine: ``"local"`` (process pool; a script that uses it needs the ``if __name__ ==
            "__main__"`` guard, since workers are spawned), ``"serial"`` (this process), ``"auto"``
            (serial unless the first chunk shows the run would take over ``AUTO_POOL_THRESHOLD_S``)
            or ``"dask"``.
        dask_address: Dask scheduler address, e.g. ``tcp://10.0.0.5:8786`` (``None``: a local cluster).
        dask_processes: the local cluster's workers are processes (False: threads of this process,
            for small runs and tests where process start-up would dominate).
        progress: True for a bar on stderr, a callable ``(done, total)``, or None/False.
        max_chunks: stop after solving this many new chunks (returns None; a rerun resumes).
        phi_rad: designs to solve instead of the grid (N, K).
        model_options: keyword options passed to ``solve_batch`` (recorded in the header).
        header_extra: further JSON-able entries for the dataset header (e.g. how designs were chosen).

    Returns:
        The assembled dataset, or None when ``max_chunks`` stopped the run early.

    Raises:
        ValueError: unknown engine or bad grid step.
        ImportError: ``engine="dask"`` without dask.distributed installed (the message says how).
    """
    t0 = time.perf_counter()
    designs = grid_designs(scene.n_segments, step_deg) if phi_rad is None else np.atleast_2d(phi_rad)
    run = _SweepRun.resume(scene, field_tesla, Path(out_path), model, designs, step_deg, chunk_size, model_options)
    report = run.reporter(progress)
    jobs = run.todo(max_chunks)
    engine = run.choose_engine(engine, jobs, report)
    run.execute(engine, jobs, report, workers, dask_address, dask_processes)
    if not run.complete:
        return None
    return run.assemble(engine, header_extra, time.perf_counter() - t0)


@dataclass
class _SweepRun:
    """One sweep's state: its chunks, which of them are already on disk, and where each goes."""

    scene: Scene
    field_tesla: float
    out_path: Path
    model: str | ForwardModel
    designs: np.ndarray
    chunk_size: int
    options: dict[str, Any]
    header: dict[str, Any]
    chunk_headers: list[dict[str, Any]]
    paths: list[Path]
    done: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)

    @classmethod
    def resume(
        cls,
        scene: Scene,
        field_tesla: float,
        out_path: Path,
        model: str | ForwardModel,
        designs: np.ndarray,
        step_deg: float,
        chunk_size: int,
        model_options: dict[str, Any] | None,
    ) -> _SweepRun:
        """The run's chunks, with every chunk a cut-short run of the same designs left on disk."""
        options = dict(model_options or {})
        header = _chunk_header(scene, field_tesla, _model_name(model), step_deg, chunk_size, options)
        parts = _parts_dir(out_path)
        parts.mkdir(parents=True, exist_ok=True)
        starts = range(0, designs.shape[0], chunk_size)
        run = cls(
            scene=scene,
            field_tesla=field_tesla,
            out_path=out_path,
            model=model,
            designs=designs,
            chunk_size=chunk_size,
            options=options,
            header=header,
            chunk_headers=[{**header, "designs_sha256": _designs_digest(designs[s : s + chunk_size])} for s in starts],
            paths=[parts / f"chunk_{i:05d}.npz" for i in range(len(starts))],
        )
        for i, path in enumerate(run.paths):
            arrays = _load_chunk(path, run.chunk_headers[i]) if path.exists() else None
            if arrays is not None:
                run.done[i] = arrays
        return run

    @property
    def n_designs(self) -> int:
        return int(self.designs.shape[0])

    @property
    def complete(self) -> bool:
        return len(self.done) == len(self.paths)

    def solved_count(self) -> int:
        return sum(a["phi_rad"].shape[0] for a in self.done.values())

    def reporter(self, progress: ProgressArg) -> Callable[[int, int], None] | None:
        """Where progress goes: a bar on stderr, the caller's callable, or nowhere."""
        if progress is True:
            label = f"babble {_model_name(self.model)} {self.field_tesla * 1e3:+.1f} mT"
            report: Callable[[int, int], None] | None = Progress(self.n_designs, label, "designs")
        else:
            report = progress or None
        if report:
            report(self.solved_count(), self.n_designs)
        return report

    def todo(self, max_chunks: int | None) -> list[tuple[int, np.ndarray]]:
        """The chunks still to solve (the first ``max_chunks`` of them), as (index, designs)."""
        missing = [i for i in range(len(self.paths)) if i not in self.done]
        if max_chunks is not None:
            missing = missing[:max_chunks]
        return [(i, self.designs[i * self.chunk_size : (i + 1) * self.chunk_size]) for i in missing]

    def finished(self, i: int, arrays: dict[str, np.ndarray], report: Callable[[int, int], None] | None) -> None:
        """A solved chunk: on disk at once (a cut run resumes from it), then counted."""
        _save_chunk(self.paths[i], self.chunk_headers[i], arrays)
        self.done[i] = arrays
        if report:
            report(self.solved_count(), self.n_designs)

    def solve(self, chunk: np.ndarray) -> dict[str, np.ndarray]:
        return solve_chunk(self.model, self.scene, chunk, self.field_tesla, self.options)

    def choose_engine(
        self, engine: str, jobs: list[tuple[int, np.ndarray]], report: Callable[[int, int], None] | None
    ) -> str:
        """``auto`` times one chunk here: a process pool only pays off when the rest takes longer than
        its start-up. That chunk is solved (and taken off ``jobs``)."""
        if engine not in ("local", "serial", "auto", "dask"):
            raise ValueError(f"unknown engine '{engine}': expected local, serial, auto or dask")
        if engine != "auto":
            return "serial" if engine == "local" and len(jobs) <= 1 else engine
        if not jobs:
            return "serial"
        t_chunk = time.perf_counter()
        i, chunk = jobs.pop(0)
        self.finished(i, self.solve(chunk), report)
        return "local" if (time.perf_counter() - t_chunk) * len(jobs) > AUTO_POOL_THRESHOLD_S else "serial"

    def execute(
        self,
        engine: str,
        jobs: list[tuple[int, np.ndarray]],
        report: Callable[[int, int], None] | None,
        workers: int | None,
        dask_address: str | None,
        dask_processes: bool,
    ) -> None:
        """Solve ``jobs`` on the chosen engine, saving each chunk as it arrives."""

        def finished(i: int, arrays: dict[str, np.ndarray]) -> None:
            self.finished(i, arrays, report)

        if engine == "serial":
            for i, chunk in jobs:
                finished(i, self.solve(chunk))
        elif engine == "local":
            import multiprocessing as mp

            n_workers = min(workers or os.cpu_count() or 1, len(jobs))
            context = mp.get_context("spawn")
            with cf.ProcessPoolExecutor(n_workers, mp_context=context, initializer=_limit_worker_threads) as pool:
                args = (self.model, self.scene)
                futures = {pool.submit(solve_chunk, *args, c, self.field_tesla, self.options): i for i, c in jobs}
                for fut in cf.as_completed(futures):
                    finished(futures[fut], fut.result())
        else:
            _run_dask(
                jobs,
                self.model,
                self.scene,
                self.field_tesla,
                self.options,
                dask_address,
                finished,
                n_workers=workers or os.cpu_count() or 1,
                processes=dask_processes,
            )

    def assemble(self, engine: str, header_extra: dict[str, Any] | None, wall_time_s: float) -> BabbleDataset:
        """Every chunk in order, as one dataset file (the chunk folder is removed once it is written)."""
        order = sorted(self.done)
        keys = ("phi_rad", "dx_m", "dy_m", "converged", "stable")
        dataset = BabbleDataset(
            **{k: np.concatenate([self.done[i][k] for i in order]) for k in keys},
            header={
                **self.header,
                **(header_extra or {}),
                "n_designs": self.n_designs,
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "wall_time_s": wall_time_s,
                "engine": engine,
            },
        )
        dataset.save(self.out_path)
        shutil.rmtree(_parts_dir(self.out_path), ignore_errors=True)
        return dataset


def _run_dask(
    jobs: list[tuple[int, np.ndarray]],
    model: str | ForwardModel,
    scene: Scene,
    field_tesla: float,
    options: dict[str, Any],
    address: str | None,
    finished: Callable[[int, dict[str, np.ndarray]], None],
    n_workers: int,
    processes: bool,
) -> None:
    """Send the chunks to a Dask distributed cluster; each result is saved as it arrives."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise ImportError(
            "engine='dask' needs dask.distributed: install it with "
            "`.venv/bin/pip install 'dask[distributed]'`, or use engine='local'"
        ) from exc
    if not jobs:
        return
    cluster = None
    if not address:
        # one BLAS thread per worker (set before the worker imports numpy): the cluster is the parallelism
        threads = {var: "1" for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
        extra: dict[str, Any] = {"env": threads} if processes else {}
        # dashboard on a free port: a second cluster on this machine must not fight for 8787
        cluster = LocalCluster(  # type: ignore[no-untyped-call]  # distributed ships no annotations here
            n_workers=min(n_workers, len(jobs)),
            threads_per_worker=1,
            processes=processes,
            dashboard_address=":0",
            **extra,
        )
    try:
        with Client(address or cluster) as client:  # type: ignore[no-untyped-call]
            futures = {
                client.submit(solve_chunk, model, scene, c, field_tesla, options, pure=False): i for i, c in jobs
            }
            for fut in as_completed(list(futures)):  # type: ignore[no-untyped-call]
                finished(futures[fut], fut.result())
    finally:
        if cluster is not None:
            cluster.close()


def load_or_run_babble(
    scene: Scene, field_tesla: float, out_path: str | Path, model: str | ForwardModel = "elastica", **kwargs: Any
) -> BabbleDataset:
    """The dataset at ``out_path`` if it matches (scene, field, model), else a fresh run."""
    out_path = Path(out_path)
    if out_path.exists():
        try:
            data = BabbleDataset.load(out_path)
            if data.matches(scene, field_tesla, model if isinstance(model, str) else model.name):
                return data
        except BabbleError:
            pass
    built = run_babble(scene, field_tesla, out_path, model=model, **kwargs)
    assert built is not None  # max_chunks is not passed through here
    return built


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m tentacle_core.physics.sweep --field-mt 5 --out FILE``."""
    parser = argparse.ArgumentParser(description="Virtual motor babble: solve every grid design at one field.")
    parser.add_argument("--field-mt", type=float, default=None, help="field in mT (default: the scene's)")
    parser.add_argument("--out", type=Path, required=True, help="dataset file to write (.npz)")
    parser.add_argument("--model", default="elastica", help="forward model (default elastica)")
    parser.add_argument("--step-deg", type=float, default=15.0, help="grid step of each angle")
    parser.add_argument("--chunk-size", type=int, default=576)
    parser.add_argument("--workers", type=int, default=0, help="local processes (0: all cores)")
    parser.add_argument("--engine", choices=("local", "serial", "auto", "dask"), default="local")
    parser.add_argument("--dask-address", default=None, help="Dask scheduler (default: a local cluster)")
    parser.add_argument(
        "--scene",
        default=None,
        metavar="NAME|FILE",
        help="a scene of config/scenes/ or a scene file (default: tentacle)",
    )
    args = parser.parse_args(argv)
    scene = load_scene(path=args.scene)
    field_tesla = scene.default_field_tesla if args.field_mt is None else args.field_mt * 1e-3
    data = run_babble(
        scene,
        field_tesla,
        args.out,
        model=args.model,
        step_deg=args.step_deg,
        chunk_size=args.chunk_size,
        workers=args.workers or None,
        engine=args.engine,
        dask_address=args.dask_address,
    )
    assert data is not None
    ok = int(np.count_nonzero(data.valid))
    print(f"{args.out}: {len(data)} designs, {ok} converged and stable, {data.header['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
