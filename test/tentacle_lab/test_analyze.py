"""`tentacle analyze`: where the report goes (beside the bags, or -o) and that it says where."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tentacle_lab.analyze import default_output_dir
from tentacle_lab.analyze import main as analyze_main
from trial_bags import FRAMES_A, FRAMES_B, shape_trial_bag

REPORT_FILES = ("report.md", "report.json", "fig8.png", "fig9.png")


@pytest.fixture
def bags(tmp_path: Path) -> tuple[Path, Path]:
    a = shape_trial_bag(tmp_path / "runs" / "A", "A", [2, 6, 5], [2.1, 6.4, 5.4], FRAMES_A, rng_seed=1)
    b = shape_trial_bag(tmp_path / "runs" / "B", "B", [-1, -2, 1], [-1.0, -1.9, 1.1], FRAMES_B, rng_seed=2)
    return a, b


def _written(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.stat().st_size > 0)


def test_one_bag_gets_its_report_beside_it(bags: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert analyze_main([str(bags[0])]) == 0
    out_dir = bags[0].parent / "A_report"
    assert _written(out_dir) == sorted(REPORT_FILES)
    captured = capsys.readouterr()
    assert f"report written to {out_dir}" in captured.err
    assert captured.out.startswith("# Trial report")
    assert json.loads((out_dir / "report.json").read_text())["mape_raw"] == pytest.approx(0.5 / 13)


def test_several_bags_share_a_report_in_their_folder(
    bags: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert analyze_main([str(b) for b in bags] + ["--json"]) == 0
    out_dir = bags[0].parent / "report"
    assert default_output_dir([str(b) for b in bags]) == out_dir.resolve()
    assert _written(out_dir) == sorted(REPORT_FILES)
    captured = capsys.readouterr()
    assert json.loads(captured.out)["mape_raw"] == pytest.approx(0.9 / 17)  # stdout stays one JSON document
    assert str(out_dir) in captured.err


def test_output_option_names_the_folder(
    bags: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert analyze_main([str(bags[1]), "-o", str(tmp_path / "elsewhere")]) == 0
    assert _written(tmp_path / "elsewhere") == sorted(REPORT_FILES)
    assert not (bags[1].parent / "B_report").exists()
    assert str(tmp_path / "elsewhere") in capsys.readouterr().err


def test_an_output_that_cannot_be_written_is_bad_input(
    bags: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert analyze_main([str(bags[0]), "-o", str(blocker / "report")]) == 2
    assert "name a folder with -o" in capsys.readouterr().err
