"""The swept dataset: forward solutions of many designs at one field, stored as a versioned file.

A dataset holds the magnetisation angles of N designs and what a forward model gave for each (the
deflections of the points of interest, whether it converged, whether the shape is stable). The design
space of the paper's "virtual motor babble" samples each angle on a 15 degree grid
(``grid_designs``); the fem3d dataset of the multi-fidelity model samples it quasi-randomly. The file
is an ``.npz`` whose ``header`` entry is a JSON document (format version, model, field, scene
fingerprint, grid step, creation time, wall time). ``tentacle_core.physics.sweep`` produces it.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.scene import Scene

#: bump when the file layout changes; older files are rebuilt, never misread
FORMAT_VERSION = 1


class BabbleError(RuntimeError):
    """A dataset file is missing, corrupt, of another format version, or of another scene/field."""


def grid_angles_rad(step_deg: float = 15.0) -> np.ndarray:
    """The grid of one magnetisation angle: 0, step, ..., < 360 degrees, in radians."""
    n = int(round(360.0 / step_deg))
    if n < 2 or abs(n * step_deg - 360.0) > 1e-9:
        raise ValueError(f"step_deg must divide 360 into at least 2 steps, got {step_deg}")
    return np.deg2rad(np.arange(n) * step_deg)


def grid_designs(n_segments: int, step_deg: float = 15.0) -> np.ndarray:
    """All grid designs, (n^K, K) radians, the last segment's angle varying fastest."""
    axis = grid_angles_rad(step_deg)
    return np.array(list(itertools.product(axis, repeat=n_segments)), dtype=float)


@dataclass
class BabbleDataset:
    """Forward solutions of a set of designs at one field.

    Attributes:
        phi_rad: (N, K) magnetisation angles.
        dx_m, dy_m: (N, K) deflections of the points of interest.
        converged, stable: (N,) flags from the forward model.
        header: the JSON header (format_version, model, field_tesla, scene_fingerprint, ...).
    """

    phi_rad: np.ndarray
    dx_m: np.ndarray
    dy_m: np.ndarray
    converged: np.ndarray
    stable: np.ndarray
    header: dict[str, Any] = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        """Designs usable as data: converged, stable and finite."""
        finite = np.all(np.isfinite(self.dx_m), axis=1) & np.all(np.isfinite(self.dy_m), axis=1)
        return self.converged & self.stable & finite

    @property
    def field_tesla(self) -> float:
        return float(self.header["field_tesla"])

    def __len__(self) -> int:
        return int(self.phi_rad.shape[0])

    def save(self, path: str | Path) -> Path:
        """Write the dataset (atomically: a temporary file renamed into place)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(
            tmp,
            header=np.array(json.dumps(self.header, sort_keys=True)),
            phi_rad=self.phi_rad,
            dx_m=self.dx_m,
            dy_m=self.dy_m,
            converged=self.converged,
            stable=self.stable,
        )
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> BabbleDataset:
        """Read a dataset file.

        Raises:
            BabbleError: unreadable file or another format version.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                arrays = {k: np.asarray(data[k]) for k in ("phi_rad", "dx_m", "dy_m", "converged", "stable")}
        except (OSError, KeyError, ValueError) as exc:
            raise BabbleError(f"{path}: not a babble dataset ({exc}); delete it and rebuild") from exc
        if header.get("format_version") != FORMAT_VERSION:
            raise BabbleError(
                f"{path}: format version {header.get('format_version')} but this code reads "
                f"{FORMAT_VERSION}; delete the file and rebuild"
            )
        return cls(header=header, **arrays)

    def matches(self, scene: Scene, field_tesla: float, model: str | None = None) -> bool:
        """Whether this dataset was made for ``scene`` at ``field_tesla`` (and ``model``)."""
        h = self.header
        ok = h.get("scene_fingerprint") == scene.fingerprint()
        ok = ok and math.isclose(float(h.get("field_tesla", math.nan)), field_tesla, abs_tol=1e-12)
        return ok and (model is None or h.get("model") == model)
