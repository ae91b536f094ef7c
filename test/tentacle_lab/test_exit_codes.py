"""One exit-code convention for every command: 0 done, 1 the request could not be met, 2 bad input.

Each command is run in-process through ``tentacle_lab.cli.main`` (the console script's entry point);
the ones that need a running lab are given input bad enough to be refused before any ROS call, or no
lab at all (the request cannot be met).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tentacle_lab import cli, design_client
from tentacle_msgs.srv import DesignTentacle

BAD_INPUT = [
    ["no-such-command"],
    [],
    ["predict", "--phi-deg", "nan", "0", "0"],
    ["predict", "--phi-deg", "90", "90"],  # the scene has three segments
    ["predict", "--model", "quadratic", "--phi-deg", "90", "90", "90"],
    ["predict", "--scene", "no_such_scene", "--phi-deg", "90", "90", "90"],
    ["design", "--dx-mm", "nan", "1", "2"],
    ["design", "--dx-mm", "1", "2", "3", "--field-mt", "inf"],
    ["trial", "--dx-mm", "1", "2", "nan"],
    ["trial", "--scenario", "D"],
    ["campaign", "--dx-mm", "nan", "1", "2", "--rounds", "1"],
    ["up", "--config", "/no/such/lab.yaml"],
    ["demo", "--config", "/no/such/lab.yaml"],
    ["paper", "--no-such-option"],
    ["view", "--no-such-option"],  # refused by ROS, which takes the options the command does not know
    ["record", "--no-such-option"],
]


def _exit_code(argv: list[str]) -> int:
    try:
        return cli.main(argv)
    except SystemExit as exc:  # argparse refuses with SystemExit(2)
        return int(exc.code or 0)


@pytest.mark.parametrize("argv", BAD_INPUT, ids=lambda a: " ".join(a) or "(nothing)")
def test_bad_input_exits_2_with_a_reason(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(argv) == 2
    assert capsys.readouterr().err.strip(), "a refusal says why on stderr"


def test_bad_bags_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty").mkdir()
    for command in ("analyze", "calibrate", "replay"):
        assert _exit_code([command, str(tmp_path / "nothing")]) == 2, command
        assert capsys.readouterr().err.strip()
    assert _exit_code(["analyze", str(tmp_path / "empty")]) == 2


def test_help_is_done_and_lists_every_command_in_aligned_columns(capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(["--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = [line for line in lines if line.startswith("  ") and line.split()[0] in cli.COMMANDS]
    assert [r.split()[0] for r in rows] == list(cli.COMMANDS)
    help_columns = {r.rindex(cli.COMMANDS[r.split()[0]][1]) for r in rows}
    assert len(help_columns) == 1, f"help texts start in different columns: {sorted(help_columns)}"
    assert all(len(r) <= 100 for r in rows), "one short line per command"
    assert "rclpy" not in "\n".join(lines) and "torch" not in "\n".join(lines), "no internal notes"


def test_predict_of_a_valid_design_is_done(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["predict", "--model", "linear", "--phi-deg", "90", "90", "90", "--field-mt", "0.01", "--json"]
    assert _exit_code(argv) == 0
    assert json.loads(capsys.readouterr().out)["converged"] is True


def _response(feasible: bool) -> DesignTentacle.Response:
    return DesignTentacle.Response(
        success=True,
        message="not reachable at 5.0 mT" if not feasible else "reachable",
        phi=[1.0, 2.0, 3.0],
        grid_phi=[1.05, 2.09, 3.14],
        predicted_dx=[0.9e-3, 4.4e-3, 4.8e-3],
        verified_dx=[0.95e-3, 4.37e-3, 4.83e-3],
        grid_predicted_dx=[0.9e-3, 4.4e-3, 4.8e-3],
        verified_by="elastica",
        feasible=feasible,
        stable=True,
        scale=2.07,
        min_field_tesla=0.0,
        error_mape=0.17,
        error_max=1.63e-3,
        method_used="surrogate+physics",
    )


def test_an_out_of_reach_design_is_never_a_success() -> None:
    data = design_client.response_to_dict(_response(feasible=False))
    assert data["feasible"] is False and data["success"] is False and data["designed"] is True
    data = design_client.response_to_dict(_response(feasible=True))
    assert data["feasible"] is True and data["success"] is True


def test_the_out_of_reach_line_says_how_far_and_what_would_reach() -> None:
    line = design_client.out_of_reach_line([2e-3, 6e-3, 5e-3], 5e-3, _response(feasible=False))
    assert "\n" not in line and "out of reach at +5.0 mT" in line
    assert "(0.95, 4.37, 4.83) mm" in line and "misses by up to 1.63 mm" in line
    assert "1/2.07 of its size" in line and "no field up to the coil's limit" in line
    assert design_client.out_of_reach_line([2e-3, 6e-3, 5e-3], 5e-3, _response(feasible=True)) == ""
    table = design_client.format_table([2e-3, 6e-3, 5e-3], _response(feasible=False), 5e-3)
    assert line in table


def test_design_without_a_lab_is_a_request_not_met(capsys: pytest.CaptureFixture[str]) -> None:
    assert _exit_code(["design", "--dx-mm", "1", "2", "3", "--timeout", "1"]) == 1
    assert "tentacle up" in capsys.readouterr().err
