"""Calibration of the rig: a compliant clamp and a tip mass, fitted where the data identify them."""

import dataclasses
import math

import numpy as np
import pytest

from plant_errors import TURN_ERRORS
from tentacle_core.analysis.calibrate import (
    CalibrationData,
    TentacleRecord,
    calibrate,
    calibrated_scene,
    clamp_unit_rad_per_nm,
    data_from_bags,
    write_scene_file,
)
from tentacle_core.scene import load_scene
from tentacle_core.sim.plant import Fabrication, PlantSolver, fabricate
from trial_bags import plant_trial_bag

SCENE = load_scene()
FIELDS = (0.005, 0.002, 0.008, -0.003, -0.006)  # the design field and the identification ramp
DESIGNS_DEG = ((90.0, 90.0, 90.0), (60.0, 120.0, 200.0), (40.0, 50.0, 265.0))
#: 1.5 mm of host rod of clamp compliance, 5 mg at the tip
COMPLIANCE = 1.5 * clamp_unit_rad_per_nm(SCENE)
RIG = Fabrication(0.7, 1.2, clamp_compliance_rad_per_nm=COMPLIANCE, tip_mass_kg=5e-6)


def _exact_records(fabrication, designs=DESIGNS_DEG, fields=FIELDS):
    """Deflections of the mean-core scene (the calibration's own model class): exact data."""
    records = []
    for i, design in enumerate(designs):
        tentacle = fabricate(SCENE, np.radians(design), fabrication, np.random.default_rng(0))
        rows = [PlantSolver(tentacle, "elastica").solve(b) for b in fields]
        records.append(
            TentacleRecord(
                f"t{i}",
                np.radians(design),
                np.array(fields),
                np.array([r.dx_m for r in rows]),
                np.array([r.dy_m for r in rows]),
            )
        )
    return records


def test_exact_data_give_the_clamp_and_the_tip_mass_exactly():
    result = calibrate(CalibrationData("tentacle", _exact_records(RIG)), SCENE)
    assert {"clamp_compliance_mm_host", "tip_mass_mg"} <= set(result.fitted)
    assert result.clamp_compliance_rad_per_nm == pytest.approx(COMPLIANCE, rel=1e-4)
    assert result.tip_mass_kg == pytest.approx(5e-6, rel=1e-4)
    assert result.moment_scale == pytest.approx(0.7, rel=1e-4) and result.modulus_scale == pytest.approx(1.2, rel=1e-4)
    for pair in ("moment_scale:clamp_compliance_mm_host", "modulus_scale:tip_mass_mg"):
        assert abs(result.correlation[pair]) < 0.98  # reported, and separable on these data
    assert math.isfinite(result.to_json()["tip_mass_kg_stderr"])


def test_a_rigid_clamp_and_no_tip_mass_come_out_near_zero_without_a_bound_warning():
    result = calibrate(CalibrationData("tentacle", _exact_records(Fabrication(0.8, 1.1))), SCENE)
    assert result.clamp_compliance_rad_per_nm < 0.01 * COMPLIANCE and result.tip_mass_kg < 0.05e-6
    assert not [w for w in result.warnings if "bound" in w]


def test_one_tentacle_or_no_ramp_holds_the_rig_at_zero_and_says_so():
    one = calibrate(CalibrationData("tentacle", _exact_records(RIG)[:1]), SCENE)
    assert one.clamp_compliance_rad_per_nm == 0.0 and one.tip_mass_kg == 0.0
    assert any("clamp compliance and tip mass held" in w for w in one.warnings)
    no_ramp = calibrate(CalibrationData("tentacle", _exact_records(RIG, fields=(0.005, 0.008))), SCENE)
    assert no_ramp.tip_mass_kg == 0.0 and any("identification ramp" in w for w in no_ramp.warnings)


def test_unidentifiable_tip_mass_is_fixed_at_zero_with_its_correlation():
    """Three designs alike up to a small angle change, near one field: the rig is not seen apart from the rest."""
    designs = ((90.0, 90.0, 90.0), (91.0, 90.0, 90.0), (90.0, 91.0, 90.0))
    result = calibrate(
        CalibrationData("tentacle", _exact_records(RIG, designs=designs, fields=(0.005, 0.0051, 0.0052, 0.0053))),
        SCENE,
        fit_core_length=False,
        fit_core_moments=False,
        fit_offsets=False,
    )
    reasons = [w for w in result.warnings if "not identifiable" in w]
    assert reasons and ("correlation" in reasons[0] or "standard error" in reasons[0])
    assert result.tip_mass_kg == 0.0 or result.clamp_compliance_rad_per_nm == 0.0


def test_plant_bags_with_the_rig_calibrate_closer_than_without_it(tmp_path):
    """Bags of the plant (each core as made, noise): the rig's parameters take the form error out of the
    moment and the modulus."""
    real = dataclasses.replace(TURN_ERRORS, clamp_compliance_rad_per_nm=COMPLIANCE, tip_mass_kg=5e-6)
    rng = np.random.default_rng(5)
    bags = [
        plant_trial_bag(
            tmp_path / f"b{i}",
            f"b{i}",
            np.radians(d),
            PlantSolver(fabricate(SCENE, np.radians(d), real, rng)),
            rng=rng,
        )
        for i, d in enumerate(DESIGNS_DEG)
    ]
    data = data_from_bags(bags)
    truth = real.truth(SCENE)
    with_rig = calibrate(data, SCENE)
    without = calibrate(data, SCENE, fit_rig=False)
    for key in ("moment_scale", "modulus_scale"):  # the rig's form error no longer drives them off
        print(key, getattr(with_rig, key), getattr(without, key), truth[key])
        assert abs(getattr(with_rig, key) / truth[key] - 1) < abs(getattr(without, key) / truth[key] - 1)
    print(with_rig.clamp_compliance_rad_per_nm / COMPLIANCE, with_rig.tip_mass_kg)
    assert with_rig.clamp_compliance_rad_per_nm == pytest.approx(COMPLIANCE, rel=0.5)
    assert with_rig.tip_mass_kg == pytest.approx(5e-6, rel=0.8)
    assert with_rig.residual_rms_m < 0.5 * without.residual_rms_m
    scene = calibrated_scene(SCENE, with_rig)
    path = write_scene_file(tmp_path / "rig.yaml", SCENE, with_rig)
    assert load_scene(path).with_changes(name=scene.name) == scene and "clamp compliance" in path.read_text()
