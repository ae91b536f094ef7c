"""The coil: one or more Helmholtz pairs (axes), their description (``config/coil.yaml``) and field.

Each axis is a Helmholtz pair with its own winding, supply and thermal mass. A positive current in
axis k makes the field ``k_k * I_k * d_k`` at the centre, where ``d_k`` is the axis's unit direction
in ``tentacle_base`` and ``k_k`` its field constant (T/A, calibrated, or from the winding as
``(4/5)^(3/2) mu0 N / R``). The one-axis coil of the paper has ``d = (0, -1, 0)``: a positive
current gives a positive signed ``field_tesla`` (docs/contract.md). The calibration matrix ``A`` (3 x N,
column k = ``k_k d_k``) maps axis currents to the field vector, ``B = A I``.

The off-axis field of each circular loop comes from the closed-form Biot–Savart solution with
complete elliptic integrals; :func:`field_uniformity` uses it to say how homogeneous each axis's
field is over the tentacle, and :func:`tentacle_coupling_matrix` gives the field the hanging tentacle
feels on average per ampere of each axis, cross-axis components included (the simulated plant's
truth; the driver itself uses ``A``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import ellipe, ellipk

from tentacle_core.config import CONFIG_DIR, read_number, read_yaml_file
from tentacle_core.scene import MU0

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
class CoilAxis:
    """One Helmholtz pair of the coil: its winding, supply, thermal mass and direction.

    ``limits`` (this axis's ``max_field_tesla`` and ``max_current_a``) stays plain data here;
    ``limits.py`` reads and checks it, with the coil-wide limits.
    """

    name: str
    direction: tuple[float, float, float]  # unit vector in tentacle_base of the field of a positive current
    field_constant_tesla_per_a: float  # centre field per ampere (calibrated, or from the winding)
    coil: CoilParameters
    supply: SupplyParameters
    thermal: ThermalParameters
    limits: dict[str, Any]


@dataclass(frozen=True)
class CoilConfig:
    """Everything ``config/coil.yaml`` says; ``limits`` and ``backends`` stay plain data here."""

    axes: tuple[CoilAxis, ...]
    workspace: Workspace
    limits: dict[str, Any]
    backends: dict[str, dict[str, Any]]
    source: str = ""

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(axis.name for axis in self.axes)

    def calibration_matrix(self) -> np.ndarray:
        """``A`` (3 x N, T/A): the field vector in tentacle_base is ``A @ currents``."""
        return np.column_stack([a.field_constant_tesla_per_a * np.asarray(a.direction) for a in self.axes])


# -- physics ------------------------------------------------------------------------------------
def field_constant_tesla_per_a(coil: CoilParameters) -> float:
    """Centre field per ampere of an ideal Helmholtz pair, ``(4/5)^(3/2) mu0 N / R`` (T/A).

    Exact only when ``separation_m == radius_m``; otherwise use :func:`axial_field_tesla` at 0.
    """
    return (4.0 / 5.0) ** 1.5 * MU0 * coil.turns_per_coil / coil.radius_m


def loop_field(radius_m: float, current_a: float, rho_m: np.ndarray, z_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    fields = [loop_field(coil.radius_m, ampere_turns, rho_m, np.asarray(axial_m) - centre) for centre in (-half, +half)]
    return fields[0][0] + fields[1][0], fields[0][1] + fields[1][1]


def axial_field_closed_form(coil: CoilParameters, current_a: float, axial_m: np.ndarray) -> np.ndarray:
    """On-axis field of the pair, ``sum mu0 N I a^2 / (2 (a^2 + z^2)^(3/2))`` (T)."""
    a, half = coil.radius_m, 0.5 * coil.separation_m
    z = np.asarray(axial_m, dtype=float)
    ni = MU0 * coil.turns_per_coil * current_a
    return np.asarray(
        ni * a**2 / (2.0 * (a**2 + (z + half) ** 2) ** 1.5) + ni * a**2 / (2.0 * (a**2 + (z - half) ** 2) ** 1.5)
    )


@dataclass(frozen=True)
class Uniformity:
    """How far one axis's field strays from its centre value over the tentacle's extent."""

    axis: str
    axial_max_rel_deviation: float  # along the hanging tentacle (x = 0), over its length
    region_max_rel_deviation: float  # |B| over the whole swept region (length x lateral extent)
    region_max_transverse_rel: float  # largest field across the axis / B_centre in that region
    centre_field_per_a: float  # T/A at the centre (Biot–Savart)
    n_points: int

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in vars(self).items() if k != "axis"}


def pair_field_vector(axis: CoilAxis, current_a: float, points_m: np.ndarray) -> np.ndarray:
    """Field (T) of one axis's pair at ``points_m`` (..., 3), in tentacle_base, centre at the coil centre.

    The pair's axis is ``axis.direction``; Biot–Savart of the winding, scaled so that the centre field
    is the axis's (calibrated) field constant times ``current_a``.
    """
    p = np.asarray(points_m, dtype=float)
    d = np.asarray(axis.direction, dtype=float)
    axial = p @ d
    radial = p - axial[..., None] * d
    rho = np.linalg.norm(radial, axis=-1)
    b_rho, b_axial = pair_field(axis.coil, 1.0, rho, axial)
    centre = float(pair_field(axis.coil, 1.0, np.array(0.0), np.array(0.0))[1])
    unit = np.where(rho[..., None] > 0.0, radial / np.where(rho > 0.0, rho, 1.0)[..., None], 0.0)
    scale = current_a * axis.field_constant_tesla_per_a / centre
    return scale * (b_axial[..., None] * d + b_rho[..., None] * unit)


def tentacle_points_m(workspace: Workspace, n: int = 43) -> np.ndarray:
    """Points along the hanging tentacle (x = z = 0, clamp to tip), relative to the coil centre (n x 3)."""
    y = np.linspace(workspace.clamp_offset_m, workspace.clamp_offset_m - workspace.tentacle_length_m, n)
    return np.column_stack([np.zeros(n), y, np.zeros(n)])


def tentacle_coupling_matrix(config: CoilConfig, n: int = 43) -> np.ndarray:
    """The field the hanging tentacle feels on average per ampere of each axis (3 x N, T/A).

    Column k is the mean over the tentacle's length of axis k's Biot–Savart field: its own component
    is a little below the centre constant, and off the axis a pair also makes cross-axis components.
    """
    points = tentacle_points_m(config.workspace, n)
    return np.column_stack([pair_field_vector(a, 1.0, points).mean(axis=0) for a in config.axes])


def field_uniformity(config: CoilConfig, n_axial: int = 43, n_radial: int = 22) -> list[Uniformity]:
    """Field homogeneity of each axis over the region the tentacle can occupy (computed once, at start).

    The tentacle hangs from the clamp, ``clamp_offset_m`` above the centre, to its tip
    ``tentacle_length_m`` below, and swings up to ``lateral_extent_m`` along x: the region is that
    span of y times x in ``0..lateral_extent_m`` (each pair's field is symmetric about its centre).
    """
    ws = config.workspace
    y = np.linspace(ws.clamp_offset_m, ws.clamp_offset_m - ws.tentacle_length_m, n_axial)
    x = np.linspace(0.0, ws.lateral_extent_m, n_radial)
    xx, yy = np.meshgrid(x, y)
    region = np.stack([xx, yy, np.zeros_like(xx)], axis=-1)
    line = np.column_stack([np.zeros_like(y), y, np.zeros_like(y)])
    out = []
    for axis in config.axes:
        d = np.asarray(axis.direction, dtype=float)
        centre = axis.field_constant_tesla_per_a
        b_line = pair_field_vector(axis, 1.0, line)
        b = pair_field_vector(axis, 1.0, region)
        along = b @ d
        across = np.linalg.norm(b - along[..., None] * d, axis=-1)
        out.append(
            Uniformity(
                axis=axis.name,
                axial_max_rel_deviation=float(np.max(np.abs(np.linalg.norm(b_line, axis=-1) / centre - 1.0))),
                region_max_rel_deviation=float(np.max(np.abs(np.linalg.norm(b, axis=-1) / centre - 1.0))),
                region_max_transverse_rel=float(np.max(across) / centre),
                centre_field_per_a=float(pair_field(axis.coil, 1.0, np.array(0.0), np.array(0.0))[1]),
                n_points=int(xx.size),
            )
        )
    return out


# -- loading ------------------------------------------------------------------------------------
def _number(section: dict[str, Any], key: str, where: str, positive: bool = True) -> float:
    return read_number(section, key, where, CoilConfigError, positive)


def _section(data: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key)
    if not isinstance(value, dict):
        raise CoilConfigError(f"{where}: missing mapping '{key}'")
    return value


def _direction(value: Any, where: str) -> tuple[float, float, float]:
    try:
        d = np.asarray(value, dtype=float).reshape(3)
    except (TypeError, ValueError) as exc:
        raise CoilConfigError(f"{where}.direction: expected three numbers [x, y, z], got {value!r}") from exc
    norm = float(np.linalg.norm(d))
    if not np.all(np.isfinite(d)) or norm == 0.0:
        raise CoilConfigError(f"{where}.direction: expected a finite non-zero vector, got {value!r}")
    if abs(norm - 1.0) > 1e-6:
        raise CoilConfigError(f"{where}.direction: must be a unit vector (|d| = {norm:.6g})")
    x, y, z = (float(v) for v in d)
    return (x, y, z)


def _axis(data: Any, index: int, where: str) -> CoilAxis:
    where = f"{where}.axes[{index}]"
    if not isinstance(data, dict):
        raise CoilConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    c = _section(data, "coil", where)
    s = _section(data, "supply", where)
    t = _section(data, "thermal", where)
    coil = CoilParameters(
        name=str(c.get("name", "helmholtz")),
        turns_per_coil=int(_number(c, "turns_per_coil", f"{where}.coil")),
        radius_m=_number(c, "radius_m", f"{where}.coil"),
        separation_m=_number(c, "separation_m", f"{where}.coil"),
        resistance_ohm=_number(c, "resistance_ohm", f"{where}.coil"),
        reference_temperature_c=_number(c, "reference_temperature_c", f"{where}.coil", positive=False),
        resistance_tempco_per_k=_number(c, "resistance_tempco_per_k", f"{where}.coil", positive=False),
        inductance_h=_number(c, "inductance_h", f"{where}.coil"),
        field_constant_uncertainty_rel=_number(c, "field_constant_uncertainty_rel", f"{where}.coil", positive=False),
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
    k = (
        _number(c, "field_constant_tesla_per_a", f"{where}.coil")
        if "field_constant_tesla_per_a" in c
        else field_constant_tesla_per_a(coil)
    )
    return CoilAxis(
        name=str(data.get("name", f"axis{index}")),
        direction=_direction(data.get("direction"), where),
        field_constant_tesla_per_a=k,
        coil=coil,
        supply=supply,
        thermal=thermal,
        limits=dict(_section(data, "limits", where)),
    )


def coil_config_from_dict(data: dict[str, Any], where: str = "coil.yaml") -> CoilConfig:
    """Build and validate a :class:`CoilConfig` from the plain-data form of ``config/coil.yaml``."""
    if not isinstance(data, dict):
        raise CoilConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    raw_axes = data.get("axes")
    if not isinstance(raw_axes, list) or not raw_axes:
        raise CoilConfigError(f"{where}: missing list 'axes' (one entry per Helmholtz pair)")
    axes = tuple(_axis(a, i, where) for i, a in enumerate(raw_axes))
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise CoilConfigError(f"{where}.axes: names must be unique, got {names}")
    if np.linalg.matrix_rank(np.column_stack([a.direction for a in axes]), tol=1e-6) < len(axes):
        raise CoilConfigError(f"{where}.axes: the directions must be linearly independent")
    w = _section(data, "workspace", where)
    workspace = Workspace(
        tentacle_length_m=_number(w, "tentacle_length_m", f"{where}.workspace"),
        clamp_offset_m=_number(w, "clamp_offset_m", f"{where}.workspace", positive=False),
        lateral_extent_m=_number(w, "lateral_extent_m", f"{where}.workspace", positive=False),
    )
    backends = data.get("backends") or {}
    if not isinstance(backends, dict):
        raise CoilConfigError(f"{where}.backends: expected a mapping of backend name -> options")
    return CoilConfig(
        axes=axes,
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
    data = read_yaml_file(file, "coil file", CoilConfigError)
    return coil_config_from_dict(data, where=str(file))
