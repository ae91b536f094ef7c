"""Levenberg-Marquardt training of small torch networks (the paper's ``trainlm``, on torch).

The loss is 0.5 |r(theta)|^2 with r the stacked residuals of all training samples. Each epoch forms
the exact Jacobian J = dr/dtheta (per sample, ``vmap`` of ``torch.func.jacrev`` over the flattened
parameters), then tries
steps (J^T J + mu I) delta = -J^T r, raising mu by ``mu_increase`` until the loss falls and lowering
it by ``mu_decrease`` after a success, as MATLAB's trainlm does (mu starts at 1e-3, gives up above
1e10). Early stopping: training ends when the validation loss has risen ``max_fail`` epochs in a
row, and the best-validation parameters are restored.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, jacfwd, jacrev, vmap


@dataclass
class LMConfig:
    """Settings of :func:`train_lm` (defaults of MATLAB's trainlm)."""

    max_epochs: int = 300
    max_fail: int = 6
    mu_initial: float = 1e-3
    mu_decrease: float = 0.1
    mu_increase: float = 10.0
    mu_max: float = 1e10
    min_grad: float = 1e-10


@dataclass
class LMHistory:
    """What happened during training."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    mu: list[float] = field(default_factory=list)
    best_epoch: int = 0
    stop_reason: str = ""


def _flat(model: nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()])


def _unflatten(model: nn.Module, theta: torch.Tensor) -> dict[str, torch.Tensor]:
    out, i = {}, 0
    for name, p in model.named_parameters():
        out[name] = theta[i : i + p.numel()].view_as(p)
        i += p.numel()
    return out


def _assign(model: nn.Module, theta: torch.Tensor) -> None:
    with torch.no_grad():
        for name, value in _unflatten(model, theta).items():
            model.get_parameter(name).copy_(value)


def residual_function(model: nn.Module, x: torch.Tensor, y: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
    """r(theta) = model_theta(x) - y, flattened, as a function of the flat parameter vector.

    The function carries a ``jacobian(theta)`` attribute: the exact (N * outputs, parameters)
    Jacobian, built per sample (``vmap`` over samples of ``jacrev``), which costs a few batched
    backward passes instead of one per residual.
    """

    def r(theta: torch.Tensor) -> torch.Tensor:
        return (functional_call(model, _unflatten(model, theta), (x,)) - y).reshape(-1)

    def one(theta: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
        return functional_call(model, _unflatten(model, theta), (xi[None, :],))[0]

    per_sample = vmap(jacrev(one), in_dims=(None, 0))

    def jacobian(theta: torch.Tensor) -> torch.Tensor:
        return per_sample(theta, x).reshape(-1, theta.numel())

    r.jacobian = jacobian  # type: ignore[attr-defined]
    return r


def lm_step(
    residual: Callable[[torch.Tensor], torch.Tensor], theta: torch.Tensor, mu: float, config: LMConfig
) -> tuple[torch.Tensor, float, float, bool]:
    """One Levenberg-Marquardt epoch from ``theta``.

    Returns:
        (new theta, new loss 0.5|r|^2, new mu, whether a step was accepted). When no damping up to
        ``mu_max`` lowers the loss, theta is returned unchanged with accepted False.
    """
    r0 = residual(theta)
    loss0 = 0.5 * float(r0 @ r0)
    jac = residual.jacobian(theta) if hasattr(residual, "jacobian") else jacfwd(residual)(theta)
    grad = jac.T @ r0
    hess = jac.T @ jac
    eye = torch.eye(theta.numel(), dtype=theta.dtype)
    while mu <= config.mu_max:
        chol, info = torch.linalg.cholesky_ex(hess + mu * eye)
        if int(info) != 0:  # not positive definite at this damping: damp harder
            mu *= config.mu_increase
            continue
        delta = torch.cholesky_solve(-grad[:, None], chol)[:, 0]
        candidate = theta + delta
        r1 = residual(candidate)
        loss1 = 0.5 * float(r1 @ r1)
        if loss1 < loss0:
            return candidate, loss1, max(mu * config.mu_decrease, 1e-20), True
        mu *= config.mu_increase
    return theta, loss0, mu, False


def train_lm(
    model: nn.Module,
    x_train: torch.Tensor,
    y_train: torch.Tensor,
    x_val: torch.Tensor | None = None,
    y_val: torch.Tensor | None = None,
    config: LMConfig | None = None,
) -> LMHistory:
    """Train ``model`` in place by Levenberg-Marquardt with validation early stopping.

    Args:
        model: a small network (the Jacobian is residuals x parameters, kept in memory).
        x_train, y_train: training inputs and targets (float64 recommended).
        x_val, y_val: validation set for early stopping (None: no early stopping).
        config: the damping schedule and stopping rules.

    Returns:
        The loss history; the model holds the best-validation parameters.
    """
    config = config or LMConfig()
    history = LMHistory()
    residual = residual_function(model, x_train, y_train)
    val_residual = residual_function(model, x_val, y_val) if x_val is not None and y_val is not None else None
    theta = _flat(model)
    best_theta, best_val, fails, mu = theta.clone(), float("inf"), 0, config.mu_initial
    for epoch in range(config.max_epochs):
        theta, loss, mu, accepted = lm_step(residual, theta, mu, config)
        history.train_loss.append(loss)
        history.mu.append(mu)
        if val_residual is not None:
            with torch.no_grad():
                rv = val_residual(theta)
            val = 0.5 * float(rv @ rv)
            history.val_loss.append(val)
            if val < best_val:
                best_theta, best_val, fails, history.best_epoch = theta.clone(), val, 0, epoch
            else:
                fails += 1
                if fails >= config.max_fail:
                    history.stop_reason = f"validation loss rose {fails} epochs in a row"
                    break
        else:
            best_theta, history.best_epoch = theta.clone(), epoch
        if not accepted:
            history.stop_reason = f"mu exceeded {config.mu_max:g}"
            break
    else:
        history.stop_reason = f"max_epochs {config.max_epochs} reached"
    _assign(model, best_theta)
    return history


# -- batched LM on the design variables (the design solver's refinement steps) ---------------------
# numpy and compiled loops, not torch: these are 3x3 problems for a handful of starts, where torch's
# per-call overhead (and thread start-up on a shared machine) costs more than the arithmetic.
def damped_step(jac: np.ndarray, res: np.ndarray, mu: np.ndarray, max_step: float) -> np.ndarray:
    """Marquardt steps -(J^T J + mu diag(J^T J))^-1 J^T r for a batch (S, K, K), each clipped to ``max_step``
    (compiled: :func:`tentacle_core.design.compiled.damped_steps`)."""
    from tentacle_core.design.compiled import damped_steps

    return damped_steps(jac, res, mu, max_step)


def shape_residual(f: np.ndarray, d: np.ndarray, jac: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """r = s* f - d with s* = f.d / f.f (the paper's normalised shape error), and dr/dphi if ``jac``."""
    ff = np.maximum(np.sum(f * f, axis=-1, keepdims=True), 1e-300)
    fd = np.sum(f * d, axis=-1, keepdims=True)
    s = fd / ff
    r = s * f - d
    if jac is None:
        return r, None
    dfd = np.einsum("k,skj->sj", d, jac)
    dff = 2.0 * np.einsum("sk,skj->sj", f, jac)
    ds = (dfd * ff - fd * dff) / ff**2
    return r, f[:, :, None] * ds[:, None, :] + s[:, :, None] * jac


#: damping at which a surrogate LM start counts as stuck at its local minimum (steps 1e3 times shorter
#: than Gauss-Newton's have kept failing)
STUCK_MU = 1e3


def surrogate_lm(
    surrogate: Any,
    phi0: np.ndarray,
    desired_dx_m: np.ndarray,
    iterations: int = 30,
    tol_m: float | np.ndarray = 0.0,
    shape: bool = False,
    max_step_rad: float = 0.5,
    iterations_per_start: np.ndarray | None = None,
    step_tol_rad: float = 0.0,
    stall_rel: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Batched LM on the surrogate's dx: minimise |f(phi) - d| (or the shape residual) per start.

    Each start stops on its own once its max |residual| is below ``tol_m``, its step below
    ``step_tol_rad`` (it sits at a local minimum) or its iterations are spent; only the starts still
    moving are evaluated.

    Args:
        surrogate: an object with ``dx_and_jacobian(phi (S, K)) -> (dx (S, K), d dx / d phi (S, K, K))``.
        phi0: (S, K) starting designs.
        desired_dx_m: (K,) request, or (S, K): one per start (several requests refined at once).
        iterations: at most this many LM iterations.
        tol_m: a start stops once its max |residual| is below this (a number, or one per start).
        shape: minimise the scale-free residual s* f - d instead.
        max_step_rad: largest step in any angle.
        iterations_per_start: (S,) at most this many iterations for each start (capped by ``iterations``).
        step_tol_rad: a start whose Marquardt step is smaller than this in every angle stops.
        stall_rel: a start stops once an accepted step lowers its cost by less than this fraction,
            or its damping has grown to :data:`STUCK_MU` (steps keep failing: a local minimum).

    Returns:
        (phi (S, K), max |residual| per start in metres).
    """
    phi = np.array(phi0, dtype=float)
    d = np.asarray(desired_dx_m, dtype=float)
    d = np.broadcast_to(d, (phi.shape[0], d.shape[-1]))  # one request per start, or one for all
    if shape and np.ptp(d, axis=0).max(initial=0.0) > 0:
        raise ValueError("the shape residual takes one request for every start")

    def evaluate(p: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, jac = surrogate.dx_and_jacobian(p)
        if shape:
            return shape_residual(f, d[0], jac)  # type: ignore[return-value]
        return f - d[rows], jac

    from tentacle_core.design.compiled import lm_accept, lm_propose
    from tentacle_core.design.compiled import surrogate_lm as whole_lm

    budget = np.full(phi.shape[0], iterations) if iterations_per_start is None else np.asarray(iterations_per_start)
    budget = np.ascontiguousarray(budget, dtype=np.int64)
    tol = np.ascontiguousarray(np.broadcast_to(np.asarray(tol_m, dtype=float), (phi.shape[0],)))
    network = getattr(surrogate, "compiled_network", None)
    if network is not None and not shape:  # the trained network: the whole loop in one compiled call
        weights, scale = network()
        r = whole_lm(phi, d, weights, scale, iterations, budget, tol, max_step_rad, step_tol_rad, stall_rel, STUCK_MU)
        return phi, np.abs(r).max(axis=1)
    r, jac = evaluate(phi, np.arange(phi.shape[0]))
    r, jac = np.ascontiguousarray(r, dtype=float), np.ascontiguousarray(jac, dtype=float)
    cost = np.sum(r * r, axis=1)
    mu = np.full(phi.shape[0], 1e-3)
    moving = np.ones(phi.shape[0], dtype=bool)
    for it in range(iterations):  # the bookkeeping compiled (design/compiled.py), the evaluations here
        idx, trial = lm_propose(phi, r, jac, mu, moving, budget, it, tol, max_step_rad, step_tol_rad)
        if idx.size == 0:
            break
        r_t, jac_t = evaluate(trial, idx)
        lm_accept(phi, r, jac, cost, mu, moving, idx, trial, r_t, jac_t, stall_rel, STUCK_MU)
    return phi, np.abs(r).max(axis=1)


def physics_lm(
    physics: Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray, np.ndarray]],
    phi0: np.ndarray,
    desired_dx_m: np.ndarray,
    field_tesla: float,
    iterations: int = 4,
    fd_step_rad: float = 1e-3,
    tol_m: float | np.ndarray = 0.0,
    shape: bool = False,
    max_step_rad: float = 0.3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Batched LM on a physics model with forward-difference Jacobians.

    Each iteration makes one ``physics`` call on S (K + 1) designs: every trial point and its K
    perturbations, so that an accepted step already carries its Jacobian.

    Args:
        physics: ``(phi (N, K), field) -> (dx (N, K), dy (N, K), valid (N,))``.
        phi0: (S, K) starting designs.
        desired_dx_m: (K,) request, or (S, K): one per start (several requests refined at once).
        field_tesla: the field passed to ``physics``.
        iterations: at most this many steps.
        fd_step_rad: forward-difference step.
        tol_m: a start stops moving once its max |residual| is below this (a number, or one per start).
        shape: minimise the scale-free residual instead.

    Returns:
        (phi, dx, dy, valid) of the best verified point of each start.
    """
    phi = np.array(phi0, dtype=float)
    s, k = phi.shape
    d = np.asarray(desired_dx_m, dtype=float)

    def residual(dx: np.ndarray) -> np.ndarray:
        if not shape:
            return dx - d
        return shape_residual(dx, d)[0]

    def evaluate(p: np.ndarray) -> tuple[np.ndarray, ...]:
        batch = np.concatenate([p, *(p + fd_step_rad * np.eye(k)[j] for j in range(k))])
        dx, dy, valid = physics(batch, field_tesla)
        n = p.shape[0]
        r0 = residual(dx[:n])
        jac = np.stack([(residual(dx[(j + 1) * n : (j + 2) * n]) - r0) / fd_step_rad for j in range(k)], axis=-1)
        ok = valid[:n] & np.all(valid.reshape(k + 1, n), axis=0) & np.all(np.isfinite(jac), axis=(1, 2))
        return dx[:n], dy[:n], valid[:n], np.nan_to_num(jac), r0, ok

    dx, dy, valid, jac, r, jac_ok = evaluate(phi)
    cost = np.where(valid, np.sum(r * r, axis=1), np.inf)
    mu = np.full(s, 1e-3)
    for _ in range(iterations):
        active = valid & jac_ok & (np.max(np.abs(r), axis=1) > tol_m)
        if not np.any(active):
            break
        step = damped_step(jac, np.nan_to_num(r), mu, max_step_rad)
        trial = np.where(active[:, None], phi + step, phi)
        dx_t, dy_t, valid_t, jac_t, r_t, ok_t = evaluate(trial)
        cost_t = np.where(valid_t, np.sum(r_t * r_t, axis=1), np.inf)
        accept = active & (cost_t < cost)
        phi[accept], dx[accept], dy[accept], valid[accept] = trial[accept], dx_t[accept], dy_t[accept], valid_t[accept]
        jac[accept], r[accept], jac_ok[accept], cost[accept] = jac_t[accept], r_t[accept], ok_t[accept], cost_t[accept]
        mu = np.clip(np.where(accept, mu * 0.3, np.where(active, mu * 10.0, mu)), 1e-9, 1e9)
    return phi, dx, dy, valid
