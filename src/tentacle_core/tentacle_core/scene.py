"""The scene of docs/contract.md: geometry, materials and field, loaded from YAML and validated.

Everything is SI. Arc length s runs from the clamp (s = 0) to the tip (s = L). A rod model sees the
tentacle through the per-length section properties returned by :meth:`Scene.section_properties`.

Scenes are files in ``config/scenes/`` (``tentacle.yaml``: the round rod of docs/contract.md; ``single.yaml``:
the calibration specimen; ``paper_strip.yaml``: the paper's plane-strain model, ...), one scene per
file; :func:`load_scene` takes a name from that folder or a path. A scene's ``section`` says how its
diameters are read:

- ``round`` (default): round sections of the host and core diameters, E I = E pi D^4 / 64.
- ``strip``: a 2D plane-strain strip per unit depth (the paper's COMSOL model). The host and core
  "diameters" are the in-plane thicknesses, every property is per metre of depth: E I = E' t^3 / 12
  with E' = E / (1 - nu^2) (the host's nu for both materials), areas t x 1, moment per length M c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.config import CONFIG_DIR, read_number, read_yaml_file

MU0 = 4e-7 * math.pi  # vacuum permeability, T m / A

#: one scene per file; a scene's name is its file's stem
SCENES_DIR = CONFIG_DIR / "scenes"
DEFAULT_SCENE_FILE = SCENES_DIR / "tentacle.yaml"
#: how a scene's diameters are read (see the module docstring)
SECTION_KINDS = ("round", "strip")


class SceneError(ValueError):
    """A scene file or value is missing, malformed or unphysical; the message names the key."""


@dataclass(frozen=True)
class HostMaterial:
    """The silicone rod that carries the cores (round section)."""

    diameter_m: float
    youngs_modulus_pa: float
    poisson_ratio: float
    density_kg_per_m3: float


@dataclass(frozen=True)
class Cores:
    """The magnetised cores, all alike, embedded concentrically in the host."""

    length_m: float
    diameter_m: float
    youngs_modulus_pa: float
    density_kg_per_m3: float
    remanence_tesla: float
    centres_m: tuple[float, ...]

    @property
    def magnetisation_a_per_m(self) -> float:
        """Magnetisation magnitude |M| = Br / mu0."""
        return self.remanence_tesla / MU0


@dataclass(frozen=True)
class FabricationTolerances:
    """How much the tentacles a lab makes scatter around this scene, one draw per tentacle made.

    Random spreads only (standard deviations): a systematic offset (cores longer on average) is the
    calibration's business. The design solver propagates them (``design/robust.py``).
    """

    angle_sigma_rad: float = 0.0  # each segment's magnetisation angle
    core_length_sigma_m: float = 0.0  # each core's length, about its nominal centre

    @property
    def any(self) -> bool:
        """Whether there is any spread at all (else every tentacle is its design)."""
        return self.angle_sigma_rad > 0.0 or self.core_length_sigma_m > 0.0


@dataclass(frozen=True)
class SectionProperties:
    """Per-length properties of the rod at arc lengths s (arrays of the shape of s)."""

    bending_stiffness_n_m2: np.ndarray  # EI
    weight_n_per_m: np.ndarray  # rho A g, summed over host and core
    magnetic_moment_a_m: np.ndarray  # |M| A_core inside a core, 0 outside (moment per length)
    segment_index: np.ndarray  # index of the core that covers s, -1 outside every core


@dataclass(frozen=True)
class Scene:
    """A clamped magnetic rod hanging along -y under gravity in a vertical homogeneous field."""

    name: str
    length_m: float
    gravity_m_per_s2: float
    default_field_tesla: float
    host: HostMaterial
    cores: Cores
    section: str = "round"  # "round" or "strip" (plane strain, per unit depth)
    #: rotation of the clamped end per unit clamp moment (rad/(N m)); 0 = a rigid clamp. A rod held in
    #: silicone or soft jaws turns a little with the moment it carries: theta(0) = c M(0)
    clamp_compliance_rad_per_nm: float = 0.0
    #: a point mass at the free end (glue, a marker bead), kg; 0 = none
    tip_mass_kg: float = 0.0
    #: the scatter of the tentacles made to a design (scene file: ``fabrication: {angle_sigma_deg,
    #: core_length_sigma_m}``); not physics of the rod, so not in the fingerprint
    fabrication: FabricationTolerances = FabricationTolerances()

    @property
    def n_segments(self) -> int:
        """Number of magnetised segments (one magnetisation angle each)."""
        return len(self.cores.centres_m)

    def segment_bounds_m(self) -> np.ndarray:
        """(n_segments, 2) array of each core's start and end arc length."""
        c = np.asarray(self.cores.centres_m, dtype=float)
        half = 0.5 * self.cores.length_m
        return np.stack([c - half, c + half], axis=1)

    # -- section properties -------------------------------------------------------------------
    def _area(self, diameter_m: float) -> float:
        return diameter_m if self.section == "strip" else math.pi * diameter_m**2 / 4.0

    def _second_moment(self, diameter_m: float) -> float:
        return diameter_m**3 / 12.0 if self.section == "strip" else math.pi * diameter_m**4 / 64.0

    def _bending_modulus(self, youngs_modulus_pa: float) -> float:
        """E for a round rod; the plane-strain E / (1 - nu^2) for a strip."""
        if self.section == "strip":
            return youngs_modulus_pa / (1.0 - self.host.poisson_ratio**2)
        return youngs_modulus_pa

    @property
    def core_area_m2(self) -> float:
        """Core cross-section, m^2 (a strip: per metre of depth)."""
        return self._area(self.cores.diameter_m)

    @property
    def outer_area_m2(self) -> float:
        return self._area(self.host.diameter_m)

    def bending_stiffness(self, in_core: bool) -> float:
        """EI of the composite section (docs/contract.md), N m^2 (a strip: per metre of depth)."""
        e_host = self._bending_modulus(self.host.youngs_modulus_pa)
        i_outer = self._second_moment(self.host.diameter_m)
        if not in_core:
            return e_host * i_outer
        i_core = self._second_moment(self.cores.diameter_m)
        return e_host * (i_outer - i_core) + self._bending_modulus(self.cores.youngs_modulus_pa) * i_core

    def weight_per_length(self, in_core: bool) -> float:
        """Weight per unit length, N/m."""
        if not in_core:
            return self.host.density_kg_per_m3 * self.outer_area_m2 * self.gravity_m_per_s2
        a_core = self.core_area_m2
        mass = self.host.density_kg_per_m3 * (self.outer_area_m2 - a_core)
        mass += self.cores.density_kg_per_m3 * a_core
        return mass * self.gravity_m_per_s2

    @property
    def moment_per_length_a_m(self) -> float:
        """Magnetic moment per unit length inside a core, |M| A_core (A m)."""
        return self.cores.magnetisation_a_per_m * self.core_area_m2

    def section_properties(self, s_m: np.ndarray) -> SectionProperties:
        """Section properties at arc lengths ``s_m`` (a core's ends count as inside it)."""
        s = np.asarray(s_m, dtype=float)
        seg = np.full(s.shape, -1, dtype=int)
        for k, (a, b) in enumerate(self.segment_bounds_m()):
            seg[(s >= a - 1e-12) & (s <= b + 1e-12)] = k
        inside = seg >= 0
        ei = np.where(inside, self.bending_stiffness(True), self.bending_stiffness(False))
        w = np.where(inside, self.weight_per_length(True), self.weight_per_length(False))
        m = np.where(inside, self.moment_per_length_a_m, 0.0)
        return SectionProperties(ei, w, m, seg)

    def magneto_elastic_number(self, field_tesla: float) -> float:
        """lambda = m |B| L^2 / EI with the core's moment per length and stiffness."""
        return self.moment_per_length_a_m * abs(field_tesla) * self.length_m**2 / self.bending_stiffness(True)

    @property
    def tip_weight_n(self) -> float:
        """The weight of the tip mass, N."""
        return self.tip_mass_kg * self.gravity_m_per_s2

    @property
    def has_boundary_extras(self) -> bool:
        """Whether the clamp is compliant or the tip carries a mass (what the FEMs do not model)."""
        return self.clamp_compliance_rad_per_nm != 0.0 or self.tip_mass_kg != 0.0

    def gravity_number(self) -> float:
        """w L^3 / EI with the host's weight and stiffness (how much gravity stiffens the rod)."""
        return self.weight_per_length(False) * self.length_m**3 / self.bending_stiffness(False)

    def with_changes(self, **changes: Any) -> Scene:
        """A copy with top-level fields replaced (``host=``, ``cores=``, ``gravity_m_per_s2=`` …)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for metadata, hashing and YAML)."""
        return {
            "name": self.name,
            "length_m": self.length_m,
            "gravity_m_per_s2": self.gravity_m_per_s2,
            "default_field_tesla": self.default_field_tesla,
            "host": dict(vars(self.host)),
            "cores": {**vars(self.cores), "centres_m": list(self.cores.centres_m)},
            "section": self.section,
            **(
                {"clamp_compliance_rad_per_nm": self.clamp_compliance_rad_per_nm}
                if self.clamp_compliance_rad_per_nm
                else {}
            ),
            **({"tip_mass_kg": self.tip_mass_kg} if self.tip_mass_kg else {}),
            **({"fabrication": _fabrication_dict(self.fabrication)} if self.fabrication.any else {}),
        }

    def fingerprint(self) -> str:
        """A short hash of the physical content (datasets and surrogates carry it)."""
        import hashlib
        import json

        data = self.to_dict()
        data.pop("name")
        data.pop("default_field_tesla")
        data.pop("fabrication", None)  # tolerances change no equilibrium: datasets stay valid
        if data["section"] == "round":  # caches built before section kinds existed stay valid
            data.pop("section")
        blob = json.dumps(data, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# -- loading ------------------------------------------------------------------------------------
def scene_from_dict(data: dict[str, Any], where: str = "scene") -> Scene:
    """Build and validate a :class:`Scene` from the plain-data form of a ``config/scenes/`` file."""
    if not isinstance(data, dict):
        raise SceneError(f"{where}: expected a mapping, got {type(data).__name__}")
    for key in ("host", "cores"):
        if not isinstance(data.get(key), dict):
            raise SceneError(f"{where}: missing mapping '{key}'")
    h, c = data["host"], data["cores"]
    host = HostMaterial(
        diameter_m=read_number(h, "diameter_m", f"{where}.host", SceneError),
        youngs_modulus_pa=read_number(h, "youngs_modulus_pa", f"{where}.host", SceneError),
        poisson_ratio=read_number(h, "poisson_ratio", f"{where}.host", SceneError),
        density_kg_per_m3=read_number(h, "density_kg_per_m3", f"{where}.host", SceneError),
    )
    centres = c.get("centres_m")
    if not isinstance(centres, (list, tuple)) or not centres:
        raise SceneError(f"{where}.cores.centres_m: expected a non-empty list of arc lengths")
    cores = Cores(
        length_m=read_number(c, "length_m", f"{where}.cores", SceneError),
        diameter_m=read_number(c, "diameter_m", f"{where}.cores", SceneError),
        youngs_modulus_pa=read_number(c, "youngs_modulus_pa", f"{where}.cores", SceneError),
        density_kg_per_m3=read_number(c, "density_kg_per_m3", f"{where}.cores", SceneError),
        remanence_tesla=read_number(c, "remanence_tesla", f"{where}.cores", SceneError),
        centres_m=tuple(float(x) for x in centres),
    )
    scene = Scene(
        name=str(data.get("name", where)),
        length_m=read_number(data, "length_m", where, SceneError),
        gravity_m_per_s2=read_number(data, "gravity_m_per_s2", where, SceneError, positive=False),
        default_field_tesla=read_number(data, "default_field_tesla", where, SceneError, positive=False),
        host=host,
        cores=cores,
        section=str(data.get("section", "round")),
        clamp_compliance_rad_per_nm=_optional_number(data, "clamp_compliance_rad_per_nm", where),
        tip_mass_kg=_optional_number(data, "tip_mass_kg", where),
        fabrication=_read_fabrication(data.get("fabrication"), f"{where}.fabrication"),
    )
    _validate(scene, where)
    return scene


def _optional_number(data: dict[str, Any], key: str, where: str) -> float:
    """An optional key that defaults to 0 (a rigid clamp, no tip mass)."""
    if data.get(key) is None:
        return 0.0
    return read_number(data, key, where, SceneError, positive=False)


def _fabrication_dict(f: FabricationTolerances) -> dict[str, float]:
    """The scene file's form of the tolerances (degrees for the angle, as a lab states it)."""
    return {"angle_sigma_deg": math.degrees(f.angle_sigma_rad), "core_length_sigma_m": f.core_length_sigma_m}


def _read_fabrication(section: Any, where: str) -> FabricationTolerances:
    """The optional ``fabrication`` mapping (absent: no spread)."""
    if section is None:
        return FabricationTolerances()
    if not isinstance(section, dict):
        raise SceneError(f"{where}: expected a mapping with angle_sigma_deg and core_length_sigma_m")
    unknown = set(section) - {"angle_sigma_deg", "core_length_sigma_m"}
    if unknown:
        raise SceneError(f"{where}: unknown key(s) {sorted(unknown)}: expected angle_sigma_deg, core_length_sigma_m")
    angle = read_number(section, "angle_sigma_deg", where, SceneError, positive=False)
    length = read_number(section, "core_length_sigma_m", where, SceneError, positive=False)
    return FabricationTolerances(math.radians(angle), length)


#: beyond these a fabrication spread is no tolerance but a typo (or a unit mistake: mm for m)
MAX_ANGLE_SIGMA_DEG = 20.0
MAX_CORE_LENGTH_SIGMA_FRACTION = 0.25

#: beyond these the clamp or the tip mass is not a small imperfection of the rig but a typo
MAX_CLAMP_COMPLIANCE_RAD_PER_NM = 1e6
MAX_TIP_MASS_KG = 1e-2


def _validate_fabrication(scene: Scene, where: str) -> None:
    f = scene.fabrication
    if not (math.isfinite(f.angle_sigma_rad) and 0.0 <= math.degrees(f.angle_sigma_rad) <= MAX_ANGLE_SIGMA_DEG):
        raise SceneError(
            f"{where}.fabrication.angle_sigma_deg: must lie in [0, {MAX_ANGLE_SIGMA_DEG:g}] deg, "
            f"got {math.degrees(f.angle_sigma_rad):g}"
        )
    limit = MAX_CORE_LENGTH_SIGMA_FRACTION * scene.cores.length_m
    if not (math.isfinite(f.core_length_sigma_m) and 0.0 <= f.core_length_sigma_m <= limit):
        raise SceneError(
            f"{where}.fabrication.core_length_sigma_m: must lie in [0, {limit:g}] m (a quarter of the core "
            f"length; metres, not mm), got {f.core_length_sigma_m:g}"
        )


def _validate(scene: Scene, where: str) -> None:
    _validate_fabrication(scene, where)
    for key, limit in (
        ("clamp_compliance_rad_per_nm", MAX_CLAMP_COMPLIANCE_RAD_PER_NM),
        ("tip_mass_kg", MAX_TIP_MASS_KG),
    ):
        value = getattr(scene, key)
        if not (math.isfinite(value) and 0.0 <= value <= limit):
            raise SceneError(f"{where}.{key}: must be a finite number in [0, {limit:g}] (0 = none), got {value}")
    if scene.section not in SECTION_KINDS:
        raise SceneError(f"{where}.section: expected one of {', '.join(SECTION_KINDS)}, got {scene.section!r}")
    if scene.section == "strip" and scene.host.poisson_ratio >= 1.0:
        raise SceneError(f"{where}.host.poisson_ratio: a strip needs nu < 1")
    if not 0.0 < scene.host.poisson_ratio <= 0.5:
        raise SceneError(f"{where}.host.poisson_ratio: must lie in (0, 0.5], got {scene.host.poisson_ratio}")
    if scene.cores.diameter_m > scene.host.diameter_m + 1e-12:
        raise SceneError(f"{where}.cores.diameter_m: a core ({scene.cores.diameter_m} m) is wider than the host")
    bounds = scene.segment_bounds_m()
    if bounds[0, 0] < -1e-12 or bounds[-1, 1] > scene.length_m + 1e-12:
        raise SceneError(f"{where}.cores.centres_m: a core reaches outside the rod [0, {scene.length_m}] m")
    if np.any(np.diff(bounds[:, 0]) <= 0) or np.any(bounds[1:, 0] < bounds[:-1, 1] - 1e-12):
        raise SceneError(f"{where}.cores.centres_m: cores must be in order along s and must not overlap")


def scene_names() -> list[str]:
    """The scenes in ``config/scenes/`` (file stems), sorted."""
    return sorted(p.stem for p in SCENES_DIR.glob("*.yaml"))


def scene_path(spec: str | Path) -> Path:
    """The file of ``spec``: a name from ``config/scenes/`` or a path to a scene file.

    Raises:
        SceneError: ``spec`` is neither a known name nor an existing file.
    """
    text = str(spec)
    looks_like_path = isinstance(spec, Path) or "/" in text or text.endswith((".yaml", ".yml"))
    if not looks_like_path:
        file = SCENES_DIR / f"{text}.yaml"
        if not file.is_file():
            raise SceneError(
                f"unknown scene '{text}': expected a scene file or one of {', '.join(scene_names())} (config/scenes/)"
            )
        return file
    return Path(text)


def load_scene(which: str | Path = "tentacle", path: str | Path | None = None) -> Scene:
    """Load a scene by name from ``config/scenes/`` or from a file.

    Args:
        which: a scene name (``"tentacle"``, ``"single"``, ``"paper_strip"``, ... : the files of
            ``config/scenes/``) or a path to a scene file.
        path: a scene name or file that overrides ``which`` (what the nodes' ``scene_file`` gives). A
            file holds one scene (a flat mapping); the old two-section layout (``scene:`` and
            ``single:``) is still read, ``which`` picking the section.

    Raises:
        SceneError: unknown name, or the file is unreadable, malformed, or a value is missing or
            unphysical (the message names the file and key).
    """
    file = scene_path(path if path is not None else which)
    data = read_yaml_file(file, "scene file", SceneError)
    if not isinstance(data, dict):
        raise SceneError(f"{file}: expected a mapping, got {type(data).__name__}")
    if "host" in data or "length_m" in data:
        return scene_from_dict({"name": file.stem, **data}, where=file.name)
    section = {"tentacle": "scene"}.get(str(which), str(which))
    if section not in data:
        raise SceneError(f"{file}: missing section '{section}'")
    return scene_from_dict(data[section], where=f"{file.name}:{section}")
