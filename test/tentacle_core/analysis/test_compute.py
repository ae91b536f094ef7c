"""analysis: medians over settled windows, MAPE by hand, Table I, figures, truncated bags."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tentacle_core import bags as bagio
from tentacle_core.analysis import compute as analysis
from tentacle_core.analysis.report import markdown, write_report
from tentacle_lab.analyze import main as analyze_main
from trial_bags import FRAMES_A, FRAMES_B, shape_trial_bag, single_trial_bag


@pytest.fixture
def bags(tmp_path: Path) -> tuple[Path, Path]:
    a = shape_trial_bag(tmp_path / "A", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A, rng_seed=1)
    b = shape_trial_bag(tmp_path / "B", "B", [-1, -2, 1], [-1.0, -1.9, 1.1], FRAMES_B, rng_seed=2)
    return a, b


def test_measurement_is_the_median_of_valid_frames_in_the_settled_window(bags):
    trial = analysis.analyze_bag(bags[0])
    assert trial.scenario == "A" and trial.trial_id == "trial_A" and trial.complete
    assert [w.index for w in trial.setpoints] == [0, 1]
    last = trial.setpoints[1]
    assert (last.n_valid, last.n_invalid) == (3, 1)  # transient and post-end frames are outside
    assert last.dx_m == pytest.approx([2.2e-3, 5.8e-3, 5.1e-3], abs=1e-15)
    assert trial.measured_dx_m == last.dx_m
    assert last.ground_truth_dx_m == pytest.approx([1.98e-3, 5.22e-3, 4.59e-3], abs=1e-15)
    assert trial.setpoints[0].dx_m == [0.0, 0.0, 0.0]
    assert trial.numerical_dx_m == pytest.approx([2.1e-3, 6.4e-3, 5.4e-3])


def test_mape_of_one_scenario_by_hand(bags):
    trial = analysis.analyze_bag(bags[0])
    # raw: (|2.2-2| + |5.8-6| + |5.1-5|) / (2 + 6 + 5) = 0.5 / 13
    assert trial.mape_raw == pytest.approx(0.5 / 13, rel=1e-12)
    # normalised: d * 13 / 13.1 -> 2.18321.., 5.75572.., 5.06106..
    s = 13 / 13.1
    expected = (abs(2.2 * s - 2) + abs(5.8 * s - 6) + abs(5.1 * s - 5)) / 13
    assert trial.mape_normalised == pytest.approx(expected, rel=1e-9)
    assert trial.mape_normalised == pytest.approx(0.0375808, rel=1e-5)
    # numerical: (0.1 + 0.4 + 0.4) / 13
    assert trial.numerical_mape == pytest.approx(0.9 / 13, rel=1e-9)


def test_mape_across_scenarios_sums_before_dividing(bags):
    report = analysis.analyze(bags)
    assert [t.scenario for t in report.trials] == ["A", "B"]
    # B raw: (0.1 + 0.1 + 0.2) / 4; across: (0.5 + 0.4) / (13 + 4), not the mean of the two
    assert report.mape_raw == pytest.approx(0.9 / 17, rel=1e-9)
    sa, sb = 13 / 13.1, 4 / 4.2
    norm = (
        abs(2.2 * sa - 2)
        + abs(5.8 * sa - 6)
        + abs(5.1 * sa - 5)
        + abs(-1.1 * sb + 1)
        + abs(-1.9 * sb + 2)
        + abs(1.2 * sb - 1)
    ) / 17
    assert report.mape_normalised == pytest.approx(norm, rel=1e-9)
    assert report.numerical_mape == pytest.approx((0.9 + 0.2) / 17, rel=1e-9)


def test_mape_functions_reject_bad_input():
    with pytest.raises(analysis.AnalysisError, match="same shape"):
        analysis.mape_raw([[1.0, 2.0]], [[1.0]])
    with pytest.raises(analysis.AnalysisError, match="zero"):
        analysis.mape_raw([[1.0]], [[0.0]])
    assert analysis.normalise_scenario([0.0, 0.0], [1.0, 1.0]).tolist() == [0.0, 0.0]


def test_report_markdown_json_and_figures(bags, tmp_path: Path):
    single = single_trial_bag(tmp_path / "S", [-0.01, 0.0, 0.01], [7.0, 0.0, -7.0])
    report = analysis.analyze([*bags, single], models=["elastica"])
    text = markdown(report)
    assert "| A (trial_A) | requested | +2.00 (+33 %) | +6.00 (+100 %) | +5.00 (+83 %)" in text
    assert "| | measured | +2.20 (+38 %) | +5.80 (+100 %) | +5.10 (+88 %) | 3.8 % | 3.8 % |" in text
    assert f"raw MAPE **{100 * 0.9 / 17:.1f} %**" in text
    assert "| +10.0 | 3 | -7.000 |" in text
    data = report.to_json()
    json.dumps(data, allow_nan=False)  # plain, finite JSON
    assert data["trials"][0]["measured_dx_m"] == pytest.approx([2.2e-3, 5.8e-3, 5.1e-3])
    curve = data["fig8_curves"]["trial_single"]["elastica"]
    assert curve[1] == 0.0 and curve[0] > 0 > curve[2]  # phi = 90 deg: positive field bends to -x
    paths = write_report(report, tmp_path / "out")
    for name in ("report.md", "report.json", "fig8.png", "fig9.png"):
        assert paths[name].stat().st_size > 0
    assert json.loads(paths["report.json"].read_text()) == data


def test_result_depends_on_stamps_not_receive_times(tmp_path: Path):
    one = analysis.analyze([shape_trial_bag(tmp_path / "1", "A", [2, 6, 5], [2, 6, 5], FRAMES_A, rng_seed=3)])
    two = analysis.analyze([shape_trial_bag(tmp_path / "2", "A", [2, 6, 5], [2, 6, 5], FRAMES_A, rng_seed=4)])
    strip = lambda d: [{k: v for k, v in t.items() if k != "path"} for t in d["trials"]]  # noqa: E731
    assert strip(one.to_json()) == strip(two.to_json())


def test_truncated_bag_gives_a_partial_analysis_with_a_warning(bags, tmp_path: Path):
    data = bagio.storage_file(bags[0]).read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut.mcap").write_bytes(data[: len(data) // 2])
    contents = bagio.read_messages(cut)
    assert 0 < len(contents) < len(bagio.read_messages(bags[0]))
    trial = analysis.analyze_bag(cut)
    assert not trial.complete
    assert any("not closed" in w for w in trial.warnings)


def test_bags_without_trial_events_give_a_clear_error(tmp_path: Path, capsys):
    with bagio.BagWriter(tmp_path / "empty") as writer:
        writer.add_topic("/trial/events", "tentacle_msgs/msg/TrialEvent")
    with pytest.raises(analysis.AnalysisError, match="no /trial/events"):
        analysis.analyze([tmp_path / "empty"])
    with pytest.raises(analysis.AnalysisError, match="no bag given"):
        analysis.analyze([])
    assert analyze_main([str(tmp_path / "empty")]) == 2
    assert analyze_main([str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "is this a trial bag?" in err and "no such bag" in err


def test_analyze_main_prints_and_writes(bags, tmp_path: Path, capsys):
    assert analyze_main([str(b) for b in bags] + ["-o", str(tmp_path / "r"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mape_raw"] == pytest.approx(0.9 / 17)
    assert (tmp_path / "r" / "fig9.png").is_file()


def test_multishape_trial_reports_mape_per_shape(tmp_path):
    """Two shapes of one design (+5 mT, then -5 mT at 30 deg): each window is its shape's measurement."""
    import math

    from trial_bags import multishape_trial_bag

    shapes = [([1.0, 2.0, 4.0], 0.005, 0.0), ([-1.0, -2.0, 2.0], -0.005, math.radians(30.0))]
    frames = [[[1.1, 2.0, 4.0]] * 3, [[-1.0, -2.2, 2.0], [-1.0, -2.2, 2.0], [-1.0, -2.0, 2.0]]]
    bag = multishape_trial_bag(tmp_path / "ms", shapes, [[1.0, 2.0, 4.0], [-1.0, -2.0, 2.1]], frames)
    trial = analysis.analyze_bag(bag)
    assert [s.index for s in trial.shapes] == [0, 1]
    first, second = trial.shapes
    assert first.mape_raw == pytest.approx(0.1 / 7.0) and second.mape_raw == pytest.approx(0.2 / 5.0)
    assert second.numerical_mape == pytest.approx(0.1 / 5.0) and second.field_angle_rad == pytest.approx(
        math.radians(30)
    )
    assert trial.measured_dx_m == pytest.approx([1.1e-3, 2.0e-3, 4.0e-3])  # shape 1, matched by index not field
    report = analysis.analyze([bag])
    assert report.mape_raw == pytest.approx(0.3 / 12.0)  # each shape counts as a scenario
    assert report.to_json()["trials"][0]["shapes"][1]["mape_raw"] == pytest.approx(0.04)
    text = markdown(report)
    assert "shape 2 (-5.0 mT at 30 deg)" in text and "| 4.0 % |" in text
