"""The field as a vector (physics/field.py) in every model, checked against independent solutions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tentacle_core.physics import InputError, get_model
from tentacle_core.physics.auto import predict, regime_of
from tentacle_core.physics.field import MAX_OUT_OF_PLANE_FRACTION, FieldVector, as_field
from tentacle_core.physics.shooting import MODEL as SHOOTING
from tentacle_core.scene import load_scene

ELASTICA = get_model("elastica")


@pytest.fixture(scope="module")
def scene():
    return load_scene("tentacle")


def test_components_follow_the_spec_convention():
    """Angle 0 is the scalar along -y, 90 deg points along +x, and the components round-trip."""
    np.testing.assert_allclose(FieldVector(0.005).components_tesla, [0.0, -0.005, 0.0], atol=1e-18)
    np.testing.assert_allclose(FieldVector(0.005, math.pi / 2).components_tesla, [0.005, 0.0, 0.0], atol=1e-18)
    back = FieldVector.from_components(0.003, 0.004, 1e-4)
    np.testing.assert_allclose(back.components_tesla, [0.003, 0.004, 1e-4], atol=1e-15)
    assert back.in_plane_tesla == pytest.approx(0.005)
    assert as_field(0.004) == FieldVector(0.004) and as_field(0.004).is_one_axis


@pytest.mark.parametrize(
    "bad", [math.nan, math.inf, "5", True, FieldVector(0.005, math.nan), FieldVector(0.005, 0.0, 0.001)]
)
def test_bad_fields_are_refused(scene, bad):
    with pytest.raises(InputError):
        ELASTICA.solve(scene, np.radians([90, 90, 90]), bad)


def test_out_of_plane_part_below_the_limit_is_reported_and_ignored(scene):
    phi = np.radians([90, 45, 0])
    bz = 0.9 * MAX_OUT_OF_PLANE_FRACTION * 0.005
    res = ELASTICA.solve(scene, phi, FieldVector(0.005, 0.0, bz))
    ref = ELASTICA.solve(scene, phi, 0.005)
    assert res.valid and res.diagnostics["out_of_plane_field_tesla"] == bz
    np.testing.assert_array_equal(res.dx_m, ref.dx_m)


def test_scalar_and_angle_zero_are_one_thing_and_angle_pi_is_the_negative_scalar(scene):
    phi = np.radians([30, 150, 260])
    scalar = ELASTICA.solve(scene, phi, 0.004)
    vector = ELASTICA.solve(scene, phi, FieldVector(0.004, 0.0))
    np.testing.assert_array_equal(scalar.dx_m, vector.dx_m)
    flipped = ELASTICA.solve(scene, phi, FieldVector(0.004, math.pi))
    negative = ELASTICA.solve(scene, phi, -0.004)
    np.testing.assert_allclose(flipped.dx_m, negative.dx_m, atol=1e-12)


def test_a_field_along_plus_x_swings_an_axial_magnetisation_to_plus_x(scene):
    """phi = 0 (along the rod) aligns with a field at +90 deg: the tip moves towards +x and up."""
    res = ELASTICA.solve(scene, np.zeros(3), FieldVector(0.005, math.radians(90)))
    assert res.valid
    assert np.all(res.dx_m > 0) and np.all(res.dy_m > 0)
    mirror = ELASTICA.solve(scene, np.zeros(3), FieldVector(0.005, math.radians(-90)))
    np.testing.assert_allclose(mirror.dx_m, -res.dx_m, atol=1e-12)


def test_reflection_x_to_minus_x_mirrors_field_angle_and_magnetisation(scene):
    """Reflecting the plane (x -> -x) turns every angle about z into its negative: an independent
    symmetry, not the phi - alpha identity."""
    phi, alpha = np.radians([20, 100, 250]), math.radians(35)
    a = ELASTICA.solve(scene, phi, FieldVector(0.004, alpha))
    b = ELASTICA.solve(scene, -phi, FieldVector(0.004, -alpha))
    assert a.valid and b.valid
    np.testing.assert_allclose(b.dx_m, -a.dx_m, atol=1e-10)
    np.testing.assert_allclose(b.dy_m, a.dy_m, atol=1e-10)


@pytest.mark.parametrize("alpha_deg", [40.0, -120.0])
def test_shooting_with_field_components_matches_elastica_at_an_angle(scene, alpha_deg):
    """Shooting integrates the couple from (Bx, By) as given; the elastica uses phi - alpha."""
    phi = np.radians([30, 150, 260])
    field = FieldVector(0.004, math.radians(alpha_deg))
    ref = ELASTICA.solve(scene, phi, field, n_elements=384)
    res = SHOOTING.solve(scene, phi, field)
    assert ref.valid and res.converged
    np.testing.assert_allclose(res.dx_m, ref.dx_m, atol=2e-4 * np.max(np.abs(ref.dx_m)))


def test_rotating_field_and_magnetisation_together_keeps_the_shape(scene):
    """The derivation of physics/field.py: field at alpha with phi0 + alpha is phi0 at angle 0,
    with gravity on. Checked on the shooting solution, which never uses the identity."""
    phi0, alpha = np.radians([90, 60, 200]), math.radians(70)
    ref = ELASTICA.solve(scene, phi0, 0.004, n_elements=384)
    rotated = SHOOTING.solve(scene, phi0 + alpha, FieldVector(0.004, alpha))
    assert rotated.converged
    np.testing.assert_allclose(rotated.dx_m, ref.dx_m, atol=2e-4 * np.max(np.abs(ref.dx_m)))


def test_linear_agrees_with_elastica_at_small_field_and_an_angle(scene):
    phi, field = np.radians([10, 80, 200]), FieldVector(2e-4, math.radians(60))
    lin = get_model("linear").solve(scene, phi, field)
    ref = ELASTICA.solve(scene, phi, field)
    assert lin.status == "ok" and ref.valid
    np.testing.assert_allclose(lin.dx_m, ref.dx_m, atol=0.01 * np.max(np.abs(ref.dx_m)))
    batch = get_model("linear").solve_batch(scene, phi[None, :], field)
    np.testing.assert_allclose(batch.dx_m[0], lin.dx_m)


def test_batch_at_an_angle_equals_single_solves(scene):
    phi = np.radians([[30, 150, 260], [90, 90, 90]])
    field = FieldVector(-0.005, math.radians(25))
    batch = ELASTICA.solve_batch(scene, phi, field)
    assert batch.field_tesla == -0.005 and batch.diagnostics["field_angle_rad"] == math.radians(25)
    for i in range(2):
        np.testing.assert_allclose(batch.dx_m[i], ELASTICA.solve(scene, phi[i], field).dx_m, atol=1e-12)


def test_auto_regime_is_antiparallel_against_the_field_as_it_points(scene):
    alpha = math.radians(50)
    assert regime_of(scene, np.radians([180, 0, 0]), 0.005).endswith("_antiparallel")
    assert not regime_of(scene, np.radians([180, 0, 0]) + 0.0, FieldVector(0.005, alpha)).endswith("_antiparallel")
    assert regime_of(scene, np.radians([180, 0, 0]) + alpha, FieldVector(0.005, alpha)).endswith("_antiparallel")
    assert regime_of(scene, np.radians([0, 90, 90]), -0.005).endswith("_antiparallel")
    result, reason = predict(scene, np.radians([90, 0, 0]), FieldVector(0.003, alpha), model="elastica")
    assert result.valid and result.diagnostics["field_angle_rad"] == alpha and "requested" in reason


@pytest.mark.slow
def test_fem3d_at_an_angle_agrees_with_elastica(scene):
    """The round-rod FEM takes (Bx, By, Bz) as they are; within 3 % of the largest deflection."""
    phi, field = np.radians([0, 90, -45]), FieldVector(0.003, math.radians(60), 1e-4)
    res = get_model("fem3d").solve(scene, phi, field, mesh_level=0)
    ref = ELASTICA.solve(scene, phi, field, n_elements=192)
    assert res.valid and ref.valid and res.diagnostics["out_of_plane_field_used"]
    np.testing.assert_allclose(res.dx_m, ref.dx_m, atol=0.03 * np.max(np.abs(ref.dx_m)))


def test_following_the_field_path_loses_the_straight_antiparallel_pose_at_its_buckling_field(scene):
    """Quasi-static loading from the straight pose: the path ends at the first field past the buckling
    field found by bisection on the straight pose's Hessian (an independent computation)."""
    from tentacle_core.physics.elastica import build_mesh, follow_field_path, straight_buckling_field

    phi = np.full(3, math.pi)
    buckling = straight_buckling_field(scene, phi, max_field_tesla=0.01)
    fields = list(np.linspace(0.0005, 0.008, 16))
    path = follow_field_path(scene, phi, fields, np.zeros(build_mesh(scene).n))
    first_lost = int(np.argmin(path["stable"]))
    assert fields[first_lost] > buckling > fields[first_lost - 1]
    assert np.all(path["stable"][:first_lost]) and np.abs(path["theta_rad"][:first_lost]).max() < 1e-9
    # a field that turns at a constant strength is followed smoothly, and ends where a cold solve does
    turn = [FieldVector(0.004, a) for a in np.linspace(0.0, math.radians(60.0), 13)]
    warm = ELASTICA.solve(scene, np.radians([90, 30, 200]), turn[0]).diagnostics["theta_rad"]
    smooth = follow_field_path(scene, np.radians([90, 30, 200]), turn[1:], warm)
    cold = ELASTICA.solve(scene, np.radians([90, 30, 200]), turn[-1]).diagnostics["theta_rad"]
    assert smooth["stable"].all()
    np.testing.assert_allclose(smooth["theta_rad"][-1], cold, atol=1e-8)
