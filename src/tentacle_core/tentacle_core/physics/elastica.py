"""Planar inextensible Kirchhoff rod (the magnetic elastica), batched over designs (docs/physics.md).

The tangent angle theta(s) is measured counter-clockwise from -y, so the tangent is
(sin theta, -cos theta). The energy of a design with magnetisation angles phi_k is

    E = int EI/2 theta'^2 ds - B int m(s) cos(theta + phi(s)) ds - int W(s) cos(theta) ds,

where W(s) is the weight of the rod beyond s, tip mass included (the gravity term int w y ds + m_tip g
y(L) rewritten with y(s) = -int_0^s cos theta). A compliant clamp (scene.clamp_compliance_rad_per_nm
= c, theta(0) = c M(0)) is a torsional spring 1/c in series with the clamp joint. Discretisation: a chain of straight elements, theta_i constant on element
i, with elastic joints at the element ends (clamp joint at s = 0, harmonic mean of the two half
elements inside). Element ends fall on every core end, so m, phi, EI and w are constant per element.
Every energy term but bending is local, so the Hessian is tridiagonal: Newton steps and the inertia
of every equilibrium (Sylvester: the signs of the LDL^T pivots) cost O(n) per design, vectorised over
the batch; the minimiser's loop over designs is compiled (physics/elastica_newton.py).

The solver minimises E with Newton (Levenberg-type pivot modification where the Hessian is
indefinite, Armijo backtracking) while the field is ramped from 0 to B (continuation, adaptive step).
A converged point whose Hessian is not positive definite is a saddle: it is never returned as valid.
The rod is perturbed along the unstable eigenvector (inverse iteration), the branch is picked by the
sign rule "tip towards +x" (mirror branches have the same energy when the straight pose is the saddle)
and the minimisation continues; the result then carries STATUS_BRANCH_SWITCH.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import eigh_tridiagonal, lapack

from tentacle_core.physics.base import (
    STATUS_BRANCH_SWITCH,
    STATUS_NOT_CONVERGED,
    STATUS_OK,
    STATUS_UNSTABLE,
    BatchResult,
    ForwardResult,
    InputError,
    check_design,
    check_inputs,
)
from tentacle_core.physics.field import FieldLike, as_field
from tentacle_core.scene import Scene

#: default number of elements (see bench/forward.py's convergence table: ~1e-4 relative at 48)
DEFAULT_N_ELEMENTS = 48
#: levels of the convergence tables, coarse to fine
DISCRETISATION_LEVELS: list[dict[str, int]] = [{"n_elements": n} for n in (12, 24, 48, 96, 192, 384)]
#: batches up to this size use LAPACK per design; larger ones the vectorised sweep
_SMALL_BATCH = 24


@dataclass(frozen=True)
class RodMesh:
    """Elements of the discrete rod (arrays of length n, clamp to tip)."""

    edges_m: np.ndarray  # (n+1,) arc length of element ends
    length_m: np.ndarray  # (n,) element lengths h_i
    stiffness_ei: np.ndarray  # (n,) EI of each element
    weight_n_per_m: np.ndarray  # (n,) w of each element
    moment_a_m: np.ndarray  # (n,) magnetic moment per length
    segment: np.ndarray  # (n,) core index, -1 outside every core
    joint_stiffness_n_m: np.ndarray  # (n,) k_0 clamp joint, k_i joint between elements i-1 and i
    weight_beyond_n: np.ndarray  # (n,) weight of the rod beyond each element's midpoint

    @property
    def n(self) -> int:
        return int(self.length_m.size)

    @functools.cached_property
    def magnetic_hm(self) -> np.ndarray:
        """h_i m_i: moment of each element per tesla (A m^2)."""
        return self.length_m * self.moment_a_m

    @functools.cached_property
    def gravity_hg(self) -> np.ndarray:
        """h_i W_i: gravity stiffness of each element (N m)."""
        return self.length_m * self.weight_beyond_n

    @functools.cached_property
    def bending_diagonal(self) -> np.ndarray:
        """k_i + k_{i+1} (k_n = 0): the bending part of the Hessian diagonal."""
        return self.joint_stiffness_n_m + np.append(self.joint_stiffness_n_m[1:], 0.0)

    @functools.cached_property
    def bending_offdiagonal(self) -> np.ndarray:
        """-k_{i+1}: the Hessian off-diagonal (bending only)."""
        return -self.joint_stiffness_n_m[1:]


@functools.lru_cache(maxsize=32)
def build_mesh(scene: Scene, n_elements: int = DEFAULT_N_ELEMENTS) -> RodMesh:
    """A mesh of about ``n_elements`` elements whose ends include every core end.

    Raises:
        InputError: ``n_elements`` is not an integer >= 2.
    """
    if int(n_elements) != n_elements or n_elements < 2:
        raise InputError(f"n_elements must be an integer >= 2, got {n_elements!r}")
    length = scene.length_m
    breaks = np.unique(np.concatenate([[0.0, length], scene.segment_bounds_m().ravel()]))
    breaks = breaks[(breaks >= 0.0) & (breaks <= length)]
    breaks = breaks[np.concatenate([[True], np.diff(breaks) > 1e-12 * length])]
    target_h = length / int(n_elements)
    edges = [np.zeros(1)]
    for a, b in zip(breaks[:-1], breaks[1:]):
        k = max(1, int(round((b - a) / target_h)))
        edges.append(np.linspace(a, b, k + 1)[1:])
    edges_m = np.concatenate(edges)
    edges_m[-1] = length
    h = np.diff(edges_m)
    props = scene.section_properties(0.5 * (edges_m[:-1] + edges_m[1:]))
    ei, w = props.bending_stiffness_n_m2, props.weight_n_per_m
    compliance = np.empty_like(h)
    # a compliant clamp (theta(0) = c M(0)) is a torsional spring in series with the clamp joint
    compliance[0] = 0.5 * h[0] / ei[0] + scene.clamp_compliance_rad_per_nm
    compliance[1:] = 0.5 * h[:-1] / ei[:-1] + 0.5 * h[1:] / ei[1:]
    element_weight = w * h
    # a tip mass hangs below every element: its weight adds to what each one carries
    beyond = np.cumsum(element_weight[::-1])[::-1] - 0.5 * element_weight + scene.tip_weight_n
    return RodMesh(
        edges_m=edges_m,
        length_m=h,
        stiffness_ei=ei,
        weight_n_per_m=w,
        moment_a_m=props.magnetic_moment_a_m,
        segment=props.segment_index,
        joint_stiffness_n_m=1.0 / compliance,
        weight_beyond_n=beyond,
    )


def element_angles(mesh: RodMesh, phi_rad: np.ndarray) -> np.ndarray:
    """(N, n) magnetisation angle of each element (0 outside the cores, where m = 0)."""
    phi = np.atleast_2d(phi_rad)
    out = np.zeros((phi.shape[0], mesh.n))
    inside = mesh.segment >= 0
    out[:, inside] = phi[:, mesh.segment[inside]]
    return out


# -- kinematics ---------------------------------------------------------------------------------
def centreline(mesh: RodMesh, theta: np.ndarray) -> np.ndarray:
    """(N, n+1, 2) x, y of the element ends for angles ``theta`` (N, n)."""
    theta = np.atleast_2d(theta)
    xy = np.zeros((theta.shape[0], mesh.n + 1, 2))
    xy[:, 1:, 0] = np.cumsum(mesh.length_m * np.sin(theta), axis=1)
    xy[:, 1:, 1] = -np.cumsum(mesh.length_m * np.cos(theta), axis=1)
    return xy


def core_centroids(mesh: RodMesh, xy: np.ndarray, n_segments: int) -> np.ndarray:
    """(N, K, 2) centroid of each core's arc (the mean of x, y over its arc length)."""
    mid = 0.5 * (xy[:, :-1, :] + xy[:, 1:, :])  # a straight element's centroid is its midpoint
    return np.einsum("nid,ki->nkd", mid, _core_weights(mesh, n_segments))


def _core_weights(mesh: RodMesh, n_segments: int) -> np.ndarray:
    """(K, n) each element's share of its core's length (0 outside it), kept on the mesh: the
    centroids are asked for at every solve."""
    cache: dict[int, np.ndarray] = mesh.__dict__.setdefault("_core_weights", {})
    if n_segments not in cache:
        member = (mesh.segment[None, :] == np.arange(n_segments)[:, None]) * mesh.length_m
        cache[n_segments] = member / np.maximum(member.sum(axis=1, keepdims=True), 1e-300)  # no elements: 0
    return cache[n_segments]


def core_deflections(mesh: RodMesh, theta: np.ndarray, n_segments: int) -> tuple[np.ndarray, np.ndarray]:
    """dx, dy (N, K) of the core centroids from the straight rod's for angles ``theta`` (N, n):
    :func:`core_centroids` of :func:`centreline` less :func:`straight_centroids`, in one compiled
    pass (the same operations in the same order)."""
    from tentacle_core.physics.elastica_newton import deflections

    return deflections(theta, mesh.length_m, _core_weights(mesh, n_segments), straight_centroids(mesh, n_segments))


def straight_centroids(mesh: RodMesh, n_segments: int) -> np.ndarray:
    """(K, 2) core centroids of the straight hanging rod (the field-0 pose)."""
    cache: dict[int, np.ndarray] = mesh.__dict__.setdefault("_straight_centroids", {})
    if n_segments not in cache:
        cache[n_segments] = core_centroids(mesh, centreline(mesh, np.zeros((1, mesh.n))), n_segments)[0]
        cache[n_segments].flags.writeable = False
    return cache[n_segments]


# -- energy, gradient, Hessian (all (N, n), field per design) ------------------------------------
def _joint_rotations(theta: np.ndarray) -> np.ndarray:
    """theta_i - theta_{i-1} with theta_{-1} = 0 (the clamp)."""
    d = theta.copy()
    d[:, 1:] -= theta[:, :-1]
    return d


def energy(mesh: RodMesh, theta: np.ndarray, phi_el: np.ndarray, field: np.ndarray) -> np.ndarray:
    """(N,) total energy in J of each design."""
    dtheta = _joint_rotations(theta)
    bend = 0.5 * (mesh.joint_stiffness_n_m * dtheta**2).sum(axis=1)
    mag = -field * (mesh.magnetic_hm * np.cos(theta + phi_el)).sum(axis=1)
    grav = -(mesh.gravity_hg * np.cos(theta)).sum(axis=1)
    return bend + mag + grav


def gradient_hessian(
    mesh: RodMesh, theta: np.ndarray, phi_el: np.ndarray, field: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradient (N, n), Hessian diagonal (N, n) and off-diagonal (n-1,) (the same for all)."""
    k = mesh.joint_stiffness_n_m
    moment = k * _joint_rotations(theta)  # joint moments
    grad = moment.copy()
    grad[:, :-1] -= moment[:, 1:]
    f = field[:, None]
    psi = theta + phi_el
    grad += f * mesh.magnetic_hm * np.sin(psi) + mesh.gravity_hg * np.sin(theta)
    diag = mesh.bending_diagonal + f * mesh.magnetic_hm * np.cos(psi) + mesh.gravity_hg * np.cos(theta)
    return grad, diag, mesh.bending_offdiagonal


# -- tridiagonal linear algebra ------------------------------------------------------------------
def ldl_pivots(diag: np.ndarray, off: np.ndarray) -> np.ndarray:
    """(N, n) LDL^T pivots of symmetric tridiagonal matrices (Sylvester: their signs = inertia)."""
    n = diag.shape[1]
    d = np.empty((n, diag.shape[0]))
    dt = np.ascontiguousarray(diag.T)
    d[0] = dt[0]
    tiny = 1e-300
    for i in range(1, n):
        prev = np.where(d[i - 1] == 0.0, tiny, d[i - 1])
        d[i] = dt[i] - off[i - 1] ** 2 / prev
    return d.T


def negative_eigenvalue_count(diag: np.ndarray, off: np.ndarray) -> np.ndarray:
    """(N,) number of negative eigenvalues of each tridiagonal Hessian."""
    if diag.shape[0] <= _SMALL_BATCH:
        count = np.zeros(diag.shape[0], dtype=int)
        for j in range(diag.shape[0]):
            if lapack.dpttrf(diag[j], off)[2] != 0:
                count[j] = int((ldl_pivots(diag[j : j + 1], off) < 0.0).sum())
        return count
    return (ldl_pivots(diag, off) < 0.0).sum(axis=1)


def _modified_solve(diag: np.ndarray, off: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve with a positive definite modification of H (pivots d_i < delta_i become max(|d_i|, delta_i)).

    Returns the solution (N, n) and whether H itself was positive definite (N,).
    """
    n = diag.shape[1]
    dt = np.ascontiguousarray(diag.T)
    rt = np.ascontiguousarray(rhs.T)
    scale = np.abs(dt).max(axis=0) + np.abs(off).max(initial=0.0)
    delta = 1e-3 * scale
    d = np.empty_like(dt)
    z = np.empty_like(rt)
    pd = np.ones(dt.shape[1], dtype=bool)
    d[0] = dt[0]
    bad = d[0] < delta
    pd &= ~bad
    d[0] = np.where(bad, np.maximum(np.abs(d[0]), delta), d[0])
    z[0] = rt[0]
    for i in range(1, n):
        li = off[i - 1] / d[i - 1]
        di = dt[i] - li * off[i - 1]
        bad = di < delta
        pd &= ~bad
        d[i] = np.where(bad, np.maximum(np.abs(di), delta), di)
        z[i] = rt[i] - li * z[i - 1]
    x = np.empty_like(rt)
    x[n - 1] = z[n - 1] / d[n - 1]
    for i in range(n - 2, -1, -1):
        x[i] = (z[i] - off[i] * x[i + 1]) / d[i]
    return x.T, pd


def newton_direction(diag: np.ndarray, off: np.ndarray, grad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Descent direction -H~^{-1} g (H~ = H where positive definite) and the PD flag per design."""
    n_batch = diag.shape[0]
    if n_batch <= _SMALL_BATCH:  # each design's LDL^T, compiled (LAPACK's dpttrf and dpttrs, per design)
        from tentacle_core.physics.elastica_newton import newton_steps

        step, pd = newton_steps(diag, off, grad)
        if not pd.all():
            x, _ = _modified_solve(diag[~pd], off, -grad[~pd])
            step[~pd] = x
        return step, pd
    return _modified_solve(diag, off, -grad)


def lowest_mode(diag: np.ndarray, off: np.ndarray, iterations: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Lowest eigenpair of each tridiagonal matrix by shifted inverse iteration.

    The shift lies below Gershgorin's lower bound, so every solve is positive definite.
    Returns (eigenvalue (N,), unit eigenvector (N, n)).
    """
    absoff = np.abs(off)
    radius = np.zeros(diag.shape[1])
    radius[:-1] += absoff
    radius[1:] += absoff
    shift = (diag - radius).min(axis=1) - 1e-6 * np.abs(diag).max(axis=1)
    shifted = diag - shift[:, None]
    v = np.ones_like(diag) + 0.01 * np.arange(diag.shape[1])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(iterations):
        v, _ = _modified_solve(shifted, off, v)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
    hv = diag * v
    hv[:, :-1] += off * v[:, 1:]
    hv[:, 1:] += off * v[:, :-1]
    return (v * hv).sum(axis=1), v


def straight_buckling_field(
    scene: Scene, phi_rad: Any, n_elements: int = DEFAULT_N_ELEMENTS, max_field_tesla: float = 1.0
) -> float:
    """The smallest field (T, same sign as ``max_field_tesla``) at which the straight pose is unstable.

    The straight pose is an equilibrium only when every phi_k is 0 or pi; the answer is found by
    bisection on the inertia of its Hessian. Returns ``inf`` when it stays stable up to the maximum.
    """
    phi, _ = check_inputs(scene, phi_rad, 0.0)
    mesh = build_mesh(scene, int(n_elements))
    phi_el = element_angles(mesh, phi.reshape(1, -1))
    zero = np.zeros((1, mesh.n))

    def unstable(field: float) -> bool:
        _, diag, off = gradient_hessian(mesh, zero, phi_el, np.array([field]))
        return bool(negative_eigenvalue_count(diag, off)[0] > 0)

    if not unstable(max_field_tesla):
        return math.inf
    lo, hi = 0.0, float(max_field_tesla)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if unstable(mid) else (mid, hi)
    return hi


# -- the batched solver --------------------------------------------------------------------------
@dataclass
class _Options:
    n_elements: int = DEFAULT_N_ELEMENTS
    max_iterations: int = 40  # Newton iterations per continuation step
    lambda_per_step: float = 12.0  # magneto-elastic number added per continuation step
    max_halvings: int = 8  # a failing continuation step is halved at most this often
    min_step_fraction: float = 1.0 / 64.0  # smallest field step (fraction of B) retried at a fold
    step_tol_rad: float = 1e-10  # converged when a positive definite Newton step is below this
    perturbation_rad: float = 0.05  # amplitude of the seeded imperfection at a saddle
    max_branch_switches: int = 3
    max_continuation_steps: int = 2000  # budget of continuation rounds: beyond it a design is not_converged
    initial_theta: np.ndarray | None = None


def _parse_options(options: dict[str, Any]) -> _Options:
    known = set(_Options.__dataclass_fields__)
    unknown = set(options) - known
    if unknown:
        raise InputError(f"unknown elastica option(s) {sorted(unknown)}: expected some of {sorted(known)}")
    opts = _Options(**options)
    if opts.max_iterations < 1 or opts.lambda_per_step <= 0 or opts.max_halvings < 0 or opts.max_continuation_steps < 1:
        raise InputError(
            "elastica options: max_iterations >= 1, lambda_per_step > 0, max_halvings >= 0, max_continuation_steps >= 1"
        )
    return opts


def _minimise(
    mesh: RodMesh, theta: np.ndarray, phi_el: np.ndarray, field: np.ndarray, opts: _Options
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Newton minimisation at a fixed field per design.

    Returns (theta, converged (N,), positive definite at the end (N,), iterations (N,), whether
    any iterate had an indefinite Hessian (N,): the step may have left its basin).
    """
    from tentacle_core.physics.elastica_newton import minimise

    return minimise(mesh, theta, phi_el, field, opts.max_iterations, opts.step_tol_rad, _SMALL_BATCH)


def _solve_field(
    mesh: RodMesh, phi_el: np.ndarray, field_tesla: float, lam: float, opts: _Options
) -> dict[str, np.ndarray]:
    """Continuation 0 -> field with adaptive steps, saddle detection and branch switching."""
    n_batch = phi_el.shape[0]
    n = mesh.n
    theta = np.zeros((n_batch, n))
    t_done = np.zeros(n_batch)
    n_steps = max(1, math.ceil(lam / opts.lambda_per_step))
    dt = np.full(n_batch, 1.0 / n_steps)
    failed = np.zeros(n_batch, dtype=bool)
    halvings = np.zeros(n_batch, dtype=int)
    iterations = np.zeros(n_batch, dtype=int)
    steps_taken = np.zeros(n_batch, dtype=int)
    switches = np.zeros(n_batch, dtype=int)
    snaps = np.zeros(n_batch, dtype=int)
    straight = np.zeros(n_batch, dtype=bool)
    switch_field = np.full(n_batch, np.nan)
    warm = opts.initial_theta
    if warm is not None:
        warm = np.asarray(warm, dtype=float)
        if warm.shape != (n_batch, n) or not np.all(np.isfinite(warm)):
            raise InputError(f"initial_theta must be a finite ({n_batch}, {n}) array, got shape {warm.shape}")
        th, conv, pd, it, _ = _minimise(mesh, warm, phi_el, np.full(n_batch, field_tesla), opts)
        iterations += it
        good = conv & pd
        theta[good] = th[good]
        t_done[good] = 1.0
        steps_taken[good] = 1
    rounds_left = opts.max_continuation_steps
    while True:
        active = np.flatnonzero((t_done < 1.0) & ~failed)
        if active.size == 0:
            break
        if rounds_left <= 0:  # the budget is spent: what has not arrived is not converged
            failed[active] = True
            break
        rounds_left -= 1
        target = np.minimum(t_done[active] + dt[active], 1.0)
        th, conv, pd, it, indef = _minimise(mesh, theta[active], phi_el[active], target * field_tesla, opts)
        iterations[active] += it
        # an indefinite iterate: the step may have jumped over a fold to another minimum; retry it
        # smaller until the step is below min_step_fraction, then accept it as a snap-through
        retry = conv & pd & indef & (dt[active] > opts.min_step_fraction)
        snapped = conv & pd & indef & ~retry
        # a saddle: perturb along the unstable mode (tip towards +x) and minimise again
        saddle = conv & ~pd
        rounds = 0
        if saddle.any():
            _, diag_all, off = gradient_hessian(mesh, th, phi_el[active], target * field_tesla)
        while saddle.any() and rounds < opts.max_branch_switches:
            rounds += 1
            idx = np.flatnonzero(saddle)
            straight[active[idx]] |= np.abs(th[idx]).max(axis=1) < 1e-8
            _, mode = lowest_mode(diag_all[idx], off)
            tip_dx = (mesh.length_m * np.cos(th[idx]) * mode).sum(axis=1)
            sign = np.where(tip_dx >= 0.0, 1.0, -1.0)
            start = th[idx] + opts.perturbation_rad * sign[:, None] * mode / np.abs(mode).max(axis=1, keepdims=True)
            th2, conv2, pd2, it2, _ = _minimise(mesh, start, phi_el[active[idx]], target[idx] * field_tesla, opts)
            iterations[active[idx]] += it2
            th[idx], conv[idx] = th2, conv2
            switches[active[idx]] += 1
            first = np.isnan(switch_field[active[idx]])
            switch_field[active[idx][first]] = target[idx][first] * field_tesla
            _, d2, _ = gradient_hessian(mesh, th2, phi_el[active[idx]], target[idx] * field_tesla)
            still = conv2 & ~pd2
            diag_all[idx] = d2
            saddle[:] = False
            saddle[idx[still]] = True
        ok = conv & ~saddle & ~retry
        snaps[active[ok & snapped]] += 1
        theta[active[ok]] = th[ok]
        t_done[active[ok]] = target[ok]
        steps_taken[active[ok]] += 1
        bad = active[~ok]
        halvings[bad] += 1
        halvings[active[retry]] -= 1  # a precaution, not a failure
        dt[bad] *= 0.5
        failed[bad[halvings[bad] > opts.max_halvings]] = True
    return {
        "theta": theta,
        "converged": ~failed,
        "iterations": iterations,
        "continuation_steps": steps_taken,
        "step_halvings": halvings,
        "branch_switches": switches,
        "snap_throughs": snaps,
        "buckled_from_straight": straight,
        "switch_field_tesla": switch_field,
    }


def follow_field_path(
    scene: Scene,
    phi_rad: Any,
    fields: list[FieldLike],
    initial_theta: np.ndarray,
    n_elements: int = DEFAULT_N_ELEMENTS,
) -> dict[str, np.ndarray]:
    """Quasi-static loading: the equilibrium of one design at each field in turn, Newton started from
    the previous one (``initial_theta`` (n,) at the field before the first). No continuation from zero
    and no branch switching: the path ends at the first field where Newton fails or the equilibrium
    is not a minimum, which is what a design's field path must not do (design/multishape.py).

    Returns ``theta_rad`` (M, n), ``converged`` (M,), ``stable`` (M,), ``negative_eigenvalues`` (M,);
    entries after the end are NaN / False.

    Raises:
        InputError: malformed angles, fields or initial shape.
    """
    phi, _ = check_design(scene, phi_rad, 0.0)
    mesh = build_mesh(scene, int(n_elements))
    theta = np.asarray(initial_theta, dtype=float).reshape(1, -1)
    if theta.shape[1] != mesh.n or not np.all(np.isfinite(theta)):
        raise InputError(f"initial_theta must be {mesh.n} finite angles, got shape {np.shape(initial_theta)}")
    m = len(fields)
    out = {
        "theta_rad": np.full((m, mesh.n), np.nan),
        "converged": np.zeros(m, dtype=bool),
        "stable": np.zeros(m, dtype=bool),
        "negative_eigenvalues": np.zeros(m, dtype=int),
    }
    opts = _Options(n_elements=int(n_elements))
    for j, raw in enumerate(fields):
        field = as_field(raw)
        phi_el = element_angles(mesh, field.equivalent_phi(phi)[None, :])
        strength = np.array([field.tesla])
        theta, converged, _, _, _ = _minimise(mesh, theta, phi_el, strength, opts)
        _, diag, off = gradient_hessian(mesh, theta, phi_el, strength)
        negative = int(negative_eigenvalue_count(diag, off)[0])
        out["theta_rad"][j], out["converged"][j] = theta[0], bool(converged[0])
        out["negative_eigenvalues"][j] = negative
        out["stable"][j] = bool(converged[0]) and negative == 0
        if not out["stable"][j]:
            break
    return out


class ElasticaModel:
    """The batched magnetic elastica (``get_model("elastica")``)."""

    name = "elastica"

    def solve_batch(self, scene: Scene, phi_rad: Any, field_tesla: FieldLike, **options: Any) -> BatchResult:
        """Equilibria of N designs (angles (N, K) in rad) at one field (a scalar along -y or a
        :class:`~tentacle_core.physics.field.FieldVector`: its angle enters as phi - alpha, see there).

        Options: ``n_elements``, ``max_iterations``, ``lambda_per_step``, ``max_halvings``,
        ``step_tol_rad``, ``perturbation_rad``, ``max_branch_switches``, ``max_continuation_steps``, ``initial_theta`` ((N, n)
        warm start at the full field; designs where it fails fall back to continuation from 0).
        Diagnostics hold per-design arrays: ``theta_rad``, ``iterations``, ``branch_switches``,
        ``negative_eigenvalues``, ``energy_j`` and the ``s_edges_m`` of the mesh.

        Raises:
            InputError: malformed angles, field or options.
        """
        t0 = time.perf_counter()
        field_vector = as_field(field_tesla)
        phi, field = check_inputs(scene, phi_rad, field_vector.tesla)
        phi = np.atleast_2d(phi)
        if phi.ndim != 2:
            raise InputError(f"solve_batch expects angles of shape (N, K), got {phi.shape}")
        opts = _parse_options(options)
        mesh = build_mesh(scene, opts.n_elements)
        phi_el = element_angles(mesh, field_vector.equivalent_phi(phi))
        lam = scene.magneto_elastic_number(field)
        out = _solve_field(mesh, phi_el, field, lam, opts)
        theta, converged = out["theta"], out["converged"]
        _, diag, off = gradient_hessian(mesh, theta, phi_el, np.full(phi.shape[0], field))
        n_negative = negative_eigenvalue_count(diag, off)
        stable = converged & (n_negative == 0)
        xy = centreline(mesh, theta)
        poi = core_centroids(mesh, xy, scene.n_segments) - straight_centroids(mesh, scene.n_segments)
        status = np.full(phi.shape[0], STATUS_OK, dtype=object)
        status[(out["branch_switches"] > 0) | (out["snap_throughs"] > 0)] = STATUS_BRANCH_SWITCH
        status[converged & ~stable] = STATUS_UNSTABLE
        status[~converged] = STATUS_NOT_CONVERGED
        nan = ~converged
        dx, dy, tip = poi[..., 0].copy(), poi[..., 1].copy(), xy[:, -1, :].copy()
        dx[nan], dy[nan], tip[nan] = np.nan, np.nan, np.nan
        theta = theta.copy()
        theta[nan] = np.nan
        e = energy(mesh, np.nan_to_num(theta), phi_el, np.full(phi.shape[0], field))
        e[nan] = np.nan
        diagnostics = {
            "theta_rad": theta,
            "s_edges_m": mesh.edges_m,
            "n_elements": mesh.n,
            # the target it was built from: rebuilding from mesh.n can give another mesh when the core
            # ends do not fall on its spacing (e.g. 7.4 mm cores)
            "mesh_target_elements": int(opts.n_elements),
            "magneto_elastic_number": lam,
            "negative_eigenvalues": n_negative,
            "energy_j": e,
            **field_vector.describe(),
            **{k: v for k, v in out.items() if k not in ("theta", "converged")},
        }
        return BatchResult(
            model=self.name,
            phi_rad=phi,
            field_tesla=field,
            dx_m=dx,
            dy_m=dy,
            tip_xy_m=tip,
            converged=converged,
            stable=stable,
            status=status.astype(str),
            diagnostics=diagnostics,
            solve_time_s=time.perf_counter() - t0,
        )

    def solve(self, scene: Scene, phi_rad: Any, field_tesla: FieldLike, **options: Any) -> ForwardResult:
        """Equilibrium of one design (angles (K,) in rad); field and options as :meth:`solve_batch`.

        Raises:
            InputError: malformed angles, field or options.
        """
        t0 = time.perf_counter()
        field_vector = as_field(field_tesla)
        phi_design, field = check_design(scene, phi_rad, field_vector.tesla)
        # everything below works on the equivalent one-axis problem (module field.py)
        phi = field_vector.equivalent_phi(phi_design)
        if options.get("initial_theta") is not None:
            options = {**options, "initial_theta": np.atleast_2d(options["initial_theta"])}
        batch = self.solve_batch(scene, phi[None, :], field, **options)
        d = batch.diagnostics
        theta = d["theta_rad"][0]
        mesh_edges = d["s_edges_m"]
        converged, stable = bool(batch.converged[0]), bool(batch.stable[0])
        n_neg = int(d["negative_eigenvalues"][0])
        diagnostics: dict[str, Any] = {
            "magneto_elastic_number": d["magneto_elastic_number"],
            "n_elements": d["n_elements"],
            "iterations": int(d["iterations"][0]),
            "continuation_steps": int(d["continuation_steps"][0]),
            "step_halvings": int(d["step_halvings"][0]),
            "negative_eigenvalues": n_neg,
            "branch_switches": int(d["branch_switches"][0]),
            "energy_j": float(d["energy_j"][0]),
            "theta_rad": theta,
            **field_vector.describe(),
        }
        status = str(batch.status[0])
        message = ""
        if converged:
            mesh = build_mesh(scene, int(d["mesh_target_elements"]))
            _, diag, off = gradient_hessian(mesh, theta[None], element_angles(mesh, phi), np.array([field]))
            lowest = eigh_tridiagonal(diag[0], off, eigvals_only=True, select="i", select_range=(0, 0))
            diagnostics["min_hessian_eigenvalue"] = float(lowest[0])
            diagnostics["max_abs_theta_rad"] = float(np.abs(theta).max())
            xy = centreline(mesh, theta[None])[0]
        else:
            xy = np.full((mesh_edges.size, 2), np.nan)
            message = (
                f"Newton did not converge within {diagnostics['iterations']} iterations and "
                f"{diagnostics['step_halvings']} step halvings and {diagnostics['continuation_steps']} "
                "continuation steps (budget max_continuation_steps); raise max_iterations or lower lambda_per_step"
            )
        if status == STATUS_BRANCH_SWITCH:
            diagnostics["snap_throughs"] = int(d["snap_throughs"][0])
            bfield = float(d["switch_field_tesla"][0])
            if bool(d["buckled_from_straight"][0]):
                diagnostics["branch"] = "+x"
                diagnostics["branch_rule"] = (
                    "straight pose became a saddle (negative Hessian eigenvalue); perturbed along the "
                    "unstable eigenvector with the sign that moves the tip towards +x (the mirror "
                    "branch, tip towards -x, has the same energy)"
                )
                bcrit = straight_buckling_field(scene, phi, int(d["mesh_target_elements"]), field)
                diagnostics["switch_field_tesla"] = bfield
                diagnostics["buckling_field_tesla"] = bcrit
                message = (
                    f"the straight pose buckles at {bcrit * 1e3:.4g} mT (unstable here); switched to the stable "
                    "branch with the tip towards +x (its mirror image is equally likely)"
                )
            else:
                diagnostics["branch"] = "snap_through"
                diagnostics["branch_rule"] = (
                    "the followed equilibrium ended at a fold during the field ramp; the solver "
                    "continued to the stable equilibrium reached by quasi-static loading"
                )
                message = (
                    "the followed equilibrium lost stability during the ramp 0 -> B (snap-through); "
                    "the shape returned is the one reached by ramping the field, others exist"
                )
        elif status == STATUS_UNSTABLE:
            message = f"the equilibrium found has {n_neg} negative Hessian eigenvalue(s): not a minimum"
        poi = np.stack([batch.dx_m[0], batch.dy_m[0]], axis=1)
        poi_xy = poi + straight_centroids(build_mesh(scene, int(d["mesh_target_elements"])), scene.n_segments)
        return ForwardResult(
            model=self.name,
            s_m=mesh_edges,
            centreline_m=xy,
            poi_xy_m=poi_xy,
            dx_m=batch.dx_m[0],
            dy_m=batch.dy_m[0],
            converged=converged,
            stable=stable,
            status=status,
            message=message,
            diagnostics=diagnostics,
            solve_time_s=time.perf_counter() - t0,
        )


MODEL = ElasticaModel()
