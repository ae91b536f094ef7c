"""The fabricated tentacle and the shape cache of the simulated plant."""

import math

import numpy as np
import pytest

from tentacle_core.scene import load_scene
from tentacle_core.sim.plant import FabricationError, ShapeCache, fabricate, smooth_centreline

SCENE = load_scene()
PHI = np.radians([90.0, 90.0, 90.0])


def test_no_error_makes_the_design():
    made = fabricate(SCENE, PHI, FabricationError(), np.random.default_rng(0))
    np.testing.assert_array_equal(made.phi_rad, PHI)
    np.testing.assert_allclose(made.core_bounds_m, SCENE.segment_bounds_m())
    assert made.scene.cores == SCENE.cores


def test_fabrication_error_is_seeded_and_per_segment():
    error = FabricationError(math.radians(3.0), 0.0074, 0.00043, math.radians(20.0))
    a = fabricate(SCENE, PHI, error, np.random.default_rng(1))
    b = fabricate(SCENE, PHI, error, np.random.default_rng(1))
    np.testing.assert_array_equal(a.phi_rad, b.phi_rad)
    lengths = a.core_bounds_m[:, 1] - a.core_bounds_m[:, 0]
    assert len(set(np.round(lengths, 9))) == 3 and np.all(np.abs(lengths - 0.0074) < 0.003)
    assert a.scene.cores.length_m == pytest.approx(lengths.mean())
    assert a.scene.cores.remanence_tesla == pytest.approx(SCENE.cores.remanence_tesla * math.cos(math.radians(20)))
    assert not np.allclose(a.phi_rad, PHI)


def test_twist_reduces_the_deflection():
    straight = ShapeCache("elastica", fabricate(SCENE, PHI, FabricationError(), np.random.default_rng(0)))
    twisted = ShapeCache("elastica", fabricate(SCENE, PHI, FabricationError(twist_rad=math.radians(60)),
                                               np.random.default_rng(0)))
    assert abs(twisted.solve(0.005).dx_m[-1]) < abs(straight.solve(0.005).dx_m[-1])


def test_cache_shares_solutions_within_its_resolution():
    cache = ShapeCache("elastica", fabricate(SCENE, PHI, FabricationError(), np.random.default_rng(0)), 1e-6)
    first = cache.solve(0.0050001)
    assert cache.solve(0.0050003) is first
    assert cache.solve(0.0050020) is not first
    assert first.dx_m[0] < 0  # SPEC sanity example: phi = 90 deg at +5 mT bends towards -x


def test_smooth_centreline_keeps_the_nodes():
    s = np.linspace(0, 0.042, 49)
    xy = np.c_[0.01 * np.sin(s / 0.042), -s]
    fine_s, fine_xy = smooth_centreline(s, xy, 1e-4)
    assert fine_s[0] == 0 and fine_s[-1] == pytest.approx(0.042)
    np.testing.assert_allclose(np.interp(s, fine_s, fine_xy[:, 0]), xy[:, 0], atol=1e-7)
