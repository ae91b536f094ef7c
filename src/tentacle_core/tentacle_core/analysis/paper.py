"""The paper, reproduced: its Table I, its pipeline and its experiment, predicted from our physics.

Every number of ``tentacle paper`` is computed here (the command only writes and draws). The study:

1. **Open choices** (:func:`reachable_choices`): the paper's 2D strip with and without gravity, its
   three cores centred in each third (7, 21, 35 mm) or ending at 14, 28 and 42 mm. For each, the
   virtual motor babble at 5 mT and the design solver say whether A, B and C are reachable. Only the
   strip without gravity and with cores ending at 14/28/42 mm reaches all three, which is what
   ``config/scenes/paper_strip.yaml`` holds.
2. **Table I, numerical column** (:func:`table_numerical`): the distinct designs that reach each
   request in the paper scene (elastica, many starts), the best one refined in fem2d (the paper's
   method class) by quasi-Newton steps with the elastica's Jacobian, verified in both.
3. **The paper's pipeline** (:func:`paper_pipeline`): the theta_max redundancy rule, the 6 x 20
   sigmoid network trained with Levenberg-Marquardt in the inverse direction, its validation MAPE,
   its designs for A, B, C verified in the physics, and why an inverse network cannot reach 6.3 %
   here: how different the designs are that reach one shape.
4. **The experiment, predicted** (:func:`predict_experiment`): each design made in the physical
   scene (the round rod of docs/contract.md, with gravity) with the paper's fabrication statistics (cores
   7.4 +- 0.43 mm; Monte Carlo over tentacles), against the paper's experimental column.
5. **Fig. 8** (:func:`fig8_curves`): the single segment from -10 to +10 mT in the paper's model and
   in the physical scene, their gap against the paper's FEM-vs-experiment 14.9 %.

Units: SI inside; every ``*_mm`` key of the JSON form is in mm, ``*_deg`` in degrees, MAPEs are fractions.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.analysis.compute import mape_normalised, mape_raw
from tentacle_core.design.inverse import DesignSolver, circular_distance, distinct_rows, load_design_config
from tentacle_core.design.levenberg_marquardt import LMConfig, physics_lm
from tentacle_core.design.paper_baseline import (
    PaperBaseline,
    magnetisation_vectors,
    mape,
    remove_redundant,
)
from tentacle_core.physics import get_model
from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.scene import Scene, load_scene
from tentacle_core.sim.plant import PLANT_MODEL, Fabrication, PlantSolver, fabricate
from tentacle_core.values import json_safe

# -- what the paper reports (Table I, Sec. IV, Fig. 8) ---------------------------------------------
SCENARIOS_MM: dict[str, tuple[float, float, float]] = {
    "A": (2.0, 6.0, 5.0),
    "B": (-1.0, -2.0, 1.0),
    "C": (1.0, 0.0, -5.0),
}
PAPER_NUMERICAL_MM: dict[str, tuple[float, float, float]] = {
    "A": (2.1, 6.4, 5.4),
    "B": (-1.0, -1.9, 1.1),
    "C": (1.0, 0.1, -4.8),
}
PAPER_EXPERIMENTAL_MM: dict[str, tuple[float, float, float]] = {
    "A": (0.9, 2.6, 2.2),
    "B": (-0.4, -0.9, 0.4),
    "C": (0.4, -0.5, -3.3),
}
PAPER_UNIQUE_DESIGNS = 2298  # kept by the theta_max rule
PAPER_VALIDATION_MAPE = 0.063  # its network, magnetisation vectors
PAPER_DESIGN_MAPE = 0.044  # its network's designs for A, B, C in its FEM
PAPER_EXPERIMENT_NORMALISED_MAPE = 0.078  # experiment vs request, shape-normalised
PAPER_FIG8_GAP = 0.149  # its FEM against its experiment, single segment
PAPER_CORE_LENGTH_M = (7.4e-3, 0.43e-3)  # mean, standard deviation of the fabricated cores
DESIGN_FIELD_TESLA = 0.005
FIG8_FIELDS_TESLA = tuple(round(-0.010 + 0.002 * i, 6) for i in range(11))
FIG8_PHI_RAD = math.pi / 2

#: the paper scene, the physical scene, and the specimens of Fig. 8 (names in config/scenes/)
PAPER_SCENE, PHYSICAL_SCENE = "paper_strip", "tentacle"
PAPER_SINGLE_SCENE, PHYSICAL_SINGLE_SCENE = "paper_strip_single", "single"
#: two designs whose deflections differ by less than this fraction of |dx| reach "the same shape"
TWIN_SHAPE_TOLERANCE = 0.05
#: the two placements of the cores the paper's "at 14 mm centres" allows
CORE_PLACEMENTS_M = {"centred": (0.007, 0.021, 0.035), "ends_14_28_42": (0.0105, 0.0245, 0.0385)}


@dataclass
class StudySettings:
    """Knobs of the study (defaults: what ``tentacle paper`` runs)."""

    n_starts: int = 16  # distinct grid basins refined per request
    physics_iterations: int = 12
    fem_iterations: int = 3  # quasi-Newton steps in fem2d
    fem_target_mape: float = 0.002  # stop refining below this
    fabrication_draws: int = 16  # Monte Carlo tentacles per design
    plant_model: str = PLANT_MODEL  # how the simulated plant solves a tentacle as made
    seed: int = 0
    fig8_fem: bool = True
    step_deg: float | None = None  # babble grid step (None: config/design.yaml); caches go to a sub-folder
    baseline_epochs: int | None = None  # LM epochs of the paper's network (None: config/design.yaml)

    @classmethod
    def quick(cls) -> StudySettings:
        """The small study (``tentacle paper --quick``, ``bench.paper --quick``): a smoke test of every step."""
        return cls(
            n_starts=4,
            physics_iterations=6,
            fem_iterations=1,
            fabrication_draws=2,
            fig8_fem=False,
            step_deg=45.0,
            baseline_epochs=3,
        )


Progress = Callable[[str], None]


def _quiet(_message: str) -> None:
    return None


def _mm(values: Any) -> list[float]:
    return [float(v) * 1e3 for v in np.asarray(values, dtype=float).reshape(-1)]


def _deg(values: Any) -> list[float]:
    return [float(v) for v in np.degrees(np.mod(np.asarray(values, dtype=float), 2 * math.pi))]


def requested_m(name: str) -> np.ndarray:
    """Scenario ``name``'s request in m."""
    return np.asarray(SCENARIOS_MM[name], dtype=float) * 1e-3


def scenario_mape(dx_m: np.ndarray, name: str) -> float:
    """sum|d - r| / sum|r| of one scenario (the paper's measure, a fraction)."""
    return mape(np.asarray(dx_m, dtype=float), requested_m(name))


# -- the design machinery -----------------------------------------------------------------------
def study_config(settings: StudySettings) -> dict[str, Any]:
    """``config/design.yaml`` with the babble run in this process (identical numbers, no pool)."""
    config = copy.deepcopy(load_design_config())
    config["babble"]["engine"] = "serial"
    if settings.step_deg is not None:
        config["babble"]["step_deg"] = float(settings.step_deg)
    if settings.baseline_epochs is not None:
        config["paper_baseline"]["max_epochs"] = int(settings.baseline_epochs)
    return config


def study_cache_dir(cache_dir: Path, settings: StudySettings) -> Path:
    """``cache_dir``, or a sub-folder of it for a non-default grid (cache names do not carry the step)."""
    if settings.step_deg is None and settings.baseline_epochs is None:
        return Path(cache_dir)
    return Path(cache_dir) / f"paper_study_step{settings.step_deg}_epochs{settings.baseline_epochs}"


def dataset_for(scene: Scene, cache_dir: Path, settings: StudySettings, progress: Progress = _quiet) -> BabbleDataset:
    """The virtual motor babble of ``scene`` at 5 mT (built once, then read from the cache).

    The design solver's own dataset step (it names the cache file), so the study and the design node
    share one babble per scene.
    """
    config = study_config(settings)
    return DesignSolver._dataset(
        scene, DESIGN_FIELD_TESLA, study_cache_dir(cache_dir, settings), config, config["babble"]["model"], progress
    )


def elastica_physics(scene: Scene) -> Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(phi (N, K), field) -> (dx, dy, valid)`` of ``scene`` in the elastica (what physics_lm takes)."""
    model = get_model("elastica")

    def physics(phi: np.ndarray, field_tesla: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        res = model.solve_batch(scene, np.atleast_2d(phi), float(field_tesla))
        valid = np.asarray(res.converged & res.stable) & np.all(np.isfinite(res.dx_m), axis=1)
        return np.asarray(res.dx_m), np.asarray(res.dy_m), valid

    return physics


@dataclass
class DistinctDesigns:
    """The designs that reach one request (elastica-verified), best first."""

    phi_rad: np.ndarray  # (M, K)
    dx_m: np.ndarray  # (M, K)
    nearest_miss_m: float  # max |error| of the best design (reachable or not)
    nearest_dx_m: np.ndarray


def distinct_designs(
    scene: Scene,
    dataset: BabbleDataset,
    desired_m: np.ndarray,
    settings: StudySettings,
    tolerance_m: float,
    separation_deg: float = 10.0,
) -> DistinctDesigns:
    """Every distinct design (more than ``separation_deg`` apart) that reaches ``desired_m`` within tolerance.

    The starts are the nearest grid designs of the babble in distinct basins (30 degrees apart); each
    is refined by Levenberg-Marquardt on the elastica.
    """
    ok = dataset.valid
    phi_grid, dx_grid = dataset.phi_rad[ok], dataset.dx_m[ok]
    dist = np.sum((dx_grid - desired_m) ** 2, axis=1)
    order = np.argsort(dist)[: 60 * settings.n_starts]
    starts = distinct_rows(phi_grid[order], math.radians(30.0), settings.n_starts)
    phi, dx, _, valid = physics_lm(
        elastica_physics(scene),
        starts,
        desired_m,
        DESIGN_FIELD_TESLA,
        settings.physics_iterations,
        1e-3,
        0.05 * tolerance_m,
    )
    err = np.where(valid, np.max(np.abs(dx - desired_m), axis=1), np.inf)
    rank = np.argsort(err)
    picked: list[int] = []
    for i in rank:
        if err[i] > tolerance_m:
            break
        if all(circular_distance(phi[i], phi[j]) > math.radians(separation_deg) for j in picked):
            picked.append(int(i))
    best = int(rank[0])
    return DistinctDesigns(np.mod(phi[picked], 2 * math.pi), dx[picked], float(err[best]), dx[best].copy())


def tolerance_m(desired_m: np.ndarray) -> float:
    """The design solver's reachability tolerance for ``desired_m`` (config/design.yaml)."""
    cfg = load_design_config()["solver"]
    return max(float(cfg["feasible_abs_m"]), float(cfg["feasible_rel"]) * float(np.max(np.abs(desired_m))))


@dataclass
class FemRefinement:
    """A design refined in fem2d and its verification in both models."""

    phi_rad: np.ndarray
    fem2d_dx_m: np.ndarray
    elastica_dx_m: np.ndarray
    fem2d_valid: bool
    history_mape: list[float] = field(default_factory=list)
    solve_time_s: float = 0.0


def refine_in_fem2d(scene: Scene, phi_rad: np.ndarray, desired_m: np.ndarray, settings: StudySettings) -> FemRefinement:
    """Quasi-Newton in fem2d from an elastica design: phi -= J_elastica^+ (dx_fem2d(phi) - d).

    fem2d and the elastica of the same strip differ by 1-2 % (the FEM shears, stretches and carries
    the couple on the core faces); their Jacobians differ by as little, so each step removes most of
    the remaining error at the cost of one fem2d solve.
    """
    t0 = time.perf_counter()
    fem = get_model("fem2d")
    physics = elastica_physics(scene)
    phi = np.asarray(phi_rad, dtype=float).copy()
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    history: list[float] = []
    for _ in range(settings.fem_iterations + 1):
        res = fem.solve(scene, phi, DESIGN_FIELD_TESLA)
        if not res.valid:
            break
        err = mape(res.dx_m, desired_m)
        history.append(err)
        if best is None or err < best[0]:
            best = (err, phi.copy(), np.asarray(res.dx_m, dtype=float))
        if err <= settings.fem_target_mape or len(history) > settings.fem_iterations:
            break
        h = 1e-3
        batch = np.vstack([phi, phi + h * np.eye(phi.size)])
        dx, _, valid = physics(batch, DESIGN_FIELD_TESLA)
        if not np.all(valid):
            break
        jac = (dx[1:] - dx[0]).T / h
        step = np.linalg.lstsq(jac, desired_m - np.asarray(res.dx_m), rcond=None)[0]
        phi = phi + np.clip(step, -0.3, 0.3)
    if best is None:
        nan = np.full(desired_m.shape, math.nan)
        return FemRefinement(phi, nan, nan, False, history, time.perf_counter() - t0)
    _, phi_best, fem_dx = best
    el_dx, _, _ = physics(phi_best[None, :], DESIGN_FIELD_TESLA)
    return FemRefinement(np.mod(phi_best, 2 * math.pi), fem_dx, el_dx[0], True, history, time.perf_counter() - t0)


# -- 1. the open choices ------------------------------------------------------------------------
def choice_scenes() -> dict[str, Scene]:
    """The paper strip with gravity on/off and both core placements (names say which)."""
    paper = load_scene(PAPER_SCENE)
    out: dict[str, Scene] = {}
    for gravity_name, g in (("gravity", 9.81), ("no_gravity", 0.0)):
        for place_name, centres in CORE_PLACEMENTS_M.items():
            name = f"strip_{gravity_name}_{place_name}"
            out[name] = paper.with_changes(name=name, gravity_m_per_s2=g, cores=replace(paper.cores, centres_m=centres))
    return out


def reachable_choices(cache_dir: Path, settings: StudySettings, progress: Progress = _quiet) -> dict[str, Any]:
    """For each open choice: is each scenario reachable at 5 mT, by how much it misses, and the max |dx|."""
    out: dict[str, Any] = {}
    for name, scene in choice_scenes().items():
        progress(f"reachable set: {name}")
        data = dataset_for(scene, cache_dir, settings, progress)
        rows: dict[str, Any] = {}
        for k in SCENARIOS_MM:
            d = requested_m(k)
            found = distinct_designs(
                scene, data, d, replace(settings, n_starts=min(settings.n_starts, 8)), tolerance_m(d)
            )
            rows[k] = {
                "reachable": bool(found.phi_rad.shape[0] > 0),
                "max_miss_mm": found.nearest_miss_m * 1e3,
                "nearest_mm": _mm(found.nearest_dx_m),
                "n_distinct_designs": int(found.phi_rad.shape[0]),
            }
        largest = np.max(np.abs(data.dx_m[data.valid]), axis=0)
        out[name] = {
            "gravity_m_per_s2": scene.gravity_m_per_s2,
            "core_centres_mm": _mm(scene.cores.centres_m),
            "largest_dx_mm": _mm(largest),
            "scenarios": rows,
            "all_reachable": all(r["reachable"] for r in rows.values()),
        }
    return out


# -- 2. Table I, numerical column -------------------------------------------------------------------
def table_numerical(
    scene: Scene, dataset: BabbleDataset, settings: StudySettings, progress: Progress = _quiet
) -> dict[str, Any]:
    """Our designs for A, B, C in ``scene``: the distinct ones (elastica) and the best refined in fem2d."""
    out: dict[str, Any] = {}
    for k in SCENARIOS_MM:
        d = requested_m(k)
        found = distinct_designs(scene, dataset, d, settings, tolerance_m(d))
        start = found.phi_rad[0] if found.phi_rad.shape[0] else None
        row: dict[str, Any] = {
            "n_distinct_designs": int(found.phi_rad.shape[0]),
            "distinct_phi_deg": [_deg(p) for p in found.phi_rad],
            "distinct_elastica_mm": [_mm(x) for x in found.dx_m],
        }
        if start is None:
            row.update(reachable=False, nearest_elastica_mm=_mm(found.nearest_dx_m))
            out[k] = row
            continue
        progress(f"scenario {k}: refining in fem2d")
        fem = refine_in_fem2d(scene, start, d, settings)
        row.update(
            reachable=True,
            phi_deg=_deg(fem.phi_rad),
            phi_rad=[float(x) for x in fem.phi_rad],
            numerical_mm=_mm(fem.fem2d_dx_m),
            numerical_elastica_mm=_mm(fem.elastica_dx_m),
            fem2d_valid=fem.fem2d_valid,
            numerical_mape=scenario_mape(fem.fem2d_dx_m, k),
            numerical_elastica_mape=scenario_mape(fem.elastica_dx_m, k),
            fem2d_refinement_mape=fem.history_mape,
            fem2d_time_s=fem.solve_time_s,
            paper_numerical_mape=scenario_mape(np.asarray(PAPER_NUMERICAL_MM[k]) * 1e-3, k),
        )
        row["_distinct_phi_rad"] = found.phi_rad
        out[k] = row
    return out


# -- 3. the paper's pipeline --------------------------------------------------------------------------
def baseline_path(cache_dir: Path, scene: Scene) -> Path:
    """Where the paper baseline of ``scene`` at 5 mT is cached (the design solver's name for it)."""
    return Path(cache_dir) / f"paper_baseline_{scene.fingerprint()}_{abs(DESIGN_FIELD_TESLA) * 1e6:.0f}uT.pt"


def train_or_load_baseline(
    scene: Scene, dataset: BabbleDataset, cache_dir: Path, settings: StudySettings, progress: Progress = _quiet
) -> tuple[PaperBaseline, dict[str, Any], dict[str, np.ndarray]]:
    """The paper's 6 x 20 inverse network of ``scene`` (config/design.yaml ``paper_baseline``), cached.

    Returns (baseline, its training report, the unique-set split: train/val/test indices into the valid designs).
    """
    c = study_config(settings)["paper_baseline"]
    ok = dataset.valid
    phi, dx = dataset.phi_rad[ok], dataset.dx_m[ok]
    path = baseline_path(study_cache_dir(cache_dir, settings), scene)
    if path.exists():
        try:
            baseline = PaperBaseline.load(path)
            if "split" in baseline.meta and "report" in baseline.meta:
                split = {k: np.asarray(v, dtype=int) for k, v in baseline.meta["split"].items()}
                return baseline, dict(baseline.meta["report"]), split
        except (ValueError, OSError, RuntimeError, KeyError):
            pass
    progress("training the paper's network (Levenberg-Marquardt)")
    lm = LMConfig(
        max_epochs=int(c["max_epochs"]),
        max_fail=int(c["max_fail"]),
        mu_initial=float(c["mu_initial"]),
        mu_decrease=float(c["mu_decrease"]),
        mu_increase=float(c["mu_increase"]),
        mu_max=float(c["mu_max"]),
    )
    baseline, report, split = PaperBaseline.train(
        phi, dx, float(c["theta_max_deg"]), int(c["hidden_layers"]), int(c["hidden_width"]), lm, int(c["seed"])
    )
    baseline.meta["split"] = {k: [int(i) for i in v] for k, v in split.items()}
    baseline.save(path)
    return baseline, dict(baseline.meta["report"]), split


def paper_pipeline(
    scene: Scene,
    dataset: BabbleDataset,
    numerical: dict[str, Any],
    cache_dir: Path,
    settings: StudySettings,
    progress: Progress = _quiet,
) -> dict[str, Any]:
    """Babble, theta_max rule, the inverse network, its validation MAPE and its designs verified."""
    theta_max = float(load_design_config()["paper_baseline"]["theta_max_deg"])
    ok = dataset.valid
    phi, dx = dataset.phi_rad[ok], dataset.dx_m[ok]
    baseline, report, split = train_or_load_baseline(scene, dataset, cache_dir, settings, progress)
    physics = elastica_physics(scene)
    # the network's designs for the validation shapes, solved: its shape error, not its vector error
    val = split["val"]
    val_phi = baseline.predict_phi(dx[val])
    val_dx, _, val_ok = physics(val_phi, DESIGN_FIELD_TESLA)
    val_shape_mape = mape(val_dx[val_ok], dx[val][val_ok]) if np.any(val_ok) else math.nan
    designs: dict[str, Any] = {}
    verified: list[np.ndarray] = []
    for k in SCENARIOS_MM:
        d = requested_m(k)
        p = baseline.predict_phi(d[None, :])
        el_dx, _, el_ok = physics(p, DESIGN_FIELD_TESLA)
        progress(f"scenario {k}: the network's design in fem2d")
        fem = get_model("fem2d").solve(scene, p[0], DESIGN_FIELD_TESLA)
        verified.append(np.asarray(fem.dx_m) if fem.valid else el_dx[0])
        designs[k] = {
            "phi_deg": _deg(p[0]),
            "phi_rad": [float(x) for x in p[0]],
            "elastica_mm": _mm(el_dx[0]),
            "elastica_valid": bool(el_ok[0]),
            "fem2d_mm": _mm(fem.dx_m),
            "fem2d_valid": bool(fem.valid),
            "fem2d_mape": scenario_mape(np.asarray(fem.dx_m), k) if fem.valid else None,
        }
    requests = [requested_m(k) for k in SCENARIOS_MM]
    return {
        "n_designs": int(dataset.phi_rad.shape[0]),
        "n_valid": int(ok.sum()),
        "theta_max_deg": theta_max,
        "n_unique": int(report["n_unique"]),
        "paper_n_unique": PAPER_UNIQUE_DESIGNS,
        "network": {
            "hidden_layers": 6,
            "hidden_width": 20,
            "epochs": report["epochs"],
            "stop_reason": report["stop_reason"],
            "n_train": report["n_train"],
            "n_val": report["n_val"],
        },
        "validation_mape_vectors": report["val_mape_vectors"],
        "test_mape_vectors": report["test_mape_vectors"],
        "paper_validation_mape": PAPER_VALIDATION_MAPE,
        "validation_shape_mape": val_shape_mape,
        "designs": designs,
        "designs_mape": mape_raw(verified, requests),
        "paper_designs_mape": PAPER_DESIGN_MAPE,
        "why": redundancy_evidence(phi, dx, split, numerical, remove_redundant(dx, math.radians(theta_max))),
    }


def redundancy_evidence(
    phi: np.ndarray, dx: np.ndarray, split: dict[str, np.ndarray], numerical: dict[str, Any], unique: np.ndarray
) -> dict[str, Any]:
    """Why an inverse network cannot learn dx -> design here: different designs reach the same shape.

    - For each validation design, its nearest neighbour in deflection among all other babble designs
      (the theta_max rule keeps one of them, at random): how far apart their magnetisation vectors
      are while their shapes agree within ``TWIN_SHAPE_TOLERANCE``.
    - The distinct designs that reach A, B and C: the vector MAPE between them.
    """
    from scipy.spatial import cKDTree

    val = split["val"]
    tree = cKDTree(dx)
    dist, idx = tree.query(dx[val], k=2)
    dist, idx = dist[:, 1], idx[:, 1]  # the nearest other design (the first is the design itself)
    close = dist <= TWIN_SHAPE_TOLERANCE * np.linalg.norm(dx[val], axis=1)
    vec_val = magnetisation_vectors(phi[val])
    vec_nb = magnetisation_vectors(phi[idx])
    per = np.sum(np.abs(vec_nb - vec_val), axis=1) / np.maximum(np.sum(np.abs(vec_val), axis=1), 1e-300)
    spread: dict[str, Any] = {}
    for k, row in numerical.items():
        designs = row.get("_distinct_phi_rad")
        if designs is None or len(designs) < 2:
            spread[k] = {"n_distinct_designs": int(row.get("n_distinct_designs", 0)), "vector_mape_max": None}
            continue
        v = magnetisation_vectors(np.asarray(designs))
        pair = [mape(v[i], v[j]) for i in range(len(v)) for j in range(i + 1, len(v))]
        spread[k] = {
            "n_distinct_designs": int(len(v)),
            "vector_mape_max": float(max(pair)),
            "vector_mape_median": float(np.median(pair)),
        }
    n_unique = int(unique.size)
    return {
        "twin_shape_tolerance": TWIN_SHAPE_TOLERANCE,
        "validation_with_a_twin": float(np.mean(close)),
        "twin_vector_mape_median": float(np.median(per[close])) if np.any(close) else None,
        "twin_vector_mape_mean": float(np.mean(per[close])) if np.any(close) else None,
        "n_unique_of_valid": f"{n_unique} of {phi.shape[0]}",
        "scenario_design_spread": spread,
    }


# -- 4. the experiment, predicted ---------------------------------------------------------------------
def fabricated_deflections(physical: Scene, designs_rad: np.ndarray, settings: StudySettings) -> np.ndarray:
    """(draws, N, K) deflections of N designs, each made ``fabrication_draws`` times with the paper's cores.

    Each tentacle is made by the simulated plant (:mod:`tentacle_core.sim.plant`: every core drawn
    from N(7.4, 0.43) mm around its nominal centre) and solved by the plant's own solver.
    """
    rng = np.random.default_rng(settings.seed)
    mean, sigma = PAPER_CORE_LENGTH_M
    how = Fabrication(segment_length_mean_m=mean, segment_length_sigma_m=sigma)
    designs = np.atleast_2d(designs_rad)
    out = np.full((settings.fabrication_draws, designs.shape[0], designs.shape[1]), math.nan)
    for i in range(settings.fabrication_draws):
        for j, phi in enumerate(designs):
            res = PlantSolver(fabricate(physical, phi, how, rng), settings.plant_model).solve(DESIGN_FIELD_TESLA)
            if res.valid:
                out[i, j] = res.dx_m
    return out


def predict_experiment(
    physical: Scene, numerical: dict[str, Any], pipeline: dict[str, Any], settings: StudySettings
) -> dict[str, Any]:
    """Every distinct design of each scenario, and the network's, made in ``physical`` with fabrication error."""
    per: dict[str, Any] = {}
    medians, paper_exp, requests = [], [], []
    for k in SCENARIOS_MM:
        row = numerical[k]
        distinct = row.get("_distinct_phi_rad")
        if distinct is None or len(distinct) == 0:
            continue
        net = np.asarray(pipeline["designs"][k]["phi_rad"])[None, :]
        designs = np.vstack([distinct, net])  # distinct[0] is the Table I design before its fem2d polish
        made = fabricated_deflections(physical, designs, settings)
        mean = np.nanmean(made, axis=0)  # (N, K) expected deflection of each design as made
        nominal, _, _ = elastica_physics(physical)(designs, DESIGN_FIELD_TESLA)
        distinct_mean = mean[:-1]
        median = np.median(distinct_mean, axis=0)
        medians.append(median)
        paper_exp.append(np.asarray(PAPER_EXPERIMENTAL_MM[k]) * 1e-3)
        requests.append(requested_m(k))
        per[k] = {
            "predicted_experimental_mm": _mm(median),
            "spread_min_mm": _mm(np.min(distinct_mean, axis=0)),
            "spread_max_mm": _mm(np.max(distinct_mean, axis=0)),
            "per_design_mm": [_mm(x) for x in distinct_mean],
            "table_design_mm": _mm(mean[0]),
            "network_design_mm": _mm(mean[-1]),
            "nominal_no_fabrication_error_mm": _mm(np.median(nominal[:-1], axis=0)),
            "fabrication_sd_mm": _mm(np.median(np.nanstd(made[:, :-1], axis=0), axis=0)),
            "paper_experimental_mm": list(PAPER_EXPERIMENTAL_MM[k]),
        }
    summary: dict[str, Any] = {
        "scenarios": per,
        "physical_scene": physical.name,
        "core_centres_mm": _mm(physical.cores.centres_m),
        "fabrication": {
            "core_length_mean_mm": PAPER_CORE_LENGTH_M[0] * 1e3,
            "core_length_sd_mm": PAPER_CORE_LENGTH_M[1] * 1e3,
            "draws_per_design": settings.fabrication_draws,
        },
    }
    networks = [np.asarray(per[k]["network_design_mm"]) * 1e-3 for k in per]
    if networks:
        summary.update(
            network_normalised_mape_vs_request=mape_normalised(networks, requests),
            network_normalised_mape_vs_paper_experiment=mape_normalised(networks, paper_exp),
            network_summed_abs_dx_mm=float(sum(np.sum(np.abs(n)) for n in networks)) * 1e3,
        )
    if medians:
        predicted_sum = float(sum(np.sum(np.abs(m)) for m in medians))
        paper_sum = float(sum(np.sum(np.abs(p)) for p in paper_exp))
        summary.update(
            summed_abs_dx_mm=predicted_sum * 1e3,
            paper_summed_abs_dx_mm=paper_sum * 1e3,
            ratio_to_paper_experiment=predicted_sum / paper_sum,
            raw_mape_vs_request=mape_raw(medians, requests),
            normalised_mape_vs_request=mape_normalised(medians, requests),
            paper_normalised_mape_vs_request=PAPER_EXPERIMENT_NORMALISED_MAPE,
            paper_raw_mape_vs_request=mape_raw(paper_exp, requests),
            raw_mape_vs_paper_experiment=mape_raw(medians, paper_exp),
            normalised_mape_vs_paper_experiment=mape_normalised(medians, paper_exp),
        )
    return summary


def gap_steps() -> list[tuple[str, Scene]]:
    """From the paper's model to the tentacle as made, one modelling choice at a time."""
    paper, physical = load_scene(PAPER_SCENE), load_scene(PHYSICAL_SCENE)
    ends = CORE_PLACEMENTS_M["ends_14_28_42"]
    round_ends = physical.with_changes(cores=replace(physical.cores, centres_m=ends))
    return [
        ("paper model: strip per unit depth, no gravity, cores ending at 14/28/42 mm", paper),
        ("round section (the lab's rod), no gravity", round_ends.with_changes(gravity_m_per_s2=0.0)),
        ("+ gravity", round_ends),
        ("+ cores centred in each third (the lab's design)", physical),
        (
            "+ cores 7.4 mm long (the paper's fabricated mean)",
            physical.with_changes(cores=replace(physical.cores, length_m=PAPER_CORE_LENGTH_M[0])),
        ),
    ]


def gap_decomposition(numerical: dict[str, Any]) -> list[dict[str, Any]]:
    """The distinct designs of A, B, C solved (elastica) in each scene of :func:`gap_steps`.

    Per step: the median over the distinct designs of each scenario, the summed |dx| over A, B, C
    and its ratio to the paper's experimental column, and the normalised MAPE against the request.
    """
    paper_exp = [np.asarray(PAPER_EXPERIMENTAL_MM[k]) * 1e-3 for k in SCENARIOS_MM]
    requests = [requested_m(k) for k in SCENARIOS_MM]
    if any(
        numerical[k].get("_distinct_phi_rad") is None or len(numerical[k]["_distinct_phi_rad"]) == 0
        for k in SCENARIOS_MM
    ):
        return []
    rows = []
    paper_exp_sum = float(sum(np.sum(np.abs(p)) for p in paper_exp))

    def medians_in(scene: Scene) -> list[np.ndarray]:
        physics = elastica_physics(scene)
        out = []
        for k in SCENARIOS_MM:
            dx, _, valid = physics(np.asarray(numerical[k]["_distinct_phi_rad"]), DESIGN_FIELD_TESLA)
            out.append(np.median(dx[valid], axis=0) if np.any(valid) else np.full(3, math.nan))
        return out

    def summed(medians: list[np.ndarray]) -> float:
        return float(sum(np.sum(np.abs(m)) for m in medians))

    # the alternative explanation of the amplitude: the paper's own model with a weaker moment, the
    # remanence scale s bisected until the summed |dx| equals the experiment's
    paper = load_scene(PAPER_SCENE)
    lo, hi = 0.05, 1.0
    for _ in range(12):
        s = 0.5 * (lo + hi)
        weak = paper.with_changes(cores=replace(paper.cores, remanence_tesla=paper.cores.remanence_tesla * s))
        lo, hi = (s, hi) if summed(medians_in(weak)) < paper_exp_sum else (lo, s)
    steps = [*gap_steps(), (f"alternative: the paper model with Br x {s:.2f} (fitted to the summed deflection)", weak)]
    for label, scene in steps:
        medians = medians_in(scene)
        total = summed(medians)
        rows.append(
            {
                "step": label,
                "scene": scene.name,
                "dx_mm": {k: _mm(m) for k, m in zip(SCENARIOS_MM, medians)},
                "summed_abs_dx_mm": total * 1e3,
                "ratio_to_paper_experiment": total / paper_exp_sum,
                "normalised_mape_vs_request": mape_normalised(medians, requests),
                "normalised_mape_vs_paper_experiment": mape_normalised(medians, paper_exp),
            }
        )
    return rows


# -- 5. Fig. 8 ------------------------------------------------------------------------------------------
def fig8_curves(settings: StudySettings, progress: Progress = _quiet) -> dict[str, Any]:
    """Tip deflection of the single segment (phi = 90 deg) from -10 to +10 mT in each model and scene."""
    paper, physical = load_scene(PAPER_SINGLE_SCENE), load_scene(PHYSICAL_SINGLE_SCENE)
    fields = np.asarray(FIG8_FIELDS_TESLA)
    runs = [
        ("paper model, elastica (strip, no gravity)", "elastica", paper),
        ("physical, elastica (round rod, gravity)", "elastica", physical),
        ("physical, linear (round rod, gravity)", "linear", physical),
    ]
    if settings.fig8_fem:
        runs.insert(0, ("paper model, fem2d (strip, no gravity)", "fem2d", paper))
    curves: dict[str, list[float]] = {}
    for label, model_name, scene in runs:
        progress(f"Fig. 8: {label}")
        model = get_model(model_name)
        tips = []
        for b in fields:
            res = model.solve(scene, np.array([FIG8_PHI_RAD]), float(b))
            tips.append(float(res.tip_dx_m) if res.converged else math.nan)
        curves[label] = tips
    reference = np.asarray(curves["physical, elastica (round rod, gravity)"])
    gaps = {label: mape(np.asarray(c), reference) for label, c in curves.items() if "paper model" in label}
    return {
        "fields_mt": [float(b) * 1e3 for b in fields],
        "tip_dx_mm": {k: _mm(v) for k, v in curves.items()},
        "gap_paper_model_to_physical": gaps,
        "paper_fem_vs_experiment_gap": PAPER_FIG8_GAP,
    }


# -- the whole study ------------------------------------------------------------------------------------
def run_study(cache_dir: Path, settings: StudySettings | None = None, progress: Progress = _quiet) -> dict[str, Any]:
    """All of the above; returns the JSON-ready report (``scenarios`` keyed A, B, C first; NaN as None)."""
    settings = settings or StudySettings()
    t0 = time.perf_counter()
    timing: dict[str, float] = {}

    def lap(name: str, start: float) -> float:
        now = time.perf_counter()
        timing[name] = now - start
        return now

    t = t0
    paper, physical = load_scene(PAPER_SCENE), load_scene(PHYSICAL_SCENE)
    choices = reachable_choices(cache_dir, settings, progress)
    t = lap("reachable_choices_s", t)
    dataset = dataset_for(paper, cache_dir, settings, progress)
    numerical = table_numerical(paper, dataset, settings, progress)
    t = lap("table_numerical_s", t)
    pipeline = paper_pipeline(paper, dataset, numerical, cache_dir, settings, progress)
    t = lap("pipeline_s", t)
    experiment = predict_experiment(physical, numerical, pipeline, settings)
    ends = physical.with_changes(
        name=f"{physical.name}_cores_ending_14_28_42",
        cores=replace(physical.cores, centres_m=CORE_PLACEMENTS_M["ends_14_28_42"]),
    )
    experiment_ends = predict_experiment(ends, numerical, pipeline, settings)
    gap = gap_decomposition(numerical)
    t = lap("experiment_s", t)
    fig8 = fig8_curves(settings, progress)
    lap("fig8_s", t)
    scenarios: dict[str, Any] = {}
    for k in SCENARIOS_MM:
        row = numerical[k]
        exp = experiment["scenarios"].get(k, {})
        scenarios[k] = {
            "requested_mm": list(SCENARIOS_MM[k]),
            "numerical_mm": row.get("numerical_mm"),
            "numerical_elastica_mm": row.get("numerical_elastica_mm"),
            "numerical_mape": row.get("numerical_mape"),
            "phi_deg": row.get("phi_deg"),
            "n_distinct_designs": row.get("n_distinct_designs"),
            "paper_numerical_mm": list(PAPER_NUMERICAL_MM[k]),
            "paper_numerical_mape": row.get("paper_numerical_mape"),
            "predicted_experimental_mm": exp.get("predicted_experimental_mm"),
            "predicted_experimental_spread_mm": [exp.get("spread_min_mm"), exp.get("spread_max_mm")],
            "predicted_experimental_network_design_mm": exp.get("network_design_mm"),
            "paper_experimental_mm": list(PAPER_EXPERIMENTAL_MM[k]),
            "network_phi_deg": pipeline["designs"][k]["phi_deg"],
            "network_fem2d_mm": pipeline["designs"][k]["fem2d_mm"],
        }
    for row in numerical.values():
        row.pop("_distinct_phi_rad", None)
    timing["total_s"] = time.perf_counter() - t0
    return json_safe(
        {
            "scene": paper.name,
            "physical_scene": physical.name,
            "field_tesla": DESIGN_FIELD_TESLA,
            "scenarios": scenarios,
            "choices": choices,
            "numerical": numerical,
            "pipeline": pipeline,
            "experiment": experiment,
            "experiment_cores_ending_14_28_42": experiment_ends,
            "gap_decomposition": gap,
            "fig8": fig8,
            "timing_s": timing,
        }
    )
