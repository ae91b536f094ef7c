"""The paper study's pieces: the open choices, distinct designs, fabrication, the twin evidence, the fem2d polish."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tentacle_core.analysis import paper
from tentacle_core.physics.sweep import run_babble
from tentacle_core.scene import load_scene


def test_choice_scenes_span_gravity_and_core_placement():
    scenes = paper.choice_scenes()
    assert len(scenes) == 4
    assert {s.gravity_m_per_s2 for s in scenes.values()} == {0.0, 9.81}
    assert {s.cores.centres_m for s in scenes.values()} == set(paper.CORE_PLACEMENTS_M.values())
    assert all(s.section == "strip" for s in scenes.values())
    # the shipped paper scene is the variant the reachable sets pick
    chosen = scenes["strip_no_gravity_ends_14_28_42"]
    assert chosen.fingerprint() == load_scene(paper.PAPER_SCENE).fingerprint()
    # cores ending at 14, 28, 42 mm
    assert np.allclose(chosen.segment_bounds_m()[:, 1], [0.014, 0.028, 0.042])


def test_gap_steps_go_from_the_paper_model_to_the_tentacle_as_made():
    steps = paper.gap_steps()
    assert steps[0][1] == load_scene(paper.PAPER_SCENE)
    assert steps[-1][1].cores.length_m == pytest.approx(paper.PAPER_CORE_LENGTH_M[0])
    assert [s.section for _, s in steps] == ["strip"] + ["round"] * 4
    assert steps[2][1].gravity_m_per_s2 == pytest.approx(9.81) and steps[1][1].gravity_m_per_s2 == 0.0


@pytest.fixture(scope="module")
def coarse_paper_babble(tmp_path_factory):
    """The paper scene's babble on a 45-degree grid (512 designs: fast, still many basins)."""
    scene = load_scene(paper.PAPER_SCENE)
    out = tmp_path_factory.mktemp("babble") / "coarse.npz"
    return scene, run_babble(scene, paper.DESIGN_FIELD_TESLA, out, step_deg=45.0, engine="serial", progress=None)


def test_distinct_designs_reach_a_known_shape(coarse_paper_babble):
    scene, data = coarse_paper_babble
    truth = np.radians([100.0, 200.0, 50.0])  # off the grid
    target, _, ok = paper.elastica_physics(scene)(truth[None, :], paper.DESIGN_FIELD_TESLA)
    assert ok[0] and np.max(np.abs(target)) > 1e-3
    tol = paper.tolerance_m(target[0])
    found = paper.distinct_designs(scene, data, target[0], paper.StudySettings(n_starts=6), tol)
    assert found.phi_rad.shape[0] >= 1 and found.nearest_miss_m <= tol
    assert np.all(np.max(np.abs(found.dx_m - target[0]), axis=1) <= tol)
    # distinct: every pair more than 10 degrees apart in some segment
    for i in range(len(found.phi_rad)):
        for j in range(i + 1, len(found.phi_rad)):
            diff = np.mod(found.phi_rad[i] - found.phi_rad[j] + math.pi, 2 * math.pi) - math.pi
            assert np.max(np.abs(diff)) > math.radians(10.0)


def test_unreachable_request_gives_no_design_and_the_miss(coarse_paper_babble):
    scene, data = coarse_paper_babble
    far = np.array([0.03, -0.03, 0.03])
    found = paper.distinct_designs(
        scene, data, far, paper.StudySettings(n_starts=2, physics_iterations=2), paper.tolerance_m(far)
    )
    assert found.phi_rad.shape[0] == 0 and found.nearest_miss_m > 0.01


def test_fabricated_cores_change_the_deflection():
    physical = load_scene(paper.PHYSICAL_SCENE)
    design = np.radians([[90.0, 90.0, 90.0]])
    made = paper.fabricated_deflections(physical, design, paper.StudySettings(fabrication_draws=3))
    assert made.shape == (3, 1, 3) and np.all(np.isfinite(made))
    nominal, _, _ = paper.elastica_physics(physical)(design, paper.DESIGN_FIELD_TESLA)
    assert np.std(made[:, 0, 2]) > 1e-6  # each tentacle drew its own cores
    # 7.4 mm cores carry more moment than 7 mm ones: the mean deflection grows
    assert abs(np.mean(made[:, 0, 2])) > abs(nominal[0, 2])


def test_twin_evidence_sees_two_designs_with_one_shape():
    phi = np.radians([[0.0, 90.0, 180.0], [180.0, 270.0, 0.0], [45.0, 45.0, 45.0], [10.0, 20.0, 30.0]])
    dx = np.array([[1e-3, 2e-3, 3e-3], [1e-3, 2e-3, 3.01e-3], [5e-3, 0.0, 0.0], [0.0, 0.0, 5e-3]])
    split = {"train": np.array([1, 2, 3]), "val": np.array([0])}
    ev = paper.redundancy_evidence(phi, dx, split, {}, np.arange(4))
    assert ev["validation_with_a_twin"] == 1.0
    assert ev["twin_vector_mape_median"] > 0.9  # opposite magnetisations, the same shape


@pytest.mark.slow
def test_fem2d_polish_brings_an_elastica_design_within_the_target():
    scene = load_scene(paper.PAPER_SCENE)
    d = paper.requested_m("B")
    start = np.radians([38.8, 6.1, 315.5])  # the elastica's design for B (fem2d misses it by 1.7 %)
    ref = paper.refine_in_fem2d(scene, start, d, paper.StudySettings())
    assert ref.fem2d_valid and ref.history_mape[0] > 0.005
    assert paper.scenario_mape(ref.fem2d_dx_m, "B") <= 0.002
