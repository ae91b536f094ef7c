"""Model selection by measured accuracy (physics.auto)."""

import numpy as np
import pytest
import yaml

from tentacle_core.physics import InputError
from tentacle_core.physics.auto import (
    ACCURACY_FILE,
    COST_ORDER,
    choose_model,
    load_accuracy,
    predict,
    regime_of,
)
from tentacle_core.scene import load_scene


@pytest.fixture(scope="module")
def scene():
    return load_scene()


def _table(tmp_path, linear_error, elastica_error=1e-3):
    regimes = ["lambda_0-0.5", "lambda_8-30", "lambda_8-30_antiparallel"]
    data = {
        "reference": "test",
        "models": {
            "linear": {"time_per_design_s": 1e-4, "errors": {r: linear_error for r in regimes}},
            "elastica": {"time_per_design_s": 2e-3, "errors": {r: elastica_error for r in regimes}},
        },
    }
    path = tmp_path / "acc.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_regimes(scene):
    assert regime_of(scene, np.radians([90, 90, 90]), 0.005) == "lambda_8-30"
    assert regime_of(scene, np.radians([90, 175, 90]), 0.005) == "lambda_8-30_antiparallel"
    assert regime_of(scene, np.radians([90, 90, 90]), 1e-5) == "lambda_0-0.5"


def test_named_model_is_called_directly(scene):
    result, reason = predict(scene, np.radians([90, 90, 90]), 0.005, model="linear")
    assert result.model == "linear" and reason == "linear: requested by name"


def test_cheapest_accurate_model_is_chosen(scene, tmp_path):
    path = _table(tmp_path, linear_error=0.001)
    result, reason = predict(scene, np.radians([90, 90, 90]), 1e-5, accuracy_file=path)
    assert result.model == "linear" and "linear" in reason and "0.10%" in reason


def test_reason_names_the_reference_of_the_regime(scene, tmp_path):
    path = _table(tmp_path, linear_error=0.001)
    data = yaml.safe_load(path.read_text())
    data["references"] = {"lambda_0-0.5": "4 designs vs fem3d mesh_level 1"}
    path.write_text(yaml.safe_dump(data))
    _, reason = predict(scene, np.radians([90, 90, 90]), 1e-5, accuracy_file=path)
    assert "(reference 4 designs vs fem3d mesh_level 1)" in reason
    _, reason = predict(scene, np.radians([90, 175, 90]), 0.005, accuracy_file=path)
    assert "(reference test)" in reason  # a regime without its own entry quotes the global reference


def test_inaccurate_cheap_model_is_skipped(scene, tmp_path):
    path = _table(tmp_path, linear_error=0.5)
    result, reason = predict(scene, np.radians([90, 90, 90]), 1e-5, accuracy_file=path)
    assert result.model == "elastica" and reason.startswith("elastica: measured error")


def test_escalates_when_the_chosen_model_is_outside_validity(scene, tmp_path):
    path = _table(tmp_path, linear_error=0.001)  # a table that wrongly trusts linear at 5 mT
    result, reason = predict(scene, np.radians([90, 90, 90]), 0.005, accuracy_file=path)
    assert result.model == "elastica" and result.valid
    assert "linear gave status outside_validity" in reason


def test_committed_accuracy_table_is_fem3d_referenced_and_used(scene):
    table = load_accuracy()
    assert table, f"{ACCURACY_FILE} is missing: run python -m bench.forward"
    assert "fem3d" in table["reference"] and "fem3d" in table["references"]["lambda_8-30"]
    assert table["models"]["linear"]["errors"]["lambda_8-30"] > 0.02
    models = table["models"]
    chain = choose_model(scene, np.radians([90, 90, 90]), 0.005, 0.02, table)
    within = [m for m in COST_ORDER if models.get(m, {}).get("errors", {}).get("lambda_8-30", 1.0) <= 0.02]
    assert chain[0][0] == within[0] and "lambda_8-30" in chain[0][1]  # the cheapest within tolerance
    # at 5 % the cheapest model the table puts within it (the table, not a name, is the expectation)
    within_5 = [m for m in COST_ORDER if models.get(m, {}).get("errors", {}).get("lambda_8-30", 1.0) <= 0.05]
    result, reason = predict(scene, np.radians([90, 90, 90]), 0.005, tolerance_fraction=0.05)
    assert result.model == within_5[0] and result.valid and "fem3d" in reason


def test_the_table_claims_no_less_than_the_shipped_fem3d_dataset_shows(scene):
    """Where a fem3d dataset is shipped, each model's entry is at least its worst miss on that data, so
    `auto` never picks a model at a tolerance it misses there (the elastica misses some 5 mT designs by
    5.5 %)."""
    from tentacle_core.physics import get_model
    from tentacle_core.physics.dataset import BabbleDataset
    from tentacle_core.physics.multifidelity import dataset_path, relative_errors

    data = BabbleDataset.load(dataset_path(scene, 0.005))
    ok = data.valid
    table = load_accuracy()["models"]
    for name in ("linear", "elastica"):
        r = get_model(name).solve_batch(scene, data.phi_rad[ok], 0.005)
        errors = relative_errors(r.dx_m, data.dx_m[ok])
        for phi, e in zip(data.phi_rad[ok], errors):
            regime = regime_of(scene, phi, 0.005)
            assert table[name]["errors"][regime] >= e - 1e-9, (name, regime, np.degrees(phi).round(1))
    predicted, reason = predict(scene, data.phi_rad[ok][0], 0.005, tolerance_fraction=0.03)
    assert predicted.model != "elastica", reason  # its 5 mT entry is above 3 %


def test_bad_requests(scene):
    with pytest.raises(InputError):
        predict(scene, [0.1, 0.2, 0.3], 0.005, model="nonsense")
    with pytest.raises(InputError):
        predict(scene, [0.1, 0.2, 0.3], 0.005, tolerance_fraction=0.0)
    with pytest.raises(InputError):
        predict(scene, [0.1, 0.2], 0.005)
