"""The elastica's Newton steps, compiled (numba): one design at a time, in machine code.

- :func:`minimise`: the elastica's Newton minimisation at a fixed field (``elastica._minimise``, which
  the ramp from zero field, the branch switches and the field paths call), with
  :func:`~tentacle_core.physics.elastica.newton_direction`'s two ways of taking a step: each design's
  LDL^T in a small batch (LAPACK's ``dpttrf`` and ``dpttrs``), the modified solve in a larger one.
- :func:`newton_steps`: that per-design direction alone (every pivot above 1e-12 of the largest
  diagonal entry, else not positive definite).
- :func:`warm_newton`: Newton steps from a warm start (the shape of a design a fraction of a degree,
  or a tolerance, away), taken in full while positive definite and short, or where the energy falls
  enough (the first Armijo trial of the line search): what the tolerance propagation and the physics
  LM of a robust design solve a few hundred times per request.
- :func:`deflections`: the core centroids' deflections of shapes (``elastica.core_deflections``), for
  the warm starts' results.
- :func:`factor_positive` and :func:`solve_factored`: a tridiagonal LDL^T with LAPACK's own test of
  definiteness, and the solve with any LDL^T here; the robust design's angle response
  (``design/compiled.py``) uses both.

Each does the numpy code's operations in its order (``test_elastica_newton.py`` checks them against
dense linear algebra). Why compiled: with numpy, each step of a batch of a few designs was a few dozen
array calls of a few microseconds each plus a LAPACK call per design. Compiled, a step of a
48-element rod costs about a microsecond per design: a design request went from 27 to 14 ms of CPU
with ``design/``'s compiled loops. The first call in a fresh checkout compiles (a few seconds) and
caches the machine code beside this file; later processes load it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _energy(theta, phi_el, field, joint, hm, hg):  # type: ignore[no-untyped-def]
    """Energy of one design (J): bending, magnetic and gravity terms of elastica.energy."""
    bend = 0.0
    mag = 0.0
    grav = 0.0
    prev = 0.0
    for i in range(theta.size):
        d = theta[i] - prev
        prev = theta[i]
        bend += joint[i] * d * d
        mag += hm[i] * math.cos(theta[i] + phi_el[i])
        grav += hg[i] * math.cos(theta[i])
    return 0.5 * bend - field * mag - grav


@njit(cache=True, nogil=True)
def _gradient_hessian(th, ph, f, joint, hm, hg, bending_diag, grad, diag):  # type: ignore[no-untyped-def]
    """One design's gradient and Hessian diagonal (elastica.gradient_hessian, its order of operations)."""
    n = th.size
    prev = 0.0
    for i in range(n):
        m_i = joint[i] * (th[i] - prev)
        m_next = joint[i + 1] * (th[i + 1] - th[i]) if i + 1 < n else 0.0
        prev = th[i]
        psi = th[i] + ph[i]
        grad[i] = (m_i - m_next) + (f * hm[i] * math.sin(psi) + hg[i] * math.sin(th[i]))
        diag[i] = bending_diag[i] + f * hm[i] * math.cos(psi) + hg[i] * math.cos(th[i])


@njit(cache=True, nogil=True)
def _modified_step(diag, off, grad, piv, step):  # type: ignore[no-untyped-def]
    """elastica._modified_solve of one design for rhs -grad: pivots below delta = 1e-3 (max |diag| +
    max |off|) become max(|pivot|, delta); True where none had to (positive definite)."""
    n = diag.size
    largest = 0.0
    for i in range(n):
        largest = max(largest, abs(diag[i]))
    off_largest = 0.0
    for i in range(n - 1):
        off_largest = max(off_largest, abs(off[i]))
    delta = 1e-3 * (largest + off_largest)
    pd = True
    piv[0] = diag[0]
    if piv[0] < delta:
        pd = False
        piv[0] = max(abs(piv[0]), delta)
    step[0] = -grad[0]
    for i in range(1, n):
        li = off[i - 1] / piv[i - 1]
        di = diag[i] - li * off[i - 1]
        if di < delta:
            pd = False
            di = max(abs(di), delta)
        piv[i] = di
        step[i] = -grad[i] - li * step[i - 1]
    step[n - 1] = step[n - 1] / piv[n - 1]
    for i in range(n - 2, -1, -1):
        step[i] = (step[i] - off[i] * step[i + 1]) / piv[i]
    return pd


@njit(cache=True, nogil=True)
def _factor(diag, off, piv, ratio):  # type: ignore[no-untyped-def]
    """LDL^T of one tridiagonal matrix (LAPACK dpttrf's operations) into ``piv``, ``ratio``; False
    where it is not positive definite (a pivot at or below 1e-12 of the largest diagonal entry)."""
    n = diag.size
    largest = 0.0
    for i in range(n):
        largest = max(largest, abs(diag[i]))
    floor = 1e-12 * largest
    piv[0] = diag[0]
    if not piv[0] > floor:
        return False
    for i in range(1, n):
        ratio[i - 1] = off[i - 1] / piv[i - 1]
        piv[i] = diag[i] - ratio[i - 1] * off[i - 1]
        if not piv[i] > floor:
            return False
    return True


@njit(cache=True, nogil=True)
def factor_positive(diag, off, piv, ratio):  # type: ignore[no-untyped-def]
    """LAPACK dpttrf's test and operations into ``piv`` and ``ratio``: False at the first pivot that
    is not positive (where dpttrf's info is not 0; :func:`_factor` asks more of a Newton step)."""
    n = diag.size
    piv[0] = diag[0]
    for i in range(n - 1):
        if piv[i] <= 0.0:
            return False
        ratio[i] = off[i] / piv[i]
        piv[i + 1] = diag[i + 1] - ratio[i] * off[i]
    return not piv[n - 1] <= 0.0


@njit(cache=True, nogil=True)
def solve_factored(piv, ratio, b):  # type: ignore[no-untyped-def]
    """b = (L D L^T)^-1 b in place, for the factors of :func:`_factor` or :func:`factor_positive`
    (LAPACK dpttrs's operations, dptts2)."""
    n = b.size
    for i in range(1, n):
        b[i] = b[i] - b[i - 1] * ratio[i - 1]
    b[n - 1] = b[n - 1] / piv[n - 1]
    for i in range(n - 2, -1, -1):
        b[i] = b[i] / piv[i] - b[i + 1] * ratio[i]


@njit(cache=True, nogil=True)
def _descend(grad, piv, ratio, step):  # type: ignore[no-untyped-def]
    """step = -(L D L^T)^-1 grad."""
    for i in range(grad.size):
        step[i] = -grad[i]
    solve_factored(piv, ratio, step)


@njit(cache=True, nogil=True)
def _newton_steps(diag, off, grad):  # type: ignore[no-untyped-def]
    n_rows, n = diag.shape
    step = np.zeros((n_rows, n))
    pd = np.zeros(n_rows, dtype=np.bool_)
    piv = np.empty(n)
    ratio = np.empty(n)
    for r in range(n_rows):
        if _factor(diag[r], off, piv, ratio):
            pd[r] = True
            _descend(grad[r], piv, ratio, step[r])
    return step, pd


def newton_steps(diag: np.ndarray, off: np.ndarray, grad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Newton steps -H^-1 g (N, n) of tridiagonal Hessians (diagonals ``diag`` (N, n), one off-diagonal
    ``off`` (n-1,) for all) and whether each is positive definite (N,); 0 where it is not."""
    return _newton_steps(
        np.ascontiguousarray(diag, dtype=float),
        np.ascontiguousarray(off, dtype=float),
        np.ascontiguousarray(grad, dtype=float),
    )


@njit(cache=True, nogil=True)
def _scratch(n):  # type: ignore[no-untyped-def]
    """Work arrays of one design: gradient, Hessian diagonal, pivots, ratios, step, trial point."""
    return np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)


@njit(cache=True, nogil=True)
def _warm_newton(  # type: ignore[no-untyped-def]
    theta,
    phi_el,
    field,
    joint,
    hm,
    hg,
    bending_diag,
    off,
    max_steps,
    full_step,
    armijo_step,
    converged_step,
):
    n_rows, n = theta.shape
    done = np.zeros(n_rows, dtype=np.bool_)
    grad, diag, piv, ratio, step, trial = _scratch(n)
    for r in range(n_rows):
        th = theta[r]
        ok = True
        for i in range(n):
            if not math.isfinite(th[i]):
                ok = False
        if not ok:
            continue
        f = field[r]
        ph = phi_el[r]
        for _ in range(max_steps):
            _gradient_hessian(th, ph, f, joint, hm, hg, bending_diag, grad, diag)
            if not _factor(diag, off, piv, ratio):
                break  # not positive definite: left to the elastica's own solver
            _descend(grad, piv, ratio, step)
            size = 0.0
            for i in range(n):
                size = max(size, abs(step[i]))
            full = size < full_step
            if not full and size < armijo_step:  # the line search's first trial: the full step
                slope = 0.0
                for i in range(n):
                    slope += grad[i] * step[i]
                    trial[i] = th[i] + step[i]
                e0 = _energy(th, ph, f, joint, hm, hg)
                e1 = _energy(trial, ph, f, joint, hm, hg)
                full = e1 <= e0 + 1e-4 * slope + 1e-15 * abs(e0)
            if not full:
                break
            for i in range(n):
                th[i] += step[i]  # the last step too: Newton leaves ~1e-14 rad after it
            if size <= converged_step:  # positive definite there: a stable minimum
                done[r] = True
                break
    return done


@njit(cache=True, nogil=True)
def _minimise(  # type: ignore[no-untyped-def]
    theta, phi_el, field, joint, hm, hg, bending_diag, off, max_iterations, step_tol, small_batch
):
    n_batch, n = theta.shape
    theta = theta.copy()
    converged = np.zeros(n_batch, dtype=np.bool_)
    pd_end = np.zeros(n_batch, dtype=np.bool_)
    iters = np.zeros(n_batch, dtype=np.int64)
    indefinite = np.zeros(n_batch, dtype=np.bool_)
    active = np.ones(n_batch, dtype=np.bool_)
    n_active = n_batch
    grad, diag, piv, ratio, step, trial = _scratch(n)
    for _ in range(max_iterations):
        if n_active == 0:
            break
        # newton_direction factorises each design (LAPACK) in a small batch, sweeps them together
        # (the modified solve throughout) in a larger one: the batch of this iteration decides
        small = n_active <= small_batch
        finished = 0
        for r in range(n_batch):
            if not active[r]:
                continue
            th = theta[r]
            ph = phi_el[r]
            f = field[r]
            _gradient_hessian(th, ph, f, joint, hm, hg, bending_diag, grad, diag)
            if small:
                pd = _factor(diag, off, piv, ratio)
                if pd:
                    _descend(grad, piv, ratio, step)
                else:
                    _modified_step(diag, off, grad, piv, step)
            else:
                pd = _modified_step(diag, off, grad, piv, step)
            iters[r] += 1
            if not pd:
                indefinite[r] = True
            size = 0.0
            for i in range(n):
                if not abs(step[i]) <= size:  # NaN propagates, as in numpy's max
                    size = abs(step[i])
            done = size <= step_tol
            alpha = min(1.0, 0.5 / max(size, 1e-300))
            if not (pd and size < 0.02) and not done:  # Armijo backtracking outside the quadratic regime
                e0 = _energy(th, ph, f, joint, hm, hg)
                slope = 0.0
                for i in range(n):
                    slope += grad[i] * step[i]
                for _ls in range(30):
                    for i in range(n):
                        trial[i] = th[i] + alpha * step[i]
                    e1 = _energy(trial, ph, f, joint, hm, hg)
                    if e1 <= e0 + 1e-4 * alpha * slope + 1e-15 * abs(e0):
                        break
                    alpha *= 0.5
            if done:
                converged[r] = True
                pd_end[r] = pd
                active[r] = False
                finished += 1
            else:
                for i in range(n):
                    th[i] = th[i] + alpha * step[i]
        n_active -= finished
    return theta, converged, pd_end, iters, indefinite


@njit(cache=True, nogil=True)
def _deflections(theta, h, weights, straight):  # type: ignore[no-untyped-def]
    """elastica.core_centroids of elastica.centreline, less the straight rod's, in their order of
    operations (running sums of the element ends, midpoints, each core's weighted sum in element order)."""
    n_rows, n = theta.shape
    k = weights.shape[0]
    dx = np.empty((n_rows, k))
    dy = np.empty((n_rows, k))
    cx = np.empty(k)
    cy = np.empty(k)
    for r in range(n_rows):
        cx[:] = 0.0
        cy[:] = 0.0
        x = 0.0
        y_sum = 0.0
        prev_x = 0.0
        prev_y = 0.0
        for i in range(n):
            x = x + h[i] * math.sin(theta[r, i])
            y_sum = y_sum + h[i] * math.cos(theta[r, i])
            y = -y_sum
            mid_x = 0.5 * (prev_x + x)
            mid_y = 0.5 * (prev_y + y)
            for c in range(k):
                cx[c] += mid_x * weights[c, i]
                cy[c] += mid_y * weights[c, i]
            prev_x = x
            prev_y = y
        for c in range(k):
            dx[r, c] = cx[c] - straight[c, 0]
            dy[r, c] = cy[c] - straight[c, 1]
    return dx, dy


def deflections(
    theta: np.ndarray, lengths_m: np.ndarray, weights: np.ndarray, straight: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The core centroids' deflections dx, dy (N, K) of the shapes ``theta`` (N, n): element lengths
    ``lengths_m``, each core's weights over the elements (K, n), the straight rod's centroids (K, 2)."""
    kernel: Any = _deflections
    return kernel(
        np.ascontiguousarray(theta, dtype=float),
        np.ascontiguousarray(lengths_m, dtype=float),
        np.ascontiguousarray(weights, dtype=float),
        np.ascontiguousarray(straight, dtype=float),
    )


def _mesh_arrays(mesh: Any) -> tuple[np.ndarray, ...]:
    """What the kernels take of a :class:`~tentacle_core.physics.elastica.RodMesh`: the joint
    stiffnesses, h m and h W per element, and the bending part of the Hessian (diagonal, off-diagonal)."""
    arrays = (
        mesh.joint_stiffness_n_m,
        mesh.magnetic_hm,
        mesh.gravity_hg,
        mesh.bending_diagonal,
        mesh.bending_offdiagonal,
    )
    return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)


def minimise(
    mesh: Any,
    theta: np.ndarray,
    phi_el: np.ndarray,
    field: np.ndarray,
    max_iterations: int,
    step_tol_rad: float,
    small_batch: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The elastica's Newton minimisation at a fixed field per design on ``mesh`` (a ``RodMesh``;
    ``elastica._minimise`` documents it); ``small_batch`` is ``newton_direction``'s switch from
    per-design factorisations to the modified solve."""
    kernel: Any = _minimise  # numba's dispatcher, typed: mypy cannot see the arguments it takes
    return kernel(
        np.ascontiguousarray(theta, dtype=float),
        np.ascontiguousarray(phi_el, dtype=float),
        np.ascontiguousarray(field, dtype=float),
        *_mesh_arrays(mesh),
        int(max_iterations),
        float(step_tol_rad),
        int(small_batch),
    )


def warm_newton(
    mesh: Any,
    theta: np.ndarray,
    phi_el: np.ndarray,
    field: np.ndarray,
    max_steps: int,
    full_step_rad: float,
    armijo_step_rad: float,
    converged_step_rad: float,
) -> np.ndarray:
    """Newton steps on each row of ``theta`` (N, n) on ``mesh`` (a ``RodMesh``), in place; True where
    it arrived at a stable minimum.

    A row stops (not arrived) at its first step that is not positive definite, or longer than
    ``full_step_rad`` and either longer than ``armijo_step_rad`` or not lowering the energy enough;
    rows with a non-finite angle are not touched. ``field`` (N,) is the strength of each row.
    """
    kernel: Any = _warm_newton
    return np.asarray(
        kernel(
            theta,
            np.ascontiguousarray(phi_el, dtype=float),
            np.ascontiguousarray(field, dtype=float),
            *_mesh_arrays(mesh),
            int(max_steps),
            float(full_step_rad),
            float(armijo_step_rad),
            float(converged_step_rad),
        )
    )
