"""The linear (small-deflection) model: agreement with elastica at small field, validity flags."""

import numpy as np
import pytest

from tentacle_core.physics import InputError, get_model
from tentacle_core.physics.base import STATUS_OK, STATUS_OUTSIDE_VALIDITY, STATUS_UNSTABLE
from tentacle_core.physics.elastica import MODEL as ELASTICA
from tentacle_core.physics.linear import LAMBDA_MAX, MODEL
from tentacle_core.scene import load_scene


@pytest.fixture(scope="module")
def scene():
    return load_scene()


@pytest.fixture(scope="module")
def designs():
    return np.random.default_rng(0).uniform(-np.pi, np.pi, (40, 3))


def test_registry_returns_linear():
    assert get_model("linear") is MODEL


@pytest.mark.parametrize("stiffness, tol", [(True, 1e-5), (False, 1e-2)])
def test_agrees_with_elastica_at_tiny_field(scene, designs, stiffness, tol):
    field = 2e-6  # lambda ~ 0.01
    lin = MODEL.solve_batch(scene, designs, field, magnetic_stiffness=stiffness)
    el = ELASTICA.solve_batch(scene, designs, field)
    rel = np.abs(lin.dx_m - el.dx_m).max(axis=1) / np.abs(el.dx_m).max(axis=1)
    assert rel.max() < tol
    assert (lin.status == STATUS_OK).all()


@pytest.mark.parametrize("lam, tol", [(2.0, 0.006), (3.0, 0.014)])
def test_error_against_elastica_is_what_the_readme_says(scene, lam, tol):
    """The README: within 0.6 % of the elastica at lambda = 2 and 1.4 % at lambda = 3 (its flag),
    worst of 200 random designs (measured 0.59 % and 1.34 %)."""
    designs = np.random.default_rng(0).uniform(-np.pi, np.pi, (200, 3))
    field = lam / scene.magneto_elastic_number(1.0)
    lin = MODEL.solve_batch(scene, designs, field)
    el = ELASTICA.solve_batch(scene, designs, field)
    assert el.valid.all() and lin.valid.all()  # inside the flag, stable
    rel = np.abs(lin.dx_m - el.dx_m).max(axis=1) / np.abs(el.dx_m).max(axis=1)
    assert rel.max() < tol


def test_pure_superposition_is_linear_in_field_and_additive(scene):
    a = MODEL.solve(scene, np.radians([90, 0, 0]), 1e-4, magnetic_stiffness=False).dx_m
    b = MODEL.solve(scene, np.radians([0, 0, 90]), 1e-4, magnetic_stiffness=False).dx_m
    ab = MODEL.solve(scene, np.radians([90, 0, 90]), 2e-4, magnetic_stiffness=False).dx_m
    np.testing.assert_allclose(ab, 2 * (a + b), rtol=1e-12)


def test_sanity_sign(scene):
    r = MODEL.solve(scene, np.radians([90, 90, 90]), 1e-4)
    assert np.all(r.dx_m < 0) and r.status == STATUS_OK and r.valid


def test_outside_validity_at_5_mt(scene):
    r = MODEL.solve(scene, np.radians([90, 90, 90]), 0.005)
    assert r.status == STATUS_OUTSIDE_VALIDITY
    assert r.diagnostics["magneto_elastic_number"] > LAMBDA_MAX
    assert r.diagnostics["max_abs_theta_rad"] > 0.15
    assert "use elastica" in r.message
    el = ELASTICA.solve(scene, np.radians([90, 90, 90]), 0.005)
    assert abs(r.dx_m[2] - el.dx_m[2]) > 0.1 * abs(el.dx_m[2])  # and it really is wrong there


def test_unstable_straight_pose_is_flagged(scene):
    r = MODEL.solve(scene, np.radians([180, 180, 180]), 0.010)
    assert r.status == STATUS_UNSTABLE and not r.stable and not r.valid


def test_bad_inputs(scene):
    with pytest.raises(InputError):
        MODEL.solve(scene, [0.1, 0.2], 0.005)
    with pytest.raises(InputError):
        MODEL.solve(scene, [0.1, 0.2, 0.3], 0.005, bogus=True)
