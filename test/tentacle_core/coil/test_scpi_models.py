"""The scpi backend's command tables against pyvisa-sim descriptions of the supplies.

Each simulated device in scpi_supplies.sim.yaml answers only the commands its maker's manual lists
and files anything else as an error, so a table entry a supply does not know fails its test.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tentacle_core.coil.backends import BackendError
from tentacle_core.coil.backends.scpi import ScpiCoilBackend, parse_error, parse_number
from tentacle_core.coil.backends.scpi_models import BUILTIN_MODELS, ScpiModelError, model_from_options
from tentacle_core.coil.helmholtz import load_coil_config

pytest.importorskip("pyvisa_sim")
LIBRARY = f"{Path(__file__).with_name('scpi_supplies.sim.yaml')}@sim"
RESOURCES = {
    "kepco_bop": "TCPIP0::127.0.0.1::5025::SOCKET",
    "keysight_n6700": "TCPIP0::127.0.0.1::5026::SOCKET",
    "tdk_genesys": "TCPIP0::127.0.0.1::5027::SOCKET",
}


def backend(model, resource=None, **options):
    config = load_coil_config()
    return ScpiCoilBackend(
        config, {"model": model, "resources": [resource or RESOURCES[model]], "visa_library": LIBRARY, **options}
    )


@pytest.mark.parametrize("model", sorted(RESOURCES))
def test_each_table_identifies_initialises_sets_and_reads_back(model):
    supply = backend(model)
    link = supply.links[0]
    assert supply.identities[0] == link.query("*IDN?")
    assert float(link.query(supply.model.voltage_limit.split()[0] + "?")) == pytest.approx(30.0)
    assert link.query(supply.model.output_query) == "OFF"  # initialised with the output off
    supply.enable()
    assert link.query(supply.model.output_query) == "ON"
    supply.set_currents(np.array([1.25]))
    reading = supply.poll(0.0)
    assert reading.currents_a[0] == pytest.approx(1.25, abs=1e-4)
    assert reading.field_tesla == pytest.approx(supply.config.axes[0].field_constant_tesla_per_a * 1.25, rel=1e-3)
    assert reading.faults == ()  # no command of the table was unknown to the supply
    supply.close()
    assert link.failure == ""


def test_the_bipolar_table_writes_negative_currents_as_they_are():
    supply = backend("kepco_bop")
    supply.enable()
    supply.set_currents(np.array([-2.5]))
    assert supply.poll(0.0).currents_a[0] == pytest.approx(-2.5, abs=1e-4)
    supply.close()


def test_the_relay_table_turns_the_relay_and_drives_the_magnitude():
    supply = backend("keysight_n6700")
    link = supply.links[0]
    supply.enable()
    assert link.query("OUTP:REL:POL?") == "NORM"
    supply.set_currents(np.array([-1.0]))  # the supply is at 0 A: the relay may turn at once
    supply.poll(0.0)
    assert link.query("OUTP:REL:POL?") == "REV"
    assert link.query(supply.model.output_query) == "ON"  # back on after the flip
    supply.poll(1.0)  # after relay_settle_s the magnitude is driven
    reading = supply.poll(1.1)
    assert reading.currents_a[0] == pytest.approx(-1.0, abs=1e-4)  # the sign is the relay's
    assert float(link.query("MEAS:CURR?")) == pytest.approx(1.0, abs=1e-4)
    supply.close()


def test_a_command_the_supply_does_not_know_is_a_fault_word():
    supply = backend("tdk_genesys")
    supply.links[0].write("FUNC:MODE CURR")  # a Kepco command a Genesys does not have
    reading = supply.poll(0.0)
    assert any("-100" in word and "axis y" in word for word in reading.faults), reading.faults
    assert "-100" in supply.axis_fault_reasons[0]
    supply.close()


def test_a_table_with_a_command_the_supply_refuses_fails_at_configure():
    with pytest.raises(BackendError, match="refused its initialisation"):
        backend(
            "genesys_as_kepco",
            RESOURCES["tdk_genesys"],
            models={"genesys_as_kepco": {"base": "kepco_bop", "idn_contains": ["LAMBDA"]}},
        )


def test_identity_is_checked_against_the_model():
    with pytest.raises(BackendError, match="not a tdk_genesys"):
        backend("tdk_genesys", RESOURCES["kepco_bop"])


def test_serial_resources_work_the_same():
    supply = backend("kepco_bop", "ASRL1::INSTR")
    assert supply.identities[0].startswith("KEPCO")
    supply.close()


def test_model_tables_from_config():
    custom = model_from_options(
        {
            "model": "genesys_relay",
            "models": {
                "genesys_relay": {
                    "base": "tdk_genesys",
                    "polarity_command": "DIG:DATA {state}",
                    "polarity_positive": "0",
                    "polarity_negative": "1",
                    "init": ["*RST"],
                }
            },
        }
    )
    assert custom.has_relay and custom.polarity(-1) == "DIG:DATA 1" and custom.init == ("*RST",)
    assert custom.current_setpoint == BUILTIN_MODELS["tdk_genesys"].current_setpoint
    assert model_from_options({}) is BUILTIN_MODELS["kepco_bop"]


@pytest.mark.parametrize(
    ("options", "words"),
    [
        ({"model": "nope"}, "unknown scpi model"),
        ({"model": "x", "models": {"x": {"curent_setpoint": "CURR {value}"}}}, "unknown keys"),
        ({"model": "x", "models": {"x": {"bipolar": "yes"}}}, "true or false"),
        ({"model": "x", "models": {"x": {"base": "nope"}}}, "base"),
        ({"model": "x", "models": {"x": {"relay_settle_s": -1.0}}}, "relay_settle_s"),
        ({"model": "x", "models": {"x": {"bipolar": False, "polarity_command": "P {state}"}}}, "polarity_positive"),
        ({"models": ["x"]}, "mapping"),
    ],
)
def test_malformed_tables_are_refused_with_the_key(options, words):
    with pytest.raises(ScpiModelError, match=words):
        model_from_options(options)


def test_reply_parsers():
    assert parse_number("+1.25000E+00\n", "q") == 1.25
    assert parse_error('-222,"Data out of range"') == (-222, "Data out of range")
    for bad in ("nan", "abc", ""):
        with pytest.raises(ValueError):
            parse_number(bad, "q")
    with pytest.raises(ValueError):
        parse_error("No error")


def test_replace_keeps_table_checks():
    with pytest.raises(ScpiModelError):
        replace(BUILTIN_MODELS["kepco_bop"], relay_settle_s=float("nan"))
