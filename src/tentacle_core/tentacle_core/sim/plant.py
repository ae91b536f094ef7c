"""The simulated plant: a fabricated tentacle and its shapes in a field (no rclpy).

A real tentacle is not its design. :class:`Fabrication` holds how it differs, in two kinds:

* **systematic** (the same for every tentacle the lab makes): the cores' remanence
  (``remanence_scale`` = actual Br / the scene's), the moduli of host and cores (``modulus_scale``),
  an out-of-plane twist of the magnetisation (only cos(twist) of the moment stays in the plane),
  and the coil constant (``field_gain`` = actual field / the field the coil driver reports);
* **random** (drawn anew for each tentacle made): each segment's magnetisation angle error
  (normal, ``angle_sigma_rad``) and each core's length (normal around ``segment_length_mean_m``; the
  paper measured 7.4 +- 0.43 mm for 7 mm cores), each core keeping its nominal centre;
* **of the rig** (errors of another form than the design model's parameters): a compliant clamp
  (``clamp_compliance_rad_per_nm`` c: the clamped end turns by c M(0) with the moment M(0) it carries;
  0 = rigid) and a point mass at the tip (``tip_mass_kg``: glue, a marker bead). A calibration that
  fits only moment and modulus cannot represent them.

The plant does not use the design's model. :class:`PlantSolver` ("shooting", the default) solves the
fabricated rod, each core with its own length, angle, moment and stiffness, by shooting on the rod's
boundary value problem (:mod:`tentacle_core.physics.shooting`'s ODE integrator, DOP853), started from
the clamp moment the elastica gives for the rod with mean cores. Near a fold the shot residual is
steep and the secant can land on another equilibrium (a moment 2-4 times the guide's, the rod bent
the other way); a shot more than 50 % from the guide is then followed from zero field in 20 steps,
the branch a tentacle ramped up from rest is on. It shares with the design and the
calibration the rod theory (planar inextensible Kirchhoff rod, m x B couple, gravity); it does not
share their discretisation (48 finite elements, one core length for all cores), their parameters or
their solver. ``model = "elastica"`` (or another registered model) solves the mean-core scene with
the design's own model instead: with no deviation that is the perfect plant
(``config/sim_camera_ideal.yaml``).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import newton

from tentacle_core.physics import get_model
from tentacle_core.physics.base import STATUS_NOT_CONVERGED, STATUS_OK, ForwardResult
from tentacle_core.physics.elastica import DEFAULT_N_ELEMENTS, build_mesh
from tentacle_core.physics.field import FieldLike, FieldVector, as_field
from tentacle_core.physics.shooting import ShootingModel
from tentacle_core.scene import Scene

#: the plant model that solves each core as made
PLANT_MODEL = "shooting"
#: a shot clamp moment this far (relative) from the mean-core elastica's is another equilibrium
#: (fabrication spread moves it by a few per cent; a secant that jumped a fold, by 100-300 %)
BRANCH_JUMP = 0.5
#: field steps of the continuation from zero field that then finds the tentacle's own branch
CONTINUATION_STEPS = 20


@dataclass(frozen=True)
class Fabrication:
    """How the tentacles a lab makes differ from their design (see the module docstring)."""

    remanence_scale: float = 1.0
    modulus_scale: float = 1.0
    twist_rad: float = 0.0
    field_gain: float = 1.0
    angle_sigma_rad: float = 0.0
    segment_length_mean_m: float = 0.0  # 0: the scene's nominal core length
    segment_length_sigma_m: float = 0.0
    clamp_compliance_rad_per_nm: float = 0.0
    tip_mass_kg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("remanence_scale", "modulus_scale", "field_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value < 100.0):
                raise ValueError(f"{name} must be a finite number in (0, 100), got {value}")
        for name in (
            "twist_rad",
            "angle_sigma_rad",
            "segment_length_mean_m",
            "segment_length_sigma_m",
            "clamp_compliance_rad_per_nm",
            "tip_mass_kg",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.twist_rad >= math.pi / 2:
            raise ValueError(f"twist must be below 90 deg, got {math.degrees(self.twist_rad):.1f} deg")

    @property
    def moment_scale(self) -> float:
        """The in-plane moment per reported tesla relative to the scene's: Br x field gain x cos(twist)."""
        return self.remanence_scale * self.field_gain * math.cos(self.twist_rad)

    def truth(self, scene: Scene) -> dict[str, float]:
        """The systematic values (simulation only), as the products a calibration can see."""
        return {
            "moment_scale": self.moment_scale,
            "modulus_scale": self.modulus_scale,
            "core_length_m": self.segment_length_mean_m or scene.cores.length_m,
            "remanence_scale": self.remanence_scale,
            "field_gain": self.field_gain,
            "twist_deg": math.degrees(self.twist_rad),
            "angle_error_deg": math.degrees(self.angle_sigma_rad),
            "segment_length_sigma_m": self.segment_length_sigma_m,
            "clamp_compliance_rad_per_nm": self.clamp_compliance_rad_per_nm,
            "tip_mass_kg": self.tip_mass_kg,
        }


@dataclass(frozen=True)
class FabricatedTentacle:
    """One tentacle as made.

    Attributes:
        scene: the scene it was designed in (nominal).
        phi_rad: (K,) magnetisation angles as made.
        design_phi_rad: (K,) as designed.
        core_bounds_m: (K, 2) arc lengths of each core as made.
        fabrication: the deviations it was made with.
    """

    scene: Scene
    phi_rad: np.ndarray
    design_phi_rad: np.ndarray
    core_bounds_m: np.ndarray
    fabrication: Fabrication

    def mean_scene(self) -> Scene:
        """The scene of this tentacle with one (mean) core length and the systematic scales applied.

        What a uniform-core model (the elastica) can represent of it; the field gain is not in it
        (it acts on the field, see :meth:`actual_field`).
        """
        f = self.fabrication
        lengths = self.core_bounds_m[:, 1] - self.core_bounds_m[:, 0]
        mean = float(np.mean(lengths))
        cores = replace(
            self.scene.cores,
            length_m=self.scene.cores.length_m if abs(mean - self.scene.cores.length_m) < 1e-12 else mean,
            youngs_modulus_pa=self.scene.cores.youngs_modulus_pa * f.modulus_scale,
            remanence_tesla=self.scene.cores.remanence_tesla * f.remanence_scale * math.cos(f.twist_rad),
        )
        host = replace(self.scene.host, youngs_modulus_pa=self.scene.host.youngs_modulus_pa * f.modulus_scale)
        return self.scene.with_changes(
            cores=cores,
            host=host,
            clamp_compliance_rad_per_nm=f.clamp_compliance_rad_per_nm,
            tip_mass_kg=f.tip_mass_kg,
        )

    def actual_field(self, reported_field_tesla: FieldLike) -> FieldLike:
        """The field the tentacle feels when the coil driver reports ``reported_field_tesla`` (a scalar
        along -y or a vector: the gain scales every axis)."""
        if isinstance(reported_field_tesla, FieldVector):
            return reported_field_tesla.scaled(self.fabrication.field_gain)
        return self.fabrication.field_gain * float(reported_field_tesla)


def fabricate(
    scene: Scene, design_phi_rad: np.ndarray, fabrication: Fabrication, rng: np.random.Generator
) -> FabricatedTentacle:
    """Make one tentacle of ``design_phi_rad``: new random deviations, the given systematic ones.

    Core lengths are drawn only where the scene's cores are shorter than the rod (the single-segment
    specimen is core material over its whole length).

    Raises:
        ValueError: the angles do not fit the scene.
    """
    phi = np.asarray(design_phi_rad, dtype=float)
    if phi.shape != (scene.n_segments,) or not np.all(np.isfinite(phi)):
        raise ValueError(f"expected {scene.n_segments} finite angles, got shape {phi.shape}")
    sigma = fabrication.angle_sigma_rad
    made_phi = phi + (rng.normal(0.0, sigma, phi.shape) if sigma > 0 else 0.0)
    nominal = scene.cores.length_m
    lengths = np.full(phi.shape, nominal)
    if nominal < scene.length_m - 1e-12:
        mean_len = fabrication.segment_length_mean_m or nominal
        lengths = np.full(phi.shape, mean_len)
        if fabrication.segment_length_sigma_m > 0:
            lengths = np.clip(rng.normal(mean_len, fabrication.segment_length_sigma_m, phi.shape), 0.2 * mean_len, None)
    centres = np.asarray(scene.cores.centres_m, dtype=float)
    bounds = np.clip(np.stack([centres - 0.5 * lengths, centres + 0.5 * lengths], axis=1), 0.0, scene.length_m)
    # neighbours drawn long must not overlap: split the overlap at its middle
    for k in range(1, len(centres)):
        if bounds[k, 0] < bounds[k - 1, 1]:
            middle = 0.5 * (bounds[k, 0] + bounds[k - 1, 1])
            bounds[k, 0] = bounds[k - 1, 1] = middle
    return FabricatedTentacle(scene, np.asarray(made_phi, dtype=float), phi.copy(), bounds, fabrication)


class _FabricatedRod(ShootingModel):
    """Shooting on the rod as made: each core with its own extent, angle, moment and stiffness."""

    def __init__(self, tentacle: FabricatedTentacle) -> None:
        super().__init__(rtol=1e-8, atol=1e-12)
        self.tentacle = tentacle
        self._piece_list = self._build_pieces()

    def _build_pieces(self) -> list[tuple[float, float, float, float, float, int]]:
        t, f = self.tentacle, self.tentacle.fabrication
        scene = t.scene
        length = scene.length_m
        breaks = np.unique(np.concatenate([[0.0, length], t.core_bounds_m.ravel()]))
        host_ei = scene.bending_stiffness(False) * f.modulus_scale
        core_ei = scene.bending_stiffness(True) * f.modulus_scale
        moment = scene.moment_per_length_a_m * f.remanence_scale * math.cos(f.twist_rad)
        pieces = []
        for a, b in zip(breaks[:-1], breaks[1:]):
            if b - a <= 1e-12 * length:
                continue
            mid = 0.5 * (a + b)
            inside = np.flatnonzero((t.core_bounds_m[:, 0] <= mid) & (mid <= t.core_bounds_m[:, 1]))
            seg = int(inside[0]) if inside.size else -1
            pieces.append(
                (
                    float(a),
                    float(b),
                    core_ei if seg >= 0 else host_ei,
                    scene.weight_per_length(seg >= 0),
                    moment if seg >= 0 else 0.0,
                    seg,
                )
            )
        return pieces

    def _pieces(self, scene: Scene, phi: np.ndarray) -> list[tuple[float, float, float, float, float, int]]:
        return self._piece_list

    def _clamp_and_tip(self, scene: Scene) -> tuple[float, float]:
        """The rig's clamp and tip mass (the fabrication's; the nominal scene has neither)."""
        f = self.tentacle.fabrication
        return f.clamp_compliance_rad_per_nm, f.tip_mass_kg * scene.gravity_m_per_s2


def _stable_element_count(scene: Scene, target: int = DEFAULT_N_ELEMENTS) -> int:
    """An element count near ``target`` that the mesh of ``scene`` reproduces exactly.

    The elastica rebuilds its mesh from the element count it reports; for cores whose ends do not
    fall on the default spacing (drawn lengths) a count that is not a fixed point gives another mesh.
    """
    for n in range(target, target + 24):
        if build_mesh(scene, n).n == n:
            return n
    return target


class PlantSolver:
    """Equilibria of one fabricated tentacle at the fields the coil driver reports.

    Args:
        tentacle: the tentacle as made.
        model: ``"shooting"`` (each core as made; see the module docstring) or a registered forward
            model name, which solves :meth:`FabricatedTentacle.mean_scene`.
    """

    def __init__(self, tentacle: FabricatedTentacle, model: str = PLANT_MODEL) -> None:
        self.tentacle = tentacle
        self.model_name = model
        self._guide = get_model("elastica" if model == PLANT_MODEL else model)
        self._mean_scene = tentacle.mean_scene()
        self._options = (
            {"n_elements": _stable_element_count(self._mean_scene)} if self._guide.name == "elastica" else {}
        )
        self._rod = _FabricatedRod(tentacle) if model == PLANT_MODEL else None

    def solve(self, reported_field_tesla: FieldLike) -> ForwardResult:
        """The tentacle's equilibrium when the coil reports ``reported_field_tesla`` (scalar or vector)."""
        field = self.tentacle.actual_field(reported_field_tesla)
        guide = self._guide.solve(self._mean_scene, self.tentacle.phi_rad, field, **self._options)
        if self._rod is None:
            return guide
        return self._shoot(field, guide)

    @staticmethod
    def _follow_from_zero(
        field: FieldLike,
        root: Callable[[float, FieldLike], float],
        residual: Callable[[float], float],
        steps: int = CONTINUATION_STEPS,
    ) -> float | None:
        """The clamp moment at ``field`` followed from zero field in ``steps`` equal steps of its
        strength (each shot started from the last); None where a step fails."""
        actual = as_field(field)
        moment = 0.0
        try:
            for j in range(1, steps + 1):
                at = FieldVector(actual.tesla * j / steps, actual.angle_rad, actual.out_of_plane_tesla * j / steps)
                moment = root(moment, at)
            return moment if abs(residual(moment)) < 1e-8 else None
        except (RuntimeError, OverflowError, FloatingPointError, ValueError):
            return None

    def _shoot(self, field: FieldLike, guide: ForwardResult) -> ForwardResult:
        """Shoot on M(L) = 0 from the guide's clamp moment; the guide (marked) where shooting fails."""
        rod, t = self._rod, self.tentacle
        assert rod is not None
        phi = t.phi_rad
        scale = t.scene.bending_stiffness(True) / t.scene.length_m
        theta = guide.diagnostics.get("theta_rad")
        m0 = 0.0
        if guide.converged and theta is not None and np.all(np.isfinite(theta)):
            m0 = float(build_mesh(self._mean_scene, **self._options).joint_stiffness_n_m[0] * theta[0])

        def residual(moment: float, at: FieldLike = field) -> float:
            return float(rod.integrate(t.scene, phi, at, moment)["end"][1] / scale)

        def root(start: float, at: FieldLike = field) -> float:
            found = newton(
                lambda m: residual(m, at), start, x1=start * (1 + 1e-3) + 1e-6 * scale, tol=1e-13 * scale, maxiter=60
            )
            return float(found)

        guide_moment = m0
        try:
            m0 = root(m0)
            ok = abs(residual(m0)) < 1e-8
        except (RuntimeError, OverflowError, FloatingPointError, ValueError):
            ok = False
        if ok and abs(m0 - guide_moment) > BRANCH_JUMP * abs(guide_moment) + 1e-9 * scale:
            # the secant jumped to another root (the residual is steep near a fold): follow the
            # equilibrium from zero field instead, the branch a tentacle ramped up from rest is on
            followed = self._follow_from_zero(field, root, residual)
            if followed is not None:
                m0 = followed
        if not ok:
            guide.message = (
                guide.message + "; " if guide.message else ""
            ) + "plant: shooting failed, mean-core elastica"
            return guide
        out = rod.integrate(t.scene, phi, field, m0, dense=True)
        k = t.scene.n_segments
        poi = np.zeros((k, 2))
        lengths = t.core_bounds_m[:, 1] - t.core_bounds_m[:, 0]
        for (_a, _b, *_rest, seg), before, after in zip(out["pieces"], out["marks"][:-1], out["marks"][1:]):
            if seg >= 0:
                poi[seg] += (after[4:6] - before[4:6]) / lengths[seg]
        straight = np.stack([np.zeros(k), -t.core_bounds_m.mean(axis=1)], axis=1)
        d = poi - straight
        actual = field if isinstance(field, FieldVector) else FieldVector(float(field))
        diagnostics: dict[str, Any] = {
            "clamp_moment_n_m": m0,
            "actual_field_tesla": actual.tesla,
            "actual_field_angle_rad": actual.angle_rad,
            "guide_status": guide.status,
        }
        return ForwardResult(
            model=f"plant:{PLANT_MODEL}",
            s_m=out["s"],
            centreline_m=out["xy"],
            poi_xy_m=poi,
            dx_m=d[:, 0],
            dy_m=d[:, 1],
            converged=True,
            stable=guide.stable,  # shooting does not check stability; the guide's Hessian does
            status=guide.status if guide.status != STATUS_NOT_CONVERGED else STATUS_OK,
            message=guide.message,
            diagnostics=diagnostics,
        )


def smooth_centreline(s_m: np.ndarray, centreline_m: np.ndarray, step_m: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Resample a model's centreline every ``step_m`` along a cubic spline (for drawing)."""
    s = np.asarray(s_m, dtype=float)
    keep = np.concatenate([[True], np.diff(s) > 1e-12])  # shooting repeats the nodes at piece ends
    s, centreline_m = s[keep], np.asarray(centreline_m)[keep]
    n = max(2, int(math.ceil((s[-1] - s[0]) / step_m)) + 1)
    fine = np.linspace(s[0], s[-1], n)
    if s.size < 4:
        return fine, np.stack([np.interp(fine, s, centreline_m[:, i]) for i in (0, 1)], axis=1)
    return fine, CubicSpline(s, centreline_m, axis=0)(fine)


class ShapeCache:
    """Equilibria of one tentacle by reported field, solved on a grid of ``resolution_tesla`` (LRU).

    A one-axis field between two grid fields gets the linear interpolation of their solutions (the
    shape is smooth in the field: at a 20 uT grid the interpolation error is below 0.1 um), so a
    field that jitters by a few uT costs no new solve; a field vector is rounded to the grid.

    Args:
        tentacle: the fabricated tentacle.
        model: the plant model (:class:`PlantSolver`).
        resolution_tesla: the grid of solved fields.
        size: how many solutions to keep.
    """

    def __init__(
        self, tentacle: FabricatedTentacle, model: str = PLANT_MODEL, resolution_tesla: float = 1e-6, size: int = 4096
    ) -> None:
        self.solver = PlantSolver(tentacle, model)
        self.tentacle = tentacle
        self.resolution_tesla = float(resolution_tesla)
        self.size = int(size)
        self._cache: OrderedDict[int | tuple[int, int], ForwardResult] = OrderedDict()

    def key(self, field_tesla: FieldLike) -> int | tuple[int, int]:
        """The cache key of a field: a scalar rounded, a vector's (Bx, By) rounded (Bz is out of plane)."""
        if isinstance(field_tesla, FieldVector):
            bx, by, _ = field_tesla.components_tesla
            return int(round(bx / self.resolution_tesla)), int(round(by / self.resolution_tesla))
        return int(round(field_tesla / self.resolution_tesla))

    def field_of(self, key: int | tuple[int, int]) -> FieldLike:
        """The (rounded) field a key stands for."""
        if isinstance(key, tuple):
            return FieldVector.from_components(key[0] * self.resolution_tesla, key[1] * self.resolution_tesla)
        return key * self.resolution_tesla

    def _solve_key(self, key: int | tuple[int, int]) -> ForwardResult:
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        result = self.solver.solve(self.field_of(key))
        self._cache[key] = result
        if len(self._cache) > self.size:
            self._cache.popitem(last=False)
        return result

    def solve(self, field_tesla: FieldLike) -> ForwardResult:
        """The equilibrium at a reported field (interpolated between grid solutions; see the class)."""
        if isinstance(field_tesla, FieldVector):
            return self._solve_key(self.key(field_tesla))
        position = float(field_tesla) / self.resolution_tesla
        below = math.floor(position)
        weight = position - below
        if weight < 1e-6 or weight > 1.0 - 1e-6:  # on the grid
            return self._solve_key(int(round(position)))
        a, b = self._solve_key(below), self._solve_key(below + 1)
        nearest = a if weight < 0.5 else b
        if a.centreline_m.shape != b.centreline_m.shape or a.status != b.status or not (a.valid and b.valid):
            return nearest

        def mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            return (1.0 - weight) * x + weight * y

        return replace(
            nearest,
            centreline_m=mix(a.centreline_m, b.centreline_m),
            poi_xy_m=mix(a.poi_xy_m, b.poi_xy_m),
            dx_m=mix(a.dx_m, b.dx_m),
            dy_m=mix(a.dy_m, b.dy_m),
            diagnostics={
                **nearest.diagnostics,
                "interpolated_between_tesla": [below * self.resolution_tesla, (below + 1) * self.resolution_tesla],
            },
        )
