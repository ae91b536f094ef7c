"""The batched magnetic elastica: signs, convergence, buckling, branch switching and failure modes."""

import math

import numpy as np
import pytest

from tentacle_core.physics import InputError, get_model
from tentacle_core.physics.base import (
    STATUS_BRANCH_SWITCH,
    STATUS_NOT_CONVERGED,
    STATUS_OK,
)
from tentacle_core.physics.elastica import (
    MODEL,
    build_mesh,
    element_angles,
    energy,
    gradient_hessian,
    lowest_mode,
    straight_buckling_field,
)
from tentacle_core.scene import load_scene


@pytest.fixture(scope="module")
def scene():
    return load_scene()


def test_registry_returns_elastica():
    assert get_model("elastica") is MODEL and MODEL.name == "elastica"


def test_sanity_phi_90_bends_every_segment_towards_minus_x(scene):
    r = MODEL.solve(scene, np.radians([90, 90, 90]), 0.005)
    assert r.valid and r.status == STATUS_OK
    assert np.all(r.dx_m < -1e-4)
    assert r.dx_m[2] < r.dx_m[1] < r.dx_m[0]  # further from the clamp, further out
    assert np.all(r.dy_m > 0)  # the bent rod rises (inextensible)


def test_mirrored_design_gives_the_mirrored_pose(scene):
    """phi -> -phi mirrors the pose about the y axis (x -> -x, y unchanged)."""
    a = MODEL.solve(scene, np.radians([90, 45, -30]), 0.005)
    b = MODEL.solve(scene, np.radians([-90, -45, 30]), 0.005)
    np.testing.assert_allclose(a.dx_m, -b.dx_m, atol=1e-12)
    np.testing.assert_allclose(a.dy_m, b.dy_m, atol=1e-12)


def test_gradient_and_hessian_match_finite_differences(scene):
    mesh = build_mesh(scene, 12)
    rng = np.random.default_rng(1)
    theta = rng.normal(0, 0.5, (2, mesh.n))
    phi_el = element_angles(mesh, rng.uniform(-3, 3, (2, 3)))
    field = np.array([0.005, -0.003])
    grad, diag, off = gradient_hessian(mesh, theta, phi_el, field)
    eps = 1e-6
    for i in (0, 5, mesh.n - 1):
        tp, tm = theta.copy(), theta.copy()
        tp[:, i] += eps
        tm[:, i] -= eps
        fd = (energy(mesh, tp, phi_el, field) - energy(mesh, tm, phi_el, field)) / (2 * eps)
        np.testing.assert_allclose(grad[:, i], fd, rtol=1e-6, atol=1e-14)
        gp = gradient_hessian(mesh, tp, phi_el, field)[0]
        gm = gradient_hessian(mesh, tm, phi_el, field)[0]
        np.testing.assert_allclose(diag[:, i], (gp[:, i] - gm[:, i]) / (2 * eps), rtol=1e-5, atol=1e-12)
        if i + 1 < mesh.n:
            np.testing.assert_allclose(off[i], (gp[:, i + 1] - gm[:, i + 1]) / (2 * eps), rtol=1e-5)


def test_batch_equals_single_solves(scene):
    phi = np.radians([[90, 90, 90], [45, -90, 135], [165, 170, 175], [0, 0, 0]])
    batch = MODEL.solve_batch(scene, phi, 0.005)
    for j, p in enumerate(phi):
        single = MODEL.solve(scene, p, 0.005)
        np.testing.assert_allclose(batch.dx_m[j], single.dx_m, atol=1e-12)
    assert batch.converged.all() and batch.stable.all()


def test_second_order_convergence_in_elements(scene):
    phi = np.radians([45, -90, 135])
    dx = [MODEL.solve(scene, phi, 0.005, n_elements=n).dx_m for n in (24, 48, 96)]
    ratio = np.abs(dx[0] - dx[1]).max() / np.abs(dx[1] - dx[2]).max()
    assert 3.5 < ratio < 4.5  # O(h^2)


def test_warm_start_reproduces_the_continuation(scene):
    phi = np.radians([[30, 60, 120], [-150, 10, 80]])
    cold = MODEL.solve_batch(scene, phi, 0.005)
    near = MODEL.solve_batch(scene, phi + 0.01, 0.005)
    warm = MODEL.solve_batch(scene, phi + 0.01, 0.005, initial_theta=cold.diagnostics["theta_rad"])
    np.testing.assert_allclose(warm.dx_m, near.dx_m, atol=1e-10)
    assert warm.diagnostics["iterations"].sum() < near.diagnostics["iterations"].sum()


def test_buckling_threshold_of_a_uniform_rod_is_pi_squared_over_four():
    uniform = load_scene("single").with_changes(gravity_m_per_s2=0.0)
    b_crit = straight_buckling_field(uniform, [math.pi], n_elements=48, max_field_tesla=0.1)
    lam_c = uniform.magneto_elastic_number(b_crit)
    assert lam_c == pytest.approx(math.pi**2 / 4, rel=1e-3)  # the README's 0.1 % (measured 0.009 %)
    assert math.isinf(straight_buckling_field(uniform, [0.0], 48, 0.1))  # parallel: never buckles


def test_unstable_straight_pose_is_not_returned_as_valid(scene):
    """Antiparallel past buckling: the straight pose is a saddle; the solver switches branch and says so."""
    phi = np.radians([180, 180, 180])
    b_crit = straight_buckling_field(scene, phi, max_field_tesla=0.02)
    assert 0.005 < b_crit < 0.010  # gravity stiffens the tentacle well above the no-gravity value
    mesh = build_mesh(scene, 48)
    _, diag, off = gradient_hessian(mesh, np.zeros((1, mesh.n)), element_angles(mesh, phi), np.array([0.01]))
    assert lowest_mode(diag, off)[0][0] < 0  # the straight equilibrium at 10 mT is unstable
    r = MODEL.solve(scene, phi, 0.010)
    assert r.status == STATUS_BRANCH_SWITCH and not r.valid
    assert r.converged and r.stable and r.diagnostics["min_hessian_eigenvalue"] > 0
    assert r.diagnostics["branch"] == "+x" and r.tip_dx_m > 1e-3  # the sign rule: tip towards +x
    assert r.diagnostics["buckling_field_tesla"] == pytest.approx(b_crit, rel=1e-6)
    assert "buckles" in r.message


def test_below_buckling_the_straight_pose_is_stable_and_ok(scene):
    r = MODEL.solve(scene, np.radians([180, 180, 180]), 0.005)
    assert r.status == STATUS_OK and r.valid
    np.testing.assert_allclose(r.dx_m, 0.0, atol=1e-12)


def test_iteration_cap_gives_not_converged_without_exception(scene):
    r = MODEL.solve(scene, np.radians([90, 90, 90]), 0.005, max_iterations=1, max_halvings=1)
    assert r.status == STATUS_NOT_CONVERGED and not r.converged and not r.valid
    assert np.all(np.isnan(r.dx_m)) and np.all(np.isnan(r.centreline_m))
    assert "did not converge" in r.message
    b = MODEL.solve_batch(scene, np.radians([[90, 90, 90], [0, 0, 0]]), 0.005, max_iterations=1, max_halvings=0)
    assert list(b.status) == [STATUS_NOT_CONVERGED, STATUS_OK]  # the straight design needs no iteration
    assert np.isnan(b.dx_m[0]).all() and not b.valid[0]


@pytest.mark.parametrize(
    "phi, field, options",
    [
        ([1.0, 2.0], 0.005, {}),
        ([1.0, np.nan, 0.0], 0.005, {}),
        ([1.0, 2.0, 3.0], float("inf"), {}),
        ([1.0, 2.0, 3.0], 0.005, {"n_elements": 1}),
        ([1.0, 2.0, 3.0], 0.005, {"no_such_option": 1}),
        ([1.0, 2.0, 3.0], 0.005, {"initial_theta": np.zeros(5)}),
    ],
)
def test_bad_inputs_raise_input_error(scene, phi, field, options):
    with pytest.raises(InputError):
        MODEL.solve(scene, phi, field, **options)


def test_cores_off_the_mesh_spacing_solve():
    """7.4 mm cores (the paper's fabricated mean): the mesh rebuilt for the result is the one solved."""
    import dataclasses

    scene = load_scene()
    scene = dataclasses.replace(scene, cores=dataclasses.replace(scene.cores, length_m=0.0074))
    for n_elements in (48, 60):  # 60 rebuilt from its own element count (61) gave another mesh
        result = get_model("elastica").solve(scene, np.radians([90.0, 90.0, 90.0]), 0.005, n_elements=n_elements)
        assert result.valid and np.all(result.dx_m < 0.0)
