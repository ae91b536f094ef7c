"""Build and fit the fem3d dataset of the multi-fidelity model (resumable, on Dask).

    python -m tentacle_core.physics.multifidelity_build build --workers 1
    python -m tentacle_core.physics.multifidelity_build fit      # hyperparameters and held-out error

Kept apart from ``multifidelity`` so that the model, which the registry loads, never imports the
sweep (which itself resolves models through the registry).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tentacle_core.physics.dataset import BabbleDataset, BabbleError
from tentacle_core.physics.multifidelity import (
    ANTIPARALLEL_HELD_OUT_SEED,
    ANTIPARALLEL_SOBOL_SEED,
    ANTIPARALLEL_WINDOW_DEG,
    CHUNK_SIZE,
    HELD_OUT_EVERY,
    HELD_OUT_SEED,
    N_ANTIPARALLEL,
    N_HELD_OUT,
    N_TRAIN,
    SOBOL_SEED,
    TARGET_MODEL,
    TARGET_OPTIONS,
    ModelDataError,
    dataset_designs,
    dataset_path,
    write_fit,
)
from tentacle_core.physics.sweep import run_babble
from tentacle_core.scene import Scene, load_scene


def build_dataset(
    scene: Scene,
    field_tesla: float,
    out_path: Path | None = None,
    n_train: int = N_TRAIN,
    n_held_out: int = N_HELD_OUT,
    engine: str = "dask",
    workers: int | None = 1,
    dask_address: str | None = None,
    chunk_size: int = CHUNK_SIZE,
    progress: bool = True,
    n_antiparallel: int = N_ANTIPARALLEL,
) -> BabbleDataset | None:
    """Solve the dataset's designs in fem3d with the sweep (resumable) and write the file.

    A dataset already at the path whose designs start the list is kept: only the designs after it are
    solved (into ``<out>.extension.npz``, resumable chunk by chunk) and appended, so a larger
    ``n_antiparallel`` extends the shipped dataset instead of solving it again.

    Raises:
        ValueError: fewer than one training design or a negative number held out.
    """
    if n_train < 1 or n_held_out < 0 or n_antiparallel < 0:
        raise ValueError(
            f"need n_train >= 1, n_held_out >= 0 and n_antiparallel >= 0, got {n_train}, {n_held_out} "
            f"and {n_antiparallel}"
        )
    designs, held_out = dataset_designs(scene.n_segments, n_train, n_held_out, n_antiparallel=n_antiparallel)
    out = out_path or dataset_path(scene, field_tesla)
    extra = {
        "sampling": (
            f"scrambled Sobol (seed {SOBOL_SEED}) over [0, 2 pi)^{scene.n_segments}, "
            f"every {HELD_OUT_EVERY}th design uniform random (seed {HELD_OUT_SEED}) held out; then "
            f"{n_antiparallel} designs with the tip core within {ANTIPARALLEL_WINDOW_DEG:g} deg of antiparallel "
            f"(Sobol seed {ANTIPARALLEL_SOBOL_SEED}, held out: uniform random seed {ANTIPARALLEL_HELD_OUT_SEED})"
        ),
        "held_out_every": HELD_OUT_EVERY,
        "held_out_index": np.flatnonzero(held_out).tolist(),
        "n_antiparallel": n_antiparallel,
        "rebuild": (
            "python -m tentacle_core.physics.multifidelity_build build "
            f"--n-train {n_train} --n-held-out {n_held_out} --n-antiparallel {n_antiparallel}"
        ),
    }
    kept = _solved_prefix(scene, field_tesla, out, designs)
    n_kept = 0 if kept is None else len(kept)
    if kept is not None and n_kept == len(designs):
        kept.header.update(extra)
        kept.save(out)
        return kept
    new = run_babble(
        scene,
        field_tesla,
        out if kept is None else out.with_name(out.stem + ".extension.npz"),
        model=TARGET_MODEL,
        chunk_size=chunk_size,
        workers=workers,
        engine=engine,
        dask_address=dask_address,
        progress=progress,
        phi_rad=designs[n_kept:],
        model_options=dict(TARGET_OPTIONS),
        header_extra=extra,
    )
    if new is None or kept is None:
        return new
    merged = BabbleDataset(
        phi_rad=np.concatenate([kept.phi_rad, new.phi_rad]),
        dx_m=np.concatenate([kept.dx_m, new.dx_m]),
        dy_m=np.concatenate([kept.dy_m, new.dy_m]),
        converged=np.concatenate([kept.converged, new.converged]),
        stable=np.concatenate([kept.stable, new.stable]),
        header={
            **new.header,
            "n_designs": len(designs),
            "wall_time_s": float(kept.header.get("wall_time_s", 0.0)) + float(new.header["wall_time_s"]),
        },
    )
    merged.save(out)
    new_path = out.with_name(out.stem + ".extension.npz")
    new_path.unlink(missing_ok=True)
    return merged


def _solved_prefix(scene: Scene, field_tesla: float, path: Path, designs: np.ndarray) -> BabbleDataset | None:
    """The dataset at ``path`` when it is of this scene, field and fidelity and its designs are the
    first of ``designs`` (None otherwise: then everything is solved afresh)."""
    if not path.is_file():
        return None
    try:
        data = BabbleDataset.load(path)
    except BabbleError:
        return None
    same_physics = data.matches(scene, field_tesla, TARGET_MODEL) and data.header.get("model_options") == dict(
        TARGET_OPTIONS
    )
    n = len(data)
    if not same_physics or n > len(designs) or not np.array_equal(data.phi_rad, designs[:n]):
        return None
    return data


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tentacle_core.physics.multifidelity_build build [--workers N] [--dask-address ADDR]``."""
    parser = argparse.ArgumentParser(description="Build the fem3d dataset of the multi-fidelity model.")
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help="solve the dataset's designs in fem3d (resumes where it stopped)")
    build.add_argument("--field-mt", type=float, default=None, help="field in mT (default: the scene's)")
    build.add_argument("--out", type=Path, default=None, help="dataset file (default config/datasets/...)")
    build.add_argument("--n-train", type=int, default=N_TRAIN)
    build.add_argument("--n-held-out", type=int, default=N_HELD_OUT)
    build.add_argument(
        "--n-antiparallel", type=int, default=N_ANTIPARALLEL, help="designs near antiparallel appended (extension)"
    )
    build.add_argument("--engine", choices=("dask", "local", "serial"), default="dask")
    build.add_argument("--workers", type=int, default=1, help="workers of the local cluster (0: all cores)")
    build.add_argument("--dask-address", default=None, help="Dask scheduler of a cluster (default: local)")
    build.add_argument("--scene", type=Path, default=None, help="scene YAML (default config/scene.yaml)")
    refit = sub.add_parser("fit", help="fit the correction on a dataset; write the fit file and held-out error")
    refit.add_argument("--field-mt", type=float, default=None, help="field in mT (default: the scene's)")
    refit.add_argument("--dataset", type=Path, default=None, help="dataset file (default config/datasets/...)")
    refit.add_argument("--scene", type=Path, default=None, help="scene YAML (default config/scene.yaml)")
    args = parser.parse_args(argv)
    scene = load_scene(path=args.scene)
    field_tesla = scene.default_field_tesla if args.field_mt is None else args.field_mt * 1e-3

    try:
        if args.command == "fit":
            fit = write_fit(scene, args.dataset or dataset_path(scene, field_tesla))
            print(json.dumps({k: v for k, v in fit["held_out"].items() if k != "held_out_rel_errors"}, indent=1))
            return 0
        t0 = time.perf_counter()
        data = build_dataset(
            scene,
            field_tesla,
            args.out,
            args.n_train,
            args.n_held_out,
            args.engine,
            args.workers or None,
            args.dask_address,
            n_antiparallel=args.n_antiparallel,
        )
    except (BabbleError, ModelDataError, ValueError) as exc:
        print(f"multifidelity {args.command}: {exc}", file=sys.stderr)
        return 2
    assert data is not None
    print(
        f"{len(data)} designs, {int(np.count_nonzero(data.valid))} converged and stable, "
        f"{time.perf_counter() - t0:.0f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
