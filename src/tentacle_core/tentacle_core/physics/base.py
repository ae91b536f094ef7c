"""The interface every forward model implements (docs/physics.md), and its result types.

A forward model maps (scene, magnetisation angles phi, field) to the deformed centreline and the
deflections of the points of interest (the core centroids). It never returns a number that looks
valid when it is not: ``converged`` and ``stable`` say so, and ``status`` says why in one word.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from tentacle_core.scene import Scene
from tentacle_core.values import json_safe, real_array, real_number

#: status words a result may carry
STATUS_OK = "ok"
STATUS_NOT_CONVERGED = "not_converged"
STATUS_UNSTABLE = "unstable"
STATUS_OUTSIDE_VALIDITY = "outside_validity"  # solved, but the model's assumptions do not hold
STATUS_BRANCH_SWITCH = "branch_switch"


class InputError(ValueError):
    """The request itself is malformed (wrong length, NaN/inf, unknown model)."""


@dataclass
class ForwardResult:
    """One equilibrium of one design.

    Attributes:
        model: name of the model that produced it (e.g. ``"elastica"``, ``"fem2d"``).
        s_m: (n,) arc lengths of the centreline nodes, clamp to tip.
        centreline_m: (n, 2) deformed x, y of those nodes in ``tentacle_base``.
        poi_xy_m: (K, 2) deformed x, y of each core centroid.
        dx_m, dy_m: (K,) deflection of each core centroid from the unactuated pose (field 0).
        converged: the solver met its tolerance.
        stable: the equilibrium is a local energy minimum (False where it was not checked and
            cannot be assumed; say so in ``diagnostics``).
        status: one of the STATUS_* words.
        message: a sentence for people (empty when ok).
        diagnostics: model-specific numbers (iterations, lambda, min Hessian eigenvalue, branch…).
        solve_time_s: wall time of the solve.
    """

    model: str
    s_m: np.ndarray
    centreline_m: np.ndarray
    poi_xy_m: np.ndarray
    dx_m: np.ndarray
    dy_m: np.ndarray
    converged: bool
    stable: bool
    status: str = STATUS_OK
    message: str = ""
    diagnostics: dict[str, Any] = field(default_factory=dict)
    solve_time_s: float = 0.0

    @property
    def valid(self) -> bool:
        """A result a caller may use as a prediction: converged, stable and within the model's validity
        (an ``outside_validity`` answer keeps its numbers for comparison, but is never valid)."""
        return self.converged and self.stable and self.status == STATUS_OK

    @property
    def tip_dx_m(self) -> float:
        return float(self.centreline_m[-1, 0])

    def to_json(self) -> dict[str, Any]:
        """The JSON form of ``tentacle predict --json`` (docs/contract.md)."""

        return json_safe(
            {
                "model": self.model,
                "dx_m": self.dx_m,
                "dy_m": self.dy_m,
                "tip_dx_m": self.tip_dx_m,
                "converged": bool(self.converged),
                "stable": bool(self.stable),
                "valid": self.valid,
                "status": self.status,
                "message": self.message,
                "solve_time_s": self.solve_time_s,
                "diagnostics": self.diagnostics,
            }
        )


@dataclass
class BatchResult:
    """Equilibria of N designs at one field (arrays indexed by design first)."""

    model: str
    phi_rad: np.ndarray  # (N, K)
    field_tesla: float
    dx_m: np.ndarray  # (N, K)
    dy_m: np.ndarray  # (N, K)
    tip_xy_m: np.ndarray  # (N, 2)
    converged: np.ndarray  # (N,) bool
    stable: np.ndarray  # (N,) bool
    status: np.ndarray  # (N,) str
    diagnostics: dict[str, Any] = field(default_factory=dict)
    solve_time_s: float = 0.0

    @property
    def valid(self) -> np.ndarray:
        """(N,) converged, stable and within the model's validity."""
        return self.converged & self.stable & (self.status != STATUS_OUTSIDE_VALIDITY)


class ForwardModel(Protocol):
    """What every model module exposes (as a module-level object ``MODEL``)."""

    name: str

    # field_tesla: a scalar along -y or a physics.field.FieldVector (typed Any here: field.py imports
    # this module, and the layer test forbids the cycle even for type checking)
    def solve(self, scene: Scene, phi_rad: np.ndarray, field_tesla: Any, **options: Any) -> ForwardResult:
        """Equilibrium of one design (field: a scalar along -y or a ``physics.field.FieldVector``)."""
        ...

    def solve_batch(self, scene: Scene, phi_rad: np.ndarray, field_tesla: Any, **options: Any) -> BatchResult:
        """Equilibria of many designs at once, (N, K) angles."""
        ...


#: The largest |field| any model accepts, as a multiple of the scene's core remanence Br. The hard-magnetic
#: material model (magnetisation fixed in the material, nothing induced) holds only while the applied field
#: is small against NdFeB's coercive field (about 1 T); Br (0.107 T in config/scene.yaml) is ten times the
#: coil's 10.5 mT limit, so no lab field comes near it, and beyond it no model here is physics.
MAX_FIELD_OVER_REMANENCE = 1.0


def max_field_tesla(scene: Scene) -> float:
    """The largest |field| (T) a model accepts for ``scene`` (see :data:`MAX_FIELD_OVER_REMANENCE`)."""
    return MAX_FIELD_OVER_REMANENCE * scene.cores.remanence_tesla


def check_field(scene: Scene, field_tesla: Any) -> float:
    """The field as a float, refused at once when it is not a finite real number or beyond the scene's bound.

    Raises:
        InputError: a string, boolean, array, NaN/inf, or |field| > :func:`max_field_tesla`.
    """
    b = real_number(field_tesla, "field", InputError)
    bound = max_field_tesla(scene)
    if abs(b) > bound:
        raise InputError(
            f"field {b * 1e3:.6g} mT is beyond the validity of every model for scene '{scene.name}': "
            f"|field| <= {bound * 1e3:.4g} mT (the cores' remanence Br: the hard-magnetic model needs "
            f"fields well below the magnets' coercivity)"
        )
    return b


def check_inputs(scene: Scene, phi_rad: Any, field_tesla: Any) -> tuple[np.ndarray, float]:
    """Validate a request; return phi as a float array (…, K) and the field as a float.

    Raises:
        InputError: angles or field not real numbers (strings, booleans), wrong number of angles,
            NaN or inf anywhere, or a field beyond :func:`max_field_tesla`.
    """
    phi = real_array(phi_rad, "magnetisation angles", InputError)
    if phi.ndim == 0 or phi.shape[-1] != scene.n_segments:
        raise InputError(
            f"expected {scene.n_segments} magnetisation angle(s) for scene '{scene.name}', got shape {phi.shape}"
        )
    return phi, check_field(scene, field_tesla)


def check_design(scene: Scene, phi_rad: Any, field_tesla: Any) -> tuple[np.ndarray, float]:
    """:func:`check_inputs` for one design: the angles must be a vector of one per segment.

    Raises:
        InputError: as :func:`check_inputs`, or a batch of designs given to a single solve.
    """
    phi, field = check_inputs(scene, phi_rad, field_tesla)
    if phi.ndim != 1:
        raise InputError(
            f"solve takes one design ({scene.n_segments} angles, shape ({scene.n_segments},)), "
            f"got shape {phi.shape}: use solve_batch for many"
        )
    return phi, field


def solve_batch_by_loop(
    model: ForwardModel, scene: Scene, phi_rad: np.ndarray, field_tesla: Any, **options: Any
) -> BatchResult:
    """Fallback ``solve_batch`` for models that solve one design at a time (field: a scalar or a
    ``physics.field.FieldVector``, whose signed strength the batch reports)."""
    import time

    t0 = time.perf_counter()
    phi = np.atleast_2d(np.asarray(phi_rad, dtype=float))
    results = [model.solve(scene, p, field_tesla, **options) for p in phi]
    return BatchResult(
        model=model.name,
        phi_rad=phi,
        field_tesla=float(getattr(field_tesla, "tesla", field_tesla)),
        dx_m=np.array([r.dx_m for r in results]),
        dy_m=np.array([r.dy_m for r in results]),
        tip_xy_m=np.array([r.centreline_m[-1] for r in results]),
        converged=np.array([r.converged for r in results]),
        stable=np.array([r.stable for r in results]),
        status=np.array([r.status for r in results]),
        solve_time_s=time.perf_counter() - t0,
    )
