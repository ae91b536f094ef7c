"""The one place that bounds physical inputs (physics/base.py) and the solvers' budgets."""

import math

import numpy as np
import pytest

from tentacle_core.physics import get_model
from tentacle_core.physics.auto import predict
from tentacle_core.physics.base import (
    STATUS_NOT_CONVERGED,
    STATUS_OUTSIDE_VALIDITY,
    InputError,
    check_inputs,
    max_field_tesla,
)
from tentacle_core.physics.shooting import MODEL as SHOOTING
from tentacle_core.scene import load_scene

SCENE = load_scene()
PHI = np.deg2rad([90.0, 90.0, 90.0])


def test_the_bound_is_the_cores_remanence():
    assert max_field_tesla(SCENE) == pytest.approx(SCENE.cores.remanence_tesla)
    assert max_field_tesla(SCENE) > 0.0105  # well above what the coil can do
    check_inputs(SCENE, PHI, -max_field_tesla(SCENE))  # the bound itself is accepted


@pytest.mark.parametrize("name", ["linear", "elastica", "fem2d", "fem3d"])
def test_every_model_refuses_an_absurd_field_at_once(name):
    model = get_model(name)
    with pytest.raises(InputError, match="beyond the validity"):
        model.solve(SCENE, PHI, 1e6)  # 1e9 mT: the elastica would take 3.7e8 continuation steps
    with pytest.raises(InputError, match="beyond the validity"):
        model.solve_batch(SCENE, PHI[None, :], -0.2)


def test_shooting_and_auto_refuse_it_too():
    with pytest.raises(InputError, match="beyond the validity"):
        SHOOTING.solve(SCENE, PHI, 0.5)
    with pytest.raises(InputError, match="beyond the validity"):
        predict(SCENE, PHI, 1e6)


@pytest.mark.parametrize(
    "phi, field, match",
    [
        (PHI, "0.005", "field must be a number"),
        (PHI, True, "field must be a number"),
        (PHI, [0.005], "field must be a number"),
        (PHI, math.nan, "finite"),
        (["1", "2", "3"], 0.005, "angles must be numbers"),
        ([True, False, True], 0.005, "angles must be numbers"),
        ([1.0, [2.0, 3.0], 4.0], 0.005, "angles must be numbers"),
        ([1.0, math.inf, 2.0], 0.005, "finite"),
        ([1.0, 2.0], 0.005, "expected 3"),
        ([[1.0, 2.0, 3.0]], 0.005, "one design"),  # a nested list is a batch, not one design
    ],
)
def test_wrong_types_and_shapes_are_refused(phi, field, match):
    with pytest.raises(InputError, match=match):
        get_model("elastica").solve(SCENE, phi, field)


def test_outside_validity_is_never_valid():
    result = get_model("linear").solve(SCENE, PHI, 0.005)  # lambda = 22
    assert result.status == STATUS_OUTSIDE_VALIDITY and result.converged
    assert not result.valid and result.to_json()["valid"] is False
    batch = get_model("linear").solve_batch(SCENE, np.stack([PHI, PHI]), 0.005)
    assert not batch.valid.any()
    small = get_model("linear").solve(SCENE, PHI, 0.0002)  # lambda < 1: inside
    assert small.valid and small.to_json()["valid"] is True


def test_elastica_reports_not_converged_when_its_budget_runs_out():
    elastica = get_model("elastica")
    result = elastica.solve(SCENE, PHI, 0.005, lambda_per_step=0.5, max_continuation_steps=5)
    assert result.status == STATUS_NOT_CONVERGED and not result.valid
    assert np.all(np.isnan(result.dx_m)) and "max_continuation_steps" in result.message
    assert elastica.solve(SCENE, PHI, 0.005, max_continuation_steps=5).valid  # 2 steps suffice by default
    with pytest.raises(InputError, match="max_continuation_steps"):
        elastica.solve(SCENE, PHI, 0.005, max_continuation_steps=0)


def test_fem_reports_not_converged_when_its_newton_budget_runs_out():
    result = get_model("fem2d").solve(SCENE, PHI, 0.005, mesh_level=0, max_newton_total=2)
    assert result.status == STATUS_NOT_CONVERGED and not result.valid and np.all(np.isnan(result.dx_m))
