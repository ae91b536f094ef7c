"""Calibration recovers what the plant made, from bags the plant's deflections were written into."""

import math

import numpy as np
import pytest

from plant_errors import TURN_ERRORS
from tentacle_core.analysis.calibrate import (
    CalibrationData,
    CalibrationError,
    TentacleRecord,
    calibrate,
    calibrated_scene,
    data_from_bags,
    write_scene_file,
)
from tentacle_core.scene import load_scene
from tentacle_core.sim.plant import Fabrication, PlantSolver, fabricate
from trial_bags import plant_trial_bag as plant_bag

SCENE = load_scene()
FIELDS = (0.005, 0.002, 0.008, -0.003, -0.006)  # the design field, then an identification ramp
DESIGNS_DEG = ((90.0, 90.0, 90.0), (60.0, 120.0, 200.0))
REAL = TURN_ERRORS


@pytest.fixture(scope="module")
def real_bags(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bags")
    rng = np.random.default_rng(11)
    bags = []
    for i, design in enumerate(DESIGNS_DEG):
        tentacle = fabricate(SCENE, np.radians(design), REAL, rng)  # a new tentacle each: new random errors
        bags.append(plant_bag(folder / f"trial_{i}", f"trial_{i}", np.radians(design), PlantSolver(tentacle), rng=rng))
    return bags


def test_recovers_the_plants_systematic_errors_from_bags(real_bags):
    data = data_from_bags(real_bags)
    assert len(data.tentacles) == 2 and data.n_field_levels == 5
    result = calibrate(data)
    truth = REAL.truth(SCENE)
    assert result.success and not [w for w in result.warnings if "cannot separate" in w]
    assert result.moment_scale == pytest.approx(truth["moment_scale"], rel=0.03)
    assert result.modulus_scale == pytest.approx(truth["modulus_scale"], rel=0.05)
    # the standard errors roughly cover the truth (the model misfit is not noise: see bench/campaign.py)
    assert abs(result.moment_scale - truth["moment_scale"]) < 4 * result.moment_scale_stderr
    assert abs(result.modulus_scale - truth["modulus_scale"]) < 4 * result.modulus_scale_stderr
    assert result.residual_rms_m < 2e-5
    out = result.to_json()
    for key in ("moment_scale", "moment_scale_stderr", "modulus_scale", "modulus_scale_stderr", "core_length_m_stderr"):
        assert math.isfinite(out[key])


def test_exact_data_give_exact_parameters():
    tentacle = fabricate(SCENE, np.radians(DESIGNS_DEG[0]), Fabrication(0.7, 1.2), np.random.default_rng(0))
    rows = [PlantSolver(tentacle, "elastica").solve(b) for b in FIELDS]
    record = TentacleRecord(
        "exact",
        np.radians(DESIGNS_DEG[0]),
        np.array(FIELDS),
        np.array([r.dx_m for r in rows]),
        np.array([r.dy_m for r in rows]),
    )
    result = calibrate(CalibrationData("tentacle", [record]), SCENE, fit_core_length=False, fit_core_moments=False)
    assert result.moment_scale == pytest.approx(0.7, rel=1e-4)
    assert result.modulus_scale == pytest.approx(1.2, rel=1e-4)
    assert max(abs(v) for v in result.angle_offsets_rad["exact"]) < 1e-4


def test_one_field_level_cannot_separate_modulus(real_bags, tmp_path):
    tentacle = fabricate(SCENE, np.radians(DESIGNS_DEG[0]), REAL, np.random.default_rng(1))
    bag = plant_bag(
        tmp_path / "one", "one", np.radians(DESIGNS_DEG[0]), PlantSolver(tentacle, "elastica"), fields=(0.005,)
    )
    result = calibrate(data_from_bags([bag]))
    assert result.modulus_scale == 1.0 and not math.isfinite(result.modulus_scale_stderr)
    assert any("cannot be separated" in w for w in result.warnings)


def test_calibrated_scene_file_loads(real_bags, tmp_path):
    result = calibrate(data_from_bags(real_bags[:1]), fit_core_length=False, fit_core_moments=False)
    path = write_scene_file(tmp_path / "calibrated.yaml", SCENE, result, [str(real_bags[0])])
    loaded = load_scene(path)
    assert loaded == calibrated_scene(SCENE, result).with_changes(name=loaded.name)
    assert loaded.cores.remanence_tesla == pytest.approx(SCENE.cores.remanence_tesla * result.moment_scale)
    assert loaded.host.youngs_modulus_pa == pytest.approx(SCENE.host.youngs_modulus_pa * result.modulus_scale)
    assert "moment_scale" in path.read_text()


def test_no_usable_data_is_a_clear_error(tmp_path):
    with pytest.raises(CalibrationError, match="no bag"):
        data_from_bags([])
    with pytest.raises(CalibrationError, match="nothing to calibrate"):
        calibrate(CalibrationData("tentacle", []))
