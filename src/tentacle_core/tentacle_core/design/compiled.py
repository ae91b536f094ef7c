"""The design solver's small inner loops, compiled (numba): the surrogate's forward pass with its
Jacobian, the Marquardt step of the batched LM and the whole LM on the surrogate, the starts'
distances to the dataset and the greedy pick of distinct grid starts, and three loops of the robust
design: the response of each candidate's shape to its magnetisation angles (the implicit function
theorem on its tridiagonal Hessian), its shapes carried onto the meshes of tentacles made with other
core lengths, and the summaries of the made tentacles' errors.

A design request calls each a few dozen times, mostly on a handful of starts. With numpy each call
was tens of array operations of a few microseconds each, whatever the batch: more than the
arithmetic. Compiled, the elementwise work is loops and the network's products are BLAS calls
(``np.dot``), so a call costs about its arithmetic. Each does numpy's operations in numpy's order
(the callers document what they compute; ``test_surrogate.py`` checks the Jacobian against torch's
autograd). The first call in a fresh checkout compiles (a few seconds) and caches the machine code
beside this file; later processes load it (``DesignSolver.warm_up`` does so before the first request).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit

from tentacle_core.physics.elastica_newton import factor_positive, solve_factored


# -- the surrogate: SiLU MLP on (cos, sin) features, forward-mode Jacobian -------------------------
@njit(cache=True, nogil=True)
def _forward(phi, weights, biases, scale, with_jacobian):  # type: ignore[no-untyped-def]
    n, k = phi.shape
    h = np.empty((n, 2 * k))
    # d (layer input) / d phi: row r k + j holds the derivative of row r by angle j
    tangent = np.zeros((n * k, 2 * k))
    for r in range(n):
        for j in range(k):
            c, s = math.cos(phi[r, j]), math.sin(phi[r, j])
            h[r, 2 * j], h[r, 2 * j + 1] = c, s
            tangent[r * k + j, 2 * j], tangent[r * k + j, 2 * j + 1] = -s, c
    last = len(weights) - 1
    for i in range(last + 1):
        w, b = weights[i], biases[i]
        z = np.dot(h, w.T)
        for r in range(n):
            for o in range(z.shape[1]):
                z[r, o] += b[o]
        if with_jacobian:
            tangent = np.dot(tangent, w.T)
        if i == last:
            h = z
            break
        h = np.empty_like(z)
        for r in range(n):
            for o in range(z.shape[1]):
                sig = 1.0 / (1.0 + math.exp(-z[r, o]))
                h[r, o] = z[r, o] * sig
                if with_jacobian:
                    slope = sig * (1.0 + z[r, o] * (1.0 - sig))
                    for j in range(k):
                        tangent[r * k + j, o] *= slope
    n_out = h.shape[1]
    out = np.empty((n, n_out))
    jac = np.empty((n, n_out, k) if with_jacobian else (0, n_out, k))
    for r in range(n):
        for o in range(n_out):
            out[r, o] = h[r, o] * scale[o]
            if with_jacobian:
                for j in range(k):
                    jac[r, o, j] = tangent[r * k + j, o] * scale[o]
    return out, jac


def weights_of(layers: list[tuple[np.ndarray, np.ndarray]]) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """The (weights, biases) of ``layers`` as :func:`forward` takes them (made once per network)."""
    return (
        tuple(np.ascontiguousarray(w, dtype=float) for w, _ in layers),
        tuple(np.ascontiguousarray(b, dtype=float) for _, b in layers),
    )


def forward(
    phi: np.ndarray,
    weights: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]],
    scale: np.ndarray,
    with_jacobian: bool,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, K) angles through the SiLU MLP of ``weights`` (:func:`weights_of`; the last layer linear)
    to (N, 2K) outputs times ``scale``, and if asked the (N, 2K, K) Jacobian."""
    out, jac = _forward(
        np.ascontiguousarray(phi, dtype=float),
        weights[0],
        weights[1],
        np.ascontiguousarray(scale, dtype=float),
        bool(with_jacobian),
    )
    return out, (jac if with_jacobian else None)


# -- the Marquardt step of levenberg_marquardt.damped_step ---------------------------------------
@njit(cache=True, nogil=True)
def _damped_row(jac, res, mu, max_step, out, a, rhs):  # type: ignore[no-untyped-def]
    """One start's step -(J^T J + mu (diag(J^T J) + floor))^-1 J^T r into ``out``, clipped."""
    m, k = jac.shape
    largest = 0.0
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for q in range(m):
                acc += jac[q, i] * jac[q, j]
            a[i, j] = acc
        largest = max(largest, a[i, i])
        acc = 0.0
        for q in range(m):
            acc += jac[q, i] * res[q]
        rhs[i] = acc
    floor = 1e-12 * largest + 1e-30
    for i in range(k):
        a[i, i] += mu * (a[i, i] + floor)
    # Gaussian elimination with partial pivoting (LAPACK's gesv, unblocked)
    for c in range(k):
        p = c
        for i in range(c + 1, k):
            if abs(a[i, c]) > abs(a[p, c]):
                p = i
        if p != c:
            for j in range(k):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            rhs[c], rhs[p] = rhs[p], rhs[c]
        for i in range(c + 1, k):
            f = a[i, c] / a[c, c]
            for j in range(c, k):
                a[i, j] -= f * a[c, j]
            rhs[i] -= f * rhs[c]
    norm = 0.0
    for i in range(k - 1, -1, -1):
        acc = rhs[i]
        for j in range(i + 1, k):
            acc -= a[i, j] * out[j]
        out[i] = acc / a[i, i]
    for i in range(k):
        out[i] = -out[i]
        norm = max(norm, abs(out[i]))
    scale = min(1.0, max_step / max(norm, 1e-300))
    for i in range(k):
        out[i] *= scale


@njit(cache=True, nogil=True)
def _damped_steps(jac, res, mu, max_step):  # type: ignore[no-untyped-def]
    s, m, k = jac.shape
    out = np.empty((s, k))
    a = np.empty((k, k))
    rhs = np.empty(k)
    for r in range(s):
        _damped_row(jac[r], res[r], mu[r], max_step, out[r], a, rhs)
    return out


def damped_steps(jac: np.ndarray, res: np.ndarray, mu: np.ndarray, max_step: float) -> np.ndarray:
    """Marquardt steps -(J^T J + mu (diag(J^T J) + floor))^-1 J^T r, (S, K), each clipped to
    ``max_step`` in its largest angle (``jac`` (S, M, K), ``res`` (S, M), ``mu`` (S,))."""
    return _damped_steps(
        np.ascontiguousarray(jac, dtype=float),
        np.ascontiguousarray(res, dtype=float),
        np.ascontiguousarray(mu, dtype=float),
        float(max_step),
    )


# -- the bookkeeping of levenberg_marquardt.surrogate_lm's iterations -------------------------------
@njit(cache=True, nogil=True)
def _nan_max_abs(row):  # type: ignore[no-untyped-def]
    """max |row| with NaN propagating, as numpy's max."""
    out = 0.0
    for x in row:
        if not abs(x) <= out:
            out = abs(x)
    return out


@njit(cache=True, nogil=True)
def _lm_propose(phi, r, jac, mu, moving, budget, it, tol, max_step, step_tol):  # type: ignore[no-untyped-def]
    s, k = phi.shape
    idx = np.empty(s, dtype=np.int64)
    trial = np.empty((s, k))
    step = np.empty(k)
    a = np.empty((k, k))
    rhs = np.empty(k)
    count = 0
    for row in range(s):
        if moving[row] and not (_nan_max_abs(r[row]) > tol[row] and budget[row] > it):
            moving[row] = False
    for row in range(s):
        if not moving[row]:
            continue
        _damped_row(jac[row], r[row], mu[row], max_step, step, a, rhs)
        if _nan_max_abs(step) < step_tol:  # at a local minimum
            moving[row] = False
            continue
        idx[count] = row
        for j in range(k):
            trial[count, j] = phi[row, j] + step[j]
        count += 1
    return idx[:count], trial[:count]


@njit(cache=True, nogil=True)
def _lm_accept(phi, r, jac, cost, mu, moving, idx, trial, r_t, jac_t, stall_rel, stuck_mu):  # type: ignore[no-untyped-def]
    for i in range(idx.size):
        row = idx[i]
        cost_t = 0.0
        for q in range(r_t.shape[1]):
            cost_t += r_t[i, q] * r_t[i, q]
        ok = cost_t < cost[row]
        if stall_rel > 0.0:  # crawling (an accepted step that barely helps) or stuck (damping run away)
            crawl = ok and cost[row] - cost_t <= stall_rel * cost[row]
            stuck = not ok and mu[row] * 10.0 >= stuck_mu
            if crawl or stuck:
                moving[row] = False
        if ok:
            phi[row] = trial[i]
            r[row] = r_t[i]
            jac[row] = jac_t[i]
            cost[row] = cost_t
        mu[row] = min(max(mu[row] * 0.3 if ok else mu[row] * 10.0, 1e-9), 1e9)


def lm_propose(
    phi: np.ndarray,
    r: np.ndarray,
    jac: np.ndarray,
    mu: np.ndarray,
    moving: np.ndarray,
    budget: np.ndarray,
    it: int,
    tol: np.ndarray,
    max_step: float,
    step_tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One LM iteration's proposals: starts still moving (max |r| above ``tol``, iterations left,
    ``moving`` updated in place) whose Marquardt step is not below ``step_tol``; their indices and
    trial points."""
    return _lm_propose(phi, r, jac, mu, moving, budget, int(it), tol, float(max_step), float(step_tol))


def lm_accept(
    phi: np.ndarray,
    r: np.ndarray,
    jac: np.ndarray,
    cost: np.ndarray,
    mu: np.ndarray,
    moving: np.ndarray,
    idx: np.ndarray,
    trial: np.ndarray,
    r_t: np.ndarray,
    jac_t: np.ndarray,
    stall_rel: float,
    stuck_mu: float,
) -> None:
    """The trials' verdicts, in place: a lower cost is taken (and the damping lowered), a higher one
    raises the damping; with ``stall_rel`` a crawling or stuck start stops."""
    _lm_accept(
        phi,
        r,
        jac,
        cost,
        mu,
        moving,
        idx,
        np.ascontiguousarray(trial, dtype=float),
        np.ascontiguousarray(r_t, dtype=float),
        np.ascontiguousarray(jac_t, dtype=float),
        float(stall_rel),
        float(stuck_mu),
    )


@njit(cache=True, nogil=True)
def _residuals(phi, rows, d, weights, biases, scale):  # type: ignore[no-untyped-def]
    """The surrogate's dx at ``phi`` minus the requests ``d[rows]``, and its Jacobian."""
    out, full = _forward(phi, weights, biases, scale, True)
    s, k = phi.shape
    r = np.empty((s, k))
    jac = np.empty((s, k, k))
    for i in range(s):
        for q in range(k):
            r[i, q] = out[i, q] - d[rows[i], q]
            for j in range(k):
                jac[i, q, j] = full[i, q, j]
    return r, jac


@njit(cache=True, nogil=True)
def _surrogate_lm(phi, d, weights, biases, scale, iterations, budget, tol, max_step, step_tol, stall_rel, stuck_mu):  # type: ignore[no-untyped-def]
    s = phi.shape[0]
    r, jac = _residuals(phi, np.arange(s), d, weights, biases, scale)
    cost = np.empty(s)
    for i in range(s):
        total = 0.0
        for q in range(r.shape[1]):
            total += r[i, q] * r[i, q]
        cost[i] = total
    mu = np.full(s, 1e-3)
    moving = np.ones(s, dtype=np.bool_)
    for it in range(iterations):
        idx, trial = _lm_propose(phi, r, jac, mu, moving, budget, it, tol, max_step, step_tol)
        if idx.size == 0:
            break
        r_t, jac_t = _residuals(trial, idx, d, weights, biases, scale)
        _lm_accept(phi, r, jac, cost, mu, moving, idx, trial, r_t, jac_t, stall_rel, stuck_mu)
    return r


def surrogate_lm(
    phi: np.ndarray,
    desired: np.ndarray,
    weights: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]],
    scale: np.ndarray,
    iterations: int,
    budget: np.ndarray,
    tol: np.ndarray,
    max_step: float,
    step_tol: float,
    stall_rel: float,
    stuck_mu: float,
) -> np.ndarray:
    """The whole of ``levenberg_marquardt.surrogate_lm`` (its dx residual) on the network of
    ``weights`` (:func:`forward`'s), in one call: ``phi`` (S, K) refined in place towards ``desired``
    (S, K); the residuals at the end. The same steps as :func:`lm_propose` and :func:`lm_accept`
    with the evaluations between them, without a return to Python per iteration."""
    return _surrogate_lm(
        phi,
        np.ascontiguousarray(desired, dtype=float),
        weights[0],
        weights[1],
        np.ascontiguousarray(scale, dtype=float),
        int(iterations),
        budget,
        tol,
        float(max_step),
        float(step_tol),
        float(stall_rel),
        float(stuck_mu),
    )


# -- robust._summaries: the raw MAPE of made tentacles, its quantiles and the shapes' spread --------
# typed: numba's cache of a recursive function inferred from its calls crashes the next process
@njit("float64(float64[::1], int64, int64)", cache=True, nogil=True)
def _pairwise_sum(a, lo, n):  # type: ignore[no-untyped-def]
    """numpy's sum of ``a[lo:lo + n]`` in its order (pairwise: eight accumulators, blocks of 128)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    if n <= 128:
        r = a[lo : lo + 8].copy()
        i = 8
        while i < n - (n % 8):
            for j in range(8):
                r[j] += a[lo + i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            res += a[lo + i]
            i += 1
        return res
    half = n // 2
    half -= half % 8
    return _pairwise_sum(a, lo, half) + _pairwise_sum(a, lo + half, n - half)


@njit(cache=True, nogil=True)
def _quantiles(values, q, out):  # type: ignore[no-untyped-def]
    """np.quantile(values, q) (its linear method), into ``out``."""
    n = values.size
    for i in range(n):
        if np.isnan(values[i]):  # numpy's answer for a column that holds NaN
            for t in range(q.size):
                out[t] = values[i]
            return
    kth = np.empty(2 * q.size, dtype=np.int64)
    for t in range(q.size):
        below = min(int(math.floor((n - 1) * q[t])), n - 1)
        kth[2 * t], kth[2 * t + 1] = below, min(below + 1, n - 1)
    ordered = np.partition(values, kth)
    for t in range(q.size):
        virtual = (n - 1) * q[t]
        below = math.floor(virtual)
        if virtual >= n - 1:
            a = b = ordered[n - 1]
        else:
            a, b = ordered[int(below)], ordered[int(below) + 1]
        gamma = virtual - below
        diff = b - a
        out[t] = b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma


@njit(cache=True, nogil=True)
def _error_summaries(made, desired, q):  # type: ignore[no-untyped-def]
    c, draws, s, k = made.shape
    flat = desired.ravel().copy()
    size = np.abs(flat)
    whole_size = max(_pairwise_sum(size, 0, s * k), 1e-300)
    shape_size = np.empty(s)
    for j in range(s):
        shape_size[j] = max(_pairwise_sum(size, j * k, k), 1e-300)
    q_whole = np.empty((q.size, c))
    q_shape = np.empty((q.size, c, s))
    sigma = np.empty((c, s, k))
    mape = np.empty((s + 1, draws))  # per shape, then the whole
    miss = np.empty(s * k)
    got = np.empty(q.size)
    for i in range(c):
        for d in range(draws):
            for j in range(s):
                for m in range(k):
                    miss[j * k + m] = abs(made[i, d, j, m] - flat[j * k + m])
            for j in range(s):
                mape[j, d] = _pairwise_sum(miss, j * k, k) / shape_size[j]
            mape[s, d] = _pairwise_sum(miss, 0, s * k) / whole_size
        for j in range(s + 1):
            _quantiles(mape[j], q, got)
            for t in range(q.size):
                if j < s:
                    q_shape[t, i, j] = got[t]
                else:
                    q_whole[t, i] = got[t]
        for j in range(s):  # np.std over the draws: a running sum in their order
            for m in range(k):
                total = 0.0
                for d in range(draws):
                    total += made[i, d, j, m]
                mean = total / draws
                squares = 0.0
                for d in range(draws):
                    x = made[i, d, j, m] - mean
                    squares += x * x
                sigma[i, j, m] = math.sqrt(squares / draws)
    return q_whole, q_shape, sigma


def error_summaries(
    made_dx: np.ndarray, desired_dx: np.ndarray, quantiles: Sequence[float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For made shapes ``made_dx`` (C, draws, S, K) of requests ``desired_dx`` (S, K): the quantiles of
    each candidate's raw MAPE over the draws, the whole request's (len(q), C) and each shape's
    (len(q), C, S), and the shapes' standard deviation over the draws (C, S, K). numpy's arithmetic
    in numpy's order (``robust.raw_mape``, ``np.quantile``, ``np.std``): the same numbers to the bit."""
    return _error_summaries(
        np.ascontiguousarray(made_dx, dtype=float),
        np.ascontiguousarray(desired_dx, dtype=float),
        np.asarray(quantiles, dtype=float),
    )


# -- inverse.distinct_rows: greedy, in order ------------------------------------------------------
@njit(cache=True, nogil=True)
def _distinct(phi, separation, n, finite):  # type: ignore[no-untyped-def]
    rows, k = phi.shape
    left = np.ones(rows, dtype=np.bool_)
    picked = np.empty(min(n, rows), dtype=np.int64)
    count = 0
    for first in range(rows):
        if count >= n:
            break
        if not left[first]:
            continue
        picked[count] = first
        count += 1
        for r in range(first + 1, rows):
            if left[r]:
                gap = 0.0
                for j in range(k):
                    d = abs((phi[r, j] - phi[first, j] + math.pi) % (2 * math.pi) - math.pi)
                    if not d <= gap:  # NaN propagates, as in numpy's max
                        gap = d
                        if finite and gap > separation:  # far enough already: the rest cannot undo it
                            break
                if not gap > separation:
                    left[r] = False
    return picked[:count]


def distinct_indices(phi: np.ndarray, separation_rad: float, n: int) -> np.ndarray:
    """Indices of the first ``n`` rows of ``phi`` that are farther than ``separation_rad`` (largest
    angle on the circle) from every row picked before them."""
    phi = np.ascontiguousarray(phi, dtype=float)
    return _distinct(phi, float(separation_rad), int(n), bool(np.isfinite(phi).all()))


# -- inverse._starts: the dataset's designs nearest a request -------------------------------------
@njit(cache=True, nogil=True)
def _squared_distances(points, target):  # type: ignore[no-untyped-def]
    rows, k = points.shape
    out = np.empty(rows)
    for r in range(rows):
        acc = 0.0
        for j in range(k):
            d = points[r, j] - target[j]
            acc = d * d if j == 0 else acc + d * d
        out[r] = acc
    return out


def squared_distances(points: np.ndarray, target: np.ndarray) -> np.ndarray:
    """sum_j (points[:, j] - target[j])^2, (N,), summed in order as numpy sums a short last axis."""
    return _squared_distances(np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(target, dtype=float))


# -- robust.angle_response: the implicit-function response of each design, per candidate ----------
@njit(cache=True, nogil=True)
def _angle_derivatives(theta, phi_el, strength, hm, hg, bending_diag, off, segment, k, sigma):  # type: ignore[no-untyped-def]
    c, n = theta.shape
    first = np.zeros((c, n, k))
    second = np.zeros((c, n, k))
    stable = np.ones(c, dtype=np.bool_)
    diag = np.empty(n)
    mag_sin = np.empty(n)
    piv = np.empty(n)
    ratio = np.empty(n)
    away = np.empty(n)
    for r in range(c):
        for i in range(n):
            psi = theta[r, i] + phi_el[r, i]
            mag = strength * hm[i]
            mag_cos = mag * math.cos(psi)
            mag_sin[i] = mag * math.sin(psi)
            diag[i] = bending_diag[i] + mag_cos + hg[i] * math.cos(theta[r, i])
            for col in range(k):
                first[r, i, col] = -mag_cos * (1.0 if segment[i] == col else 0.0)
        if not factor_positive(diag, off, piv, ratio):
            stable[r] = False
            first[r] = 0.0
            continue
        for col in range(k):
            solve_factored(piv, ratio, first[r, :, col])
        for i in range(n):
            grav_sin = hg[i] * math.sin(theta[r, i])
            for col in range(k):
                f = first[r, i, col]
                moved = f + (1.0 if segment[i] == col else 0.0)
                second[r, i, col] = -(-mag_sin[i] * (moved * moved) - grav_sin * (f * f))
        for col in range(k):
            solve_factored(piv, ratio, second[r, :, col])
        for sign in (1.0, -1.0):  # the Hessian at the shapes one sigma away (one column per angle)
            for col in range(k):
                for i in range(n):
                    shifted = theta[r, i] + sign * sigma * first[r, i, col] + 0.5 * sigma**2 * second[r, i, col]
                    on_core = 1.0 if segment[i] == col else 0.0
                    field_part = strength * hm[i] * math.cos(shifted + phi_el[r, i] + sign * sigma * on_core)
                    away[i] = bending_diag[i] + field_part + hg[i] * math.cos(shifted)
                if not factor_positive(away, off, piv, ratio):
                    stable[r] = False
    return first, second, stable


def angle_derivatives(
    mesh: Any, theta: np.ndarray, phi_el: np.ndarray, strength_tesla: float, n_segments: int, sigma_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each design's equilibrium ``theta`` (C, n) on ``mesh`` (a ``RodMesh``) with element
    magnetisation angles ``phi_el`` at a one-axis field: the first and second derivatives of the
    element angles by each core's magnetisation angle, (C, n, K) each
    (:func:`~tentacle_core.design.robust.angle_response` derives them), and (C,) whether the Hessian
    is positive definite at the design and at the shapes one ``sigma_rad`` away on either side.
    A design whose own Hessian is not positive definite gets zeros."""
    kernel: Any = _angle_derivatives
    return kernel(
        np.ascontiguousarray(theta, dtype=float),
        np.ascontiguousarray(phi_el, dtype=float),
        float(strength_tesla),
        np.ascontiguousarray(mesh.magnetic_hm, dtype=float),
        np.ascontiguousarray(mesh.gravity_hg, dtype=float),
        np.ascontiguousarray(mesh.bending_diagonal, dtype=float),
        np.ascontiguousarray(mesh.bending_offdiagonal, dtype=float),
        np.ascontiguousarray(mesh.segment, dtype=np.int64),
        int(n_segments),
        float(sigma_rad),
    )


# -- robust._on_mesh: shapes carried from one mesh to another ---------------------------------------
@njit(cache=True, nogil=True)
def _carried(theta, edges_from, edges_to):  # type: ignore[no-untyped-def]
    if edges_from.size == edges_to.size:  # np.allclose's test: the same mesh, nothing to carry
        same = True
        for i in range(edges_to.size):
            if not abs(edges_from[i] - edges_to[i]) <= 1e-8 + 1e-5 * abs(edges_to[i]):
                same = False
                break
        if same:
            return theta.copy()
    rows, n_from = theta.shape
    n_to = edges_to.size - 1
    mid_from = 0.5 * (edges_from[1:] + edges_from[:-1])
    out = np.empty((rows, n_to))
    for q in range(n_to):
        x = 0.5 * (edges_to[q + 1] + edges_to[q])
        if x <= mid_from[0] or x >= mid_from[n_from - 1]:  # np.interp holds the end values
            end = 0 if x <= mid_from[0] else n_from - 1
            for r in range(rows):
                out[r, q] = theta[r, end]
            continue
        lo, hi = 0, n_from - 1  # mid_from[lo] <= x < mid_from[hi]
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if mid_from[mid] <= x:
                lo = mid
            else:
                hi = mid
        for r in range(rows):  # np.interp's arithmetic: fp[j] + slope (x - xp[j])
            slope = (theta[r, lo + 1] - theta[r, lo]) / (mid_from[lo + 1] - mid_from[lo])
            out[r, q] = slope * (x - mid_from[lo]) + theta[r, lo]
    return out


def carried(theta: np.ndarray, edges_from: np.ndarray, edges_to: np.ndarray) -> np.ndarray:
    """Element angles ``theta`` (N, n) on the mesh of ``edges_from`` carried to the mesh of
    ``edges_to``: ``np.interp`` in arc length between element midpoints, row by row (ends held);
    a copy when the meshes are the same (``np.allclose``)."""
    kernel: Any = _carried
    return kernel(
        np.ascontiguousarray(theta, dtype=float),
        np.ascontiguousarray(edges_from, dtype=float),
        np.ascontiguousarray(edges_to, dtype=float),
    )
