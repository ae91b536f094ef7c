"""The embarrassingly parallel parts of the benchmarks (one FEM solve per design) on a Dask cluster.

Every benchmark that solves designs one by one in a slow model takes ``--dask-address
tcp://HOST:8786``: the designs then go to that cluster's workers (each needs this repository and its
``.venv``; start them with ``dask worker tcp://HOST:8786 --nthreads 1``), and the benchmark waits for
them within the same wall-time budget it would have spent here. Without an address everything runs
in this process, as before. A design's answer does not depend on where it ran.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

#: set by :func:`connect`; None: solve here
_CLIENT: Any = None


def connect(address: str | None) -> Any:
    """Connect to the Dask scheduler at ``address`` (None: no cluster); the client, or None.

    Raises:
        SystemExit: dask.distributed is missing or the scheduler does not answer (the message says what to do).
    """
    global _CLIENT
    if not address:
        _CLIENT = None
        return None
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise SystemExit("--dask-address needs dask.distributed: .venv/bin/pip install 'dask[distributed]'") from exc
    try:
        _CLIENT = Client(address, timeout=30)  # type: ignore[no-untyped-call]
    except OSError as exc:
        raise SystemExit(f"no Dask scheduler answers at {address} ({exc}); start one with `dask scheduler`") from exc
    return _CLIENT


def client() -> Any:
    """The connected cluster's client, or None."""
    return _CLIENT


def describe() -> str:
    """Where the parallel parts ran, for a results file."""
    if _CLIENT is None:
        return "this process (no --dask-address)"
    workers = _CLIENT.scheduler_info().get("workers", {})
    return f"Dask cluster {_CLIENT.scheduler.address} ({len(workers)} workers)"


def map_within_budget(
    function: Callable[..., Any], items: Sequence[tuple[Any, ...]], budget_s: float
) -> list[tuple[bool, Any, float]]:
    """``function(*item)`` for every item on the cluster, stopping at ``budget_s``.

    Returns:
        Per item, in order: (ran, result or None, seconds it took on its worker; NaN if not run).
    """
    from dask.distributed import wait

    assert _CLIENT is not None, "map_within_budget needs connect(address) first"

    def timed(*args: Any) -> tuple[Any, float]:
        t0 = time.perf_counter()
        return function(*args), time.perf_counter() - t0

    futures = [_CLIENT.submit(timed, *item, pure=False) for item in items]
    try:
        wait(futures, timeout=max(budget_s, 0.1))  # type: ignore[no-untyped-call]
    except TimeoutError:  # the budget is spent: take what finished
        pass
    out: list[tuple[bool, Any, float]] = []
    for future in futures:
        if future.status == "finished":
            result, seconds = future.result()
            out.append((True, result, seconds))
        elif future.status == "error":
            out.append((True, future.exception(), float("nan")))
        else:
            future.cancel()
            out.append((False, None, float("nan")))
    return out
