"""`tentacle coil check` against the supply simulator over TCP: a good supply, a miswired coil, none."""

import json
from dataclasses import replace

import pytest
import yaml

from tentacle_core.config import CONFIG_DIR
from tentacle_core.sim.supply import SupplySimulator, models_from_coil_file
from tentacle_lab.coil_check import main


def coil_file(tmp_path, resources):
    data = yaml.safe_load((CONFIG_DIR / "coil.yaml").read_text())
    data["backends"]["scpi"]["resources"] = resources
    path = tmp_path / "coil.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def run(capsys, *argv):
    code = main(["check", *argv, "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_a_good_supply_passes_every_step(tmp_path, capsys):
    sim = SupplySimulator(models_from_coil_file()).start()
    try:
        code, report = run(capsys, "--coil-config", coil_file(tmp_path, sim.resources))
    finally:
        sim.stop()
    assert code == 0 and report["ok"], report
    assert report["identify"][0]["idn"].startswith("KEPCO,BOP")
    ramp = report["ramps"][0]
    assert ramp["measured_field_tesla"] == pytest.approx(0.001, rel=0.01)
    assert ramp["resistance_ohm"] == pytest.approx(4.8, rel=0.02)  # the simulator's winding
    state = sim.supplies[0].snapshot()
    assert abs(state["current_a"]) < 1e-3 and not state["output_on"]  # left safe


def test_a_winding_of_twice_the_resistance_is_reported(tmp_path, capsys):
    models = [replace(m, resistance_ohm=2 * m.resistance_ohm) for m in models_from_coil_file()]
    sim = SupplySimulator(models).start()
    try:
        code, report = run(capsys, "--coil-config", coil_file(tmp_path, sim.resources))
    finally:
        sim.stop()
    assert code == 1 and report["step"] == "test ramp"
    assert "check the wiring" in report["reason"]


def test_no_supply_fails_at_identify(tmp_path, capsys):
    code, report = run(capsys, "--coil-config", coil_file(tmp_path, ["TCPIP0::127.0.0.1::1::SOCKET"]))
    assert code == 1 and report["step"] == "identify" and "axis y" in report["reason"]


def test_bad_arguments(capsys):
    assert main(["check", "--field-mt", "50"]) == 2
