"""Designs at fem3d fidelity: targets taken from the shipped fem3d data, designed on the multi-fidelity
model, optionally verified in fem3d."""

import pytest

from tentacle_core.design.fidelity import design_at_fem3d
from tentacle_core.design.inverse import DesignRequestError, DesignSolver, load_design_config
from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.physics.multifidelity import dataset_path, relative_errors, training_split
from tentacle_core.physics.sweep import run_babble
from tentacle_core.scene import load_scene

FIELD_T = 0.005


@pytest.fixture(scope="module")
def solver(tmp_path_factory):
    scene = load_scene()
    cfg = load_design_config()
    cfg["babble"].update(step_deg=30.0, engine="serial")
    grid = run_babble(
        scene, FIELD_T, tmp_path_factory.mktemp("b") / "b.npz", step_deg=30.0, engine="serial", progress=None
    )
    return DesignSolver(scene, FIELD_T, grid, None, cfg)  # no surrogate: grid screen + LM on the physics


@pytest.fixture(scope="module")
def fem3d_targets():
    """Shapes fem3d really makes: the held-out designs of the shipped dataset (reachable by construction)."""
    data = BabbleDataset.load(dataset_path(load_scene(), FIELD_T))
    _, held = training_split(data)
    return data.phi_rad[held][:3], data.dx_m[held][:3]


def test_designs_on_the_multifidelity_model_and_predicts_the_fem3d_error(solver, fem3d_targets):
    for desired in fem3d_targets[1]:
        result = design_at_fem3d(solver, desired)
        assert result.verified_by == "multifidelity" and result.feasible and result.stable
        assert "not verified in fem3d: predicted fem3d error" in result.message
        assert result.error_mape < 0.01 and result.method_used.startswith("fem3d (")
        assert relative_errors(result.predicted_dx_m[None], desired[None])[0] < 0.01


def test_a_field_without_fem3d_data_is_refused(solver, fem3d_targets):
    with pytest.raises(DesignRequestError, match="no fem3d data"):
        design_at_fem3d(solver, fem3d_targets[1][0], field_tesla=0.004)


@pytest.mark.slow
def test_verified_in_fem3d_within_one_percent(solver, fem3d_targets):
    result = design_at_fem3d(solver, fem3d_targets[1][0], verify=True)
    assert result.verified_by == "fem3d" and result.stable
    assert result.error_mape < 0.01 and "verified in fem3d" in result.message
