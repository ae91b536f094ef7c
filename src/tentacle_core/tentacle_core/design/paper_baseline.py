"""The paper's inverse network, reproduced faithfully as a baseline.

Pipeline (as in the paper):

1. **Redundancy removal** with the angular resolution theta_max. What is implemented, exactly: the
   designs are visited in grid order; a design is kept when the angle between its deflection vector
   dx (in R^K, one entry per segment) and the deflection vector of *every* design kept so far exceeds
   theta_max; otherwise it is discarded as redundant. Deflection vectors shorter than ``zero_tol_m``
   have no direction: the first of them is kept, the rest discarded. Only converged and stable
   designs enter. (The paper kept 2,298 of 13,824; our count is reported by the benchmark.)
2. A random **70/15/15 split** (train, validation, test).
3. A fully connected network, **6 hidden layers x 20 sigmoid neurons**, linear output, inputs and
   outputs mapped to [-1, 1] (MATLAB's mapminmax), trained by **Levenberg-Marquardt** with validation
   early stopping (:mod:`.levenberg_marquardt`).
4. The **inverse direction**: input dx (K values), output the magnetisation vectors
   (cos phi_k, sin phi_k) per segment (2K values); phi_k = atan2(sin, cos).

MAPE everywhere is sum|error| / sum|reference| (never a mean of per-point percentages).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tentacle_core.design.levenberg_marquardt import LMConfig, LMHistory, train_lm

#: bump when the saved layout changes
BASELINE_VERSION = 1


def mape(predicted: np.ndarray, reference: np.ndarray) -> float:
    """sum|predicted - reference| / sum|reference| over every entry (a fraction, not %)."""
    p, r = np.asarray(predicted, dtype=float), np.asarray(reference, dtype=float)
    return float(np.sum(np.abs(p - r)) / max(np.sum(np.abs(r)), 1e-300))


def magnetisation_vectors(phi_rad: np.ndarray) -> np.ndarray:
    """(N, K) angles -> (N, 2K) unit vectors, (cos phi_1, sin phi_1, cos phi_2, ...)."""
    phi = np.atleast_2d(phi_rad)
    return np.stack([np.cos(phi), np.sin(phi)], axis=-1).reshape(phi.shape[0], -1)


def angles_from_vectors(vectors: np.ndarray) -> np.ndarray:
    """(N, 2K) (not necessarily unit) vectors -> (N, K) angles in [0, 2 pi)."""
    v = np.atleast_2d(vectors).reshape(np.atleast_2d(vectors).shape[0], -1, 2)
    return np.mod(np.arctan2(v[..., 1], v[..., 0]), 2.0 * np.pi)


def remove_redundant(dx_m: np.ndarray, theta_max_rad: float, zero_tol_m: float = 1e-6) -> np.ndarray:
    """Indices of the designs kept by the theta_max rule (see the module docstring), in order.

    Args:
        dx_m: (N, K) deflection vectors, in the order the designs are visited.
        theta_max_rad: angular resolution; closer directions are redundant.
        zero_tol_m: vectors shorter than this count as "no deflection" (one of them is kept).
    """
    dx = np.asarray(dx_m, dtype=float)
    norms = np.linalg.norm(dx, axis=1)
    cos_max = np.cos(theta_max_rad)
    kept: list[int] = []
    kept_dirs = np.empty((0, dx.shape[1]))
    zero_kept = False
    for i in range(dx.shape[0]):
        if norms[i] < zero_tol_m:
            if not zero_kept:
                kept.append(i)
                zero_kept = True
            continue
        direction = dx[i] / norms[i]
        if kept_dirs.shape[0] and np.max(kept_dirs @ direction) >= cos_max:
            continue
        kept.append(i)
        kept_dirs = np.vstack([kept_dirs, direction])
    return np.array(kept, dtype=int)


def split_indices(
    n: int, fractions: tuple[float, float, float] = (0.7, 0.15, 0.15), seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random (train, validation, test) split of range(n)."""
    order = np.random.default_rng(seed).permutation(n)
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    return order[:n_train], order[n_train : n_train + n_val], order[n_train + n_val :]


class _MapMinMax:
    """MATLAB's mapminmax: each column to [-1, 1]."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo, self.span = np.asarray(lo, float), np.maximum(np.asarray(hi, float) - lo, 1e-12)

    @classmethod
    def fit(cls, x: np.ndarray) -> _MapMinMax:
        return cls(x.min(axis=0), x.max(axis=0))

    def forward(self, x: np.ndarray) -> np.ndarray:
        return 2.0 * (x - self.lo) / self.span - 1.0

    def inverse(self, y: np.ndarray) -> np.ndarray:
        return (y + 1.0) * 0.5 * self.span + self.lo


def build_network(n_in: int, n_out: int, layers: int = 6, width: int = 20) -> nn.Sequential:
    """The paper's fully connected net: ``layers`` x ``width`` sigmoid neurons, linear output."""
    modules: list[nn.Module] = []
    size = n_in
    for _ in range(layers):
        modules += [nn.Linear(size, width), nn.Sigmoid()]
        size = width
    modules.append(nn.Linear(size, n_out))
    return nn.Sequential(*modules).double()


@dataclass
class BaselineReport:
    """Training figures of the baseline (fractions, not %)."""

    n_designs: int
    n_unique: int
    theta_max_deg: float
    n_train: int
    n_val: int
    n_test: int
    val_mape_vectors: float
    test_mape_vectors: float
    epochs: int
    stop_reason: str
    train_time_s: float


class PaperBaseline:
    """The trained inverse network: dx (m) -> magnetisation angles (rad)."""

    def __init__(self, network: nn.Sequential, x_map: _MapMinMax, y_map: _MapMinMax, meta: dict[str, Any]) -> None:
        self.network, self.x_map, self.y_map, self.meta = network, x_map, y_map, meta

    @classmethod
    def train(
        cls,
        phi_rad: np.ndarray,
        dx_m: np.ndarray,
        theta_max_deg: float = 2.5,
        hidden_layers: int = 6,
        hidden_width: int = 20,
        lm: LMConfig | None = None,
        seed: int = 0,
        meta: dict[str, Any] | None = None,
    ) -> tuple[PaperBaseline, BaselineReport, dict[str, np.ndarray]]:
        """Redundancy removal, split, LM training.

        Args:
            phi_rad, dx_m: (N, K) valid (converged, stable) designs and their deflections.

        Returns:
            (baseline, report, split) where split holds the unique-set indices of train/val/test
            into the arrays given.
        """
        t0 = time.perf_counter()
        unique = remove_redundant(dx_m, np.deg2rad(theta_max_deg))
        train, val, test = (unique[s] for s in split_indices(unique.size, seed=seed))
        x_map = _MapMinMax.fit(dx_m[unique])
        y_map = _MapMinMax(-np.ones(2 * phi_rad.shape[1]), np.ones(2 * phi_rad.shape[1]))
        torch.manual_seed(seed)
        net = build_network(dx_m.shape[1], 2 * phi_rad.shape[1], hidden_layers, hidden_width)

        def tensors(idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
            return (
                torch.from_numpy(x_map.forward(dx_m[idx])),
                torch.from_numpy(y_map.forward(magnetisation_vectors(phi_rad[idx]))),
            )

        history: LMHistory = train_lm(net, *tensors(train), *tensors(val), config=lm or LMConfig())
        baseline = cls(
            net,
            x_map,
            y_map,
            {
                **(meta or {}),
                "theta_max_deg": theta_max_deg,
                "hidden_layers": hidden_layers,
                "hidden_width": hidden_width,
            },
        )

        def vec_mape(idx: np.ndarray) -> float:
            return (
                mape(baseline.predict_vectors(dx_m[idx]), magnetisation_vectors(phi_rad[idx]))
                if idx.size
                else float("nan")
            )

        report = BaselineReport(
            n_designs=int(dx_m.shape[0]),
            n_unique=int(unique.size),
            theta_max_deg=theta_max_deg,
            n_train=int(train.size),
            n_val=int(val.size),
            n_test=int(test.size),
            val_mape_vectors=vec_mape(val),
            test_mape_vectors=vec_mape(test),
            epochs=len(history.train_loss),
            stop_reason=history.stop_reason,
            train_time_s=time.perf_counter() - t0,
        )
        baseline.meta["report"] = asdict(report)
        return baseline, report, {"train": train, "val": val, "test": test}

    def predict_vectors(self, dx_m: np.ndarray) -> np.ndarray:
        """(N, K) deflections -> (N, 2K) predicted magnetisation vectors (cos, sin per segment)."""
        x = torch.from_numpy(self.x_map.forward(np.atleast_2d(np.asarray(dx_m, dtype=float))))
        with torch.no_grad():
            y = self.network(x).numpy()
        return self.y_map.inverse(y)

    def predict_phi(self, dx_m: np.ndarray) -> np.ndarray:
        """(N, K) or (K,) deflections -> magnetisation angles in [0, 2 pi), same leading shape."""
        phi = angles_from_vectors(self.predict_vectors(dx_m))
        return phi[0] if np.asarray(dx_m).ndim == 1 else phi

    def save(self, path: str | Path) -> Path:
        """Write the network and its normalisation (torch file with a metadata dict)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(
            {
                "version": BASELINE_VERSION,
                "state_dict": self.network.state_dict(),
                "x_lo": self.x_map.lo,
                "x_span": self.x_map.span,
                "y_lo": self.y_map.lo,
                "y_span": self.y_map.span,
                "n_in": int(self.x_map.lo.size),
                "n_out": int(self.y_map.lo.size),
                "meta": self.meta,
            },
            path,
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> PaperBaseline:
        """Read a saved baseline.

        Raises:
            ValueError: another version (delete the file to rebuild it).
        """
        blob = torch.load(Path(path), weights_only=False)
        if blob.get("version") != BASELINE_VERSION:
            raise ValueError(f"{path}: baseline version {blob.get('version')}, expected {BASELINE_VERSION}; delete it")
        meta = blob["meta"]
        net = build_network(blob["n_in"], blob["n_out"], meta["hidden_layers"], meta["hidden_width"])
        net.load_state_dict(blob["state_dict"])
        x_map = _MapMinMax(blob["x_lo"], blob["x_lo"] + blob["x_span"])
        y_map = _MapMinMax(blob["y_lo"], blob["y_lo"] + blob["y_span"])
        return cls(net, x_map, y_map, meta)
