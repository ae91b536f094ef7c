"""The design solver's compiled loops against plain numpy (LAPACK) and a loop written out in Python."""

import math

import numpy as np
import torch

from tentacle_core.design.compiled import (
    angle_derivatives,
    carried,
    damped_steps,
    distinct_indices,
    squared_distances,
)
from tentacle_core.design.robust import ShapePair, solve_designs
from tentacle_core.design.surrogate import ForwardNet, Surrogate
from tentacle_core.physics.elastica import build_mesh, element_angles, gradient_hessian
from tentacle_core.scene import load_scene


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
    # with a NaN angle, each angle's gap counts in turn (a NaN one is replaced by the next): no shortcut
    phi[7, 1] = phi[40, 2] = math.nan
    picked = []
    for i, row in enumerate(phi):
        far = True
        for j in picked:
            gap = 0.0
            for d in np.abs(np.mod(row - phi[j] + math.pi, 2 * math.pi) - math.pi):
                gap = d if not d <= gap else gap
            far &= bool(gap > separation)
        if far:
            picked.append(i)
    assert list(distinct_indices(phi, separation, 1000)) == picked


def test_squared_distances_are_numpys_sum():
    rng = np.random.default_rng(6)
    points = rng.normal(0.0, 1e-3, (5000, 3))
    target = rng.normal(0.0, 1e-3, 3)
    np.testing.assert_allclose(squared_distances(points, target), np.sum((points - target) ** 2, axis=1), rtol=1e-15)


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


class _StepByStep:
    """A surrogate's network seen only through dx_and_jacobian: the LM loop written in Python."""

    def __init__(self, surrogate: Surrogate) -> None:
        self.dx_and_jacobian = surrogate.dx_and_jacobian


def test_the_compiled_lm_loop_takes_the_python_loops_steps():
    """One compiled call for the whole LM on the trained network: the same phi and residuals, to the
    last bit, as the loop that returns to Python for each evaluation (budgets, tolerances, stalls)."""
    from tentacle_core.design.levenberg_marquardt import surrogate_lm

    torch.manual_seed(1)
    net = ForwardNet(3, hidden=(32, 32))
    surrogate = Surrogate(net, np.array([4e-3, 4e-3, 4e-3, 1e-3, 1e-3, 1e-3]), {"field_tesla": 0.005})
    rng = np.random.default_rng(5)
    starts = rng.uniform(0.0, 2 * math.pi, (40, 3))
    wanted = surrogate.predict(rng.uniform(0.0, 2 * math.pi, (40, 3)))[0]  # reachable, one per start
    budget = rng.integers(0, 31, 40)
    tol = rng.choice([0.0, 1e-7, 1e-5], 40)
    for kwargs in ({}, {"stall_rel": 1e-3, "step_tol_rad": 1e-6}):
        fused = surrogate_lm(surrogate, starts, wanted, 30, tol, iterations_per_start=budget, **kwargs)
        looped = surrogate_lm(_StepByStep(surrogate), starts, wanted, 30, tol, iterations_per_start=budget, **kwargs)
        np.testing.assert_array_equal(fused[0], looped[0])
        np.testing.assert_array_equal(fused[1], looped[1])
        assert np.any(fused[0] != starts)  # it moved
    one_request = surrogate_lm(surrogate, starts[:5], wanted[0], 30, 1e-9)  # one request for every start
    np.testing.assert_array_equal(
        one_request[0], surrogate_lm(_StepByStep(surrogate), starts[:5], wanted[0], 30, 1e-9)[0]
    )


def test_error_summaries_are_numpys_quantiles_and_spread_to_the_bit():
    """raw MAPE per shape and of the whole request, np.quantile's p50 and p90 over the draws and
    np.std: the numbers numpy gives, bit for bit (sums in numpy's pairwise order: 1 to 50 shapes), with
    unstable tentacles (inf) and a NaN shape among them."""
    from tentacle_core.design.compiled import error_summaries
    from tentacle_core.design.robust import raw_mape

    rng = np.random.default_rng(8)
    for c, draws, s in [(8, 500, 1), (3, 500, 2), (2, 48, 8), (1, 7, 3), (2, 40, 50)]:
        for case in range(4):
            desired = rng.normal(0.0, 2e-3, (s, 3)) * 10 ** rng.uniform(-2, 0, (s, 3))
            made = desired + rng.normal(0.0, 1e-4, (c, draws, s, 3)) * 10 ** rng.uniform(-2, 1)
            if case == 1:
                made[0, rng.integers(draws)] = np.inf  # a tentacle without a stable shape (Monte Carlo)
            if case == 2:
                made[c - 1, rng.integers(draws), 0, 1] = np.nan
            if case == 3:
                made[:, : draws // 2] = np.inf  # the median itself unstable
            per_shape = np.stack([raw_mape(made[:, :, j, :], desired[j]) for j in range(s)], axis=-1)
            whole = raw_mape(made.reshape(c, draws, -1), desired.ravel())
            with np.errstate(invalid="ignore"):
                want = np.quantile(np.concatenate([per_shape, whole[..., None]], axis=-1), [0.5, 0.9], axis=1)
                sigma = np.std(made, axis=1)
            got_whole, got_shape, got_sigma = error_summaries(made, desired, (0.5, 0.9))
            np.testing.assert_array_equal(got_whole, want[..., -1])
            np.testing.assert_array_equal(got_shape, want[..., :-1])
            np.testing.assert_array_equal(got_sigma, sigma)


def _dense(diag: np.ndarray, off: np.ndarray) -> np.ndarray:
    return np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)


def test_angle_derivatives_solve_the_implicit_function_equations():
    """theta' = -H^-1 dg/dphi_k and theta'' = -H^-1 r at equilibria, by dense solves; the stability
    flag is the sign of the dense Hessians' eigenvalues at the shapes one sigma away."""
    scene = load_scene()
    mesh = build_mesh(scene)
    rng = np.random.default_rng(4)
    phi = rng.uniform(0.0, 2 * math.pi, (6, 3))
    b, sigma = 0.006, 0.08
    theta = solve_designs(scene, phi, [ShapePair(np.zeros(3), b)]).theta[0]
    phi_el = element_angles(mesh, phi)
    first, second, stable = angle_derivatives(mesh, theta, phi_el, b, 3, sigma)
    member = (mesh.segment[:, None] == np.arange(3)[None, :]).astype(float)
    _, diag, off = gradient_hessian(mesh, theta, phi_el, np.full(6, b))
    for i in range(6):
        h = _dense(diag[i], off)
        psi = theta[i] + phi_el[i]
        want_first = np.linalg.solve(h, -(b * mesh.magnetic_hm * np.cos(psi))[:, None] * member)
        np.testing.assert_allclose(first[i], want_first, rtol=1e-8, atol=1e-12)
        r = -(b * mesh.magnetic_hm * np.sin(psi))[:, None] * (want_first + member) ** 2
        r -= (mesh.gravity_hg * np.sin(theta[i]))[:, None] * want_first**2
        np.testing.assert_allclose(second[i], np.linalg.solve(h, -r), rtol=1e-7, atol=1e-12)
        definite = True
        for sign in (1.0, -1.0):
            for col in range(3):
                shifted = theta[i] + sign * sigma * want_first[:, col] + 0.5 * sigma**2 * second[i][:, col]
                d = mesh.bending_diagonal + b * mesh.magnetic_hm * np.cos(
                    shifted + phi_el[i] + sign * sigma * member[:, col]
                )
                d += mesh.gravity_hg * np.cos(shifted)
                definite &= bool(np.linalg.eigvalsh(_dense(d, off)).min() > 0)
        assert stable[i] == definite
    assert stable.all()  # equilibria a few degrees from their neighbours' stability limits are rare


def test_angle_derivatives_of_an_unstable_shape_are_zero_and_flagged():
    mesh = build_mesh(load_scene())
    theta = np.zeros((2, mesh.n))
    phi_el = element_angles(mesh, np.array([[math.pi] * 3, [0.0] * 3]))  # magnetised against the field / along it
    first, second, stable = angle_derivatives(mesh, theta, phi_el, 0.5, 3, 0.05)
    assert list(stable) == [False, True]
    assert not first[0].any() and not second[0].any() and first[1].any()


def test_carried_angles_are_numpys_interp_row_by_row():
    rng = np.random.default_rng(2)
    for _ in range(200):
        edges_from = np.sort(np.concatenate([[0.0, 0.042], rng.uniform(0.0, 0.042, int(rng.integers(2, 50)))]))
        edges_to = np.sort(np.concatenate([[0.0, 0.042], rng.uniform(-0.002, 0.044, int(rng.integers(2, 50)))]))
        theta = rng.normal(0.0, 1.0, (int(rng.integers(1, 6)), edges_from.size - 1))
        mid_from, mid_to = 0.5 * (edges_from[1:] + edges_from[:-1]), 0.5 * (edges_to[1:] + edges_to[:-1])
        want = np.stack([np.interp(mid_to, mid_from, row) for row in theta])
        np.testing.assert_array_equal(carried(theta, edges_from, edges_to), want)
    same = carried(theta, edges_from, edges_from * (1 + 1e-9))  # np.allclose: the same mesh
    np.testing.assert_array_equal(same, theta)
    assert same is not theta
