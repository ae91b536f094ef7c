"""Calibration of the tentacle's model from trial bags: what the lab made, fitted to what it measured.

No rclpy. The data are the vision's settled deflections (dx and dy of every core) at every recorded
field of every trial bag (:func:`data_from_bags`, through :func:`~tentacle_core.analysis.compute.analyze_bag`).
The model is the design's: the elastica of the nominal scene with

* ``moment_scale`` s_m: the in-plane magnetic moment per *reported* tesla over the scene's. A real
  tentacle's remanence, the coil constant the driver's read-back cannot see and the cos(twist) of an
  out-of-plane twist all multiply the same couple m x B, so the data see only their product (and a
  mean core length other than the scene's adds its ratio to it): one parameter, not three;
* ``modulus_scale`` s_E: E of host and cores over the scene's. It separates from s_m through gravity:
  the equilibrium depends on B s_m / s_E and on the gravity number w L^3 / (s_E EI), and the weight
  does not scale with the field, so deflections at several field levels (an identification ramp)
  pin down both. With one field level the two are nearly one parameter: the fit says so;
* per-segment magnetisation angle offsets of each tentacle (bag): they belong to the tentacle that
  was made and do not carry over to the next one (they are reported, not written to the scene).

The fit is nonlinear least squares (``scipy.optimize.least_squares``, trust region with bounds) on
the residuals model - measured. Each evaluation solves all tentacles at one field in one batched
elastica call per field level. The Jacobian is exact for the discrete model and costs no extra
solve: at an equilibrium g(theta, p) = 0 of the energy gradient, d theta / dp = -H^-1 dg/dp with the
tridiagonal Hessian H (the implicit function theorem), and the core centroids are linear in
(sin theta, cos theta). Standard errors come from the Jacobian at the optimum,
cov = s^2 (J^T J)^-1 with s^2 = |r|^2 / (m - p): they include the model's own misfit, not only
camera noise. A pair of parameters whose correlation exceeds ``SEPARATION_LIMIT`` is reported as
not separable.

:func:`calibrated_scene` applies s_m and s_E to the scene (Br x s_m, E x s_E);
:func:`write_scene_file` writes it in the layout of ``config/scenes/tentacle.yaml``, which
``tentacle predict --scene FILE``, the design node (``scene_file``) and the analysis load.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.linalg import solveh_banded
from scipy.optimize import least_squares

from tentacle_core.physics import get_model
from tentacle_core.physics.elastica import (
    RodMesh,
    build_mesh,
    element_angles,
    gradient_hessian,
    negative_eigenvalue_count,
    newton_direction,
)
from tentacle_core.scene import FabricationTolerances, Scene, load_scene

#: |correlation| above which two estimates are reported as not separable by the data
SEPARATION_LIMIT = 0.98
#: bounds of the scales and of the angle offsets (rad)
SCALE_BOUNDS = (0.1, 10.0)
ANGLE_OFFSET_BOUND_RAD = math.radians(30.0)
LOG_CORE_MOMENT_BOUND = math.log(2.0)
CORE_LENGTH_BOUNDS = (0.5, 1.5)
#: relative step of the core length's forward difference (the mesh changes with it)
LENGTH_STEP = 1e-2
#: fields closer than this are solved in one batch (T; each design keeps its exact read-back field otherwise)
FIELD_LEVEL_RESOLUTION_TESLA = 1e-7
#: fields closer than this count as one field level for identifiability (the read-back jitters by a few uT)
IDENTIFICATION_LEVEL_TESLA = 1e-4

#: the clamp compliance is fitted in mm of nominal host rod (c = value x 1e-3 m / EI_host): a number a lab
#: can picture; the tip mass in mg
CLAMP_PARAMETER = "clamp_compliance_mm_host"
TIP_PARAMETER = "tip_mass_mg"
TIP_MASS_UNIT_KG = 1e-6
RIG_BOUNDS = {CLAMP_PARAMETER: (0.0, 10.0), TIP_PARAMETER: (0.0, 50.0)}
#: where the fit of a rig parameter starts (inside its bounds)
RIG_START = {CLAMP_PARAMETER: 0.5, TIP_PARAMETER: 2.0}
#: a rig parameter known worse than this is no use to the model: it is held at the scene's value
RIG_USEFUL_STDERR = {CLAMP_PARAMETER: 1.0, TIP_PARAMETER: 5.0}
RIG_UNIT = {CLAMP_PARAMETER: "mm of host rod", TIP_PARAMETER: "mg"}
RIG_WHAT = {CLAMP_PARAMETER: "clamp compliance", TIP_PARAMETER: "tip mass"}
#: the rig is fitted only from an identification ramp (the design field and four levels)
RIG_MIN_FIELD_LEVELS = 4
#: ... of this many tentacles: the rig's parameters and each core's own moment must be told apart, which
#: takes each core position's moments summing to zero over the tentacles (two are too few for that)
RIG_MIN_TENTACLES = 3


def clamp_unit_rad_per_nm(scene: Scene) -> float:
    """The compliance of 1 mm of the scene's host rod, rad/(N m): the unit the clamp is fitted in."""
    return 1e-3 / scene.bending_stiffness(False)


IDENTIFIABILITY = (
    "moment_scale = Br x field gain x cos(twist) (x mean core length / the scene's): one product, the "
    "data cannot split it; modulus_scale separates from it through gravity (needs several field levels); "
    "angle offsets belong to each tentacle made and do not carry over to the next; the clamp compliance "
    "and the tip mass need the identification ramp (`tentacle trial --identify`: fields of both signs, weak "
    "and strong) on several tentacles, and are held at 0 with a warning where the data do not separate them"
)


class CalibrationError(ValueError):
    """The data cannot be calibrated (no usable measurement, mixed scenes); the message says why."""


@dataclass(frozen=True)
class TentacleRecord:
    """One tentacle's settled measurements (from one trial bag).

    Attributes:
        label: the trial id (or the bag path).
        phi_rad: (K,) the design's magnetisation angles.
        fields_tesla: (n,) the fields the coil driver reported at each settled setpoint.
        dx_m, dy_m: (n, K) the vision's median deflections at those setpoints.
    """

    label: str
    phi_rad: np.ndarray
    fields_tesla: np.ndarray
    dx_m: np.ndarray
    dy_m: np.ndarray


@dataclass
class CalibrationData:
    """Everything a calibration fits, and what it left out."""

    scene_spec: str
    tentacles: list[TentacleRecord]
    skipped: list[str] = field(default_factory=list)

    @property
    def n_field_levels(self) -> int:
        """Distinct field magnitudes over all tentacles (what separates modulus from moment)."""
        fields = np.concatenate([np.abs(t.fields_tesla) for t in self.tentacles]) if self.tentacles else np.zeros(0)
        return int(np.unique(np.round(fields / IDENTIFICATION_LEVEL_TESLA)).size)


def data_from_bags(paths: Iterable[str | Path], scene: str | None = None) -> CalibrationData:
    """The settled measurements of every shape trial in ``paths``.

    Single-segment trials are left out (another specimen), as are setpoints at zero field (no
    information) and without a valid measurement; each is named in ``skipped``.

    Raises:
        CalibrationError: no bag, no usable setpoint, or bags of different scenes without ``scene``.
        AnalysisError, BagError: a bag is unreadable or not a trial bag.
    """
    from tentacle_core.analysis.compute import analyze_bag

    tentacles: list[TentacleRecord] = []
    skipped: list[str] = []
    scenes: set[str] = set()
    paths = list(paths)
    if not paths:
        raise CalibrationError("no bag given: pass one or more trial bag folders")
    for path in paths:
        trial = analyze_bag(path)
        label = trial.trial_id or str(path)
        if trial.bag_damage:
            skipped.append(f"{label}: calibrated from what the damaged bag holds ({trial.bag_damage})")
        if trial.is_single:
            skipped.append(f"{label}: single-segment specimen (another object), left out")
            continue
        if trial.phi_rad is None:
            skipped.append(f"{label}: no design in the bag, left out")
            continue
        rows = [
            w
            for w in trial.setpoints
            if w.dx_m is not None
            and w.dy_m is not None
            and abs(w.field_tesla) > IDENTIFICATION_LEVEL_TESLA
            and len(w.dx_m) == len(trial.phi_rad)
        ]
        skipped += [
            f"{label}: setpoint {w.index} ({w.field_tesla * 1e3:+.2f} mT) has no valid measurement"
            for w in trial.setpoints
            if w.dx_m is None
        ]
        if not rows:
            skipped.append(f"{label}: no settled measurement at a nonzero field, left out")
            continue
        scenes.add(str(trial.metadata.get("scene", "tentacle")))
        tentacles.append(
            TentacleRecord(
                label=label,
                phi_rad=np.asarray(trial.phi_rad, dtype=float),
                fields_tesla=np.array([w.field_tesla for w in rows]),
                dx_m=np.array([w.dx_m for w in rows], dtype=float),
                dy_m=np.array([w.dy_m for w in rows], dtype=float),
            )
        )
    if not tentacles:
        raise CalibrationError("no usable measurement in the bags: " + "; ".join(skipped))
    if scene is None and len(scenes) > 1:
        raise CalibrationError(f"the bags are of different scenes ({', '.join(sorted(scenes))}): name one with --scene")
    return CalibrationData(scene if scene is not None else scenes.pop(), tentacles, skipped)


@dataclass
class CalibrationResult:
    """The fitted parameters, their standard errors and how well they are determined (SI units)."""

    moment_scale: float
    moment_scale_stderr: float
    modulus_scale: float
    modulus_scale_stderr: float
    core_length_m: float
    core_length_m_stderr: float
    angle_offsets_rad: dict[str, list[float]]
    angle_offsets_stderr_rad: dict[str, list[float]]
    core_moment_factors: dict[str, list[float]]
    residual_rms_m: float
    residual_max_m: float
    n_residuals: int
    n_parameters: int
    n_tentacles: int
    n_field_levels: int
    correlation: dict[str, float]
    warnings: list[str]
    fitted: list[str]
    scene_name: str
    success: bool
    message: str
    fit_time_s: float
    n_solves: int
    #: the rig: the clamp's rotation per unit clamp moment and the tip mass (0 where not fitted)
    clamp_compliance_rad_per_nm: float = 0.0
    clamp_compliance_rad_per_nm_stderr: float = math.nan
    tip_mass_kg: float = 0.0
    tip_mass_kg_stderr: float = math.nan
    #: the spread of the magnetisation angles the lab makes, from the tentacles' angle offsets (NaN with
    #: fewer than ANGLE_SPREAD_MIN_TENTACLES or without offsets); the design's fabrication tolerance
    angle_sigma_rad: float = math.nan
    angle_sigma_rad_stderr: float = math.nan

    def to_json(self) -> dict[str, Any]:
        """Plain data (``tentacle calibrate --json``); angles also in degrees."""

        def clean(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "moment_scale": clean(self.moment_scale),
            "moment_scale_stderr": clean(self.moment_scale_stderr),
            "modulus_scale": clean(self.modulus_scale),
            "modulus_scale_stderr": clean(self.modulus_scale_stderr),
            "core_length_m": clean(self.core_length_m),
            "core_length_m_stderr": clean(self.core_length_m_stderr),
            "clamp_compliance_rad_per_nm": clean(self.clamp_compliance_rad_per_nm),
            "clamp_compliance_rad_per_nm_stderr": clean(self.clamp_compliance_rad_per_nm_stderr),
            "tip_mass_kg": clean(self.tip_mass_kg),
            "tip_mass_kg_stderr": clean(self.tip_mass_kg_stderr),
            "angle_sigma_deg": clean(math.degrees(self.angle_sigma_rad)),
            "angle_sigma_deg_stderr": clean(math.degrees(self.angle_sigma_rad_stderr)),
            "angle_offsets_deg": {k: [math.degrees(x) for x in v] for k, v in self.angle_offsets_rad.items()},
            "angle_offsets_deg_stderr": {
                k: [clean(math.degrees(x)) for x in v] for k, v in self.angle_offsets_stderr_rad.items()
            },
            "core_moment_factors": self.core_moment_factors,
            "residual_rms_m": self.residual_rms_m,
            "residual_max_m": self.residual_max_m,
            "n_residuals": self.n_residuals,
            "n_parameters": self.n_parameters,
            "n_tentacles": self.n_tentacles,
            "n_field_levels": self.n_field_levels,
            "correlation": {k: clean(v) for k, v in self.correlation.items()},
            "fitted": self.fitted,
            "identifiability": IDENTIFIABILITY,
            "warnings": self.warnings,
            "scene": self.scene_name,
            "success": self.success,
            "message": self.message,
            "fit_time_s": self.fit_time_s,
            "n_solves": self.n_solves,
        }


def scaled_scene(scene: Scene, moment_scale: float, modulus_scale: float) -> Scene:
    """``scene`` with Br x ``moment_scale`` and E (host and cores) x ``modulus_scale``."""
    cores = replace(
        scene.cores,
        remanence_tesla=scene.cores.remanence_tesla * moment_scale,
        youngs_modulus_pa=scene.cores.youngs_modulus_pa * modulus_scale,
    )
    host = replace(scene.host, youngs_modulus_pa=scene.host.youngs_modulus_pa * modulus_scale)
    return scene.with_changes(cores=cores, host=host)


# -- the model and its exact Jacobian ------------------------------------------------------------
def _centroid_map(mesh: RodMesh, n_segments: int) -> np.ndarray:
    """(K, n) A with d(centroid_k)/d(theta_i) = A_ki h_i (cos theta_i, sin theta_i) for (x, y).

    An element's midpoint is the sum of the full elements before it plus half of itself; a core's
    centroid is the length-weighted mean of its elements' midpoints.
    """
    n = mesh.n
    before = np.tril(np.ones((n, n)), -1) + 0.5 * np.eye(n)  # before[e, i]: weight of element i in midpoint e
    weights = np.zeros((n_segments, n))
    for k in range(n_segments):
        sel = mesh.segment == k
        weights[k, sel] = mesh.length_m[sel] / mesh.length_m[sel].sum()
    return weights @ before


def _bending_gradient(mesh: RodMesh, theta: np.ndarray, joint_stiffness: np.ndarray | None = None) -> np.ndarray:
    """The elastic part of the energy gradient, (N, n) (with other joint stiffnesses: its derivative)."""
    rotation = theta.copy()
    rotation[:, 1:] -= theta[:, :-1]
    moment = (mesh.joint_stiffness_n_m if joint_stiffness is None else joint_stiffness) * rotation
    grad = moment.copy()
    grad[:, :-1] -= moment[:, 1:]
    return grad


def _newton(
    mesh: RodMesh, theta: np.ndarray, phi_el: np.ndarray, fields_tesla: np.ndarray, iterations: int = 30
) -> tuple[np.ndarray, np.ndarray]:
    """Newton on designs (N, n) from nearby equilibria; returns (theta, converged to a stable minimum)."""
    th = theta.copy()
    done = np.zeros(th.shape[0], dtype=bool)
    for _ in range(iterations):
        grad, diag, off = gradient_hessian(mesh, th, phi_el, fields_tesla)
        step, pd = newton_direction(diag, off, grad)
        size = np.abs(step).max(axis=1)
        scale = np.minimum(1.0, 0.2 / np.maximum(size, 1e-300))[:, None]  # no jumps to another basin
        th += np.where(done[:, None], 0.0, scale * step)
        done |= pd & (size < 1e-11)
        if done.all():
            break
    _, diag, off = gradient_hessian(mesh, th, phi_el, fields_tesla)
    stable = done & (negative_eigenvalue_count(diag, off) == 0)
    return th, stable & np.all(np.isfinite(th), axis=1)


class _Model:
    """Residuals and Jacobian of the calibration problem, solved once per parameter vector.

    Parameters, in order: moment_scale; modulus_scale and core_length_scale (when fitted); each
    tentacle's K angle offsets (when fitted); each tentacle's K log moment factors of its cores
    (when fitted; they sum to zero over all cores, so moment_scale is their geometric mean: the
    last one is eliminated). The core length changes the mesh: its column is a forward difference.
    """

    def __init__(
        self,
        scene: Scene,
        data: CalibrationData,
        fit_modulus: bool,
        fit_length: bool,
        fit_offsets: bool,
        fit_core_moments: bool,
        fit_clamp: bool = False,
        fit_tip: bool = False,
    ) -> None:
        self.scene, self.data = scene, data
        self.fit_modulus, self.fit_length = fit_modulus, fit_length
        self.fit_offsets, self.fit_core_moments = fit_offsets, fit_core_moments
        self.fit_clamp, self.fit_tip = fit_clamp, fit_tip
        self.k = scene.n_segments
        self.n_tentacles = len(data.tentacles)
        self.clamp_unit = clamp_unit_rad_per_nm(scene)
        self.global_names = (
            ["moment_scale"]
            + (["modulus_scale"] if fit_modulus else [])
            + (["core_length_scale"] if fit_length else [])
            + ([CLAMP_PARAMETER] if fit_clamp else [])
            + ([TIP_PARAMETER] if fit_tip else [])
        )
        self.n_global = len(self.global_names)
        self.n_offsets = self.k * self.n_tentacles if fit_offsets else 0
        n_u = self.k * self.n_tentacles
        # the cores' own moments scatter around the lab's mean: their logs sum to zero over every core
        # made, and with the rig fitted over each core position too (else a tip mass, which weighs most
        # on the last core, and "every tentacle's last core weaker" are one parameter)
        self.per_position = fit_core_moments and (fit_clamp or fit_tip)
        if not fit_core_moments:
            self.factor_map = np.zeros((n_u, 0))
        elif self.per_position:
            free = self.k * (self.n_tentacles - 1)
            self.factor_map = np.vstack([np.eye(free), -np.tile(np.eye(self.k), (1, self.n_tentacles - 1))])
        else:
            self.factor_map = np.vstack([np.eye(n_u - 1), -np.ones((1, n_u - 1))])
        self.n_factors = self.factor_map.shape[1]
        self.n_params = self.n_global + self.n_offsets + self.n_factors
        rows = []  # (tentacle index, row in its record)
        for t, rec in enumerate(data.tentacles):
            rows += [(t, i) for i in range(rec.fields_tesla.size)]
        self.rows = rows
        self.measured = np.concatenate(
            [np.concatenate([data.tentacles[t].dx_m[i], data.tentacles[t].dy_m[i]]) for t, i in rows]
        )
        fields = np.array([data.tentacles[t].fields_tesla[i] for t, i in rows])
        keys = np.round(fields / FIELD_LEVEL_RESOLUTION_TESLA).astype(np.int64)
        self.levels = [(float(fields[keys == key][0]), np.flatnonzero(keys == key)) for key in np.unique(keys)]
        self.solver = get_model("elastica")
        self._cache: tuple[bytes, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._tentacle_of_row = np.array([t for t, _ in rows], dtype=int)
        self._warm: dict[int, np.ndarray] = {}  # mesh size -> last equilibria (NaN where none)
        self.n_solves = 0

    def unpack(self, x: np.ndarray) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
        """(global parameters by name, offsets (T, K), log core moment factors (T, K))."""
        values = {"moment_scale": 1.0, "modulus_scale": 1.0, "core_length_scale": 1.0}
        values[CLAMP_PARAMETER] = self.scene.clamp_compliance_rad_per_nm / self.clamp_unit  # unfitted: the scene's
        values[TIP_PARAMETER] = self.scene.tip_mass_kg / TIP_MASS_UNIT_KG
        values.update({name: float(v) for name, v in zip(self.global_names, x)})
        shape = (self.n_tentacles, self.k)
        offsets = (
            x[self.n_global : self.n_global + self.n_offsets].reshape(shape) if self.fit_offsets else np.zeros(shape)
        )
        log_factors = (self.factor_map @ x[self.n_global + self.n_offsets :]).reshape(shape)
        return values, offsets, log_factors

    def scene_at(self, values: dict[str, float]) -> Scene:
        """The scene of the global parameters."""
        scene = scaled_scene(self.scene, values["moment_scale"], values["modulus_scale"])
        return scene.with_changes(
            cores=replace(scene.cores, length_m=self.scene.cores.length_m * values["core_length_scale"]),
            clamp_compliance_rad_per_nm=max(0.0, values[CLAMP_PARAMETER]) * self.clamp_unit,
            tip_mass_kg=max(0.0, values[TIP_PARAMETER]) * TIP_MASS_UNIT_KG,
        )

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(residuals (m), Jacobian, valid per observation row) at ``x``; cached for the Jacobian call."""
        key = np.asarray(x, dtype=float).tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2], self._cache[3]
        values, offsets, log_factors = self.unpack(x)
        model, jac_u, valid = self._predict(values, offsets, log_factors, need_jacobian=True)
        if self.fit_length:  # the mesh moves with the core ends: a forward difference
            step = LENGTH_STEP * values["core_length_scale"]
            shifted = {**values, "core_length_scale": values["core_length_scale"] + step}
            model2, _, valid2 = self._predict(shifted, offsets, log_factors, need_jacobian=False)
            valid &= valid2
            jac_u[:, self.global_names.index("core_length_scale")] = (model2 - model) / step
        jac = jac_u
        if self.fit_core_moments:
            jac = np.hstack(
                [
                    jac_u[:, : self.n_global + self.n_offsets],
                    jac_u[:, self.n_global + self.n_offsets :] @ self.factor_map,
                ]
            )
        residual = model - self.measured
        bad = np.repeat(~valid, 2 * self.k)
        residual[bad] = 0.0  # an observation the model cannot reproduce at x carries no gradient
        jac[bad] = 0.0
        self._cache = (key, residual, jac, valid)
        return residual, jac, valid

    def _predict(
        self, values: dict[str, float], offsets: np.ndarray, log_factors: np.ndarray, need_jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Model deflections (dx, dy per observation), their analytic Jacobian columns, validity."""
        s_m, s_e = values["moment_scale"], values["modulus_scale"]
        scene = self.scene_at(values)
        mesh = build_mesh(scene)
        a_map = _centroid_map(mesh, self.k)
        masks = np.stack([mesh.segment == s for s in range(self.k)])  # (K, n)
        meshes = (
            [
                replace(mesh, moment_a_m=mesh.moment_a_m * np.exp(log_factors[t] @ masks.astype(float)))
                for t in range(self.n_tentacles)
            ]
            if self.fit_core_moments
            else [mesh] * self.n_tentacles
        )
        straight = np.stack([np.zeros(self.k), -np.asarray(scene.cores.centres_m)], axis=1)
        n_rows, k = len(self.rows), self.k
        n_u = k * self.n_tentacles
        model = np.zeros(2 * k * n_rows)
        jac_u = np.zeros((2 * k * n_rows, self.n_global + self.n_offsets + (n_u if self.fit_core_moments else 0)))
        valid = np.zeros(n_rows, dtype=bool)
        theta = np.zeros((n_rows, mesh.n))
        phi_el = np.zeros((n_rows, mesh.n))
        fields = np.array([self.data.tentacles[t].fields_tesla[i] for t, i in self.rows])
        for j, (t, _) in enumerate(self.rows):
            phi_el[j] = element_angles(mesh, self.data.tentacles[t].phi_rad + offsets[t])[0]
        # warm start: each observation's equilibrium of the last evaluation on a mesh of this size
        warm = self._warm.get(mesh.n)
        cold = np.ones(n_rows, dtype=bool) if warm is None else ~np.all(np.isfinite(warm), axis=1)
        if warm is not None:
            theta[~cold] = warm[~cold]
        for t in range(self.n_tentacles):
            rows = np.flatnonzero((self._tentacle_of_row == t) & ~cold)
            if rows.size:
                theta[rows], valid[rows] = _newton(meshes[t], theta[rows], phi_el[rows], fields[rows])
        retry = ~valid  # continuation from zero field (the branch the plant's ramp follows)
        for b, idx in self.levels:
            idx = idx[retry[idx]]
            if not idx.size:
                continue
            tentacle = self._tentacle_of_row[idx]
            phi = np.stack([self.data.tentacles[t].phi_rad for t in tentacle]) + offsets[tentacle]
            batch = self.solver.solve_batch(scene, phi, b)
            self.n_solves += 1
            ok = np.asarray(batch.converged & batch.stable) & np.all(np.isfinite(batch.dx_m), axis=1)
            start = np.nan_to_num(np.asarray(batch.diagnostics["theta_rad"], dtype=float))
            for j, row in enumerate(idx):
                if ok[j]:
                    th, good = _newton(
                        meshes[tentacle[j]], start[j : j + 1], phi_el[row : row + 1], fields[row : row + 1]
                    )
                    theta[row], valid[row] = th[0], good[0]
        self._warm[mesh.n] = np.where(valid[:, None], theta, np.nan)
        for row in np.flatnonzero(valid):
            t = self._tentacle_of_row[row]
            m_t = meshes[t]
            span = slice(2 * k * row, 2 * k * (row + 1))
            ends = np.zeros((m_t.n + 1, 2))
            ends[1:, 0] = np.cumsum(m_t.length_m * np.sin(theta[row]))
            ends[1:, 1] = -np.cumsum(m_t.length_m * np.cos(theta[row]))
            poi = _core_centroids(m_t, 0.5 * (ends[:-1] + ends[1:]), k) - straight
            model[span] = np.concatenate([poi[:, 0], poi[:, 1]])
            if need_jacobian:
                jac_u[span] = self._jacobian_block(m_t, theta[row], phi_el[row], fields[row], s_m, s_e, a_map, masks, t)
        return model, jac_u, valid

    def _jacobian_block(
        self,
        mesh: RodMesh,
        theta: np.ndarray,
        phi_el: np.ndarray,
        b: float,
        s_m: float,
        s_e: float,
        a_map: np.ndarray,
        masks: np.ndarray,
        t: int,
    ) -> np.ndarray:
        """d(dx, dy)/dp of one observation by the implicit function theorem (see the module docstring)."""
        k = self.k
        _, diag, off = gradient_hessian(mesh, theta[None, :], phi_el[None, :], np.array([b]))
        psi = theta + phi_el
        magnetic = b * mesh.magnetic_hm * np.sin(psi)
        columns = [magnetic / s_m]  # dg/ds_m
        k0 = mesh.joint_stiffness_n_m[0]
        if self.fit_modulus:  # every joint scales with E but the clamp's spring in series (it does not)
            dk = mesh.joint_stiffness_n_m / s_e
            dk[0] = k0**2 * (0.5 * mesh.length_m[0] / mesh.stiffness_ei[0]) / s_e
            columns.append(_bending_gradient(mesh, theta[None, :], dk)[0])  # dg/ds_E
        if self.fit_length:
            columns.append(np.zeros_like(theta))  # filled by the forward difference
        if self.fit_clamp:  # k_0 = 1 / (h_0 / 2 EI_0 + c): dk_0/dc = -k_0^2
            column = np.zeros_like(theta)
            column[0] = -(k0**2) * self.clamp_unit * theta[0]
            columns.append(column)
        if self.fit_tip:  # the tip weight adds to the weight each element carries
            columns.append(TIP_MASS_UNIT_KG * self.scene.gravity_m_per_s2 * mesh.length_m * np.sin(theta))
        if self.fit_offsets:
            turn = b * mesh.magnetic_hm * np.cos(psi)
            columns += [np.where(masks[s], turn, 0.0) for s in range(k)]
        if self.fit_core_moments:
            columns += [np.where(masks[s], magnetic, 0.0) for s in range(k)]
        banded = np.vstack([np.concatenate([[0.0], off]), diag[0]])
        dtheta = solveh_banded(banded, -np.stack(columns, axis=1))
        block = np.vstack(
            [(a_map * (mesh.length_m * np.cos(theta))) @ dtheta, (a_map * (mesh.length_m * np.sin(theta))) @ dtheta]
        )
        out = np.zeros((2 * k, self.n_global + self.n_offsets + (k * self.n_tentacles if self.fit_core_moments else 0)))
        out[:, : self.n_global] = block[:, : self.n_global]
        col = self.n_global
        if self.fit_offsets:
            start = self.n_global + k * t
            out[:, start : start + k] = block[:, col : col + k]
            col += k
        if self.fit_core_moments:
            start = self.n_global + self.n_offsets + k * t
            out[:, start : start + k] = block[:, col : col + k]
        return out


def _core_centroids(mesh: RodMesh, midpoints: np.ndarray, n_segments: int) -> np.ndarray:
    """(K, 2) length-weighted centroid of each core from the element midpoints (n, 2)."""
    out = np.empty((n_segments, 2))
    for s in range(n_segments):
        sel = mesh.segment == s
        out[s] = (mesh.length_m[sel, None] * midpoints[sel]).sum(axis=0) / mesh.length_m[sel].sum()
    return out


@dataclass
class _FitPlan:
    """Which parameters a calibration fits; ``warnings`` say why the others are not."""

    fit_modulus: bool
    fit_length: bool
    fit_offsets: bool
    fit_core_moments: bool
    fit_clamp: bool
    fit_tip: bool
    warnings: list[str]


@dataclass
class _Fit:
    """One least-squares fit and its statistics at the optimum."""

    model: _Model
    x: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    success: bool
    status: int
    nfev: int
    message: str
    residual: np.ndarray
    valid: np.ndarray
    n_used: int
    cov: np.ndarray
    stderr: np.ndarray
    corr: np.ndarray
    names: list[str]


def calibrate(
    data: CalibrationData,
    scene: Scene | None = None,
    fit_core_length: bool = True,
    fit_offsets: bool = True,
    fit_core_moments: bool = True,
    fit_rig: bool = True,
) -> CalibrationResult:
    """Fit moment_scale, modulus_scale, the rig's clamp and tip mass and each tentacle's own deviations.

    Args:
        data: the measurements (:func:`data_from_bags`).
        scene: the nominal scene the designs were made in (default: ``data.scene_spec``).
        fit_core_length: also fit the cores' mean length (a lab's cores come out longer or
            shorter than designed; it changes where the moment acts and the stiff, heavy length).
        fit_offsets: also fit each tentacle's per-segment magnetisation angle offsets.
        fit_core_moments: also fit each core's moment relative to the others (a core made longer or
            shorter than the rest carries more or less moment); their geometric mean over every
            core in the data is 1, so moment_scale is the lab's mean, and its standard error adds
            the scatter of the cores made (their sample's standard error of the mean).
        fit_rig: also fit the clamp's compliance and a tip mass where the data identify them (an
            identification ramp on several tentacles); each one they do not is held at the scene's
            value with a warning.

    Raises:
        CalibrationError: no observation, or fewer measured values than parameters.
    """
    t0 = time.perf_counter()
    scene = scene if scene is not None else load_scene(data.scene_spec)
    if not data.tentacles:
        raise CalibrationError("nothing to calibrate: no tentacle with a settled measurement")
    plan = _plan_fit(data, scene, fit_core_length, fit_offsets, fit_core_moments, fit_rig)
    fit = _fit(_model_for(scene, data, plan), plan)
    n_solves = fit.model.n_solves
    unidentified = _unidentified_rig_parameters(fit)
    if unidentified:
        plan.warnings += [reason for _, reason in unidentified]
        names = {name for name, _ in unidentified}
        plan = replace(
            plan,
            fit_clamp=plan.fit_clamp and CLAMP_PARAMETER not in names,
            fit_tip=plan.fit_tip and TIP_PARAMETER not in names,
        )
        fit = _fit(_model_for(scene, data, plan), plan)
        n_solves += fit.model.n_solves
    warnings = plan.warnings + _fit_warnings(fit)
    return _result(scene, data, fit, warnings, n_solves, time.perf_counter() - t0)


def _plan_fit(
    data: CalibrationData,
    scene: Scene,
    fit_core_length: bool,
    fit_offsets: bool,
    fit_core_moments: bool,
    fit_rig: bool,
) -> _FitPlan:
    """What the data can determine before any fit: field levels for the modulus, tentacles for the rest."""
    warnings: list[str] = list(data.skipped)
    fit_modulus = data.n_field_levels >= 2
    if not fit_modulus:
        warnings.append(
            "one field level only: moment_scale and modulus_scale cannot be separated; modulus_scale "
            "held at 1 (record an identification ramp: `tentacle trial --identify`)"
        )
    several = len(data.tentacles) >= 2
    if not several and (fit_core_length or fit_core_moments):
        warnings.append(
            "one tentacle: the cores' length and their moments relative to each other are not fitted "
            "(only several tentacles separate them from the modulus), so the standard errors leave out "
            "a core length other than the scene's (bench/campaign.py: one bag misses moment_scale by up "
            "to 5 % and modulus_scale by up to 20 %; calibrate from three bags or more)"
        )
    rig = fit_rig and len(data.tentacles) >= RIG_MIN_TENTACLES and data.n_field_levels >= RIG_MIN_FIELD_LEVELS
    if fit_rig and not rig:
        warnings.append(
            "clamp compliance and tip mass held at the scene's values "
            f"({scene.clamp_compliance_rad_per_nm:g} rad/(N m), {scene.tip_mass_kg * 1e6:g} mg): they need "
            f"the identification ramp ({RIG_MIN_FIELD_LEVELS} field levels or more, `tentacle trial --identify`) "
            f"on {RIG_MIN_TENTACLES} tentacles or more"
        )
    return _FitPlan(
        fit_modulus=fit_modulus,
        fit_length=fit_core_length and several and fit_modulus and scene.cores.length_m < scene.length_m,
        fit_offsets=fit_offsets,
        fit_core_moments=fit_core_moments and several,
        fit_clamp=rig,
        fit_tip=rig,
        warnings=warnings,
    )


def _model_for(scene: Scene, data: CalibrationData, plan: _FitPlan) -> _Model:
    """The calibration problem of ``plan``; without each tentacle's own deviations when the data are too few.

    Raises:
        CalibrationError: fewer measured values than parameters even then.
    """

    def build(own: bool) -> _Model:
        return _Model(
            scene,
            data,
            plan.fit_modulus,
            plan.fit_length,
            plan.fit_offsets and own,
            plan.fit_core_moments and own,
            plan.fit_clamp,
            plan.fit_tip,
        )

    model = build(True)
    n_values = model.measured.size
    if n_values < 2 * model.n_params and (plan.fit_offsets or plan.fit_core_moments):
        plan.warnings.append(
            f"{n_values} measured values are too few for each tentacle's own deviations: "
            "fitted without them (record an identification ramp)"
        )
        plan.fit_offsets = plan.fit_core_moments = False
        model = build(False)
    if n_values <= model.n_params:
        raise CalibrationError(f"{n_values} measured values cannot determine {model.n_params} parameters")
    return model


def _parameter_names(model: _Model, labels: list[str]) -> list[str]:
    """The name of every fitted parameter, in the order of the parameter vector."""
    k = model.k
    names = list(model.global_names)
    names += [f"angle offset {s + 1} of {label}" for label in labels for s in range(k)] if model.fit_offsets else []
    if model.fit_core_moments:
        names += [f"core moment {s + 1} of {label}" for label in labels for s in range(k)][: model.n_factors]
    return names


def _bounds_and_start(model: _Model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, start) of the parameter vector."""
    global_bounds = [
        CORE_LENGTH_BOUNDS if name == "core_length_scale" else RIG_BOUNDS.get(name, SCALE_BOUNDS)
        for name in model.global_names
    ]
    own = np.concatenate([[ANGLE_OFFSET_BOUND_RAD] * model.n_offsets, [LOG_CORE_MOMENT_BOUND] * model.n_factors])
    lower = np.concatenate([[lo for lo, _ in global_bounds], -own])
    upper = np.concatenate([[hi for _, hi in global_bounds], own])
    start = np.concatenate([[RIG_START.get(name, 1.0) for name in model.global_names], np.zeros(own.size)])
    return lower, upper, start


def _fit(model: _Model, plan: _FitPlan) -> _Fit:
    """Least squares (trust region with bounds, the exact Jacobian) and the covariance at the optimum.

    cov = s^2 (J^T J)^-1 with s^2 = |r|^2 / (m - p) by SVD; a direction the data do not see at all
    gets an infinite standard error on every parameter along it.
    """
    lower, upper, start = _bounds_and_start(model)
    fit = least_squares(
        lambda x: model.evaluate(x)[0],
        start,
        jac=lambda x: model.evaluate(x)[1],
        bounds=(lower, upper),
        method="trf",
        x_scale="jac",
        xtol=1e-10,
        ftol=1e-12,
        gtol=1e-12,
        max_nfev=100,
    )
    residual, jac, valid = model.evaluate(fit.x)
    n_used = int(valid.sum()) * 2 * model.k
    dof = max(1, n_used - model.n_params)
    s2 = float(residual @ residual) / dof
    _, sing, vt = np.linalg.svd(jac, full_matrices=False)
    tiny = sing <= sing.max() * 1e-10
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, sing) ** 2)
    cov = (vt.T * inv) @ vt * s2
    stderr = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    if tiny.any():
        stderr[np.abs(vt[tiny]).max(axis=0) > 0.1] = math.inf
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(stderr, stderr)
    return _Fit(
        model=model,
        x=fit.x,
        lower=lower,
        upper=upper,
        success=bool(fit.success),
        status=int(fit.status),
        nfev=int(fit.nfev),
        message=str(fit.message),
        residual=residual,
        valid=valid,
        n_used=n_used,
        cov=cov,
        stderr=stderr,
        corr=corr,
        names=_parameter_names(model, [t.label for t in model.data.tentacles]),
    )


def _unidentified_rig_parameters(fit: _Fit) -> list[tuple[str, str]]:
    """(name, reason) of each fitted rig parameter the data do not determine: correlated with another
    parameter beyond ``SEPARATION_LIMIT``, or a standard error beyond its useful precision."""
    out = []
    for name in (CLAMP_PARAMETER, TIP_PARAMETER):
        if name not in fit.names:
            continue
        i = fit.names.index(name)
        others = [j for j in range(len(fit.names)) if j != i]
        worst = max(others, key=lambda j: abs(np.nan_to_num(fit.corr[i, j], nan=1.0)))
        r = float(np.nan_to_num(fit.corr[i, worst], nan=1.0))
        what = RIG_WHAT[name]
        if abs(r) > SEPARATION_LIMIT:
            out.append(
                (
                    name,
                    f"{what}: not identifiable from these trials (correlation {r:+.3f} with {fit.names[worst]}), "
                    "held at the scene's value: record the identification ramp (`tentacle trial --identify`) on more designs",
                )
            )
        elif not fit.stderr[i] <= RIG_USEFUL_STDERR[name]:
            out.append(
                (
                    name,
                    f"{what}: not identifiable from these trials (standard error {fit.stderr[i]:.3g} "
                    f"{RIG_UNIT[name]}, useful below {RIG_USEFUL_STDERR[name]:g}), held at the scene's value: "
                    "record the identification ramp (`tentacle trial --identify`) on more designs",
                )
            )
    return out


def _fit_warnings(fit: _Fit) -> list[str]:
    """What the fit itself says: it stopped early, left setpoints out, could not separate, hit a bound."""
    model, names, corr = fit.model, fit.names, fit.corr
    warnings = []
    if fit.status == 0:
        warnings.append(f"the fit stopped after {fit.nfev} evaluations before its tolerances: treat it with care")
    if not fit.valid.all():
        warnings.append(
            f"{int((~fit.valid).sum())} of {fit.valid.size} setpoints the calibrated model cannot solve "
            "(not converged or unstable): left out of the fit"
        )
    if model.fit_modulus and abs(corr[0, 1]) > SEPARATION_LIMIT:
        warnings.append(
            f"the data cannot separate moment_scale from modulus_scale (correlation {corr[0, 1]:+.3f}): "
            "record field levels further apart and of both signs"
        )
    for i in range(model.n_global):
        for j in range(model.n_global, model.n_params):
            if abs(corr[i, j]) > SEPARATION_LIMIT:
                warnings.append(f"the data cannot separate {names[i]} from {names[j]} (correlation {corr[i, j]:+.3f})")
    for name, value, lo, hi in zip(names, fit.x, fit.lower, fit.upper):
        if name in RIG_BOUNDS and value - lo <= 1e-6 * (hi - lo):
            continue  # a rig parameter at 0: the data show none (its standard error says how little is excluded)
        if min(value - lo, hi - value) <= 1e-6 * (hi - lo):
            warnings.append(f"{name} ended at its bound ({value:.4g}): the fit is not trustworthy")
    return warnings


def _global_correlations(fit: _Fit) -> dict[str, float]:
    """Every pair of global parameters' correlation (``a:b``)."""
    model = fit.model
    out = {}
    for i in range(model.n_global):
        for j in range(i + 1, model.n_global):
            out[f"{model.global_names[i]}:{model.global_names[j]}"] = float(fit.corr[i, j])
    return out


def _result(
    scene: Scene, data: CalibrationData, fit: _Fit, warnings: list[str], n_solves: int, fit_time_s: float
) -> CalibrationResult:
    """The result of the final fit, in SI units."""
    model, stderr, names = fit.model, fit.stderr, fit.names
    k = model.k
    labels = [t.label for t in data.tentacles]
    values, offsets, log_factors = model.unpack(fit.x)
    s_m, s_e = values["moment_scale"], values["modulus_scale"]
    moment_se = float(stderr[0])
    if model.fit_core_moments:  # moment_scale is the mean over the cores made: add their sampling error
        n_cores = log_factors.size
        moment_se = math.hypot(moment_se, s_m * float(np.std(log_factors, ddof=1)) / math.sqrt(n_cores))
    offset_se = (
        stderr[model.n_global : model.n_global + model.n_offsets].reshape(-1, k)
        if model.fit_offsets
        else np.full((len(labels), k), math.nan)
    )

    def stderr_of(name: str) -> float:
        return float(stderr[names.index(name)]) if name in names else math.nan

    used = fit.residual[np.repeat(fit.valid, 2 * k)]
    fitted = names[: model.n_global] + (["angle_offsets"] if model.fit_offsets else [])
    fitted += ["core_moments"] if model.fit_core_moments else []
    fitted_scene = model.scene_at(values)
    return CalibrationResult(
        moment_scale=s_m,
        moment_scale_stderr=moment_se,
        modulus_scale=s_e,
        modulus_scale_stderr=stderr_of("modulus_scale"),
        core_length_m=scene.cores.length_m * values["core_length_scale"],
        core_length_m_stderr=scene.cores.length_m * stderr_of("core_length_scale"),
        angle_offsets_rad={lab: [float(v) for v in offsets[i]] for i, lab in enumerate(labels)},
        angle_offsets_stderr_rad={lab: [float(v) for v in offset_se[i]] for i, lab in enumerate(labels)},
        core_moment_factors={lab: [float(v) for v in np.exp(log_factors[i])] for i, lab in enumerate(labels)},
        residual_rms_m=float(np.sqrt(np.mean(used**2))) if used.size else math.nan,
        residual_max_m=float(np.max(np.abs(used))) if used.size else math.nan,
        n_residuals=fit.n_used,
        n_parameters=model.n_params,
        n_tentacles=len(labels),
        n_field_levels=data.n_field_levels,
        correlation=_global_correlations(fit),
        warnings=warnings,
        fitted=fitted,
        scene_name=scene.name,
        success=fit.success,
        message=fit.message,
        fit_time_s=fit_time_s,
        n_solves=n_solves,
        clamp_compliance_rad_per_nm=fitted_scene.clamp_compliance_rad_per_nm,
        clamp_compliance_rad_per_nm_stderr=stderr_of(CLAMP_PARAMETER) * model.clamp_unit,
        tip_mass_kg=fitted_scene.tip_mass_kg,
        tip_mass_kg_stderr=stderr_of(TIP_PARAMETER) * TIP_MASS_UNIT_KG,
        **_angle_spread(offsets, offset_se, model.fit_offsets),
    )


#: the angle spread is estimated from this many tentacles or more (two give one difference per segment)
ANGLE_SPREAD_MIN_TENTACLES = 3


def _angle_spread(offsets: np.ndarray, offsets_stderr: np.ndarray, fitted: bool) -> dict[str, float]:
    """The random spread of the made angles from each tentacle's fitted offsets (T, K), with its standard error.

    Each segment's mean offset over the tentacles is a systematic error (the calibration's, not a
    tolerance), so the spread is taken about it: s^2 = sum (o_tk - mean_k)^2 / (K (T - 1)), less the
    offsets' own fitting variance; its standard error is s / sqrt(2 K (T - 1)) (chi-square).
    """
    t, k = offsets.shape
    if not fitted or t < ANGLE_SPREAD_MIN_TENTACLES:
        return {"angle_sigma_rad": math.nan, "angle_sigma_rad_stderr": math.nan}
    dof = k * (t - 1)
    spread = float(np.sum((offsets - offsets.mean(axis=0)) ** 2)) / dof
    noise = float(np.nanmean(offsets_stderr**2)) if np.any(np.isfinite(offsets_stderr)) else 0.0
    sigma = math.sqrt(max(spread - noise, 0.0))
    return {"angle_sigma_rad": sigma, "angle_sigma_rad_stderr": math.sqrt(spread) / math.sqrt(2.0 * dof)}


# -- the calibrated scene ------------------------------------------------------------------------
def calibrated_scene(scene: Scene, result: CalibrationResult) -> Scene:
    """The nominal scene with the calibrated moment, modulus and core length (``<scene>_calibrated``)."""
    out = scaled_scene(scene, result.moment_scale, result.modulus_scale)
    return out.with_changes(
        name=f"{scene.name}_calibrated",
        cores=replace(out.cores, length_m=result.core_length_m),
        clamp_compliance_rad_per_nm=result.clamp_compliance_rad_per_nm,
        tip_mass_kg=result.tip_mass_kg,
        fabrication=_calibrated_tolerances(scene, result),
    )


def _calibrated_tolerances(scene: Scene, result: CalibrationResult) -> FabricationTolerances:
    """The scene's fabrication tolerances with the measured angle spread where there is one."""
    if not math.isfinite(result.angle_sigma_rad):
        return scene.fabrication
    return replace(scene.fabrication, angle_sigma_rad=result.angle_sigma_rad)


def _angle_spread_text(result: CalibrationResult) -> str:
    if not math.isfinite(result.angle_sigma_rad):
        return f"not measured (needs the angle offsets of {ANGLE_SPREAD_MIN_TENTACLES} tentacles or more): the nominal scene's kept"
    return (
        f"{math.degrees(result.angle_sigma_rad):.2f} +- {math.degrees(result.angle_sigma_rad_stderr):.2f} deg "
        f"from {result.n_tentacles} tentacles"
    )


def write_scene_file(path: str | Path, scene: Scene, result: CalibrationResult, sources: Sequence[str] = ()) -> Path:
    """Write the calibrated scene in the layout of ``config/scenes/tentacle.yaml``; returns the path.

    The calibration's figures go into the header comment (the scene loader reads only the scene).
    """
    path = Path(path)
    calibrated = calibrated_scene(scene, result)
    header = [
        f"# Calibrated from {len(sources) or result.n_tentacles} trial bag(s) by `tentacle calibrate` "
        f"({time.strftime('%Y-%m-%d %H:%M:%S')}); nominal scene '{scene.name}'.",
        f"# moment_scale {result.moment_scale:.4f} +- {result.moment_scale_stderr:.4f} (Br x field gain x cos twist: "
        "applied to remanence_tesla)",
        f"# modulus_scale {result.modulus_scale:.4f} +- {result.modulus_scale_stderr:.4f} (applied to both moduli)",
        f"# core length {result.core_length_m * 1e3:.3f} +- {result.core_length_m_stderr * 1e3:.3f} mm",
        f"# clamp compliance {result.clamp_compliance_rad_per_nm:.4g} +- {result.clamp_compliance_rad_per_nm_stderr:.3g} "
        f"rad/(N m), tip mass {result.tip_mass_kg * 1e6:.3f} +- {result.tip_mass_kg_stderr * 1e6:.3f} mg",
        f"# residual RMS {result.residual_rms_m * 1e3:.4f} mm over {result.n_residuals} values",
        f"# angle spread (fabrication.angle_sigma_deg) {_angle_spread_text(result)}",
    ]
    header += [f"# bag: {s}" for s in sources]
    header += [f"# WARNING: {w}" for w in result.warnings]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(header) + "\n" + yaml.safe_dump(calibrated.to_dict(), sort_keys=False))
    return path
