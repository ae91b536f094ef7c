"""Per-model SCPI command tables for the ``scpi`` coil backend.

A table says how one kind of supply is identified, initialised, set and read. The default is a
bipolar current-mode supply of the Kepco BOP class (IEEE 488.2 + SCPI); the others are written from
their makers' programming manuals. A lab adds its own under ``backends: scpi: models:`` in the coil
config (every key optional, missing keys are the Kepco BOP's) and names it with ``model:``.

A *unipolar* supply (``bipolar: false``) only makes currents of one sign; a polarity relay after it
makes the other. The backend never flips that relay under load: it ramps the output to zero, waits
until the measured current is below ``relay_switch_below_a``, sends ``polarity_command`` with
``polarity_positive`` / ``polarity_negative``, waits ``relay_settle_s`` and only then drives the new
sign. A unipolar table without a ``polarity_command`` refuses negative currents with an error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any


class ScpiModelError(ValueError):
    """A command table in the coil config is malformed; the message names the key."""


@dataclass(frozen=True)
class ScpiModel:
    """How to talk to one kind of supply. Commands take ``{value}`` (a float) or ``{state}``."""

    name: str
    #: substrings that must all appear (case-insensitive) in the ``*IDN?`` reply; empty accepts any
    idn_contains: tuple[str, ...] = ("KEPCO", "BOP")
    identify: str = "*IDN?"
    #: sent in order at configure and on every reconnect (after *IDN? was checked)
    init: tuple[str, ...] = ("*RST", "*CLS", "FUNC:MODE CURR")
    voltage_limit: str = "VOLT {value:.4f}"
    current_setpoint: str = "CURR {value:.5f}"
    output_on: str = "OUTP ON"
    output_off: str = "OUTP OFF"
    output_query: str = "OUTP?"
    measure_current: str = "MEAS:CURR?"
    measure_voltage: str = "MEAS:VOLT?"
    error_query: str = "SYST:ERR?"
    #: a reply whose leading integer is this means the queue is empty
    no_error_code: int = 0
    operation_complete: str = "*OPC?"
    bipolar: bool = True
    polarity_command: str = ""
    polarity_positive: str = ""
    polarity_negative: str = ""
    relay_switch_below_a: float = 0.02
    relay_settle_s: float = 0.02

    def __post_init__(self) -> None:
        if not self.bipolar and self.polarity_command and not (self.polarity_positive and self.polarity_negative):
            raise ScpiModelError(
                f"scpi model {self.name!r}: polarity_command needs polarity_positive and polarity_negative"
            )
        for key in ("relay_switch_below_a", "relay_settle_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0.0):
                raise ScpiModelError(f"scpi model {self.name!r}: {key} must be a number >= 0, got {value!r}")

    @property
    def has_relay(self) -> bool:
        return not self.bipolar and bool(self.polarity_command)

    def polarity(self, sign: int) -> str:
        """The command that sets the relay for currents of ``sign`` (+1 or -1)."""
        state = self.polarity_positive if sign > 0 else self.polarity_negative
        return self.polarity_command.format(state=state)


KEPCO_BOP = ScpiModel(name="kepco_bop")

#: Keysight N6700 modules with the output polarity-reversal relay (option 760): unipolar, the relay
#: turns the output round; the instrument refuses to switch it with the output on (the backend
#: switches the output off around every flip); init leaves the relay at NORMal
KEYSIGHT_N6700 = ScpiModel(
    name="keysight_n6700",
    idn_contains=("KEYSIGHT", "N67"),
    init=("*RST", "*CLS", "OUTP:REL:POL NORM"),
    current_setpoint="CURR {value:.5f}",
    output_on="OUTP ON",
    output_off="OUTP OFF",
    bipolar=False,
    polarity_command="OUTP:REL:POL {state}",
    polarity_positive="NORM",
    polarity_negative="REV",
)

#: TDK-Lambda Genesys (SCPI mode): unipolar with no relay of its own. Copy it under ``models:`` and
#: give ``polarity_command`` for the relay you wired (a digital output, say), or it drives one sign only.
TDK_GENESYS = ScpiModel(
    name="tdk_genesys",
    idn_contains=("LAMBDA", "GEN"),
    init=("*RST", "*CLS"),
    voltage_limit="SOUR:VOLT {value:.4f}",
    current_setpoint="SOUR:CURR {value:.5f}",
    output_on="OUTP:STAT ON",
    output_off="OUTP:STAT OFF",
    output_query="OUTP:STAT?",
    bipolar=False,
)

BUILTIN_MODELS: dict[str, ScpiModel] = {m.name: m for m in (KEPCO_BOP, KEYSIGHT_N6700, TDK_GENESYS)}

_FLOAT_KEYS = {"relay_switch_below_a", "relay_settle_s"}


def _coerce(name: str, key: str, value: Any) -> Any:
    if key in ("idn_contains", "init"):
        if isinstance(value, str):
            return (value,) if value else ()
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ScpiModelError(f"scpi model {name!r}: {key} must be a list of strings, got {value!r}")
        return tuple(value)
    if key == "bipolar":
        if not isinstance(value, bool):
            raise ScpiModelError(f"scpi model {name!r}: bipolar must be true or false, got {value!r}")
        return value
    if key == "no_error_code":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScpiModelError(f"scpi model {name!r}: no_error_code must be an integer, got {value!r}")
        return value
    if key in _FLOAT_KEYS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScpiModelError(f"scpi model {name!r}: {key} must be a number, got {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise ScpiModelError(f"scpi model {name!r}: {key} must be a string (an SCPI command), got {value!r}")
    return value


def model_from_options(options: Mapping[str, Any]) -> ScpiModel:
    """The command table that ``backends: scpi:`` names with ``model`` (default ``kepco_bop``).

    A table under ``models: <name>:`` starts from the built-in of the same name (or from the
    ``base:`` it names, or the Kepco BOP) and overrides the keys it gives.

    Raises:
        ScpiModelError: unknown model, unknown key, or a value of the wrong kind.
    """
    name = str(options.get("model", KEPCO_BOP.name))
    custom = options.get("models") or {}
    if not isinstance(custom, Mapping):
        raise ScpiModelError("backends.scpi.models must be a mapping: model name -> command table")
    if name not in custom:
        if name not in BUILTIN_MODELS:
            known = ", ".join(sorted(set(BUILTIN_MODELS) | set(custom)))
            raise ScpiModelError(f"unknown scpi model {name!r}: known are {known} (or add it under models:)")
        return BUILTIN_MODELS[name]
    table = custom[name]
    if not isinstance(table, Mapping):
        raise ScpiModelError(f"scpi model {name!r}: its table must be a mapping of keys to commands")
    base_name = str(table.get("base", name if name in BUILTIN_MODELS else KEPCO_BOP.name))
    if base_name not in BUILTIN_MODELS:
        raise ScpiModelError(f"scpi model {name!r}: base {base_name!r} is not one of {', '.join(BUILTIN_MODELS)}")
    allowed = {f.name for f in fields(ScpiModel)} - {"name"}
    unknown = sorted(set(table) - allowed - {"base"})
    if unknown:
        raise ScpiModelError(f"scpi model {name!r}: unknown keys {unknown}; known are {sorted(allowed)}")
    changes = {key: _coerce(name, key, value) for key, value in table.items() if key != "base"}
    return replace(BUILTIN_MODELS[base_name], name=name, **changes)
