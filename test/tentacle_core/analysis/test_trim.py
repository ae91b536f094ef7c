"""The field trim closes the size of a shape gap on the plant, within the coil's limit, and stops."""

import math

import numpy as np
import pytest

from tentacle_core.analysis.trim import trim_field
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene
from tentacle_core.sim.plant import Fabrication, PlantSolver, fabricate

SCENE = load_scene()
PHI = np.radians([90.0, 90.0, 90.0])
WEAK = Fabrication(remanence_scale=0.75, modulus_scale=1.1, twist_rad=math.radians(10.0))


def test_trim_raises_the_field_of_a_weak_tentacle():
    requested = get_model("elastica").solve(SCENE, PHI, 0.005).dx_m
    plant = PlantSolver(fabricate(SCENE, PHI, WEAK, np.random.default_rng(0)), "elastica")
    calls = []

    def measure(b):
        calls.append(b)
        return plant.solve(b).dx_m

    result = trim_field(measure, requested, 0.005, measure(0.005), limit_tesla=0.010)
    assert result.start_raw_mape > 0.15 and result.best_raw_mape < 0.05
    assert 0.005 < result.best_field_tesla <= 0.010 and result.converged
    assert all(abs(b) <= 0.010 for b in calls) and len(result.steps) <= 9


def test_trim_stops_at_the_limit():
    requested = get_model("elastica").solve(SCENE, PHI, 0.009).dx_m  # needs ~13 mT on this tentacle
    plant = PlantSolver(fabricate(SCENE, PHI, WEAK, np.random.default_rng(0)), "elastica")
    result = trim_field(lambda b: plant.solve(b).dx_m, requested, 0.005, plant.solve(0.005).dx_m, 0.010)
    assert max(abs(s.field_tesla) for s in result.steps) == pytest.approx(0.010)
    assert result.best_raw_mape < result.start_raw_mape


def test_trim_refuses_bad_input():
    with pytest.raises(ValueError):
        trim_field(lambda b: None, [1e-3, 2e-3, 3e-3], 0.02, [0.0, 0.0, 0.0], 0.010)
    with pytest.raises(ValueError):
        trim_field(lambda b: None, [math.nan, 2e-3, 3e-3], 0.005, [0.0, 0.0, 0.0], 0.010)
