"""Campaign plumbing: the design node takes a calibrated scene through its parameter service."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from rclpy.parameter import Parameter

from tentacle_core.analysis.calibrate import CalibrationResult, calibrated_scene, write_scene_file
from tentacle_core.design.inverse import load_design_config
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene
from tentacle_design_node.node import TentacleDesignNode
from tentacle_lab.campaign import CampaignError, get_parameters, set_parameters, wait_for_designs
from tentacle_lab.design_client import request_design
from tentacle_msgs.srv import PredictShape
from tentacle_ros.client import RosSession

pytestmark = pytest.mark.ros
SCENE = load_scene()


def _result(moment: float, modulus: float) -> CalibrationResult:
    return CalibrationResult(
        moment_scale=moment,
        moment_scale_stderr=0.01,
        modulus_scale=modulus,
        modulus_scale_stderr=0.02,
        core_length_m=0.0072,
        core_length_m_stderr=1e-4,
        angle_offsets_rad={},
        angle_offsets_stderr_rad={},
        core_moment_factors={},
        residual_rms_m=1e-6,
        residual_max_m=2e-6,
        n_residuals=30,
        n_parameters=8,
        n_tentacles=1,
        n_field_levels=5,
        correlation={},
        warnings=[],
        fitted=[],
        scene_name=SCENE.name,
        success=True,
        message="",
        fit_time_s=0.1,
        n_solves=1,
    )


def test_design_node_switches_to_a_calibrated_scene(ros, tmp_path):
    config = load_design_config()
    config["babble"].update(step_deg=30.0, engine="serial")  # a small grid: the test is about the plumbing
    (tmp_path / "design.yaml").write_text(yaml.safe_dump(config))
    node = ros.add(
        TentacleDesignNode(
            context=ros.context,
            parameter_overrides=[
                Parameter("cache_dir", value=str(tmp_path / "cache")),
                Parameter("design_config_file", value=str(tmp_path / "design.yaml")),
                Parameter("train_surrogate", value=False),
            ],
        ),
        events=True,
    )
    ros.spin_in_background()
    assert ros.spin_until(lambda: node.solver is not None or bool(node.solver_error), timeout_s=120.0), "not ready"
    assert node.solver is not None and node.solver.levels, node.solver_error
    scene_file = write_scene_file(tmp_path / "calibrated.yaml", SCENE, _result(0.7, 1.1))
    phi = [math.radians(a) for a in (60.0, 120.0, 200.0)]
    with RosSession("campaign_test_client") as session:
        set_parameters(session, "tentacle_design", scene_file=str(scene_file), train_surrogate=False)
        assert get_parameters(session, "tentacle_design", ["scene_file"])["scene_file"] == str(scene_file)
        wait_for_designs(session, [-0.5e-3, -2e-3, 1e-3], 0.005, 120.0)
        response = session.call(
            PredictShape, "/tentacle_design/predict", PredictShape.Request(phi=phi, field_tesla=0.005, model="elastica")
        )
        expected = get_model("elastica").solve(calibrated_scene(SCENE, _result(0.7, 1.1)), phi, 0.005)
        assert response.success
        np.testing.assert_allclose(response.dx, expected.dx_m, rtol=1e-9)
        assert not np.allclose(response.dx, get_model("elastica").solve(SCENE, phi, 0.005).dx_m, rtol=1e-3)
        # a learned correction of this scene: the design says what it did with it
        correction = _correction_of(calibrated_scene(SCENE, _result(0.7, 1.1)), phi)
        set_parameters(session, "tentacle_design", correction_file=str(correction.write(tmp_path / "c.json")))
        designed = request_design(session, [-0.5e-3, -2e-3, 1e-3], 0.005, publish=False, timeout_s=120.0)
        assert designed.success and "learned correction" in designed.message, designed.message
        # one of another scene is refused (logged): the design is the model's alone
        other = _correction_of(SCENE, phi)
        set_parameters(session, "tentacle_design", correction_file=str(other.write(tmp_path / "other.json")))
        assert node.correction is None
        with pytest.raises(CampaignError, match="scene_file"):
            set_parameters(session, "tentacle_design", scene_file=str(tmp_path / "missing.yaml"))
    assert node.scene.name == "tentacle_calibrated" and node.solver is not None


def _correction_of(scene, phi):
    """A correction learned on ``scene`` from two trials near ``phi`` (measured = model + 50 um)."""
    from tentacle_core.analysis.calibrate import CalibrationData, TentacleRecord
    from tentacle_core.analysis.residual import learn_correction

    fields = (0.005, 0.002, 0.008)
    records = []
    for i, shift in enumerate((0.0, 0.05)):
        p = np.asarray(phi) + shift
        rows = [get_model("elastica").solve(scene, p, b) for b in fields]
        records.append(
            TentacleRecord(
                f"t{i}",
                p,
                np.array(fields),
                np.array([r.dx_m + 5e-5 for r in rows]),
                np.array([r.dy_m for r in rows]),
            )
        )
    return learn_correction(CalibrationData("tentacle", records), scene)


def test_calibrate_command_prints_the_contract_and_writes_a_scene(tmp_path, capsys):
    from tentacle_core.sim.plant import Fabrication, PlantSolver, fabricate
    from tentacle_lab.calibrate import main
    from trial_bags import plant_trial_bag

    phi = np.radians([90.0, 90.0, 90.0])
    tentacle = fabricate(SCENE, phi, Fabrication(0.75, 1.1), np.random.default_rng(0))
    bag = plant_trial_bag(tmp_path / "bag", "cli", phi, PlantSolver(tentacle, "elastica"))
    out = tmp_path / "calibrated.yaml"
    assert main([str(bag), "--json", "--out", str(out)]) == 0
    result = __import__("json").loads(capsys.readouterr().out)
    for key in ("moment_scale", "moment_scale_stderr", "modulus_scale", "modulus_scale_stderr"):
        assert math.isfinite(result[key])
    assert result["moment_scale"] == pytest.approx(0.75, rel=0.03)
    assert load_scene(out).cores.remanence_tesla == pytest.approx(SCENE.cores.remanence_tesla * result["moment_scale"])
    assert main([str(tmp_path / "no_such_bag")]) == 2


def test_report_says_per_round_what_the_parameters_and_the_correction_closed(tmp_path):
    from tentacle_lab.campaign import markdown, write_report

    calibration = {
        **_result(0.7, 1.1).to_json(),
        "clamp_compliance_rad_per_nm": 2.5e4,
        "clamp_compliance_rad_per_nm_stderr": 1e3,
        "tip_mass_kg": 5.1e-6,
        "tip_mass_kg_stderr": 0.4e-6,
    }
    rounds = [
        {
            "round": n,
            "design_scene": "tentacle",
            "predicted_m": [-7e-4, -4e-3, -9.5e-3],
            "measured_m": [-6e-4, -3e-3, -7e-3],
            "raw_mape": 0.2,
            "normalised_mape": 0.01,
            "calibration": calibration,
            "gap": gap,
        }
        for n, gap in (
            (1, {"nominal_rms_m": 9.6e-4, "calibrated_rms_m": None, "corrected_rms_m": None}),
            (
                2,
                {
                    "nominal_rms_m": 9.0e-4,
                    "calibrated_rms_m": 1.2e-4,
                    "corrected_rms_m": 4e-5,
                    "closed_by_parameters": 0.87,
                    "closed_by_correction": 0.09,
                    "correction_extrapolated": False,
                },
            ),
        )
    ]
    report = {
        "campaign_id": "campaign_test",
        "requested_m": [-7e-4, -4e-3, -9.5e-3],
        "field_tesla": 0.005,
        "nominal_scene": "tentacle",
        "rounds": rounds,
        "truth_simulation_only": None,
    }
    text = markdown(report)
    assert "| 2 | 25.000 ± 1.000 | 5.100 ± 0.400 | 900 | 87 % | 9 % |" in text
    assert "| 1 |" in text and "| 960 | - | - |" in text
    write_report(report, tmp_path)
    assert (tmp_path / "campaign.png").stat().st_size > 0
