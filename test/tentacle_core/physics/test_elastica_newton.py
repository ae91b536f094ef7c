"""The compiled Newton steps of the elastica against dense linear algebra (numpy's LAPACK)."""

import numpy as np

from tentacle_core.physics.elastica import _minimise, _Options, build_mesh, element_angles, gradient_hessian
from tentacle_core.physics.elastica_newton import newton_steps
from tentacle_core.scene import load_scene


def _dense(diag: np.ndarray, off: np.ndarray) -> np.ndarray:
    return np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)


def test_newton_steps_solve_each_positive_definite_hessian_and_flag_the_others():
    rng = np.random.default_rng(3)
    n = 40
    off = rng.normal(0.0, 1.0, n - 1)
    diag = np.abs(rng.normal(3.0, 1.0, (30, n))) + 2.0  # diagonally dominant: positive definite
    diag[::3, 7] = -5.0  # a negative pivot on the way: indefinite
    grad = rng.normal(0.0, 1.0, (30, n))
    step, pd = newton_steps(diag, off, grad)
    for j in range(30):
        hessian = _dense(diag[j], off)
        assert pd[j] == (np.linalg.eigvalsh(hessian).min() > 0)
        if pd[j]:
            np.testing.assert_allclose(step[j], -np.linalg.solve(hessian, grad[j]), rtol=1e-10, atol=1e-12)
        else:
            assert not np.any(step[j])


def test_the_minimiser_ends_at_a_stationary_point_whose_stability_it_reports():
    scene = load_scene()
    mesh = build_mesh(scene)
    rng = np.random.default_rng(4)
    for batch in (5, 40):  # per-design factorisations, then the modified solve of larger batches
        phi = rng.uniform(0.0, 2 * np.pi, (batch, scene.n_segments))
        phi_el = element_angles(mesh, phi)
        field = rng.uniform(0.002, 0.008, batch)
        theta, converged, pd_end, iters, _ = _minimise(mesh, np.zeros((batch, mesh.n)), phi_el, field, _Options())
        assert converged.mean() > 0.8 and np.all(iters >= 1)
        grad, diag, off = gradient_hessian(mesh, theta, phi_el, field)
        for j in np.flatnonzero(converged):
            scale = np.abs(mesh.joint_stiffness_n_m).max()
            assert np.abs(grad[j]).max() < 1e-6 * scale  # a Newton step below 1e-10 rad: g ~ H dtheta
            assert pd_end[j] == (np.linalg.eigvalsh(_dense(diag[j], off)).min() > 0)


def test_core_deflections_are_the_centroids_of_the_centreline():
    from tentacle_core.physics.elastica import centreline, core_centroids, core_deflections, straight_centroids

    scene = load_scene()
    mesh = build_mesh(scene)
    theta = np.random.default_rng(5).normal(0.0, 0.6, (25, mesh.n))
    dx, dy = core_deflections(mesh, theta, 3)
    want = core_centroids(mesh, centreline(mesh, theta), 3) - straight_centroids(mesh, 3)
    np.testing.assert_allclose(dx, want[..., 0], rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(dy, want[..., 1], rtol=1e-13, atol=1e-18)
    # a straight rod turned by alpha about the clamp: each centroid turns with it, at its arc midpoint
    alpha = 0.7
    dx, dy = core_deflections(mesh, np.full((1, mesh.n), alpha), 3)
    arc_mid = np.array([np.mean(b) for b in scene.segment_bounds_m()])
    np.testing.assert_allclose(dx[0], arc_mid * np.sin(alpha), rtol=1e-12)
    np.testing.assert_allclose(dy[0], arc_mid * (1.0 - np.cos(alpha)), rtol=1e-12)
