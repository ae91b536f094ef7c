"""The sweep ("virtual motor babble"): every design of a set solved forward at one field, into a dataset file.

The sweep of SPEC §1 samples each magnetisation angle phi_k on a 15 degree grid (24 values, 24^3 =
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
        field_tesla: signed field (SPEC §1).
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
    out_path = Path(out_path)
    name = _model_name(model)
    designs = grid_designs(scene.n_segments, step_deg) if phi_rad is None else np.atleast_2d(phi_rad)
    n = designs.shape[0]
    starts = list(range(0, n, chunk_size))
    options = dict(model_options or {})
    header = _chunk_header(scene, field_tesla, name, step_deg, chunk_size, options)
    parts = _parts_dir(out_path)
    parts.mkdir(parents=True, exist_ok=True)
    paths = [parts / f"chunk_{i:05d}.npz" for i in range(len(starts))]
    chunk_headers = [{**header, "designs_sha256": _designs_digest(designs[s : s + chunk_size])} for s in starts]
    done: dict[int, dict[str, np.ndarray]] = {}
    for i, p in enumerate(paths):
        arrays = _load_chunk(p, chunk_headers[i]) if p.exists() else None
        if arrays is not None:
            done[i] = arrays
    todo = [i for i in range(len(starts)) if i not in done]
    if max_chunks is not None:
        todo = todo[:max_chunks]
    report = (
        Progress(n, f"babble {name} {field_tesla * 1e3:+.1f} mT", "designs") if progress is True else progress or None
    )
    count = sum(a["phi_rad"].shape[0] for a in done.values())

    def finished(i: int, arrays: dict[str, np.ndarray]) -> None:
        nonlocal count
        _save_chunk(paths[i], chunk_headers[i], arrays)
        done[i] = arrays
        count += arrays["phi_rad"].shape[0]
        if report:
            report(count, n)

    if report:
        report(count, n)
    jobs = [(i, designs[starts[i] : starts[i] + chunk_size]) for i in todo]
    if engine == "auto":
        # time one chunk here; a process pool only pays off when the rest takes longer than its start-up
        engine = "serial"
        if jobs:
            t_chunk = time.perf_counter()
            i, chunk = jobs.pop(0)
            finished(i, solve_chunk(model, scene, chunk, field_tesla, options))
            if (time.perf_counter() - t_chunk) * len(jobs) > AUTO_POOL_THRESHOLD_S:
                engine = "local"
    if engine == "serial" or (engine == "local" and len(jobs) <= 1):
        for i, chunk in jobs:
            finished(i, solve_chunk(model, scene, chunk, field_tesla, options))
    elif engine == "local":
        n_workers = min(workers or os.cpu_count() or 1, len(jobs))
        import multiprocessing as mp

        with cf.ProcessPoolExecutor(
            n_workers, mp_context=mp.get_context("spawn"), initializer=_limit_worker_threads
        ) as pool:
            futures = {pool.submit(solve_chunk, model, scene, c, field_tesla, options): i for i, c in jobs}
            for fut in cf.as_completed(futures):
                finished(futures[fut], fut.result())
    elif engine == "dask":
        _run_dask(
            jobs,
            model,
            scene,
            field_tesla,
            options,
            dask_address,
            finished,
            n_workers=workers or os.cpu_count() or 1,
            processes=dask_processes,
        )
    else:
        raise ValueError(f"unknown engine '{engine}': expected local, serial, auto or dask")

    if len(done) < len(starts):
        return None
    order = sorted(done)
    dataset = BabbleDataset(
        **{k: np.concatenate([done[i][k] for i in order]) for k in ("phi_rad", "dx_m", "dy_m", "converged", "stable")},
        header={
            **header,
            **(header_extra or {}),
            "n_designs": n,
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "wall_time_s": time.perf_counter() - t0,
            "engine": engine,
        },
    )
    dataset.save(out_path)
    shutil.rmtree(parts, ignore_errors=True)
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
