"""Designs that survive fabrication: the error a design will show on the tentacles a lab makes.

A tentacle is never its design: each segment's magnetisation angle is off by a random error of
standard deviation ``angle_sigma_rad`` and each core's length (about its nominal centre) by one of
``core_length_sigma_m`` (the scene's :class:`~tentacle_core.scene.FabricationTolerances`, independent
normal draws per tentacle). This module propagates those tolerances through the batched elastica to
the *raw MAPE* sum|dx_made - d| / sum|d| a made tentacle shows against the request d, and reports its
median (p50), 90th percentile (p90) and the spread of each segment's deflection. Two propagations:

* **linear** (the default; a few ms for 8 designs): the response to each of the 2K tolerances (K
  angles, K core lengths) to second order, with the quadratic term of each tolerance kept (no cross
  terms): dx_made = dx + sum_i a_i z_i + c_i z_i^2, z ~ N(0, 1). For the angles a_i and c_i come
  from the design's equilibrium by the implicit function theorem (:func:`angle_response`: the
  factorised Hessian, no solve); for the core lengths from central differences of ONE standard
  deviation (a secant over the tolerance): a core longer or shorter by sigma is another mesh, so one
  warm-started solve per (core, sign), batched over the candidates (:func:`solve_warm`: Newton from
  the design's own shape). The raw MAPE of that model is evaluated on ``n_draws`` fixed normal draws,
  the same for every candidate, so two designs are compared without sampling noise.
* **monte_carlo** (~0.5 s): ``n_tentacles`` tentacles drawn, each solved as made (its own mesh, its
  own angles) by the elastica from zero field (the ramp a real tentacle sees), batched over the
  candidates (the same tentacle errors for each).

Which is used: linear, unless a candidate fails the linearity check, then Monte Carlo for the whole
set. The check fails when a perturbed shape is not a converged stable equilibrium (the design is
within a tolerance of a fold or a stability boundary; for the angles, the Hessian at the predicted
shapes one sigma away is not positive definite), or when the quadratic terms exceed
``nonlinearity_limit`` of the linear ones (the response bends over one sigma, so cross terms matter).
``test/tentacle_core/design/test_robust.py`` checks one against the other; ``bench/robust.py`` checks
both against tentacles made in the plant (:mod:`tentacle_core.sim.plant`), which is an independent
implementation (shooting on each core as made) and is not used here.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from tentacle_core.design.compiled import angle_derivatives, carried, error_summaries
from tentacle_core.physics.elastica import MODEL as ELASTICA
from tentacle_core.physics.elastica import (
    RodMesh,
    build_mesh,
    core_deflections,
    element_angles,
)
from tentacle_core.physics.elastica_newton import warm_newton
from tentacle_core.scene import FabricationTolerances, Scene

#: defaults of the robust design (keys of the solver's ``robust`` config section, if any)
DEFAULTS: dict[str, Any] = {
    "candidates": 8,  # at most this many designs that reach the request are compared
    "n_starts": 16,  # distinct grid basins refined on the surrogate to find them
    "n_draws": 500,  # normal draws of the linear model (fixed seed: the same for every candidate; p90 to ~4 %)
    "n_tentacles": 48,  # tentacles drawn when the Monte Carlo is needed
    "nonlinearity_limit": 0.3,  # quadratic / linear response above this: Monte Carlo
    "tie_relative": 0.01,  # expected p50 within this of the lowest is a tie: the design nearer its grid design
    "nearest_tie_relative": 0.10,  # the nearest solution is kept within this of the lowest (40 tentacles cannot tell)
    "seed": 0,
}

LINEAR, MONTE_CARLO, NO_TOLERANCE = "linear", "monte_carlo", "none"


@dataclass(frozen=True)
class ShapePair:
    """One (request, field) pair a design is evaluated at, in the one-axis form of physics/field.py:
    the elastica sees ``phi - shift_rad`` at the positive strength ``strength_tesla``."""

    desired_dx_m: np.ndarray
    strength_tesla: float
    shift_rad: float = 0.0


@dataclass
class ExpectedError:
    """What the tentacles made to one design will show (fractions; metres).

    Attributes:
        raw_mape_p50: median of sum|dx_made - d| / sum|d| over every pair (NaN when not valid).
        raw_mape_p90: its 90th percentile.
        dx_sigma_m: (S, K) standard deviation of each segment's deflection at each pair.
        raw_mape_p50_per_shape: (S,) median raw MAPE of each pair alone.
        raw_mape_p90_per_shape: (S,) its 90th percentile.
        method: ``linear``, ``monte_carlo`` or ``none`` (no tolerances: every tentacle is its design).
        valid: false when the design itself has no stable equilibrium (then everything is NaN).
        reason: why this method, or why not valid, in words.
        nonlinearity: largest quadratic / linear response ratio of the check (0 for Monte Carlo).
        stable_share: share of the Monte Carlo's tentacles that reached a stable equilibrium (1 for linear).
    """

    raw_mape_p50: float
    raw_mape_p90: float
    dx_sigma_m: np.ndarray
    raw_mape_p50_per_shape: np.ndarray
    raw_mape_p90_per_shape: np.ndarray
    method: str
    valid: bool
    reason: str = ""
    nonlinearity: float = 0.0
    stable_share: float = 1.0
    nominal_dx_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def invalid(cls, n_shapes: int, n_segments: int, method: str, reason: str) -> ExpectedError:
        nan = np.full(n_shapes, math.nan)
        return cls(
            math.nan,
            math.nan,
            np.full((n_shapes, n_segments), math.nan),
            nan,
            nan.copy(),
            method,
            False,
            reason,
            nominal_dx_m=np.full((n_shapes, n_segments), math.nan),
        )


@dataclass(frozen=True)
class _MadeScene(Scene):
    """A scene whose cores have individual lengths (about their nominal centres): one tentacle as made,
    as the elastica meshes it."""

    core_lengths_m: tuple[float, ...] = ()

    def segment_bounds_m(self) -> np.ndarray:
        centres = np.asarray(self.cores.centres_m, dtype=float)
        half = 0.5 * np.asarray(self.core_lengths_m, dtype=float)
        bounds = np.clip(np.stack([centres - half, centres + half], axis=1), 0.0, self.length_m)
        for k in range(1, len(centres)):  # neighbours drawn long must not overlap: split at the middle
            if bounds[k, 0] < bounds[k - 1, 1]:
                bounds[k, 0] = bounds[k - 1, 1] = 0.5 * (bounds[k, 0] + bounds[k - 1, 1])
        return bounds


def made_scene(scene: Scene, core_lengths_m: Sequence[float] | np.ndarray) -> Scene:
    """``scene`` with core k of length ``core_lengths_m[k]`` about its nominal centre.

    Raises:
        ValueError: not one finite positive length per core.
    """
    lengths = np.asarray(core_lengths_m, dtype=float)
    if lengths.shape != (scene.n_segments,) or not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise ValueError(f"expected {scene.n_segments} finite positive core lengths, got {core_lengths_m!r}")
    return _made_scene(scene, tuple(float(x) for x in lengths))


@functools.lru_cache(maxsize=64)
def _made_scene(scene: Scene, core_lengths_m: tuple[float, ...]) -> Scene:
    """One object per made tentacle: a robust design makes the same 2K tentacles (one tolerance each)
    for every candidate, and their meshes are cached by scene."""
    base = {f.name: getattr(scene, f.name) for f in fields(Scene)}
    return _MadeScene(**base, core_lengths_m=core_lengths_m)


def has_length_spread(scene: Scene) -> bool:
    """Core lengths can scatter only where the cores are shorter than the rod (not the specimen)."""
    return scene.fabrication.core_length_sigma_m > 0.0 and scene.cores.length_m < scene.length_m - 1e-12


def raw_mape(dx_m: np.ndarray, desired_dx_m: np.ndarray) -> np.ndarray:
    """sum|dx - d| / sum|d| over the last axis (the paper's raw MAPE, a fraction)."""
    d = np.asarray(desired_dx_m, dtype=float)
    return np.asarray(np.sum(np.abs(np.asarray(dx_m) - d), axis=-1) / max(float(np.sum(np.abs(d))), 1e-300))


# -- solving many designs at every pair ---------------------------------------------------------
@dataclass
class Shapes:
    """dx and dy (N, S, K), validity (N,) and each pair's tangent angles (N, n) of a batch of designs."""

    dx: np.ndarray
    dy: np.ndarray
    valid: np.ndarray
    theta: list[np.ndarray]
    edges_m: np.ndarray

    def subset(self, rows: np.ndarray) -> Shapes:
        """These shapes for some of the designs only."""
        return Shapes(self.dx[rows], self.dy[rows], self.valid[rows], [t[rows] for t in self.theta], self.edges_m)

    @staticmethod
    def concat(parts: Sequence[Shapes]) -> Shapes:
        """The shapes of several batches (on one mesh) as one."""
        return Shapes(
            np.concatenate([p.dx for p in parts]),
            np.concatenate([p.dy for p in parts]),
            np.concatenate([p.valid for p in parts]),
            [np.concatenate([p.theta[j] for p in parts]) for j in range(len(parts[0].theta))],
            parts[0].edges_m,
        )

    def replace(self, rows: np.ndarray, other: Shapes) -> Shapes:
        """These shapes with ``rows`` taken from ``other`` (its rows in the same order, the same mesh)."""
        out = Shapes(self.dx.copy(), self.dy.copy(), self.valid.copy(), [t.copy() for t in self.theta], self.edges_m)
        out.dx[rows], out.dy[rows], out.valid[rows] = other.dx, other.dy, other.valid
        for mine, theirs in zip(out.theta, other.theta):
            mine[rows] = theirs
        return out

    def warm(self, repeat: int = 1) -> _Warm:
        """These shapes as a warm start for ``repeat`` copies of the batch."""
        return _Warm([np.tile(t, (repeat, 1)) for t in self.theta], self.edges_m)


#: Newton steps of a warm start are taken in full while below this (rad), as the elastica does in its
#: quadratic regime; a larger or indefinite step leaves the design to the elastica's own solver
FULL_STEP_RAD = 0.02
#: a longer positive definite step is taken in full when the energy falls enough (Armijo, the elastica's
#: first line-search trial, which starts from the full step up to this size)
ARMIJO_STEP_RAD = 0.5
#: a warm start has converged when its Newton step is below this (rad); the step is still taken, and
#: Newton's quadratic convergence leaves the square of it, below the elastica's own 1e-10 rad
CONVERGED_STEP_RAD = 1e-7
#: at most this many Newton steps from a warm start (quadratic convergence needs 3-4)
WARM_NEWTON_STEPS = 8


def solve_warm(
    scene: Scene, phi: np.ndarray, strength_tesla: float, theta0: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Equilibria of designs ``phi`` (N, K) at a positive one-axis field, Newton started from the
    element angles ``theta0`` (N, n) on this scene's mesh: ``(dx, dy, valid, theta)``.

    A start close to its equilibrium (the shape of a design a fraction of a degree away, or of the
    same design on a mesh a tolerance longer) converges in a few full Newton steps; each step is the
    elastica's own (its gradient, tridiagonal Hessian and Newton direction; compiled, one design at a
    time: :func:`~tentacle_core.physics.elastica_newton.warm_newton`), taken in full only while
    the Hessian is positive definite and the step below :data:`FULL_STEP_RAD` or, up to
    :data:`ARMIJO_STEP_RAD`, where the energy falls enough: exactly where the elastica's minimiser
    takes the full step too. The rest (a start in another basin, a Hessian that
    is not positive definite on the way) go to :meth:`ElasticaModel.solve_batch` with the same warm
    start, which line-searches, and ramps the field from zero where that fails. Skipping that call
    for the easy majority is what makes the tolerance propagation and the physics LM cheap: a batched
    call costs about a millisecond whatever it solves.
    """
    mesh = build_mesh(scene)
    n, k = phi.shape
    phi_el = element_angles(mesh, phi)
    field = np.full(n, float(strength_tesla))
    theta = np.array(theta0, dtype=float)
    done = warm_newton(
        mesh, theta, phi_el, field, WARM_NEWTON_STEPS, FULL_STEP_RAD, ARMIJO_STEP_RAD, CONVERGED_STEP_RAD
    )
    dx, dy = core_deflections(mesh, theta, k)
    valid = done.copy()
    rest = np.flatnonzero(~done)
    if rest.size:
        start = np.where(np.isfinite(theta0[rest]), theta0[rest], 0.0)
        res = ELASTICA.solve_batch(scene, phi[rest], strength_tesla, initial_theta=start)
        dx[rest], dy[rest] = res.dx_m, res.dy_m
        valid[rest] = np.asarray(res.converged & res.stable) & np.all(np.isfinite(res.dx_m), axis=1)
        theta[rest] = np.nan_to_num(np.asarray(res.diagnostics["theta_rad"]))
    return dx, dy, valid, theta


def solve_designs(scene: Scene, phi: np.ndarray, pairs: Sequence[ShapePair], warm: _Warm | None = None) -> Shapes:
    """Every design of ``phi`` (N, K) at every pair by the elastica, from zero field (the ramp a
    tentacle sees) unless ``warm`` gives shapes to start Newton from (carried onto this scene's mesh
    when it differs; :func:`solve_warm`)."""
    n, k = phi.shape
    dx = np.full((n, len(pairs), k), math.nan)
    dy = np.full_like(dx, math.nan)
    valid = np.ones(n, dtype=bool)
    thetas = []
    mesh = build_mesh(scene)
    for j, pair in enumerate(pairs):
        if warm is not None:
            start = _on_mesh(warm.theta[j], warm.edges_m, mesh.edges_m)
            dx[:, j, :], dy[:, j, :], ok, theta = solve_warm(scene, phi - pair.shift_rad, pair.strength_tesla, start)
            valid &= ok
            thetas.append(theta)
            continue
        res = ELASTICA.solve_batch(scene, phi - pair.shift_rad, pair.strength_tesla)
        dx[:, j, :], dy[:, j, :] = res.dx_m, res.dy_m
        valid &= np.asarray(res.converged & res.stable) & np.all(np.isfinite(res.dx_m), axis=1)
        thetas.append(np.nan_to_num(np.asarray(res.diagnostics["theta_rad"])))
    return Shapes(dx, dy, valid, thetas, mesh.edges_m)


@dataclass
class _Warm:
    """Shapes to start Newton from: per pair (N, n) tangent angles on the mesh of ``edges_m``."""

    theta: list[np.ndarray]
    edges_m: np.ndarray


def _on_mesh(theta: np.ndarray, edges_from: np.ndarray, edges_to: np.ndarray) -> np.ndarray:
    """Element tangent angles of one mesh carried to another (linear in arc length between midpoints)."""
    return theta if edges_from is edges_to else carried(theta, edges_from, edges_to)


# -- the two propagations ------------------------------------------------------------------------
def _summaries(
    made_dx: np.ndarray, pairs: Sequence[ShapePair], method: str, reason: str, nominal: np.ndarray
) -> list[ExpectedError]:
    """Quantiles of the raw MAPE of made shapes ``made_dx`` (C, draws, S, K), one entry per design."""
    desired = np.stack([p.desired_dx_m for p in pairs])
    # raw_mape per shape and of the whole request, their p50 and p90, np.std over the draws: compiled
    q_whole, q_shape, sigma = error_summaries(made_dx, desired, (0.5, 0.9))  # (2, C), (2, C, S), (C, S, K)
    return [
        ExpectedError(
            raw_mape_p50=float(q_whole[0, i]),
            raw_mape_p90=float(q_whole[1, i]),
            dx_sigma_m=sigma[i],
            raw_mape_p50_per_shape=q_shape[0, i],
            raw_mape_p90_per_shape=q_shape[1, i],
            method=method,
            valid=True,
            reason=reason,
            nominal_dx_m=nominal[i],
        )
        for i in range(made_dx.shape[0])
    ]


def centroid_map(mesh: RodMesh, n_segments: int) -> np.ndarray:
    """(K, n) A with core centroid x = A sin(theta) and y = -A cos(theta) (element midpoints weighted
    by length over each core; :func:`~tentacle_core.physics.elastica.core_centroids` in matrix form)."""
    h = mesh.length_m
    along = np.tril(np.broadcast_to(h, (mesh.n, mesh.n)), -1) + np.diag(0.5 * h)  # midpoint i: sum_{l<i} h_l + h_i/2
    member = (mesh.segment[None, :] == np.arange(n_segments)[:, None]).astype(float) * h
    return np.asarray((member / member.sum(axis=1, keepdims=True)) @ along)


def angle_response(
    scene: Scene, phi: np.ndarray, pairs: Sequence[ShapePair], nominal: Shapes, sigma_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The response of each design's deflections to one ``sigma_rad`` of each magnetisation angle, to
    second order, by the implicit function theorem at its equilibrium (no solve: one factorisation
    of the tridiagonal Hessian per design and pair).

    At an equilibrium g(theta, phi) = 0 (g the energy gradient), moving angle k by t moves the shape
    by theta' = -H^-1 dg/dphi_k and theta'' = -H^-1 r with r_i = -B hm_i sin(psi_i) (theta'_i +
    e_i)^2 - hg_i sin(theta_i) theta'_i^2 (e_i = 1 on core k's elements, psi = theta + phi); the
    deflections dx = A sin(theta) (:func:`centroid_map`) then move by a = sigma A cos(theta) theta' and
    c = sigma^2 / 2 A (cos(theta) theta'' - sin(theta) theta'^2). The central differences of one
    sigma these replace agree to O(sigma^2) relative (1e-4 at 1 degree; ``test_robust.py`` checks).

    Returns:
        linear (C, K, S, K) and quadratic (C, K, S, K) terms (tolerance first), and (C,) whether the
        Hessian is positive definite at the design and at the predicted shapes one sigma away on
        either side (false: the design is within a tolerance of a stability boundary).
    """
    c, k = phi.shape
    mesh = build_mesh(scene)
    a = centroid_map(mesh, k)
    linear = np.zeros((c, k, len(pairs), k))
    quadratic = np.zeros_like(linear)
    stable = np.ones(c, dtype=bool)
    for j, pair in enumerate(pairs):
        theta = nominal.theta[j]
        phi_el = element_angles(mesh, phi - pair.shift_rad)
        # theta' and theta'' (C, n, K) per unit angle, and the Hessian's definiteness (compiled)
        first, second, ok = angle_derivatives(mesh, theta, phi_el, pair.strength_tesla, k, sigma_rad)
        stable &= ok
        cos0, sin0 = np.cos(theta)[:, :, None], np.sin(theta)[:, :, None]
        linear[:, :, j, :] = np.matmul(sigma_rad * a, cos0 * first).transpose(0, 2, 1)
        quadratic[:, :, j, :] = np.matmul(0.5 * sigma_rad**2 * a, cos0 * second - sin0 * first**2).transpose(0, 2, 1)
    return linear, quadratic, stable


@dataclass
class _Response:
    """The response of every candidate to one standard deviation of each tolerance."""

    nominal: Shapes
    linear: np.ndarray  # (C, 2K, S, K): a_i
    quadratic: np.ndarray  # (C, 2K, S, K): c_i
    perturbed_valid: np.ndarray  # (C,)

    def subset(self, rows: np.ndarray) -> _Response:
        """The response of some of the candidates only."""
        return _Response(self.nominal.subset(rows), self.linear[rows], self.quadratic[rows], self.perturbed_valid[rows])


def _tolerance_response(scene: Scene, phi: np.ndarray, pairs: Sequence[ShapePair], nominal: Shapes) -> _Response:
    """The response to one sigma of each angle (from the Hessian at the design: :func:`angle_response`)
    and of each core length (central differences: a warm-started solve per core and sign)."""
    tol = scene.fabrication
    c, k = phi.shape
    n_tol = 2 * k
    linear = np.zeros((c, n_tol, len(pairs), k))
    quadratic = np.zeros_like(linear)
    ok = nominal.valid.copy()
    if tol.angle_sigma_rad > 0:
        lin, quad, stable = angle_response(scene, phi, pairs, nominal, tol.angle_sigma_rad)
        linear[:, :k], quadratic[:, :k] = lin, quad
        ok &= stable
    if has_length_spread(scene):
        base = np.full(k, scene.cores.length_m)
        for i in range(k):
            results = []
            for sign in (1.0, -1.0):
                lengths = base.copy()
                lengths[i] += sign * tol.core_length_sigma_m
                results.append(solve_designs(made_scene(scene, lengths), phi, pairs, nominal.warm()))
            plus, minus = results[0].dx, results[1].dx
            linear[:, k + i] = 0.5 * (plus - minus)
            quadratic[:, k + i] = 0.5 * (plus + minus) - nominal.dx
            ok &= results[0].valid & results[1].valid
    return _Response(nominal, linear, quadratic, ok)


@functools.lru_cache(maxsize=16)
def _draws(n: int, dims: int, seed: int) -> np.ndarray:
    """The standard normal draws of the linear model (the same for every design: kept, read-only)."""
    z = np.random.default_rng(seed).standard_normal((n, dims))
    z.flags.writeable = False
    return z


def _linear_errors(response: _Response, pairs: Sequence[ShapePair], cfg: dict[str, Any]) -> list[ExpectedError]:
    z = _draws(int(cfg["n_draws"]), response.linear.shape[1], int(cfg["seed"]))
    nominal = response.nominal.dx
    c, t, s, k = response.linear.shape
    # (draws, 2T) @ (C, 2T, S K): one matrix product for every candidate
    terms = np.concatenate([response.linear, response.quadratic], axis=1).reshape(c, 2 * t, s * k)
    made = nominal[:, None] + (np.concatenate([z, z**2], axis=1) @ terms).reshape(c, z.shape[0], s, k)
    return _summaries(made, pairs, LINEAR, "linear in each tolerance (with its quadratic term)", nominal)


def _nonlinearity(response: _Response) -> np.ndarray:
    """(C,) the quadratic terms' size relative to the linear ones (root sum of squares)."""
    lin = np.sqrt(np.sum(response.linear**2, axis=(1, 2, 3)))
    quad = np.sqrt(np.sum(response.quadratic**2, axis=(1, 2, 3)))
    return np.asarray(quad / np.maximum(lin, 1e-12))


def monte_carlo_errors(
    scene: Scene, phi: np.ndarray, pairs: Sequence[ShapePair], n_tentacles: int, seed: int = 0, reason: str = ""
) -> list[ExpectedError]:
    """Make ``n_tentacles`` tentacles of each design (the same errors for every design) and solve each
    from zero field in the elastica; the quantiles of their raw MAPE.

    A tentacle without a stable equilibrium counts with an infinite error (it fails)."""
    tol = scene.fabrication
    c, k = phi.shape
    rng = np.random.default_rng(seed)
    made = np.full((n_tentacles, c, len(pairs), k), math.nan)
    stable = np.zeros((n_tentacles, c), dtype=bool)
    nominal = solve_designs(scene, phi, pairs)
    for t in range(n_tentacles):
        angle_error = rng.normal(0.0, tol.angle_sigma_rad, k) if tol.angle_sigma_rad > 0 else np.zeros(k)
        lengths = np.full(k, scene.cores.length_m)
        if has_length_spread(scene):
            lengths = np.clip(rng.normal(lengths, tol.core_length_sigma_m), 0.2 * lengths, None)
        out = solve_designs(made_scene(scene, lengths), phi + angle_error, pairs)
        made[t], stable[t] = out.dx, out.valid
    sample = np.where(stable[:, :, None, None], made, np.inf).swapaxes(0, 1)  # (C, tentacles, S, K)
    result = _summaries(sample, pairs, MONTE_CARLO, reason or "Monte Carlo", nominal.dx)
    for i, err in enumerate(result):
        finite = sample[i][stable[:, i]]
        err.dx_sigma_m = np.std(finite, axis=0) if finite.shape[0] > 1 else np.full((len(pairs), k), math.inf)
        err.stable_share = float(np.mean(stable[:, i]))
        if not nominal.valid[i]:
            result[i] = ExpectedError.invalid(len(pairs), k, MONTE_CARLO, "the design has no stable equilibrium")
    return result


def expected_errors(
    scene: Scene,
    phi_rad: np.ndarray,
    pairs: Sequence[ShapePair],
    config: dict[str, Any] | None = None,
    method: str = "auto",
    nominal: Shapes | None = None,
) -> list[ExpectedError]:
    """The expected error of each design in ``phi_rad`` (C, K) at every pair, for ``scene.fabrication``.

    Args:
        scene: the tentacle and its tolerances.
        phi_rad: designs, one per row (the angles the design solver returns).
        pairs: the request(s) and field(s) each design is evaluated at (one for a single shape).
        config: keys of :data:`DEFAULTS` to override.
        method: ``auto`` (linear unless the linearity check fails; see the module docstring),
            ``linear`` or ``monte_carlo``.
        nominal: the designs' shapes from zero field (:func:`solve_designs`), if the caller has them.

    Raises:
        ValueError: an unknown method or config key, or angles of the wrong shape.
    """
    return expected_errors_grouped(scene, [(phi_rad, pairs, nominal)], config, method)[0]


def expected_errors_grouped(
    scene: Scene,
    groups: Sequence[tuple[np.ndarray, Sequence[ShapePair], Shapes | None]],
    config: dict[str, Any] | None = None,
    method: str = "auto",
) -> list[list[ExpectedError]]:
    """:func:`expected_errors` of several groups of designs (one group per request: its designs, its
    pairs, its nominal shapes or None) whose pairs have the same fields: the tolerance responses of
    every group are solved together, in the same batched calls (they do not depend on the request),
    and each group is then summarised, and checked for linearity, on its own.

    Raises:
        ValueError: as :func:`expected_errors`, or groups at different fields.
    """
    cfg = _config(config)
    if method not in ("auto", LINEAR, MONTE_CARLO):
        raise ValueError(f"unknown propagation {method!r}: expected auto, linear or monte_carlo")
    phis: list[np.ndarray] = []
    pair_lists: list[list[ShapePair]] = []
    nominals: list[Shapes | None] = []
    for phi_rad, pairs, nominal in groups:
        phi = np.atleast_2d(np.asarray(phi_rad, dtype=float))
        if phi.ndim != 2 or phi.shape[1] != scene.n_segments or not np.all(np.isfinite(phi)):
            raise ValueError(f"expected designs of {scene.n_segments} finite angles, got shape {phi.shape}")
        if not pairs:
            raise ValueError("expected at least one (request, field) pair")
        propagated = scene.fabrication.any and method != MONTE_CARLO
        if propagated and (nominal is None or nominal.dx.shape != (phi.shape[0], len(pairs), scene.n_segments)):
            nominal = solve_designs(scene, phi, pairs)
        phis.append(phi)
        pair_lists.append(list(pairs))
        nominals.append(nominal)
    fields_of = [[(p.strength_tesla, p.shift_rad) for p in pairs] for pairs in pair_lists]
    if any(f != fields_of[0] for f in fields_of):
        raise ValueError("expected_errors_grouped: every group must be at the same fields")
    if not scene.fabrication.any:
        return [_exact(scene, phi, pairs) for phi, pairs in zip(phis, pair_lists)]
    n_tentacles, seed = int(cfg["n_tentacles"]), int(cfg["seed"])
    if method == MONTE_CARLO:
        return [
            monte_carlo_errors(scene, phi, pairs, n_tentacles, seed, "Monte Carlo (asked)")
            for phi, pairs in zip(phis, pair_lists)
        ]
    known = [n for n in nominals if n is not None]
    response = _tolerance_response(scene, np.concatenate(phis), pair_lists[0], Shapes.concat(known))
    ratio = _nonlinearity(response)
    out, start = [], 0
    for phi, pairs in zip(phis, pair_lists):
        rows = np.arange(start, start + phi.shape[0])
        start += phi.shape[0]
        out.append(_group_errors(scene, phi, pairs, response.subset(rows), ratio[rows], cfg, method))
    return out


def _group_errors(
    scene: Scene,
    phi: np.ndarray,
    pairs: Sequence[ShapePair],
    response: _Response,
    ratio: np.ndarray,
    cfg: dict[str, Any],
    method: str,
) -> list[ExpectedError]:
    """One group's expected errors from its tolerance response: linear, or Monte Carlo where the
    linearity check fails (``auto``)."""
    nominal = response.nominal
    suspect = nominal.valid & (~response.perturbed_valid | (ratio > float(cfg["nonlinearity_limit"])))
    if method == "auto" and np.any(suspect):
        i = int(np.flatnonzero(suspect)[0])
        why = (
            "a shape one tolerance away is not a stable equilibrium"
            if not response.perturbed_valid[i]
            else f"the response bends over one tolerance (quadratic/linear {ratio[i]:.2f} > {cfg['nonlinearity_limit']})"
        )
        return monte_carlo_errors(
            scene, phi, pairs, int(cfg["n_tentacles"]), int(cfg["seed"]), f"Monte Carlo: {why} (design {i + 1})"
        )
    linear = _linear_errors(response, pairs, cfg)
    k = scene.n_segments
    for i, err in enumerate(linear):
        err.nonlinearity = float(ratio[i])
        if not nominal.valid[i]:
            linear[i] = ExpectedError.invalid(len(pairs), k, LINEAR, "the design has no stable equilibrium")
    return linear


def _exact(scene: Scene, phi: np.ndarray, pairs: Sequence[ShapePair]) -> list[ExpectedError]:
    """No tolerances: every tentacle is its design, the expected error is the design's own."""
    nominal = solve_designs(scene, phi, pairs)
    out = _summaries(nominal.dx[:, None], pairs, NO_TOLERANCE, "the scene has no fabrication tolerances", nominal.dx)
    for i in np.flatnonzero(~nominal.valid):
        out[i] = ExpectedError.invalid(
            len(pairs), scene.n_segments, NO_TOLERANCE, "the design has no stable equilibrium"
        )
    return out


def _config(config: dict[str, Any] | None) -> dict[str, Any]:
    section = dict(config or {})
    unknown = set(section) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"robust design: unknown key(s) {sorted(unknown)}: expected some of {sorted(DEFAULTS)}")
    return {**DEFAULTS, **section}


def least_sensitive(
    errors: Sequence[ExpectedError],
    nearness: Sequence[float],
    tie_relative: float,
    preferred: int = -1,
    preferred_tie_relative: float = 0.0,
) -> int:
    """The index of the design with the lowest expected p50.

    Args:
        errors: each design's expected error.
        nearness: the tie-break, smaller first (the caller's: the design nearer its grid design).
        tie_relative: designs within this (relative) of the lowest p50 are a tie, broken by ``nearness``.
        preferred: a design kept when its p50 is within ``preferred_tie_relative`` of the lowest (the
            nearest solution: a difference that small is below what 40-60 made tentacles resolve).
        preferred_tie_relative: see ``preferred``.

    Returns:
        The index, or -1 when no design has a valid expected error.
    """
    p50 = np.array([e.raw_mape_p50 if e.valid and math.isfinite(e.raw_mape_p50) else math.inf for e in errors])
    if not np.any(np.isfinite(p50)):
        return -1
    best = float(np.min(p50))
    if 0 <= preferred < p50.size and p50[preferred] <= best * (1.0 + preferred_tie_relative) + 1e-15:
        return preferred
    tied = np.flatnonzero(p50 <= best * (1.0 + tie_relative) + 1e-15)
    return int(tied[np.argmin(np.asarray(nearness, dtype=float)[tied])])


def tolerances_text(tol: FabricationTolerances) -> str:
    """The tolerances in a lab's words."""
    return f"angle sigma {math.degrees(tol.angle_sigma_rad):.2g} deg, core length sigma {tol.core_length_sigma_m * 1e3:.2g} mm"
