"""`tentacle predict` refuses what the physics refuses, at once, and never calls an invalid answer valid."""

from tentacle_lab.cli import main as tentacle


def test_the_cli_refuses_an_absurd_field_with_a_message(capsys):
    code = tentacle(["predict", "--model", "linear", "--phi-deg", "90", "90", "90", "--field-mt", "1e9", "--json"])
    assert code == 2
    assert "beyond the validity" in capsys.readouterr().err


def test_the_cli_exits_nonzero_outside_validity(capsys):
    code = tentacle(["predict", "--model", "linear", "--phi-deg", "90", "90", "90", "--field-mt", "5", "--json"])
    assert code == 1
    assert '"valid": false' in capsys.readouterr().out
