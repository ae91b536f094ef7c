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
