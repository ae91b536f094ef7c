"""The forward surrogate: a torch MLP from magnetisation angles to PoI deflections at one field.

Inputs are (cos phi_k, sin phi_k) per segment, so the map is exactly 2 pi periodic in each angle;
outputs are dx and dy per segment, each divided by a fixed scale (the standard deviation over the
training set) so that both train alike. Training uses only the converged and stable designs of a
babble dataset: a non-converged design has no number to learn, and an unstable equilibrium is not a
shape the tentacle can hold, so neither is imitated (the design solver verifies every answer in the
physics model, which reports stability, so the surrogate never has the last word on it).

A saved surrogate carries its format version, the scene fingerprint and the field; loading checks
them against what the caller expects.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tentacle_core.design.paper_baseline import mape, split_indices
from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.progress import Progress

#: bump when the saved layout changes
SURROGATE_VERSION = 1


class SurrogateMismatchError(ValueError):
    """A saved surrogate belongs to another scene, field or format version."""


def angle_features(phi: torch.Tensor) -> torch.Tensor:
    """(..., K) angles -> (..., 2K) features (cos phi_1, sin phi_1, cos phi_2, ...)."""
    return torch.stack([torch.cos(phi), torch.sin(phi)], dim=-1).flatten(-2)


class ForwardNet(nn.Module):
    """MLP on angle features; output (…, 2K) normalised (dx_1..dx_K, dy_1..dy_K)."""

    def __init__(self, n_segments: int, hidden: Sequence[int] = (128, 128, 128)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        size = 2 * n_segments
        for width in hidden:
            layers += [nn.Linear(size, int(width)), nn.SiLU()]
            size = int(width)
        layers.append(nn.Linear(size, 2 * n_segments))
        self.body = nn.Sequential(*layers)

    def forward(self, phi: torch.Tensor) -> torch.Tensor:
        return self.body(angle_features(phi))


@dataclass
class SurrogateReport:
    """Training figures (MAPE as fractions)."""

    n_valid: int
    n_excluded: int
    n_train: int
    n_val: int
    n_test: int
    test_mape_dx: float
    test_mape_dy: float
    val_mape_dx: float
    epochs: int
    train_time_s: float


class Surrogate:
    """A trained forward surrogate at one field.

    Attributes:
        net: the network (float64 after training, for smooth gradients in the design solver).
        scale: (2K,) output scales in metres (dx then dy).
        meta: version, scene_fingerprint, field_tesla, hidden, report, ...
    """

    def __init__(self, net: ForwardNet, scale: np.ndarray, meta: dict[str, Any]) -> None:
        self.net = net.double().eval()
        self.scale = np.asarray(scale, dtype=float)
        self._scale_t = torch.from_numpy(self.scale)
        self.meta = meta
        self.n_segments = self.scale.size // 2
        self._compiled_weights: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]] | None = None

    @property
    def field_tesla(self) -> float:
        return float(self.meta["field_tesla"])

    # -- prediction --------------------------------------------------------------------------------
    def torch_forward(self, phi: torch.Tensor) -> torch.Tensor:
        """Differentiable (…, K) float64 angles -> (…, 2K) deflections in metres (dx then dy)."""
        return self.net(phi) * self._scale_t

    def compiled_network(self) -> tuple[tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]], np.ndarray]:
        """The trained network's layers as design/compiled.py takes them (copied once), and the output scale."""
        from tentacle_core.design.compiled import weights_of

        if self._compiled_weights is None:
            linears = [m for m in self.net.body if isinstance(m, nn.Linear)]
            self._compiled_weights = weights_of(
                [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in linears]
            )
        return self._compiled_weights, self.scale

    def _numpy_forward(self, phi: np.ndarray, with_jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """(N, K) -> (N, 2K) metres and, if asked, the (N, 2K, K) Jacobian (forward mode by hand).

        Compiled (design/compiled.py) rather than torch: for a handful of designs torch's
        per-call overhead, and numpy's, cost more than the arithmetic.
        """
        from tentacle_core.design.compiled import forward

        weights, scale = self.compiled_network()
        return forward(phi, weights, scale, with_jacobian)

    def dx_and_jacobian(self, phi_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S, K) angles -> dx (S, K) in metres and d dx / d phi (S, K, K)."""
        out, jac = self._numpy_forward(np.atleast_2d(np.asarray(phi_rad, dtype=float)), True)
        k = self.n_segments
        assert jac is not None
        return out[:, :k], jac[:, :k, :]

    def predict(self, phi_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Angles (K,) or (N, K) -> (dx_m, dy_m) of the same leading shape."""
        phi = np.asarray(phi_rad, dtype=float)
        out, _ = self._numpy_forward(np.atleast_2d(phi), False)
        k = self.n_segments
        dx, dy = out[:, :k], out[:, k:]
        return (dx[0], dy[0]) if phi.ndim == 1 else (dx, dy)

    # -- training ----------------------------------------------------------------------------------
    @classmethod
    def train(
        cls,
        dataset: BabbleDataset,
        hidden: Sequence[int] = (128, 128, 128),
        epochs: int = 3000,
        batch_size: int = 1024,
        learning_rate: float = 3e-3,
        val_fraction: float = 0.15,
        test_fraction: float = 0.15,
        seed: int = 0,
        threads: int = 2,
        progress: Callable[[str], None] | None = None,
    ) -> tuple[Surrogate, SurrogateReport]:
        """Train on the valid designs of ``dataset`` (Adam, cosine learning rate, keep best on val).

        Returns:
            (surrogate, report); the report's test MAPE is on the held-out test split.
        """
        t0 = time.perf_counter()
        torch.set_num_threads(max(1, min(threads, torch.get_num_threads())))
        torch.manual_seed(seed)
        valid = np.flatnonzero(dataset.valid)
        if valid.size < 10:
            raise ValueError(f"only {valid.size} valid designs in the dataset: too few to train a surrogate")
        phi = dataset.phi_rad[valid]
        target = np.concatenate([dataset.dx_m[valid], dataset.dy_m[valid]], axis=1)
        scale = np.maximum(target.std(axis=0), 1e-9)
        train, val, test = split_indices(
            valid.size, (1 - val_fraction - test_fraction, val_fraction, test_fraction), seed
        )
        x = torch.from_numpy(phi).float()
        y = torch.from_numpy(target / scale).float()
        net = ForwardNet(dataset.phi_rad.shape[1], hidden)
        opt = torch.optim.Adam(net.parameters(), lr=learning_rate)
        steps_per_epoch = max(1, math.ceil(train.size / batch_size))
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=learning_rate, total_steps=epochs * steps_per_epoch, pct_start=0.05
        )
        xt, yt = x[train], y[train]
        best_state, best_val = None, float("inf")
        gen = torch.Generator().manual_seed(seed)
        check_every = max(1, epochs // 50)
        # one line per check, with the rate and the time left (the caller's logger prints it)
        meter = (
            Progress(epochs, "surrogate training", "epochs", emit=progress, min_interval_s=0.0) if progress else None
        )
        for epoch in range(epochs):
            net.train()
            order = torch.randperm(train.size, generator=gen)
            for b in range(steps_per_epoch):
                idx = order[b * batch_size : (b + 1) * batch_size]
                loss = torch.mean((net(xt[idx]) - yt[idx]) ** 2)
                opt.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[no-untyped-call]
                opt.step()
                sched.step()
            if (epoch + 1) % check_every == 0 or epoch == epochs - 1:
                net.eval()
                with torch.no_grad():
                    val_loss = float(torch.mean((net(x[val]) - y[val]) ** 2)) if val.size else float(loss)
                if val_loss < best_val:
                    best_val = val_loss
                    best_state = {k: v.clone() for k, v in net.state_dict().items()}
                if meter is not None:
                    meter(epoch + 1, note=f"val mse {val_loss:.2e}")
        assert best_state is not None
        net.load_state_dict(best_state)
        meta = {
            "version": SURROGATE_VERSION,
            "scene_fingerprint": dataset.header.get("scene_fingerprint"),
            "field_tesla": dataset.field_tesla,
            "model": dataset.header.get("model"),
            "hidden": [int(h) for h in hidden],
            "n_segments": int(dataset.phi_rad.shape[1]),
        }
        surrogate = cls(net, scale, meta)
        k = surrogate.n_segments

        def err(idx: np.ndarray, cols: slice) -> float:
            if idx.size == 0:
                return float("nan")
            dx, dy = surrogate.predict(phi[idx])
            return mape(np.concatenate([dx, dy], axis=1)[:, cols], target[idx][:, cols])

        report = SurrogateReport(
            n_valid=int(valid.size),
            n_excluded=int(len(dataset) - valid.size),
            n_train=int(train.size),
            n_val=int(val.size),
            n_test=int(test.size),
            test_mape_dx=err(test, slice(0, k)),
            test_mape_dy=err(test, slice(k, 2 * k)),
            val_mape_dx=err(val, slice(0, k)),
            epochs=epochs,
            train_time_s=time.perf_counter() - t0,
        )
        surrogate.meta["report"] = asdict(report)
        return surrogate, report

    # -- files -------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the network, output scales and metadata."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save({"state_dict": self.net.state_dict(), "scale": self.scale, "meta": self.meta}, tmp)
        tmp.replace(path)
        return path

    @classmethod
    def load(
        cls, path: str | Path, scene_fingerprint: str | None = None, field_tesla: float | None = None
    ) -> Surrogate:
        """Read a saved surrogate, checking version, scene and field when given.

        Raises:
            SurrogateMismatchError: another version, scene or field (rebuild it).
            OSError: the file cannot be read.
        """
        blob = torch.load(Path(path), weights_only=False)
        meta = blob.get("meta", {})
        if meta.get("version") != SURROGATE_VERSION:
            raise SurrogateMismatchError(
                f"{path}: surrogate version {meta.get('version')}, expected {SURROGATE_VERSION}"
            )
        if scene_fingerprint is not None and meta.get("scene_fingerprint") != scene_fingerprint:
            raise SurrogateMismatchError(
                f"{path}: made for scene {meta.get('scene_fingerprint')}, not {scene_fingerprint}"
            )
        if field_tesla is not None and not math.isclose(meta.get("field_tesla", math.nan), field_tesla, abs_tol=1e-12):
            raise SurrogateMismatchError(f"{path}: made at {meta.get('field_tesla')} T, not {field_tesla} T")
        net = ForwardNet(meta["n_segments"], meta["hidden"]).double()
        net.load_state_dict(blob["state_dict"])
        return cls(net, blob["scale"], meta)
