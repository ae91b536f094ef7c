"""fem3d (round rod) against the closed-form cantilever and the elastica, and its failure modes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tentacle_core.physics import InputError, fem3d, get_model
from tentacle_core.physics.fem3d import square_to_disc
from tentacle_core.scene import load_scene


@pytest.fixture(scope="module")
def scene():
    return load_scene("tentacle")


def test_model_interface():
    assert get_model("fem3d") is fem3d.MODEL and fem3d.MODEL.name == "fem3d"
    assert fem3d.DISCRETISATION_LEVELS[0] == {"mesh_level": 0}
    assert fem3d.DEFAULT_OPTIONS["predictor"] == "elastica"


def test_square_to_disc_maps_rings_to_circles():
    t = np.linspace(-1.0, 1.0, 9)
    for level in (0.75, 1.0):
        a = np.r_[t, t, np.full(9, level), np.full(9, -level)] * np.r_[np.full(18, level), np.ones(18)]
        b = np.r_[np.full(9, level), np.full(9, -level), t * level, t * level]
        x, y = square_to_disc(a, b, 0.75)
        np.testing.assert_allclose(np.hypot(x, y), level, rtol=1e-12)
    x, y = square_to_disc(np.array([0.1]), np.array([0.05]), 0.75)
    assert x[0] == pytest.approx(0.1, rel=0.02)  # near the centre the map is nearly the identity


def test_mesh_has_the_round_section(scene):
    rod = fem3d.MODEL.rod_for(scene, 0, 0.495)
    volume = rod.dx.sum()
    assert volume == pytest.approx(scene.outer_area_m2 * scene.length_m, rel=2e-3)
    core = rod.dx[rod.mesh.core_index == 1].sum()
    assert core == pytest.approx(scene.core_area_m2 * scene.cores.length_m, rel=5e-3)  # measured 0.4 %


def test_uniform_couple_matches_cantilever_formula():
    """A fully doped round rod 20 diameters long, phi = 90 deg, no gravity, weak field: uniform
    couple c = M A B, tip -c L^3 / (3 E I) (in 3D the bending modulus is E whatever nu). Without the
    reduced volumetric integration this came out 20 % stiff (locking); the clamp costs ~1 %. The README
    says 1.7 % (measured 1.59 %)."""
    base = load_scene("single")
    length = 0.030
    rod = base.with_changes(
        gravity_m_per_s2=0.0, length_m=length, cores=replace(base.cores, length_m=length, centres_m=(length / 2,))
    )
    field = 2e-5
    res = fem3d.MODEL.solve(rod, [math.pi / 2], field, mesh_level=0)
    assert res.valid
    couple = rod.cores.magnetisation_a_per_m * rod.core_area_m2 * field
    expected = -couple * length**3 / (3.0 * rod.bending_stiffness(True))
    assert res.tip_dx_m == pytest.approx(expected, rel=0.017)
    assert abs(res.centreline_m[-1, 0] - res.poi_xy_m[0, 0]) > 0  # the centreline is the deformed axis


def test_agrees_with_elastica_on_the_round_rod(scene):
    """3 mT, phi = 90 deg everywhere: within 0.8 % of the largest deflection at level 0, as the README
    says (measured 0.74 %). The rest is what the elastica leaves out: the gravity stretch (~0.3 %), shear
    and the 3D stress state around the core ends and the clamp, and the couple carried by forces on the
    core end faces rather than spread along the core."""
    phi = np.deg2rad([90.0, 90.0, 90.0])
    ref = get_model("elastica").solve(scene, phi, 3e-3, n_elements=192)
    res = fem3d.MODEL.solve(scene, phi, 3e-3, mesh_level=0)
    assert res.valid and ref.valid and res.diagnostics["stable"]
    scale = np.max(np.abs(ref.dx_m))
    np.testing.assert_allclose(res.dx_m, ref.dx_m, atol=0.008 * scale)
    assert np.all(np.abs(res.centreline_m[:, 0]) <= np.abs(res.centreline_m[-1, 0]) + 1e-9)


def test_ramp_without_predictor_reaches_the_same_equilibrium():
    single = load_scene("single")
    a = fem3d.MODEL.solve(single, [math.pi / 2], 4e-3, mesh_level=0, predictor="none")
    b = fem3d.MODEL.solve(single, [math.pi / 2], 4e-3, mesh_level=0, predictor="elastica")
    assert a.valid and b.valid and not a.diagnostics["predictor_used"]
    np.testing.assert_allclose(a.dx_m, b.dx_m, rtol=1e-6)
    assert a.dx_m[0] < -1e-4  # phi = 90 deg, positive field: towards -x


def test_iteration_cap_gives_not_converged(scene):
    res = fem3d.MODEL.solve(
        load_scene("single"), [math.pi / 2], 5e-3, mesh_level=0, max_newton_total=2, predictor="none"
    )
    assert not res.converged and res.status == "not_converged" and np.all(np.isnan(res.dx_m))


def test_bad_requests_raise_input_error(scene):
    with pytest.raises(InputError, match="predictor"):
        fem3d.MODEL.solve(scene, [0.0, 0.0, 0.0], 5e-3, predictor="guess")
    with pytest.raises(InputError):
        fem3d.MODEL.solve(scene, [0.0, np.nan, 0.0], 5e-3)


@pytest.mark.slow
def test_default_level_converged_to_half_a_percent(scene):
    phi = np.deg2rad([90.0, 90.0, 90.0])
    coarse = fem3d.MODEL.solve(scene, phi, 5e-3, mesh_level=fem3d.DEFAULT_LEVEL - 1)
    default = fem3d.MODEL.solve(scene, phi, 5e-3, mesh_level=fem3d.DEFAULT_LEVEL)
    assert coarse.valid and default.valid
    assert abs(default.tip_dx_m - coarse.tip_dx_m) < 5e-3 * abs(default.tip_dx_m)


def test_a_strip_scene_is_refused_not_meshed_as_a_cylinder():
    with pytest.raises(InputError, match="round rod"):
        fem3d.MODEL.solve(load_scene("paper_strip"), np.deg2rad([90.0, 90.0, 90.0]), 5e-3, mesh_level=0)
