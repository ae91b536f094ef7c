"""fem2d (plane strain) against closed forms, against the elastica of the same strip, and its failures."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tentacle_core.physics import InputError, fem2d, get_model
from tentacle_core.physics.fem_common import DEFAULT_POISSON
from tentacle_core.physics.field import FieldVector
from tentacle_core.scene import MU0, load_scene

NU = DEFAULT_POISSON
E_FACTOR = 1.0 / (1.0 - NU**2)  # the plane-strain modulus the strip has


@pytest.fixture(scope="module")
def scene():
    return load_scene("tentacle")


def test_model_interface():
    model = get_model("fem2d")
    assert model is fem2d.MODEL and model.name == "fem2d"
    assert fem2d.DISCRETISATION_LEVELS[0] == {"mesh_level": 0}
    assert fem2d.DEFAULT_OPTIONS["mesh_level"] == fem2d.DEFAULT_LEVEL


def test_uniform_couple_matches_cantilever_formula():
    """A fully doped strip at phi = 90 deg, no gravity, a weak field: a uniform couple c = M W B
    per thickness, tip deflection -c L^3 / (3 E' I) with I = W^3 / 12 (no shear force: exact EB).

    The strip is made 20 widths long: the clamp's restraint of the lateral contraction stiffens the
    rod over about a width (measured: -2.6 % at L/W = 6.7, -1.0 % at L/W = 20).
    """
    base = load_scene("single")
    length = 0.030
    single = base.with_changes(
        gravity_m_per_s2=0.0, length_m=length, cores=replace(base.cores, length_m=length, centres_m=(length / 2,))
    )
    field = 2e-5
    res = fem2d.MODEL.solve(single, [math.pi / 2], field, mesh_level=1)
    assert res.valid
    w = single.host.diameter_m
    couple = single.cores.remanence_tesla / MU0 * w * field
    ei = single.host.youngs_modulus_pa * E_FACTOR * w**3 / 12.0
    expected = -couple * single.length_m**3 / (3.0 * ei)
    assert res.tip_dx_m == pytest.approx(expected, rel=0.015)


def test_gravity_stretch_matches_bar_formula():
    """Under gravity alone the strip stretches by rho g L^2 (1 - nu^2) / (2 E) at the tip."""
    base = load_scene("single")
    length = 0.030  # 20 widths: the clamp's restraint of the contraction matters over a width
    single = base.with_changes(length_m=length, cores=replace(base.cores, length_m=length, centres_m=(length / 2,)))
    res = fem2d.MODEL.solve(single, [0.0], 0.0, mesh_level=1)
    assert res.valid and np.allclose(res.dx_m, 0.0)
    stretch = -res.centreline_m[-1, 1] - single.length_m
    expected = (
        single.host.density_kg_per_m3
        * single.gravity_m_per_s2
        * single.length_m**2
        / (2.0 * single.host.youngs_modulus_pa * E_FACTOR)
    )
    assert stretch == pytest.approx(expected, rel=0.02)
    assert np.all(np.abs(res.centreline_m[:, 0]) < 1e-12)


def strip_equivalent_scene(scene):
    """A round-rod scene whose section properties are those of fem2d's strip (thickness t = D).

    Per thickness t, the strip has EI = E' (W^3 - w^3)/12 + E'_c w^3/12, weight (rho (W - w) +
    rho_c w) g and moment M w: the scene's moduli, densities and remanence are rescaled so that its
    round-section formulas give exactly these numbers.
    """
    h, c = scene.host, scene.cores
    t = W = h.diameter_m
    w = c.diameter_m
    i_o, i_c = math.pi * W**4 / 64.0, math.pi * w**4 / 64.0
    a_o, a_c = math.pi * W**2 / 4.0, math.pi * w**2 / 4.0
    e_h = h.youngs_modulus_pa * E_FACTOR * W**3 * t / 12.0 / i_o
    ei_core = t * (h.youngs_modulus_pa * E_FACTOR * (W**3 - w**3) + c.youngs_modulus_pa * E_FACTOR * w**3) / 12.0
    e_c = (ei_core - e_h * (i_o - i_c)) / i_c
    rho_h = h.density_kg_per_m3 * W * t / a_o
    rho_c = ((h.density_kg_per_m3 * (W - w) + c.density_kg_per_m3 * w) * t - rho_h * (a_o - a_c)) / a_c
    br = c.remanence_tesla * w * t / a_c
    assert e_c > 0 and rho_c > 0
    return scene.with_changes(
        host=replace(h, youngs_modulus_pa=e_h, density_kg_per_m3=rho_h),
        cores=replace(c, youngs_modulus_pa=e_c, density_kg_per_m3=rho_c, remanence_tesla=br),
    )


def test_strip_equivalent_scene_has_the_strip_section(scene):
    eq = strip_equivalent_scene(scene)
    W, w = scene.host.diameter_m, scene.cores.diameter_m
    assert eq.bending_stiffness(False) == pytest.approx(scene.host.youngs_modulus_pa * E_FACTOR * W**4 / 12)
    assert eq.moment_per_length_a_m == pytest.approx(scene.cores.remanence_tesla / MU0 * w * W)


@pytest.mark.parametrize(
    ("phi_deg", "angle_deg"), [((90.0, 90.0, 90.0), 0.0), ((0.0, 90.0, -45.0), 0.0), ((0.0, 90.0, -45.0), 60.0)]
)
def test_agrees_with_elastica_of_the_same_strip(scene, phi_deg, angle_deg):
    """Moderate deflection (3 mT): within 0.35 % of the largest deflection, as the README says
    (measured 0.28-0.33 %: the FEM also stretches, shears and carries the couple as tractions on the
    core faces; the elastica does none of it).
    At a field angle the FEM takes (Bx, By) as they are, the elastica phi - alpha (physics/field.py)."""
    phi = np.deg2rad(phi_deg)
    eq = strip_equivalent_scene(scene)
    field = FieldVector(3e-3, math.radians(angle_deg))
    ref = get_model("elastica").solve(eq, phi, field, n_elements=192)
    res = fem2d.MODEL.solve(scene, phi, field, mesh_level=2)
    assert res.valid and ref.valid
    scale = np.max(np.abs(ref.dx_m))
    assert scale > 1e-3  # a moderate, not a small, deflection
    np.testing.assert_allclose(res.dx_m, ref.dx_m, atol=0.0035 * scale)


def test_mirror_design_mirrors_deflection(scene):
    phi = np.deg2rad([30.0, 120.0, -75.0])
    a = fem2d.MODEL.solve(scene, phi, 3e-3, mesh_level=0)
    b = fem2d.MODEL.solve(scene, -phi, 3e-3, mesh_level=0)
    assert a.valid and b.valid
    np.testing.assert_allclose(b.dx_m, -a.dx_m, atol=1e-9)
    np.testing.assert_allclose(b.dy_m, a.dy_m, atol=1e-9)
    assert np.max(np.abs(a.dx_m)) > 1e-3


def test_antiparallel_straight_pose_is_reported_unstable_and_the_imperfection_finds_the_branch(scene):
    single = load_scene("single")
    phi = [math.pi]
    field = 0.02  # well above the buckling field of the specimen
    straight = fem2d.MODEL.solve(single, phi, field, mesh_level=0)
    assert straight.converged and not straight.stable and straight.status == "unstable"
    assert not straight.valid and straight.diagnostics["negative_eigenvalues"] >= 1
    assert abs(straight.dx_m[0]) < 1e-9
    bent = fem2d.MODEL.solve(single, phi, field, mesh_level=0, imperfection=0.05)
    assert bent.valid
    assert bent.dx_m[0] > 1e-4  # the +x imperfection picked the +x branch, and it was removed


def test_iteration_cap_gives_not_converged_not_numbers(scene):
    res = fem2d.MODEL.solve(scene, np.deg2rad([90, 90, 90]), 5e-3, mesh_level=0, max_newton_total=3)
    assert not res.converged and not res.valid and res.status == "not_converged"
    assert np.all(np.isnan(res.dx_m)) and "cap" in res.message


def test_bad_requests_raise_input_error(scene):
    with pytest.raises(InputError, match="angle"):
        fem2d.MODEL.solve(scene, [0.0, 1.0], 5e-3)
    with pytest.raises(InputError, match="unknown option"):
        fem2d.MODEL.solve(scene, [0.0, 0.0, 0.0], 5e-3, mesh_size=1)
    with pytest.raises(InputError, match="mesh_level"):
        fem2d.MODEL.solve(scene, [0.0, 0.0, 0.0], 5e-3, mesh_level=99)
    with pytest.raises(InputError, match="poisson"):
        fem2d.MODEL.solve(scene, [0.0, 0.0, 0.0], 5e-3, poisson_ratio=0.5)


def test_batch_by_loop(scene):
    phi = np.deg2rad([[90, 90, 90], [-90, -90, -90]])
    batch = fem2d.MODEL.solve_batch(scene, phi, 1e-3, mesh_level=0)
    assert batch.dx_m.shape == (2, 3) and batch.valid.all()
    np.testing.assert_allclose(batch.dx_m[0], -batch.dx_m[1], atol=1e-9)


@pytest.mark.slow
def test_default_level_is_converged_to_a_tenth_of_a_percent(scene):
    phi = np.deg2rad([90, 90, 90])
    coarse = fem2d.MODEL.solve(scene, phi, 5e-3, mesh_level=fem2d.DEFAULT_LEVEL - 1)
    default = fem2d.MODEL.solve(scene, phi, 5e-3, mesh_level=fem2d.DEFAULT_LEVEL)
    assert coarse.valid and default.valid
    assert abs(default.tip_dx_m - coarse.tip_dx_m) < 1e-3 * abs(default.tip_dx_m)
