"""The correction learned from the lab's own trials: what the calibrated model misses, scored by trial."""

import json
import math

import numpy as np
import pytest

from tentacle_core.analysis.calibrate import CalibrationData, TentacleRecord, clamp_unit_rad_per_nm
from tentacle_core.analysis.residual import (
    CorrectionError,
    design_with_correction,
    gap_report,
    learn_correction,
    read_correction,
)
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene

SCENE = load_scene()
FIELDS = (0.005, 0.002, 0.008, -0.003, -0.006)
#: the "lab": the scene with a compliant clamp the model below does not have (a form error)
LAB = SCENE.with_changes(clamp_compliance_rad_per_nm=1.5 * clamp_unit_rad_per_nm(SCENE))
BASE_DEG = np.array([60.0, 110.0, 200.0])


def _records(n, spread_deg=6.0, seed=0, noise_m=2e-6):
    """``n`` trials of designs near one another (as a campaign's rounds are), measured on the lab."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        phi = np.radians(BASE_DEG + rng.normal(0.0, spread_deg, 3))
        rows = [get_model("elastica").solve(LAB, phi, b) for b in FIELDS]
        dx = np.array([r.dx_m for r in rows]) + rng.normal(0, noise_m, (len(FIELDS), 3))
        dy = np.array([r.dy_m for r in rows]) + rng.normal(0, noise_m, (len(FIELDS), 3))
        out.append(TentacleRecord(f"trial_{i}", phi, np.array(FIELDS), dx, dy))
    return out


@pytest.fixture(scope="module")
def correction():
    return learn_correction(CalibrationData("tentacle", _records(4)), SCENE)


def test_held_out_trials_are_corrected(correction):
    held = correction.held_out
    assert held["scored"] and set(held["per_trial"]) == {f"trial_{i}" for i in range(4)}
    assert held["closed_fraction"] > 0.5  # most of the clamp's effect on an unseen trial
    assert held["coverage_2sigma"] > 0.7


def test_a_new_nearby_design_is_corrected_within_its_uncertainty(correction):
    (new,) = _records(1, seed=9, noise_m=0.0)
    phi, b = new.phi_rad, 0.005
    model = get_model("elastica").solve(SCENE, phi, b)
    truth = np.concatenate([new.dx_m[0] - model.dx_m, new.dy_m[0] - model.dy_m])
    pred = correction.predict(phi, b)
    assert not pred.extrapolated[0]
    assert np.linalg.norm(truth - pred.mean_m[0]) < 0.5 * np.linalg.norm(truth)
    assert np.all(np.abs(truth - pred.mean_m[0]) < 3 * pred.std_m[0] + 5e-6)


def test_extrapolation_is_flagged_with_a_reason(correction):
    far = correction.predict(np.radians([250.0, 10.0, 90.0]), 0.005)
    strong = correction.predict(np.radians(BASE_DEG), 0.02)
    assert far.extrapolated[0] and "unlike every recorded" in far.reasons[0]
    assert strong.extrapolated[0] and "outside the recorded" in strong.reasons[0]
    assert np.all(far.std_m[0] > 0.8 * np.sqrt(np.mean(correction.residual_m**2, axis=0)))


def test_one_trial_is_not_scored_and_bad_input_is_refused():
    one = learn_correction(CalibrationData("tentacle", _records(1)), SCENE)
    assert not one.held_out["scored"] and "one trial" in one.held_out["reason"]
    with pytest.raises(CorrectionError, match="finite angles"):
        one.predict([math.nan, 0.0, 0.0], 0.005)
    with pytest.raises(CorrectionError, match="shape"):
        one.predict([0.0, 0.0], 0.005)


def test_file_round_trip_and_scene_check(correction, tmp_path):
    path = correction.write(tmp_path / "c.json")
    again = read_correction(path, SCENE)
    phi = np.radians(BASE_DEG)
    np.testing.assert_allclose(again.predict(phi, 0.005).mean_m, correction.predict(phi, 0.005).mean_m, rtol=1e-6)
    with pytest.raises(CorrectionError, match="learned for scene"):
        read_correction(path, LAB)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CorrectionError, match="not a readable"):
        read_correction(tmp_path / "bad.json")
    data = json.loads(path.read_text())
    data["format_version"] = 99
    (tmp_path / "v.json").write_text(json.dumps(data))
    with pytest.raises(CorrectionError, match="format_version"):
        read_correction(tmp_path / "v.json")


def test_design_with_correction_meets_the_request_on_model_plus_correction(correction):
    """A toy design function (the model's response inverted by Newton on the elastica) through the fixed point."""
    target = np.array([-0.5e-3, -3.0e-3, -6.0e-3])
    model = get_model("elastica")

    def design(desired):
        phi = np.radians(BASE_DEG)
        for _ in range(8):
            base = model.solve(SCENE, phi, 0.005).dx_m
            jac = np.stack(
                [(model.solve(SCENE, phi + 1e-4 * np.eye(3)[k], 0.005).dx_m - base) / 1e-4 for k in range(3)], axis=1
            )
            phi = phi + np.linalg.lstsq(jac, np.asarray(desired) - base, rcond=None)[0]
        return phi

    phi, note = design_with_correction(design, lambda p: p, list(target), 0.005, correction)
    assert "applied" in note and "not applied" not in note
    lab = model.solve(LAB, phi, 0.005).dx_m
    plain = model.solve(LAB, design(list(target)), 0.005).dx_m
    assert np.abs(lab - target).max() < 0.5 * np.abs(plain - target).max()


def test_gap_report_splits_the_gap(correction):
    (new,) = _records(1, seed=4)
    gap = gap_report(new, SCENE.with_changes(clamp_compliance_rad_per_nm=0.0), SCENE, correction)
    assert gap["nominal_rms_m"] > 0 and gap["closed_by_parameters"] == pytest.approx(0.0, abs=1e-9)
    assert gap["closed_by_correction"] > 0.5 and gap["correction_extrapolated"] is False


def test_a_correction_that_does_not_help_held_out_trials_is_not_applied(correction):
    from dataclasses import replace

    calls = []

    def design(desired):
        calls.append(desired)
        return np.radians(BASE_DEG)

    worse = replace(correction, held_out={**correction.held_out, "closed_fraction": -0.3})
    _, note = design_with_correction(design, lambda p: p, [-1e-3, -3e-3, -6e-3], 0.005, worse)
    assert "not applied" in note and "does not help" in note and len(calls) == 1
    unscored = learn_correction(CalibrationData("tentacle", _records(1)), SCENE)
    _, note = design_with_correction(design, lambda p: p, [-1e-3, -3e-3, -6e-3], 0.005, unscored)
    assert "not scored" in note
    assert correction.earns_its_use()[0]
