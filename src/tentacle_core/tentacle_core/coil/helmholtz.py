"""The Helmholtz pair: its description (``config/coil.yaml``), field constant and off-axis field.

The coil axis is the ``tentacle_base`` y axis. A positive current makes a field along -y, i.e. a
positive signed ``field_tesla`` (SPEC §1): ``field_tesla = k * current_a`` with the centre field
constant ``k = (4/5)^(3/2) mu0 N / R``. The off-axis field of each circular loop comes from the
closed-form Biot–Savart solution with complete elliptic integrals; :func:`field_uniformity` uses it to
say how homogeneous the field is over the tentacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.special import ellipe, ellipk

from tentacle_core.config import CONFIG_DIR, read_number

MU0 = 4e-7 * math.pi  # vacuum permeability, T m / A (the same constant as tentacle_core.scene)

DEFAULT_COIL_FILE = CONFIG_DIR / "coil.yaml"


class CoilConfigError(ValueError):
    """``config/coil.yaml`` is unreadable, or a value is missing or unphysical; the message names the key."""


@dataclass(frozen=True)
class CoilParameters:
    """The winding and its circuit (both coils in series)."""

    name: str
    turns_per_coil: int
    radius_m: float
    separation_m: float
    resistance_ohm: float
    reference_temperature_c: float
    resistance_tempco_per_k: float
    inductance_h: float
    field_constant_uncertainty_rel: float

    def resistance_at(self, temperature_c: float) -> float:
        """Copper resistance at ``temperature_c`` (linear temperature coefficient), ohm."""
        return self.resistance_ohm * (
            1.0 + self.resistance_tempco_per_k * (temperature_c - self.reference_temperature_c)
        )

    @property
    def time_constant_s(self) -> float:
        """L/R time constant of the current response at the reference temperature."""
        return self.inductance_h / self.resistance_ohm


@dataclass(frozen=True)
class SupplyParameters:
    """The bipolar supply that drives the pair."""

    max_voltage_v: float
    max_current_a: float


@dataclass(frozen=True)
class ThermalParameters:
    """Lumped thermal model: one heat capacity coupled to ambient through one thermal resistance."""

    ambient_c: float
    heat_capacity_j_per_k: float
    thermal_resistance_k_per_w: float

    @property
    def time_constant_s(self) -> float:
        return self.heat_capacity_j_per_k * self.thermal_resistance_k_per_w


@dataclass(frozen=True)
class Workspace:
    """Where the tentacle sits in the coil (for the uniformity diagnostic)."""

    tentacle_length_m: float
    clamp_offset_m: float
    lateral_extent_m: float


@dataclass(frozen=True)
class CoilConfig:
    """Everything ``config/coil.yaml`` says; ``limits`` and ``backends`` stay plain data here."""

    coil: CoilParameters
    supply: SupplyParameters
    thermal: ThermalParameters
    workspace: Workspace
    limits: dict[str, Any]
    backends: dict[str, dict[str, Any]]
    source: str = ""


# -- physics ------------------------------------------------------------------------------------
def field_constant_tesla_per_a(coil: CoilParameters) -> float:
    """Centre field per ampere of an ideal Helmholtz pair, ``(4/5)^(3/2) mu0 N / R`` (T/A).

    Exact only when ``separation_m == radius_m``; otherwise use :func:`axial_field_tesla` at 0.
    """
    return (4.0 / 5.0) ** 1.5 * MU0 * coil.turns_per_coil / coil.radius_m


def loop_field(
    radius_m: float, current_a: float, rho_m: np.ndarray, z_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Field of one circular loop in the plane z = 0, centred on the axis (Biot–Savart, closed form).

    Args:
        radius_m: loop radius a.
        current_a: current (times turns for a thin winding), positive counter-clockwise about +z.
        rho_m: radial distances from the axis.
        z_m: axial positions.

    Returns:
        (B_rho, B_z) in tesla, arrays of the broadcast shape of ``rho_m`` and ``z_m``.
    """
    rho = np.abs(np.asarray(rho_m, dtype=float))
    z = np.asarray(z_m, dtype=float)
    rho, z = np.broadcast_arrays(rho, z)
    a = radius_m
    plus = (a + rho) ** 2 + z**2
    minus = (a - rho) ** 2 + z**2
    m = 4.0 * a * rho / plus  # parameter k^2 of scipy's ellipk/ellipe
    k_int, e_int = ellipk(m), ellipe(m)
    pref = MU0 * current_a / (2.0 * math.pi * np.sqrt(plus))
    b_z = pref * (k_int + (a**2 - rho**2 - z**2) / minus * e_int)
    with np.errstate(divide="ignore", invalid="ignore"):
        b_rho = np.where(
            rho > 1e-12 * a,
            pref * z / np.where(rho > 0, rho, 1.0) * (-k_int + (a**2 + rho**2 + z**2) / minus * e_int),
            0.0,
        )
    return b_rho, b_z


def pair_field(
    coil: CoilParameters, current_a: float, rho_m: np.ndarray, axial_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Field of the pair (coil planes at ``±separation/2``) at radius ``rho_m`` and axial ``axial_m``.

    ``axial_m`` is measured from the pair's centre along the direction in which a positive current
    points the field, so ``B_axial > 0`` for ``current_a > 0`` (the signed ``field_tesla``).

    Returns:
        (B_rho, B_axial) in tesla.
    """
    ampere_turns = current_a * coil.turns_per_coil
    half = 0.5 * coil.separation_m
    total_rho, total_z = 0.0, 0.0
    for centre in (-half, +half):
        b_rho, b_z = loop_field(coil.radius_m, ampere_turns, rho_m, np.asarray(axial_m) - centre)
        total_rho, total_z = total_rho + b_rho, total_z + b_z
    return np.asarray(total_rho), np.asarray(total_z)


def axial_field_closed_form(coil: CoilParameters, current_a: float, axial_m: np.ndarray) -> np.ndarray:
    """On-axis field of the pair, ``sum mu0 N I a^2 / (2 (a^2 + z^2)^(3/2))`` (T)."""
    a, half = coil.radius_m, 0.5 * coil.separation_m
    z = np.asarray(axial_m, dtype=float)
    ni = MU0 * coil.turns_per_coil * current_a
    return sum(ni * a**2 / (2.0 * (a**2 + (z - c) ** 2) ** 1.5) for c in (-half, half))


@dataclass(frozen=True)
class Uniformity:
    """How far the field strays from its centre value over the tentacle's extent."""

    axial_max_rel_deviation: float  # on the axis, over the tentacle's length
    region_max_rel_deviation: float  # |B| over the whole swept region (length x lateral extent)
    region_max_transverse_rel: float  # largest B_rho / B_centre in that region
    centre_field_per_a: float  # T/A at the centre (Biot–Savart)
    n_points: int

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in vars(self).items()}


def field_uniformity(config: CoilConfig, n_axial: int = 43, n_radial: int = 22) -> Uniformity:
    """Field homogeneity over the region the tentacle can occupy (computed once, at start).

    The tentacle hangs on the axis from the clamp, ``clamp_offset_m`` above the centre, to its tip
    ``tentacle_length_m`` below; the region is that axial span times radii ``0..lateral_extent_m``.
    """
    coil, ws = config.coil, config.workspace
    # field_tesla points along -y, so the "axial" coordinate of pair_field runs downwards: the clamp
    # (above the centre) is at -clamp_offset, the tip at tentacle_length - clamp_offset.
    axial = np.linspace(-ws.clamp_offset_m, ws.tentacle_length_m - ws.clamp_offset_m, n_axial)
    rho = np.linspace(0.0, ws.lateral_extent_m, n_radial)
    centre = float(pair_field(coil, 1.0, np.array(0.0), np.array(0.0))[1])
    _, b_axis = pair_field(coil, 1.0, np.zeros_like(axial), axial)
    rr, zz = np.meshgrid(rho, axial)
    b_rho, b_z = pair_field(coil, 1.0, rr, zz)
    magnitude = np.hypot(b_rho, b_z)
    return Uniformity(
        axial_max_rel_deviation=float(np.max(np.abs(b_axis / centre - 1.0))),
        region_max_rel_deviation=float(np.max(np.abs(magnitude / centre - 1.0))),
        region_max_transverse_rel=float(np.max(np.abs(b_rho)) / abs(centre)),
        centre_field_per_a=centre,
        n_points=int(rr.size),
    )


# -- loading ------------------------------------------------------------------------------------
def _number(section: dict[str, Any], key: str, where: str, positive: bool = True) -> float:
    return read_number(section, key, where, CoilConfigError, positive)


def _section(data: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key)
    if not isinstance(value, dict):
        raise CoilConfigError(f"{where}: missing mapping '{key}'")
    return value


def coil_config_from_dict(data: dict[str, Any], where: str = "coil.yaml") -> CoilConfig:
    """Build and validate a :class:`CoilConfig` from the plain-data form of ``config/coil.yaml``."""
    if not isinstance(data, dict):
        raise CoilConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    c = _section(data, "coil", where)
    s = _section(data, "supply", where)
    t = _section(data, "thermal", where)
    w = _section(data, "workspace", where)
    coil = CoilParameters(
        name=str(c.get("name", "helmholtz")),
        turns_per_coil=int(_number(c, "turns_per_coil", f"{where}.coil")),
        radius_m=_number(c, "radius_m", f"{where}.coil"),
        separation_m=_number(c, "separation_m", f"{where}.coil"),
        resistance_ohm=_number(c, "resistance_ohm", f"{where}.coil"),
        reference_temperature_c=_number(c, "reference_temperature_c", f"{where}.coil", positive=False),
        resistance_tempco_per_k=_number(c, "resistance_tempco_per_k", f"{where}.coil", positive=False),
        inductance_h=_number(c, "inductance_h", f"{where}.coil"),
        field_constant_uncertainty_rel=_number(
            c, "field_constant_uncertainty_rel", f"{where}.coil", positive=False
        ),
    )
    supply = SupplyParameters(
        max_voltage_v=_number(s, "max_voltage_v", f"{where}.supply"),
        max_current_a=_number(s, "max_current_a", f"{where}.supply"),
    )
    thermal = ThermalParameters(
        ambient_c=_number(t, "ambient_c", f"{where}.thermal", positive=False),
        heat_capacity_j_per_k=_number(t, "heat_capacity_j_per_k", f"{where}.thermal"),
        thermal_resistance_k_per_w=_number(t, "thermal_resistance_k_per_w", f"{where}.thermal"),
    )
    workspace = Workspace(
        tentacle_length_m=_number(w, "tentacle_length_m", f"{where}.workspace"),
        clamp_offset_m=_number(w, "clamp_offset_m", f"{where}.workspace", positive=False),
        lateral_extent_m=_number(w, "lateral_extent_m", f"{where}.workspace", positive=False),
    )
    backends = data.get("backends") or {}
    if not isinstance(backends, dict):
        raise CoilConfigError(f"{where}.backends: expected a mapping of backend name -> options")
    return CoilConfig(
        coil=coil,
        supply=supply,
        thermal=thermal,
        workspace=workspace,
        limits=dict(_section(data, "limits", where)),
        backends={str(k): dict(v or {}) for k, v in backends.items()},
        source=where,
    )


def load_coil_config(path: str | Path | None = None) -> CoilConfig:
    """Load ``config/coil.yaml`` (or ``path``).

    Raises:
        CoilConfigError: the file is unreadable, malformed, or a value is missing or unphysical.
    """
    file = Path(path) if path else DEFAULT_COIL_FILE
    try:
        text = file.read_text()
    except OSError as exc:
        raise CoilConfigError(f"{file}: cannot read coil file ({exc.strerror})") from exc
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise CoilConfigError(f"{file}: malformed YAML ({exc})") from exc
    return coil_config_from_dict(data, where=str(file))
