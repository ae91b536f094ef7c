"""Multi-shape design: one magnetisation for several (shape, field) pairs, verified in the physics."""

import math

import numpy as np
import pytest

from tentacle_core.design.inverse import DesignRequestError, DesignSolver, load_design_config
from tentacle_core.design.multishape import MultiShapeDesigner
from tentacle_core.physics import get_model
from tentacle_core.physics.field import FieldVector
from tentacle_core.scene import load_scene

FIELD_T = 0.005
ELASTICA = get_model("elastica")


def small_config():
    cfg = load_design_config()
    cfg["babble"].update(step_deg=30.0, engine="serial")
    cfg["surrogate"].update(hidden=[64, 64], epochs=300, batch_size=512)
    cfg["solver"]["field_levels_tesla"] = [0.005]
    return cfg


@pytest.fixture(scope="module")
def designer(tmp_path_factory):
    """Grid + physics on a 30-degree babble (a second to build; the surrogate path is tested slow)."""
    scene, cfg, cache = load_scene(), small_config(), tmp_path_factory.mktemp("cache")
    dataset = DesignSolver._dataset(scene, FIELD_T, cache, cfg, "elastica", lambda _m: None)
    return scene, MultiShapeDesigner(DesignSolver(scene, FIELD_T, dataset, None, cfg, "elastica", cache))


@pytest.mark.slow
def test_the_surrogate_path_recovers_a_design(tmp_path):
    scene = load_scene()
    ms = MultiShapeDesigner(DesignSolver.load_or_build(scene, FIELD_T, tmp_path, config=small_config()))
    phi_true = np.array([1.0, 2.0, 4.0])
    fields = [FIELD_T, FieldVector(FIELD_T, math.radians(-70.0))]
    desired = shapes_of(scene, phi_true, fields)
    result = ms.design(desired, fields)
    assert result.method_used == "surrogate+physics" and result.feasible, result.message
    assert np.all(result.error_mape < 0.02)


def shapes_of(scene, phi, fields):
    return [ELASTICA.solve(scene, phi, f).dx_m for f in fields]


def test_recovers_one_design_from_its_shapes_at_plus_and_minus_5_mT(designer):
    scene, ms = designer
    phi_true = np.array([1.0, 2.0, 4.0])
    fields = [FIELD_T, -FIELD_T]
    desired = shapes_of(scene, phi_true, fields)
    result = ms.design(desired, fields)
    assert result.feasible and result.stable and result.limiting_shape == -1
    assert result.n_shapes == 2 and result.verified_dx_m.shape == (2, 3)
    assert np.all(result.error_mape < 0.02) and np.all(result.error_max_m <= result.tolerance_m)
    for j, f in enumerate(fields):  # the one design really makes both shapes
        check = ELASTICA.solve(scene, result.phi_rad, f)
        assert check.valid
        np.testing.assert_allclose(check.dx_m, result.verified_dx_m[j], atol=1e-9)
        np.testing.assert_allclose(check.dx_m, desired[j], atol=result.tolerance_m[j])
    # +5 -> -5 mT passes through zero: the path check follows it and finds no snap
    assert result.path.stable and result.path.n_solves > 10, result.path.message


def test_two_field_angles_off_the_grid(designer):
    scene, ms = designer
    phi_true = np.array([0.5, 2.5, 3.5])
    fields = [FieldVector(FIELD_T, math.radians(20.0)), FieldVector(FIELD_T, math.radians(-55.0))]
    desired = shapes_of(scene, phi_true, fields)
    result = ms.design(np.concatenate(desired), fields)  # flat, as the service sends it
    assert result.feasible, result.message
    assert np.all(result.error_mape < 0.02)
    for j, f in enumerate(fields):
        np.testing.assert_allclose(
            ELASTICA.solve(scene, result.phi_rad, f).dx_m, desired[j], atol=result.tolerance_m[j]
        )


def test_an_impossible_set_names_the_limiting_pair(designer):
    """Two shapes that are each reachable, but not by one magnetisation: one shape at +5 mT and
    its opposite at +5 mT again; then a pair that is out of reach on its own."""
    scene, ms = designer
    a = ELASTICA.solve(scene, np.array([1.0, 2.0, 4.0]), FIELD_T).dx_m
    result = ms.design([a, -a], [FIELD_T, FIELD_T])
    assert not result.feasible and result.limiting_shape in (0, 1)
    assert result.feasible_per_shape.all()  # each alone is fine: the combination is the problem
    assert "each shape is reachable alone" in result.message
    far = ms.design([a, 3.0 * a], [FIELD_T, -FIELD_T])
    assert not far.feasible and far.limiting_shape == 1 and not far.feasible_per_shape[1]
    assert "limits it" in far.message and "unreachable even alone" in far.message
    # the nearest reachable set is what the design really makes
    np.testing.assert_allclose(ELASTICA.solve(scene, far.phi_rad, -FIELD_T).dx_m, far.verified_dx_m[1], atol=1e-9)


def test_a_snap_through_on_the_field_path_is_found(designer):
    """All cores antiparallel to +5 mT buckle past 5.87 mT; between -8 mT (aligned, straight) and
    +8 mT (buckled) the straight pose loses stability on the way: the path check must say so."""
    scene, ms = designer
    phi = np.full(3, math.pi)
    fields = [-0.008, 0.008]
    pairs = ms.requests(shapes_of(scene, phi, fields), fields)
    path = ms.walk_path(pairs, phi)
    assert not path.stable
    assert "mT" in path.message and any(w in path.message for w in ("unstable", "snap", "lost", "another equilibrium"))
    smooth = ms.walk_path(ms.requests(shapes_of(scene, phi, [-0.008, 0.004]), [-0.008, 0.004]), phi)
    assert smooth.stable, smooth.message  # below buckling the same path is fine


@pytest.mark.parametrize(
    ("dx", "fields", "needle"),
    [
        ([[1e-3, 2e-3, 3e-3]], [], "at least one"),
        ([1e-3, 2e-3, 3e-3, 1e-3], [FIELD_T, -FIELD_T], "need 2 x 3"),
        ([[1e-3, 2e-3, 3e-3], [1e-3, 2e-3, 3e-3]], [FIELD_T, 0.0], "0 T"),
        ([[1e-3, 2e-3, 3e-3], [1e-3, 2e-3, math.nan]], [FIELD_T, -FIELD_T], "finite"),
        ([[1e-3, 2e-3, 3e-3], [1e-3, 2e-3, 3e-3]], [FIELD_T, 0.5], "outside the configured range"),
        ([[1e-3, 2e-3, 3e-3], [1e-3, 2e-3, 3e-3]], [FIELD_T, FieldVector(FIELD_T, math.inf)], "finite"),
    ],
)
def test_bad_requests_are_refused_with_the_reason(designer, dx, fields, needle):
    _, ms = designer
    with pytest.raises(DesignRequestError, match=needle):
        ms.design(dx, fields)
