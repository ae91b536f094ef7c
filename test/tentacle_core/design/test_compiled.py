"""The design solver's compiled loops against plain numpy (LAPACK) and a loop written out in Python."""

import math

import numpy as np
import torch

from tentacle_core.design.compiled import damped_steps, distinct_indices
from tentacle_core.design.surrogate import ForwardNet, Surrogate


def test_marquardt_steps_are_numpys_solve_clipped():
    rng = np.random.default_rng(0)
    jac = rng.normal(0.0, 1.0, (20, 3, 3))
    res = rng.normal(0.0, 1e-3, (20, 3))
    mu = 10.0 ** rng.uniform(-6, 2, 20)
    got = damped_steps(jac, res, mu, 0.05)
    jtj = np.swapaxes(jac, 1, 2) @ jac
    diag = np.diagonal(jtj, axis1=1, axis2=2)
    floor = 1e-12 * diag.max(axis=1, keepdims=True) + 1e-30
    a = jtj + np.eye(3) * (mu[:, None] * (diag + floor))[:, None, :]
    want = -np.linalg.solve(a, (np.swapaxes(jac, 1, 2) @ res[..., None]))[..., 0]
    want *= np.minimum(1.0, 0.05 / np.abs(want).max(axis=1, keepdims=True))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-16)
    assert np.abs(got).max() <= 0.05 + 1e-15


def test_distinct_rows_are_picked_greedily_in_order():
    rng = np.random.default_rng(1)
    phi = rng.uniform(0.0, 2 * math.pi, (300, 3))
    separation = math.radians(40.0)
    picked: list[int] = []
    for i, row in enumerate(phi):  # the rule, written out
        gaps = [np.max(np.abs(np.mod(row - phi[j] + math.pi, 2 * math.pi) - math.pi)) for j in picked]
        if all(g > separation for g in gaps):
            picked.append(i)
    assert list(distinct_indices(phi, separation, 1000)) == picked
    assert list(distinct_indices(phi, separation, 5)) == picked[:5]


def test_the_compiled_network_is_torchs():
    torch.manual_seed(0)
    net = ForwardNet(3, hidden=(32, 16))
    surrogate = Surrogate(net, np.array([1e-3, 2e-3, 3e-3, 1e-3, 1e-3, 1e-3]), {"field_tesla": 0.005})
    phi = np.random.default_rng(2).uniform(0.0, 2 * math.pi, (7, 3))
    dx, dy = surrogate.predict(phi)
    want = surrogate.torch_forward(torch.from_numpy(phi)).detach().numpy()
    np.testing.assert_allclose(np.concatenate([dx, dy], axis=1), want, rtol=1e-12, atol=1e-18)


class _Linear:
    """dx = A phi: the LM's exact answer is A^-1 d."""

    def __init__(self, a: np.ndarray) -> None:
        self.a = a

    def dx_and_jacobian(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        phi = np.atleast_2d(phi)
        return phi @ self.a.T, np.broadcast_to(self.a, (phi.shape[0], *self.a.shape)).copy()


def test_the_lm_reaches_a_linear_maps_answer_and_keeps_each_starts_budget():
    from tentacle_core.design.levenberg_marquardt import surrogate_lm

    rng = np.random.default_rng(3)
    a = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    want = np.array([0.2, -0.4, 0.1])
    starts = rng.uniform(-0.5, 0.5, (6, 3))
    budget = np.array([30, 30, 30, 30, 0, 0])  # the last two may not move
    phi, err = surrogate_lm(_Linear(a), starts, a @ want, 30, 1e-12, iterations_per_start=budget)
    np.testing.assert_allclose(phi[:4], np.broadcast_to(want, (4, 3)), atol=1e-9)
    assert np.all(err[:4] < 1e-11)
    np.testing.assert_array_equal(phi[4:], starts[4:])
