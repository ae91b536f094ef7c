"""The fabricated tentacle, the plant's own model, and the shape cache of the simulated plant."""

import math

import numpy as np
import pytest

from plant_errors import TURN_ERRORS
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene
from tentacle_core.sim.plant import Fabrication, PlantSolver, ShapeCache, fabricate, smooth_centreline

SCENE = load_scene()
PHI = np.radians([90.0, 90.0, 90.0])
REAL = TURN_ERRORS


def test_no_deviation_makes_the_design():
    made = fabricate(SCENE, PHI, Fabrication(), np.random.default_rng(0))
    np.testing.assert_array_equal(made.phi_rad, PHI)
    np.testing.assert_allclose(made.core_bounds_m, SCENE.segment_bounds_m())
    assert made.mean_scene().cores == SCENE.cores and made.actual_field(0.005) == 0.005


def test_fabrication_is_seeded_and_random_per_tentacle():
    a = fabricate(SCENE, PHI, REAL, np.random.default_rng(1))
    b = fabricate(SCENE, PHI, REAL, np.random.default_rng(1))
    np.testing.assert_array_equal(a.phi_rad, b.phi_rad)
    lengths = a.core_bounds_m[:, 1] - a.core_bounds_m[:, 0]
    assert len(set(np.round(lengths, 9))) == 3 and np.all(np.abs(lengths - 0.0074) < 0.003)
    assert not np.allclose(a.phi_rad, PHI)
    rng = np.random.default_rng(2)
    first, second = fabricate(SCENE, PHI, REAL, rng), fabricate(SCENE, PHI, REAL, rng)
    assert not np.allclose(first.phi_rad, second.phi_rad)  # the next tentacle made differs
    mean = a.mean_scene()
    assert mean.cores.remanence_tesla == pytest.approx(SCENE.cores.remanence_tesla * 0.78 * math.cos(math.radians(15)))
    assert mean.host.youngs_modulus_pa == pytest.approx(1.1 * SCENE.host.youngs_modulus_pa)
    assert a.actual_field(0.005) == pytest.approx(0.95 * 0.005)
    assert REAL.moment_scale == pytest.approx(0.78 * 0.95 * math.cos(math.radians(15)))


def test_single_specimen_keeps_its_length():
    single = load_scene("single")
    made = fabricate(single, np.radians([90.0]), REAL, np.random.default_rng(0))
    np.testing.assert_allclose(made.core_bounds_m, [[0.0, single.length_m]])


@pytest.mark.parametrize(
    "bad", [dict(remanence_scale=0.0), dict(field_gain=math.nan), dict(twist_rad=2.0), dict(angle_sigma_rad=-1.0)]
)
def test_absurd_deviation_is_refused(bad):
    with pytest.raises(ValueError):
        Fabrication(**bad)


def test_plant_model_agrees_with_the_elastica_on_a_perfect_tentacle():
    ideal = PlantSolver(fabricate(SCENE, PHI, Fabrication(), np.random.default_rng(0)))
    made = ideal.solve(0.005)
    reference = get_model("elastica").solve(SCENE, PHI, 0.005)
    assert made.model == "plant:shooting" and made.valid
    # a different discretisation of the same rod: close, not equal
    np.testing.assert_allclose(made.dx_m, reference.dx_m, atol=1e-5)
    assert np.max(np.abs(made.dx_m - reference.dx_m)) > 1e-7


def test_real_tentacle_deflects_less_and_each_core_counts():
    made = fabricate(SCENE, PHI, REAL, np.random.default_rng(3))
    real = PlantSolver(made).solve(0.005)
    nominal = get_model("elastica").solve(SCENE, PHI, 0.005)
    assert real.valid and 0.6 < real.dx_m[-1] / nominal.dx_m[-1] < 0.9
    mean_core = PlantSolver(made, "elastica").solve(0.005)
    assert np.max(np.abs(real.dx_m - mean_core.dx_m)) > 1e-5  # per-core lengths are not the mean


def test_cache_shares_solutions_on_its_grid():
    cache = ShapeCache(fabricate(SCENE, PHI, Fabrication(), np.random.default_rng(0)), "elastica", 1e-6)
    first = cache.solve(0.005)
    assert cache.solve(0.005 + 1e-13) is first
    assert cache.solve(0.005002) is not first
    assert first.dx_m[0] < 0  # the contract's sanity example: phi = 90 deg at +5 mT bends towards -x


def test_smooth_centreline_keeps_the_nodes():
    s = np.linspace(0, 0.042, 49)
    xy = np.c_[0.01 * np.sin(s / 0.042), -s]
    fine_s, fine_xy = smooth_centreline(s, xy, 1e-4)
    assert fine_s[0] == 0 and fine_s[-1] == pytest.approx(0.042)
    np.testing.assert_allclose(np.interp(s, fine_s, fine_xy[:, 0]), xy[:, 0], atol=1e-7)


def test_plant_follows_the_field_vector():
    """A field along +x (90 deg) swings an axially magnetised tentacle to +x; the plant's own rod model
    (per-core shooting) agrees with the elastica there, and the cache keys vectors by (Bx, By)."""
    from tentacle_core.physics.field import FieldVector

    made = fabricate(SCENE, np.zeros(3), Fabrication(), np.random.default_rng(0))
    field = FieldVector(0.004, math.radians(90.0))
    real = PlantSolver(made).solve(field)
    reference = get_model("elastica").solve(SCENE, np.zeros(3), field)
    assert real.valid and np.all(real.dx_m > 0)
    np.testing.assert_allclose(real.dx_m, reference.dx_m, atol=1e-5)
    cache = ShapeCache(made, "elastica", 1e-6)
    first = cache.solve(field)
    assert cache.key(field) == (4000, 0) and cache.solve(FieldVector.from_components(0.0040002, 0.0)) is first
    assert cache.solve(0.004) is not first  # the scalar is the one-axis field, a different shape


def test_cache_interpolates_between_grid_fields():
    made = fabricate(SCENE, PHI, Fabrication(), np.random.default_rng(0))
    cache = ShapeCache(made, "elastica", resolution_tesla=2e-5)
    between = cache.solve(0.0050073)
    exact = get_model("elastica").solve(SCENE, PHI, 0.0050073)
    np.testing.assert_allclose(between.dx_m, exact.dx_m, atol=1e-7)  # well below the camera's resolution
    solved = []
    plain = cache.solver.solve
    cache.solver.solve = lambda b: solved.append(b) or plain(b)
    cache.solve(0.0050071)
    assert solved == []  # a field that jitters inside the grid cell costs no new solve


def test_a_made_tentacle_near_a_fold_stays_on_the_branch_it_ramps_up_on():
    """One of 40 tentacles made to a design of the robust benchmark (angles off by 1-3 degrees, cores
    6.1-7.9 mm): shooting from the mean-core elastica's clamp moment jumped a fold to an equilibrium
    with three times that moment (raw MAPE 4.7 against 0.3 in the elastica). Followed from zero field,
    it agrees with the elastica solving the same made tentacle (each core's own length and angle:
    design.robust.made_scene), an independent discretisation, to a few um."""
    from tentacle_core.design.robust import made_scene
    from tentacle_core.sim.plant import FabricatedTentacle

    design = np.radians([86.12, 315.56, 21.07])
    made_phi = np.radians([86.46322705211244, 315.3499898483648, 18.78508578344555])
    bounds = np.array([[0.00306438472999182, 0.01093561527000818], [0.01796762013538179, 0.02403237986461821],
                       [0.03194753171355513, 0.03805246828644488]])  # fmt: skip
    tentacle = FabricatedTentacle(SCENE, made_phi, design, bounds, Fabrication())
    plant = PlantSolver(tentacle).solve(0.005)
    elastica = get_model("elastica").solve_batch(made_scene(SCENE, bounds[:, 1] - bounds[:, 0]), made_phi[None], 0.005)
    assert np.max(np.abs(plant.dx_m - elastica.dx_m[0])) < 1e-5
