"""`tentacle design` and `tentacle predict`: argument checks and the multi-shape table (no service needed)."""

from __future__ import annotations

import json
import math

import pytest

from tentacle_lab import cli, design_client
from tentacle_msgs.srv import DesignTentacle


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--dx-mm", "1", "0", "-5", "--field-mt", "5", "--dx-mm", "-1", "-2", "1"], "need 2 --field-mt"),
        (["--dx-mm", "1", "0", "-5", "--field-mt", "5", "--field-mt", "-5"], "one --field-mt per --dx-mm"),
        (
            [
                "--dx-mm",
                "1",
                "0",
                "-5",
                "--field-mt",
                "5",
                "--dx-mm",
                "-1",
                "-2",
                "1",
                "--field-mt",
                "-5",
                "--field-angle-deg",
                "10",
            ],
            "once per shape",
        ),
    ],
)
def test_pairs_that_do_not_match_are_refused_before_any_call(argv, needle, capsys):
    with pytest.raises(SystemExit) as exit_info:
        design_client.main(argv)
    assert exit_info.value.code == 2 and needle in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--dx-mm", "1", "2", "3", "--verify"], "--verify needs --fidelity fem3d"),
        (["--dx-mm", "1", "2", "3", "--fidelity", "fem3d", "--method", "grid"], "drop --method"),
    ],
)
def test_fidelity_options_that_do_not_fit_are_refused_before_any_call(argv, needle, capsys):
    with pytest.raises(SystemExit) as exit_info:
        design_client.main(argv)
    assert exit_info.value.code == 2 and needle in capsys.readouterr().err


def test_multishape_table_shows_each_shape_and_the_limiting_pair():
    response = DesignTentacle.Response(
        success=True,
        message="not reachable as a set: shape 2 limits it",
        phi=[1.0, 2.0, 3.0],
        grid_phi=[1.05, 2.09, 3.14],
        verified_dx=[1e-3, 0.0, -5e-3, -1e-3, -2e-3, 0.5e-3],
        feasible=False,
        stable=True,
        n_shapes=2,
        error_max_per_shape=[1e-5, 5e-4],
        error_mape_per_shape=[0.001, 0.1],
        error_max=5e-4,
        limiting_shape=1,
        path_stable=False,
        path_message="snap-through at 0.400 of the way",
        method_used="surrogate+physics",
    )
    text = design_client.format_multishape(
        [1e-3, 0.0, -5e-3, -1e-3, -2e-3, 1e-3], [5e-3, -5e-3], [0.0, math.radians(30)], response
    )
    assert "shape 2 at -5.00 mT at 30 deg" in text and "limiting pair: shape 2" in text
    assert "10.00 % MAPE" in text and "snap-through" in text
    data = design_client.response_to_dict(response)
    assert data["limiting_shape"] == 1 and data["error_mape_per_shape"] == [0.001, 0.1]
    json.dumps(data)  # plain JSON, as --json prints it


def test_predict_takes_a_field_angle(capsys):
    assert (
        cli.main(
            [
                "predict",
                "--model",
                "elastica",
                "--phi-deg",
                "0",
                "0",
                "0",
                "--field-mt",
                "5",
                "--field-angle-deg",
                "90",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["field_angle_rad"] == pytest.approx(math.pi / 2) and all(dx > 0 for dx in out["dx_m"])
    assert cli.main(["predict", "--model", "elastica", "--phi-deg", "0", "0", "0", "--field-angle-deg", "nan"]) == 2


def test_the_table_and_the_json_carry_the_expected_error_on_made_tentacles():
    response = DesignTentacle.Response(
        success=True,
        feasible=True,
        stable=True,
        phi=[0.7, 0.4, 5.0],
        grid_phi=[0.79, 0.52, 5.0],
        predicted_dx=[-0.48e-3, -1.47e-3, 1.42e-3],
        verified_dx=[-0.48e-3, -1.47e-3, 1.42e-3],
        grid_predicted_dx=[0.0, 0.0, 0.0],
        alternative_phi=[2.6, 0.4, 5.0, 0.7, 2.8, 3.4],
        expected_raw_mape_p50=0.075,
        expected_raw_mape_p90=0.158,
        expected_dx_sigma_m=[2.6e-5, 9.1e-5, 2.4e-4],
        expected_raw_mape_p50_per_shape=[0.075],
        expected_raw_mape_p90_per_shape=[0.158],
        expected_method="linear",
        robust=True,
        alternative_expected_raw_mape_p50=[0.08, 0.264],
    )
    text = design_client.format_table([-0.479e-3, -1.474e-3, 1.424e-3], response)
    assert "raw MAPE p50 7.5 %, p90 15.8 %" in text and "least sensitive design" in text
    assert "0.026, 0.091, 0.240 mm" in text and "p50 8.0 to 26.4 %" in text
    data = design_client.response_to_dict(response)
    assert data["expected_raw_mape_p50"] == 0.075 and data["expected_method"] == "linear" and data["robust"]
    assert data["alternative_expected_raw_mape_p50"] == [0.08, 0.264]
    json.dumps(data)
    response.expected_raw_mape_p50 = math.nan  # not evaluated: no line, no made-up number
    assert "expected on made tentacles" not in design_client.format_table([0.0, 0.0, 1e-3], response)
