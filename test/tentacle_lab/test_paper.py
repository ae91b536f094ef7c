"""`tentacle paper`: the report's files and the JSON contract of docs/contract.md (the quick study)."""

from __future__ import annotations

import json

import pytest

from tentacle_lab import cli


@pytest.mark.slow
def test_paper_json_contract_and_report_files(tmp_path, capsys):
    runs = tmp_path / "runs"
    rc = cli.main(["paper", "--quick", "--json", "--cache-dir", str(tmp_path / "cache"), "--runs-dir", str(runs)])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["scenarios"]) == {"A", "B", "C"}
    for name, row in report["scenarios"].items():
        for key in (
            "requested_mm",
            "numerical_mm",
            "paper_numerical_mm",
            "predicted_experimental_mm",
            "paper_experimental_mm",
        ):
            assert key in row, (name, key)
        assert len(row["requested_mm"]) == 3 and len(row["paper_experimental_mm"]) == 3
    assert report["scene"] == "paper_strip" and report["physical_scene"] == "tentacle"
    (out,) = runs.iterdir()
    assert out.name.startswith("paper_")
    assert {"report.md", "report.json", "table1.png", "fig8.png"} <= {p.name for p in out.iterdir()}
    assert "Table I, numerical column" in (out / "report.md").read_text()


def test_predict_takes_a_scene_by_name_and_reports_it(capsys):
    rc = cli.main(
        [
            "predict",
            "--scene",
            "paper_strip",
            "--model",
            "elastica",
            "--phi-deg",
            "90",
            "90",
            "90",
            "--field-mt",
            "5",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["scene"] == "paper_strip" and out["valid"]
    assert out["dx_m"][2] < -5e-3  # the contract's sanity example: (90, 90, 90) at +5 mT bends towards -x


def test_predict_refuses_an_unknown_scene(capsys):
    assert cli.main(["predict", "--scene", "octopus", "--phi-deg", "90", "90", "90"]) == 2
    assert "unknown scene 'octopus'" in capsys.readouterr().err
