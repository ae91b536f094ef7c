"""`tentacle trial`: the multi-shape plan and its argument checks (the recorded run needs the lab)."""

from __future__ import annotations

import math

import pytest

from tentacle_lab import trial


def test_multishape_plan_visits_each_field_in_order():
    plan = trial.TrialPlan.multishape(
        [((1e-3, 3e-3, 8e-3), 0.005, 0.0), ((-1e-3, -3e-3, -8e-3), -0.005, math.radians(30.0))]
    )
    assert plan.is_multishape and plan.scenario == "multishape"
    assert plan.setpoints_tesla == (0.005, -0.005) and plan.field_tesla == 0.005
    assert plan.setpoint_angle_rad(1) == pytest.approx(math.radians(30.0)) and plan.setpoint_angle_rad(5) == 0.0
    assert plan.desired_dx_m == (1e-3, 3e-3, 8e-3)  # the trial-level request is shape 1's
    with pytest.raises(trial.TrialError):
        trial.TrialPlan.multishape([((1e-3, 3e-3, 8e-3), 0.005, 0.0)])


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--dx-mm", "1", "3", "8", "--field-mt", "5", "--dx-mm", "-1", "-3", "-8"], "need 2 --field-mt"),
        (
            [
                "--dx-mm",
                "1",
                "3",
                "8",
                "--field-mt",
                "5",
                "--dx-mm",
                "-1",
                "-3",
                "-8",
                "--field-mt",
                "-5",
                "--identify",
            ],
            "single-shape",
        ),
        (["--dx-mm", "1", "3", "8", "--field-mt", "5", "--field-angle-deg", "30"], "several --dx-mm"),
    ],
)
def test_bad_multishape_arguments_are_refused_before_the_lab_is_touched(argv, needle, capsys):
    with pytest.raises(SystemExit) as exit_info:
        trial.main(argv)
    assert exit_info.value.code == 2 and needle in capsys.readouterr().err
