"""The design solver: recovery of known designs, reachability, minimum field, bad requests."""

import shutil
import time

import numpy as np
import pytest

from tentacle_core.design import inverse
from tentacle_core.design.inverse import (
    SHIPPED_DIR,
    DesignRequest,
    DesignRequestError,
    DesignSolver,
    load_design_config,
    load_surrogate,
    shape_scale,
    training_settings,
)
from tentacle_core.design.surrogate import SurrogateMismatchError
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene

FIELD_T = 0.005
ELASTICA = get_model("elastica")


def small_config():
    cfg = load_design_config()
    cfg["babble"].update(step_deg=30.0, engine="serial")
    # tiny solvers (seconds): one torch thread, since two contend badly on a loaded 2-core machine
    cfg["surrogate"].update(hidden=[64, 64], epochs=300, batch_size=512, threads=1)
    cfg["paper_baseline"].update(max_epochs=5, hidden_layers=2, hidden_width=8)
    cfg["solver"]["field_levels_tesla"] = [0.005, 0.009]
    return cfg


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    scene = load_scene()
    cache = tmp_path_factory.mktemp("cache")
    log: list[str] = []
    solver = DesignSolver.load_or_build(scene, FIELD_T, cache, progress=log.append, config=small_config())
    return scene, cache, solver, log


def test_builds_then_loads_from_cache(built):
    scene, cache, _, log = built
    assert any("training surrogate" in line for line in log)
    again: list[str] = []
    t0 = time.perf_counter()
    solver = DesignSolver.load_or_build(scene, FIELD_T, cache, progress=again.append, config=small_config())
    assert time.perf_counter() - t0 < 30.0
    assert any("loaded cached surrogate" in line for line in again) and not any("training" in line for line in again)
    assert solver.predict([0.1, 0.2, 0.3])[0].shape == (3,)


def test_a_shipped_surrogate_is_used_only_when_scene_field_and_settings_match(built, tmp_path, monkeypatch):
    scene, cache, _, _ = built
    name = f"surrogate_{DesignSolver._stem(scene, FIELD_T)}.pt"
    shipped = tmp_path / "trained"
    shipped.mkdir()
    shutil.copyfile(cache / name, shipped / name)
    monkeypatch.setattr(inverse, "SHIPPED_DIR", shipped)
    log: list[str] = []  # a fresh clone: empty cache, the babble rebuilds in a second, nothing is trained
    DesignSolver.load_or_build(scene, FIELD_T, tmp_path / "fresh", progress=log.append, config=small_config())
    assert any("loaded shipped surrogate" in line for line in log) and not any("training" in line for line in log)
    settings = training_settings(small_config(), "elastica")
    other = small_config()
    other["surrogate"]["epochs"] += 1
    with pytest.raises(SurrogateMismatchError, match="epochs"):
        load_surrogate(shipped / name, scene, FIELD_T, training_settings(other, "elastica"))
    with pytest.raises(SurrogateMismatchError, match="scene"):  # a changed scene is rebuilt
        load_surrogate(shipped / name, scene.with_changes(length_m=0.043), FIELD_T, settings)
    with pytest.raises(SurrogateMismatchError, match="T"):
        load_surrogate(shipped / name, scene, 0.006, settings)


def test_the_shipped_surrogate_fits_the_shipped_scene_and_config():
    scene, cfg = load_scene(), load_design_config()
    field = abs(scene.default_field_tesla)
    path = SHIPPED_DIR / f"surrogate_{DesignSolver._stem(scene, field)}.pt"
    assert path.exists(), "no shipped surrogate for this scene: python -m tentacle_core.design.inverse --ship"
    surrogate = load_surrogate(path, scene, field, training_settings(cfg, cfg["babble"]["model"]))
    assert surrogate.meta["report"]["test_mape_dx"] < 0.01
    assert path.stat().st_size < 1_000_000  # small enough to ship in the repository


def test_recovers_a_known_designs_shape(built):
    scene, _, solver, _ = built
    phi_true = np.array([1.0, 2.0, 4.0])
    desired = ELASTICA.solve(scene, phi_true, FIELD_T).dx_m
    result = solver.design(desired)
    assert result.feasible and result.stable and result.method_used == "surrogate+physics"
    assert result.error_max_m <= 5e-5 and result.error_mape < 0.01
    check = ELASTICA.solve(scene, result.phi_rad, FIELD_T)  # the answer really produces the shape
    assert np.allclose(check.dx_m, desired, atol=5e-5) and check.valid
    assert np.allclose(check.dx_m, result.verified_dx_m, atol=1e-9)
    assert result.scale == pytest.approx(1.0, abs=0.02)
    assert result.grid_phi_rad.shape == (3,) and np.all(np.isfinite(result.grid_predicted_dx_m))
    steps = result.grid_phi_rad / np.deg2rad(30)  # on the grid, and the nearest grid design
    assert np.allclose(steps, np.round(steps), atol=1e-9)
    assert (
        np.max(np.abs(np.mod(result.grid_phi_rad - result.phi_rad + np.pi, 2 * np.pi) - np.pi)) <= np.deg2rad(15) + 1e-9
    )
    for alt, alt_dx in zip(result.alternatives, result.alternatives_dx_m):
        assert np.max(np.abs(alt_dx - desired)) <= 5e-5 and alt.shape == (3,)


def test_unreachable_request_is_flagged_with_a_sensible_scale(built):
    scene, _, solver, _ = built
    reachable = ELASTICA.solve(scene, np.array([1.0, 2.0, 4.0]), FIELD_T).dx_m
    result = solver.design(3.0 * reachable, search_min_field=False)
    assert not result.feasible and result.error_max_m > 5e-5
    assert 1.5 < result.scale < 4.0  # the request is about 3 times what the shape match reaches
    assert result.shape_phi_rad.shape == (3,)
    assert shape_scale(result.shape_dx_m, 3.0 * reachable) == pytest.approx(result.scale)
    assert "not reachable" in result.message


def test_minimum_field_is_found(built):
    scene, _, solver, _ = built
    desired = ELASTICA.solve(scene, np.deg2rad([90.0, 90.0, 90.0]), 0.009).dx_m
    result = solver.design(desired)
    assert not result.feasible and result.min_field_tesla == pytest.approx(0.009)
    check = ELASTICA.solve(scene, result.min_field_phi_rad, 0.009)
    assert np.max(np.abs(check.dx_m - desired)) <= 2e-4
    assert "reachable at 9.0 mT" in result.message


def test_requests_designed_together_get_what_each_gets_alone(built):
    """design_many (what the service does with concurrent requests) answers each request exactly as
    design does alone, whatever else is in the batch: robust or not, either field sign, a bad one."""
    scene, _, solver, _ = built
    rng = np.random.default_rng(11)
    targets = ELASTICA.solve_batch(scene, rng.uniform(0.0, 2 * np.pi, (4, 3)), FIELD_T).dx_m
    requests = [
        DesignRequest(targets[0], FIELD_T),
        DesignRequest(targets[1], -FIELD_T),
        DesignRequest(targets[2], FIELD_T, robust=False),
        DesignRequest([1e-3, 2e-3], FIELD_T),
        DesignRequest(targets[3], FIELD_T),
    ]
    together = solver.design_many(requests)
    assert isinstance(together[3], DesignRequestError) and "3 desired deflections" in str(together[3])
    for req, got in zip(requests, together):
        if isinstance(got, Exception):
            continue
        alone = solver.design(req.desired_dx_m, req.field_tesla, robust=req.robust)
        np.testing.assert_allclose(got.phi_rad, alone.phi_rad, atol=1e-12)
        np.testing.assert_allclose(got.verified_dx_m, alone.verified_dx_m, atol=1e-15)
        assert got.feasible == alone.feasible and got.robust == alone.robust
        assert got.expected is not None and alone.expected is not None
        assert got.expected.raw_mape_p50 == pytest.approx(alone.expected.raw_mape_p50, rel=1e-12)


def test_negative_field_reuses_the_positive_one(built):
    scene, _, solver, _ = built
    desired = ELASTICA.solve(scene, np.array([0.5, 1.5, 2.5]), -FIELD_T).dx_m
    result = solver.design(desired, field_tesla=-FIELD_T)
    assert result.feasible and result.field_tesla == -FIELD_T
    assert np.allclose(ELASTICA.solve(scene, result.phi_rad, -FIELD_T).dx_m, desired, atol=5e-5)


@pytest.mark.parametrize("method", ["grid", "surrogate", "grid+physics", "paper_baseline"])
def test_other_methods_return_verified_designs(built, method):
    scene, _, solver, _ = built
    desired = ELASTICA.solve(scene, np.array([1.0, 2.0, 4.0]), FIELD_T).dx_m
    result = solver.design(desired, method=method)
    assert result.method_used == method and result.verified_by == "elastica"
    check = ELASTICA.solve(scene, result.phi_rad, FIELD_T)
    assert np.allclose(check.dx_m, result.verified_dx_m, atol=1e-9)
    if method == "grid+physics":
        assert result.feasible


@pytest.mark.parametrize(
    "request_dx, kwargs, match",
    [
        ([0.001, 0.002], {}, "expected 3"),
        ([0.001, np.nan, 0.0], {}, "finite"),
        ([0.001, np.inf, 0.0], {}, "finite"),
        ([0.0, 0.0, 1.0], {}, "far beyond"),
        ([0.001, 0.002, 0.003], {"method": "magic"}, "unknown method"),
        ([0.001, 0.002, 0.003], {"field_tesla": 0.05}, "outside the configured range"),
        (["a", "b", "c"], {}, "numbers"),
        ([True, False, True], {}, "numbers"),
        ([[0.001, 0.002, 0.003]], {}, "shape"),  # a nested list is not one request
        ([0.001, 0.002, 0.003], {"field_tesla": "0.005"}, "field must be a number"),
        ([0.001, 0.002, 0.003], {"field_tesla": [0.005]}, "field must be a number"),
    ],
)
def test_bad_requests_raise(built, request_dx, kwargs, match):
    _, _, solver, _ = built
    with pytest.raises(DesignRequestError, match=match):
        solver.design(request_dx, **kwargs)


def test_predict_is_close_to_the_physics(built):
    scene, _, solver, _ = built
    phi = np.array([0.7, 3.0, 5.5])
    dx, dy = solver.predict(phi)
    truth = ELASTICA.solve(scene, phi, FIELD_T)
    assert np.max(np.abs(dx - truth.dx_m)) < 0.1 * np.max(np.abs(truth.dx_m))
    with pytest.raises(DesignRequestError):
        solver.predict([0.1, 0.2])
    with pytest.raises(DesignRequestError, match="numbers"):
        solver.predict(["0.1", "0.2", "0.3"])
    with pytest.raises(DesignRequestError, match="field must be a number"):
        solver.predict(phi, "0.005")
