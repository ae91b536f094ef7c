"""Robust design: fabrication tolerances propagated through the elastica, the least sensitive design chosen.

The example request of issue 23, (-0.479, -1.474, +1.424) mm at 5 mT, has 2^3 exact designs (each
segment's angle on one of two branches) that fabrication spoils very differently.
"""

import math

import numpy as np
import pytest

from tentacle_core.design.inverse import DesignSolver, load_design_config
from tentacle_core.design.robust import (
    LINEAR,
    MONTE_CARLO,
    NO_TOLERANCE,
    ShapePair,
    angle_response,
    centroid_map,
    expected_errors,
    expected_errors_grouped,
    least_sensitive,
    made_scene,
    raw_mape,
    solve_designs,
    solve_warm,
)
from tentacle_core.physics import get_model
from tentacle_core.physics.elastica import build_mesh, centreline, core_centroids
from tentacle_core.scene import FabricationTolerances, SceneError, load_scene, scene_from_dict
from tentacle_core.sim.plant import Fabrication, PlantSolver, fabricate

FIELD_T = 0.005
REQUEST_M = np.array([-0.479, -1.474, 1.424]) * 1e-3
#: the exact designs of REQUEST_M (deg), found by the robust search; the first is the least sensitive
EXAMPLE_DESIGNS_DEG = [
    [40.8, 22.3, 289.0],
    [151.3, 21.8, 289.5],
    [40.7, 159.9, 290.6],
    [151.4, 160.3, 290.9],
    [40.9, 22.1, 197.4],
    [151.3, 21.7, 197.2],
    [40.8, 160.1, 196.5],
    [151.4, 160.3, 196.5],
]


@pytest.fixture(scope="module")
def scene():
    return load_scene()


@pytest.fixture(scope="module")
def solver(tmp_path_factory, scene):
    """The shipped configuration (15-degree babble in a second, the shipped surrogate)."""
    config = load_design_config()
    config["babble"]["engine"] = "serial"
    return DesignSolver.load_or_build(scene, FIELD_T, tmp_path_factory.mktemp("cache"), config=config)


def exact_designs(scene):
    """The example designs refined to the request (the rounded angles miss it by ~10 um)."""
    from tentacle_core.design.levenberg_marquardt import physics_lm

    elastica = get_model("elastica")

    def physics(phi, b):
        r = elastica.solve_batch(scene, phi, b)
        return r.dx_m, r.dy_m, r.valid

    phi, dx, _, valid = physics_lm(physics, np.radians(EXAMPLE_DESIGNS_DEG), REQUEST_M, FIELD_T, 6, 1e-3, 1e-7)
    assert valid.all() and np.max(np.abs(dx - REQUEST_M)) < 2e-5
    return phi


def test_the_scene_states_its_tolerances_and_refuses_absurd_ones(scene):
    assert scene.fabrication.angle_sigma_rad == pytest.approx(math.radians(1.0))
    assert scene.fabrication.core_length_sigma_m == pytest.approx(0.43e-3)
    assert load_scene("tentacle").fingerprint() == scene.with_changes(fabrication=FabricationTolerances()).fingerprint()
    data = scene.to_dict()
    assert data["fabrication"] == {"angle_sigma_deg": pytest.approx(1.0), "core_length_sigma_m": 0.00043}
    assert scene_from_dict(data).fabrication == scene.fabrication  # written and read back (calibrated scenes)
    for bad, match in [
        ({"angle_sigma_deg": 45.0, "core_length_sigma_m": 0.0}, "angle_sigma_deg"),
        ({"angle_sigma_deg": 1.0, "core_length_sigma_m": 0.43}, "metres, not mm"),
        ({"angle_sigma_deg": float("nan"), "core_length_sigma_m": 0.0}, "finite"),
        ({"angle_sigma_deg": 1.0}, "core_length_sigma_m"),
        ({"angle_sigma_deg": 1.0, "core_length_sigma_m": 0.0, "twist": 1}, "unknown"),
        ("1 deg", "mapping"),
    ]:
        with pytest.raises(SceneError, match=match):
            scene_from_dict({**data, "fabrication": bad})


def test_a_made_scene_with_nominal_cores_is_the_scene(scene):
    phi = np.radians([[40.0, 20.0, 290.0]])
    pairs = [ShapePair(REQUEST_M, FIELD_T)]
    nominal = solve_designs(scene, phi, pairs)
    same = solve_designs(made_scene(scene, [scene.cores.length_m] * 3), phi, pairs)
    np.testing.assert_allclose(same.dx, nominal.dx, atol=1e-12)
    longer = solve_designs(made_scene(scene, [scene.cores.length_m + 0.43e-3, 0.007, 0.007]), phi, pairs)
    assert np.max(np.abs(longer.dx - nominal.dx)) > 1e-6  # a longer core is another rod
    with pytest.raises(ValueError, match="core lengths"):
        made_scene(scene, [0.007, 0.007])


def test_linearisation_agrees_with_monte_carlo(scene):
    """The check of one propagation against the other: p50, p90 and the dx spread of every example
    design within 25 % (48 Monte Carlo tentacles: their own sampling error is ~10-15 %)."""
    phi = exact_designs(scene)
    pairs = [ShapePair(REQUEST_M, FIELD_T)]
    linear = expected_errors(scene, phi, pairs, method=LINEAR)
    carlo = expected_errors(scene, phi, pairs, method=MONTE_CARLO)
    assert all(e.method == LINEAR and e.valid for e in linear) and all(e.method == MONTE_CARLO for e in carlo)
    for lin, mc in zip(linear, carlo):
        assert lin.raw_mape_p50 == pytest.approx(mc.raw_mape_p50, rel=0.25)
        assert lin.raw_mape_p90 == pytest.approx(mc.raw_mape_p90, rel=0.25)
        np.testing.assert_allclose(lin.dx_sigma_m[0, 1:], mc.dx_sigma_m[0, 1:], rtol=0.25)
        assert mc.stable_share == 1.0
    # the designs differ by more than the two methods do: the best 3x better than the worst
    p50 = np.array([e.raw_mape_p50 for e in linear])
    assert p50.max() > 3.0 * p50.min()
    assert int(np.argmin(p50)) == 0  # the first of EXAMPLE_DESIGNS_DEG
    auto = expected_errors(scene, phi, pairs)
    assert [e.method for e in auto] == [LINEAR] * len(phi)  # these designs are far from any fold
    assert max(e.nonlinearity for e in auto) < 0.1


def test_the_angle_response_from_the_hessian_is_the_central_difference(scene):
    """The implicit-function response to one sigma of each angle (first and second order) against
    central differences of one sigma solved in the elastica, at two pairs (one at a field angle)."""
    rng = np.random.default_rng(3)
    phi = np.concatenate([exact_designs(scene)[:3], rng.uniform(0.0, 2 * math.pi, (5, 3))])
    pairs = [ShapePair(REQUEST_M, FIELD_T), ShapePair(REQUEST_M, 0.004, 0.3)]
    nominal = solve_designs(scene, phi, pairs)
    sigma = scene.fabrication.angle_sigma_rad
    linear, quadratic, stable = angle_response(scene, phi, pairs, nominal, sigma)
    ok = nominal.valid
    assert ok.sum() >= 6 and np.all(stable[ok])
    for k in range(3):
        step = sigma * np.eye(3)[k]
        plus = solve_designs(scene, phi + step, pairs, nominal.warm()).dx
        minus = solve_designs(scene, phi - step, pairs, nominal.warm()).dx
        secant, bend = 0.5 * (plus - minus), 0.5 * (plus + minus) - nominal.dx
        scale = np.max(np.abs(secant[ok]))
        assert np.max(np.abs(linear[ok, k] - secant[ok])) < 1e-2 * scale  # O(sigma^2) apart
        assert np.max(np.abs(quadratic[ok, k] - bend[ok])) < 1e-3 * scale


def test_a_warm_start_gives_the_elasticas_own_equilibrium(scene):
    """solve_warm (Newton steps from a nearby shape) against the batched solver from the same start."""
    rng = np.random.default_rng(1)
    phi = rng.uniform(0.0, 2 * math.pi, (30, 3))
    base = get_model("elastica").solve_batch(scene, phi, FIELD_T)
    start = np.nan_to_num(base.diagnostics["theta_rad"])
    moved = phi + np.radians(1.0) * rng.choice([-1.0, 1.0], phi.shape)
    ref = get_model("elastica").solve_batch(scene, moved, FIELD_T, initial_theta=start)
    dx, _, valid, _ = solve_warm(scene, moved, FIELD_T, start)
    np.testing.assert_array_equal(valid, ref.converged & ref.stable)
    np.testing.assert_allclose(dx[valid], ref.dx_m[valid], atol=1e-12)
    mesh = build_mesh(scene)  # the centroid map is the elastica's core centroids
    theta = start[base.valid]
    np.testing.assert_allclose(
        centroid_map(mesh, 3) @ np.sin(theta).T, core_centroids(mesh, centreline(mesh, theta), 3)[..., 0].T, atol=1e-15
    )


def test_grouped_requests_get_what_each_gets_alone(scene):
    phi = exact_designs(scene)
    other = REQUEST_M[::-1].copy()
    groups = [(phi[:3], [ShapePair(REQUEST_M, FIELD_T)], None), (phi[3:], [ShapePair(other, FIELD_T)], None)]
    together = expected_errors_grouped(scene, groups)
    for (p, pairs, _), errors in zip(groups, together):
        alone = expected_errors(scene, p, pairs)
        assert [e.raw_mape_p50 for e in errors] == pytest.approx([e.raw_mape_p50 for e in alone], rel=1e-9)
    with pytest.raises(ValueError, match="same fields"):
        expected_errors_grouped(scene, [groups[0], (phi[3:], [ShapePair(other, 0.004)], None)])


def test_without_tolerances_every_tentacle_is_its_design(scene):
    exact = scene.with_changes(fabrication=FabricationTolerances())
    phi = exact_designs(scene)[:2]
    errors = expected_errors(exact, phi, [ShapePair(REQUEST_M, FIELD_T)])
    dx = get_model("elastica").solve_batch(scene, phi, FIELD_T).dx_m
    for e, row in zip(errors, dx):
        assert e.method == NO_TOLERANCE
        assert e.raw_mape_p50 == pytest.approx(float(raw_mape(row, REQUEST_M)), abs=1e-12)
        assert np.all(e.dx_sigma_m == 0.0)


def test_only_the_angle_spread_when_the_core_is_the_whole_rod():
    single = load_scene("single")
    assert single.fabrication.core_length_sigma_m == 0.0
    dx = get_model("elastica").solve(single, [math.radians(90.0)], 0.005).dx_m
    (e,) = expected_errors(single, np.radians([[90.0]]), [ShapePair(dx, 0.005)])
    assert e.valid and e.method == LINEAR and 0.0 < e.raw_mape_p50 < 0.1


def test_bad_requests_are_refused(scene):
    pairs = [ShapePair(REQUEST_M, FIELD_T)]
    with pytest.raises(ValueError, match="finite angles"):
        expected_errors(scene, np.array([[0.1, math.nan, 0.2]]), pairs)
    with pytest.raises(ValueError, match="finite angles"):
        expected_errors(scene, np.zeros((1, 2)), pairs)
    with pytest.raises(ValueError, match="propagation"):
        expected_errors(scene, np.zeros((1, 3)), pairs, method="guess")
    with pytest.raises(ValueError, match="unknown key"):
        expected_errors(scene, np.zeros((1, 3)), pairs, config={"draws": 5})


def test_ties_go_to_the_design_nearer_its_grid_design():
    class E:
        def __init__(self, p50):
            self.raw_mape_p50, self.valid = p50, True

    assert least_sensitive([E(0.10), E(0.101), E(0.2)], [0.3, 0.1, 0.0], 0.02) == 1
    assert least_sensitive([E(0.10), E(0.15)], [0.3, 0.1], 0.10) == 0
    assert least_sensitive([E(math.nan)], [0.0], 0.02) == -1
    # the nearest solution (preferred) is kept within its own tie, else the lowest wins
    assert least_sensitive([E(0.10), E(0.104), E(0.2)], [0.3, 0.1, 0.0], 0.01, 1, 0.05) == 1
    assert least_sensitive([E(0.10), E(0.11), E(0.2)], [0.3, 0.1, 0.0], 0.01, 1, 0.05) == 0


def test_the_solver_returns_the_least_sensitive_of_the_example_designs(solver):
    robust = solver.design(REQUEST_M, FIELD_T)
    nearest = solver.design(REQUEST_M, FIELD_T, robust=False)
    assert robust.feasible and nearest.feasible and robust.robust and not nearest.robust
    designs = [robust.phi_rad, *robust.alternatives]
    assert len(designs) >= 6  # several exact designs found (of the 8)
    expected = [robust.expected, *robust.alternatives_expected]
    assert all(e is not None and e.valid for e in expected)
    p50 = [e.raw_mape_p50 for e in expected if e is not None]
    assert robust.expected is not None and robust.expected.raw_mape_p50 <= min(p50) * 1.10  # nearest kept within 10 %
    assert max(p50) > 2.5 * min(p50)
    assert nearest.expected is not None and nearest.expected.raw_mape_p50 >= robust.expected.raw_mape_p50 * 0.98
    assert nearest.error_max_m <= robust.error_max_m + 1e-12 or nearest.error_max_m < 5e-5
    assert "expected on made tentacles" in robust.message and "least sensitive" in robust.message
    assert robust.expected.dx_sigma_m.shape == (1, 3)


@pytest.mark.slow
def test_the_expected_error_is_what_plant_tentacles_show(scene):
    """The plant (shooting on each core as made, its own fabrication model) makes 60 tentacles of the
    best and the worst example design: measured p50 and p90 within 1.5x of the expected ones (with
    160 tentacles the p50s agree within 6 %; 40 scatter by 0.8-1.3x)."""
    phi = exact_designs(scene)
    expected = expected_errors(scene, phi, [ShapePair(REQUEST_M, FIELD_T)])
    order = np.argsort([e.raw_mape_p50 for e in expected])
    fab = Fabrication(angle_sigma_rad=math.radians(1.0), segment_length_sigma_m=0.43e-3)
    for i in (int(order[0]), int(order[-1])):
        rng = np.random.default_rng(0)
        measured = [
            float(raw_mape(PlantSolver(fabricate(scene, phi[i], fab, rng)).solve(FIELD_T).dx_m, REQUEST_M))
            for _ in range(60)
        ]
        e = expected[i]
        assert e.raw_mape_p50 / 1.5 <= np.median(measured) <= e.raw_mape_p50 * 1.5
        assert e.raw_mape_p90 / 1.5 <= np.quantile(measured, 0.9) <= e.raw_mape_p90 * 1.5


def test_calibration_estimates_the_angle_spread_from_three_tentacles_or_more(scene):
    from tentacle_core.analysis.calibrate import _angle_spread, calibrated_scene

    rng = np.random.default_rng(3)
    true_sigma = math.radians(1.0)
    offsets = rng.normal(0.0, true_sigma, (12, 3)) + math.radians(2.0)  # a systematic 2 deg is no spread
    fit_se = np.full((12, 3), math.radians(0.1))
    est = _angle_spread(offsets, fit_se, True)
    assert abs(est["angle_sigma_rad"] - true_sigma) < 3 * est["angle_sigma_rad_stderr"]
    assert 0.1 * true_sigma < est["angle_sigma_rad_stderr"] < 0.3 * true_sigma
    assert math.isnan(_angle_spread(offsets[:2], fit_se[:2], True)["angle_sigma_rad"])  # two are too few
    assert math.isnan(_angle_spread(offsets, fit_se, False)["angle_sigma_rad"])  # offsets not fitted

    class Result:  # the fields calibrated_scene reads
        moment_scale, modulus_scale, core_length_m = 1.0, 1.0, scene.cores.length_m
        clamp_compliance_rad_per_nm, tip_mass_kg = 0.0, 0.0
        angle_sigma_rad = est["angle_sigma_rad"]

    out = calibrated_scene(scene, Result())  # type: ignore[arg-type]
    assert out.fabrication.angle_sigma_rad == pytest.approx(est["angle_sigma_rad"])
    assert out.fabrication.core_length_sigma_m == scene.fabrication.core_length_sigma_m
    Result.angle_sigma_rad = math.nan
    assert calibrated_scene(scene, Result()).fabrication == scene.fabrication  # type: ignore[arg-type]
