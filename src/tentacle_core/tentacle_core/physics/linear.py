"""Small-deflection Euler-Bernoulli superposition (the paper's eq. 3 generalised, docs/physics.md).

Linear in the rotation about the straight hanging pose: each core k applies the distributed couple
-m B sin(phi_k + theta) ~ -m B sin(phi_k) - m B cos(phi_k) theta per length, the rod resists by
bending and by the stiffening of its own weight:

    -(EI theta')' + (W(s) + c m(s) B cos(phi(s))) theta = -m(s) B sin(phi(s)),
    theta(0) = c_clamp EI theta'(0), theta'(L) = 0,   x(s) = int_0^s theta,   y(s) = -s   (dy = 0 at first order),

with W(s) the weight beyond s, the scene's tip mass included, and c_clamp the scene's clamp compliance
(0: rigid); both come in through the elastica's mesh (its clamp joint and its weights).

With ``magnetic_stiffness=False`` (c = 0) this is first order in the field, the paper's pure
superposition: the response is the sum of K cached unit responses (one matrix product per batch); its
error grows like lambda. The default (c = 1) keeps the linearised couple whole; its error grows like
theta^2 and it needs one tridiagonal solve per design. The operator is discretised on the elastica's
mesh (its Hessian at theta = 0, so both agree exactly as B -> 0). Stability of the straight pose is checked at second order (the magnetic stiffness
m B cos(phi) may make it indefinite: antiparallel cores past buckling). Validity: the result is
flagged STATUS_OUTSIDE_VALIDITY when the magneto-elastic number or the largest rotation exceed the
thresholds below; measured errors against elastica are in config/model_accuracy.yaml.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np
from scipy.linalg import solve_banded

from tentacle_core.physics.base import (
    STATUS_OK,
    STATUS_OUTSIDE_VALIDITY,
    STATUS_UNSTABLE,
    BatchResult,
    ForwardResult,
    InputError,
    check_design,
    check_inputs,
)
from tentacle_core.physics.elastica import (
    DEFAULT_N_ELEMENTS,
    build_mesh,
    core_centroids,
    element_angles,
    gradient_hessian,
    negative_eigenvalue_count,
    newton_direction,
)
from tentacle_core.physics.field import FieldLike, as_field
from tentacle_core.scene import Scene

#: beyond this magneto-elastic number m|B|L^2/EI the linear model is flagged outside its validity
#: (measured against elastica on 200 random designs: max error 0.7% of the deflection at lambda 2.2,
#: 3% at 4.5; the rotation bound below is the sharper test: error ~ 0.7 theta_max^2)
LAMBDA_MAX = 3.0
#: ... or beyond this largest tangent rotation (rad)
THETA_MAX_RAD = 0.15
#: discretisation levels for convergence tables
DISCRETISATION_LEVELS: list[dict[str, int]] = [{"n_elements": n} for n in (12, 48, 192)]


@functools.lru_cache(maxsize=16)
def unit_responses(scene: Scene, n_elements: int = DEFAULT_N_ELEMENTS) -> np.ndarray:
    """(K, n) tangent angles for B sin(phi_k) = 1 T on core k alone (rad per tesla)."""
    mesh = build_mesh(scene, n_elements)
    _, diag, off = gradient_hessian(mesh, np.zeros((1, mesh.n)), np.zeros((1, mesh.n)), np.zeros(1))
    banded = np.zeros((3, mesh.n))
    banded[0, 1:], banded[1], banded[2, :-1] = off, diag[0], off
    loads = np.stack(
        [-(mesh.length_m * mesh.moment_a_m) * (mesh.segment == k) for k in range(scene.n_segments)], axis=1
    )
    out = solve_banded((1, 1), banded, loads).T
    out.setflags(write=False)
    return out


class LinearModel:
    """Linear superposition of the cores' couples on the straight, gravity-stiffened rod."""

    name = "linear"

    def _parse(self, options: dict[str, Any]) -> tuple[int, float, float, bool]:
        known = {"n_elements", "lambda_max", "theta_max_rad", "magnetic_stiffness"}
        unknown = set(options) - known
        if unknown:
            raise InputError(f"unknown linear option(s) {sorted(unknown)}: expected some of {sorted(known)}")
        return (
            int(options.get("n_elements", DEFAULT_N_ELEMENTS)),
            float(options.get("lambda_max", LAMBDA_MAX)),
            float(options.get("theta_max_rad", THETA_MAX_RAD)),
            bool(options.get("magnetic_stiffness", True)),
        )

    def _batch(self, scene: Scene, phi: np.ndarray, field: float, n_el: int, stiff: bool) -> dict[str, np.ndarray]:
        mesh = build_mesh(scene, n_el)
        phi_el = element_angles(mesh, phi)
        zero = np.zeros((phi.shape[0], mesh.n))
        load, diag, off = gradient_hessian(mesh, zero, phi_el, np.full(phi.shape[0], field))
        if stiff:
            theta, _ = newton_direction(diag, off, load)
        else:
            theta = field * np.sin(phi) @ unit_responses(scene, n_el)
        xy = np.zeros((phi.shape[0], mesh.n + 1, 2))
        xy[:, 1:, 0] = np.cumsum(mesh.length_m * theta, axis=1)
        xy[:, :, 1] = -mesh.edges_m
        poi = core_centroids(mesh, xy, scene.n_segments)
        return {"theta": theta, "xy": xy, "dx": poi[..., 0], "n_negative": negative_eigenvalue_count(diag, off)}

    def solve_batch(self, scene: Scene, phi_rad: Any, field_tesla: FieldLike, **options: Any) -> BatchResult:
        """Linear responses of N designs (angles (N, K) in rad) at a scalar field or a FieldVector
        (linearised about the straight pose with phi - alpha, module field.py); options ``n_elements``,
        ``lambda_max``, ``theta_max_rad``.

        Raises:
            InputError: malformed angles, field or options.
        """
        t0 = time.perf_counter()
        field_vector = as_field(field_tesla)
        phi, field = check_inputs(scene, phi_rad, field_vector.tesla)
        phi = np.atleast_2d(phi)
        n_el, lam_max, th_max, stiff = self._parse(options)
        out = self._batch(scene, field_vector.equivalent_phi(phi), field, n_el, stiff)
        lam = scene.magneto_elastic_number(field)
        max_theta = np.abs(out["theta"]).max(axis=1)
        stable = out["n_negative"] == 0
        status = np.where((lam > lam_max) | (max_theta > th_max), STATUS_OUTSIDE_VALIDITY, STATUS_OK)
        status = np.where(stable, status, STATUS_UNSTABLE)
        return BatchResult(
            model=self.name,
            phi_rad=phi,
            field_tesla=field,
            dx_m=out["dx"],
            dy_m=np.zeros_like(out["dx"]),
            tip_xy_m=out["xy"][:, -1, :],
            converged=np.ones(phi.shape[0], dtype=bool),
            stable=stable,
            status=status.astype(str),
            diagnostics={
                "magneto_elastic_number": lam,
                "max_abs_theta_rad": max_theta,
                "negative_eigenvalues": out["n_negative"],
                "lambda_max": lam_max,
                "theta_max_rad": th_max,
                "magnetic_stiffness": stiff,
                **field_vector.describe(),
            },
            solve_time_s=time.perf_counter() - t0,
        )

    def solve(self, scene: Scene, phi_rad: Any, field_tesla: FieldLike, **options: Any) -> ForwardResult:
        """Linear response of one design (angles (K,) in rad); field and options as :meth:`solve_batch`.

        Raises:
            InputError: malformed angles, field or options.
        """
        t0 = time.perf_counter()
        field_vector = as_field(field_tesla)
        phi, field = check_design(scene, phi_rad, field_vector.tesla)
        n_el, lam_max, th_max, stiff = self._parse(options)
        out = self._batch(scene, field_vector.equivalent_phi(phi)[None, :], field, n_el, stiff)
        lam = scene.magneto_elastic_number(field)
        max_theta = float(np.abs(out["theta"][0]).max())
        stable = bool(out["n_negative"][0] == 0)
        status, message = STATUS_OK, ""
        if lam > lam_max or max_theta > th_max:
            status = STATUS_OUTSIDE_VALIDITY
            message = (
                f"linear theory is outside its validity: lambda = {lam:.3g} (limit {lam_max:g}), "
                f"max |theta| = {max_theta:.3g} rad (limit {th_max:g}); use elastica"
            )
        if not stable:
            status = STATUS_UNSTABLE
            message = (
                "the straight pose is unstable at this field (antiparallel cores past buckling): "
                "the linear answer is meaningless; use elastica"
            )
        dx = out["dx"][0]
        mesh = build_mesh(scene, n_el)
        centroids = np.stack([dx, -np.asarray(scene.cores.centres_m)], axis=1)
        return ForwardResult(
            model=self.name,
            s_m=mesh.edges_m,
            centreline_m=out["xy"][0],
            poi_xy_m=centroids,
            dx_m=dx,
            dy_m=np.zeros_like(dx),
            converged=True,
            stable=stable,
            status=status,
            message=message,
            diagnostics={
                "magneto_elastic_number": lam,
                "max_abs_theta_rad": max_theta,
                "lambda_max": lam_max,
                "theta_max_rad": th_max,
                "n_elements": mesh.n,
                "magnetic_stiffness": stiff,
                **field_vector.describe(),
                "dy": "zero at first order in the field",
                "stability": "straight pose checked at second order (Hessian inertia)",
            },
            solve_time_s=time.perf_counter() - t0,
        )


MODEL = LinearModel()
