"""The simulated plant: a fabricated tentacle and its shapes in a field (no rclpy).

Fabrication error (all off by default): each segment's magnetisation angle misses the design by a
normal error; each core's length is drawn from a normal distribution (the paper measured
7.4 +- 0.43 mm); an out-of-plane twist of the magnetisation leaves only cos(twist) of the in-plane
moment. The scene of the forward models has one core length for all cores, so the physics uses the
mean of the drawn lengths while the renderer draws each core with its own length around its nominal
centre.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import CubicSpline

from tentacle_core.physics import get_model
from tentacle_core.physics.base import ForwardResult
from tentacle_core.scene import Scene


@dataclass(frozen=True)
class FabricationError:
    """How far a fabricated tentacle may differ from its design (standard deviations)."""

    angle_sigma_rad: float = 0.0
    segment_length_mean_m: float = 0.0  # 0: the scene's nominal core length
    segment_length_sigma_m: float = 0.0
    twist_rad: float = 0.0  # out-of-plane twist of every segment's magnetisation


@dataclass(frozen=True)
class FabricatedTentacle:
    """One tentacle as made: the scene the physics sees, its angles, and each core's extent."""

    scene: Scene
    phi_rad: np.ndarray  # (K,) as fabricated
    design_phi_rad: np.ndarray  # (K,) as designed
    core_bounds_m: np.ndarray  # (K, 2) arc lengths of each core as drawn


def fabricate(
    scene: Scene, design_phi_rad: np.ndarray, error: FabricationError, rng: np.random.Generator
) -> FabricatedTentacle:
    """Make one tentacle of ``design_phi_rad`` with the given fabrication error."""
    phi = np.asarray(design_phi_rad, dtype=float)
    if phi.shape != (scene.n_segments,):
        raise ValueError(f"expected {scene.n_segments} angles, got shape {phi.shape}")
    made_phi = phi + (rng.normal(0.0, error.angle_sigma_rad, phi.shape) if error.angle_sigma_rad > 0 else 0.0)
    mean_len = error.segment_length_mean_m or scene.cores.length_m
    lengths = np.full(phi.shape, mean_len)
    if error.segment_length_sigma_m > 0:
        lengths = np.clip(rng.normal(mean_len, error.segment_length_sigma_m, phi.shape), 0.2 * mean_len, None)
    centres = np.asarray(scene.cores.centres_m, dtype=float)
    bounds = np.stack([centres - 0.5 * lengths, centres + 0.5 * lengths], axis=1)
    bounds = np.clip(bounds, 0.0, scene.length_m)
    cores = replace(
        scene.cores,
        length_m=float(np.mean(bounds[:, 1] - bounds[:, 0])) if np.any(lengths != scene.cores.length_m)
        else scene.cores.length_m,
        remanence_tesla=scene.cores.remanence_tesla * math.cos(error.twist_rad),
    )
    return FabricatedTentacle(scene.with_changes(cores=cores), made_phi, phi, bounds)


def smooth_centreline(s_m: np.ndarray, centreline_m: np.ndarray, step_m: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Resample a model's centreline every ``step_m`` along a cubic spline (for drawing)."""
    s = np.asarray(s_m, dtype=float)
    n = max(2, int(math.ceil((s[-1] - s[0]) / step_m)) + 1)
    fine = np.linspace(s[0], s[-1], n)
    if s.size < 4:
        return fine, np.stack([np.interp(fine, s, centreline_m[:, i]) for i in (0, 1)], axis=1)
    return fine, CubicSpline(s, centreline_m, axis=0)(fine)


class ShapeCache:
    """Equilibria of one tentacle by field, the field rounded to ``resolution_tesla`` (LRU).

    Args:
        model_name: forward model (``get_model`` name).
        tentacle: the fabricated tentacle.
        resolution_tesla: fields closer than this share a solution.
        size: how many solutions to keep.
    """

    def __init__(self, model_name: str, tentacle: FabricatedTentacle, resolution_tesla: float = 1e-6, size: int = 4096) -> None:
        self.model = get_model(model_name)
        self.tentacle = tentacle
        self.resolution_tesla = float(resolution_tesla)
        self.size = int(size)
        self._cache: OrderedDict[int, ForwardResult] = OrderedDict()

    def key(self, field_tesla: float) -> int:
        """The cache key of a field."""
        return int(round(field_tesla / self.resolution_tesla))

    def solve(self, field_tesla: float) -> ForwardResult:
        """The equilibrium at the rounded field (solved once)."""
        key = self.key(field_tesla)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        result = self.model.solve(self.tentacle.scene, self.tentacle.phi_rad, key * self.resolution_tesla)
        self._cache[key] = result
        if len(self._cache) > self.size:
            self._cache.popitem(last=False)
        return result
