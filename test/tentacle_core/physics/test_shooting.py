"""Elastica against an independent shooting solution of the same boundary value problem."""

import numpy as np
import pytest

from tentacle_core.physics.elastica import MODEL as ELASTICA
from tentacle_core.physics.shooting import MODEL as SHOOTING
from tentacle_core.scene import load_scene


@pytest.mark.parametrize("phi_deg", [(90, 90, 90), (45, -90, 135), (165, 170, 175)])
def test_elastica_richardson_matches_shooting_to_1e_4(phi_deg):
    """Richardson extrapolation of elastica at 96 and 192 elements (O(h^2)) against shooting.

    Compared: dx and dy of the three core centroids, relative to the largest |dx|.
    """
    scene = load_scene()
    phi = np.radians(phi_deg)
    coarse = ELASTICA.solve(scene, phi, 0.005, n_elements=96)
    fine = ELASTICA.solve(scene, phi, 0.005, n_elements=192)
    shot = SHOOTING.solve(scene, phi, 0.005, initial_moment_n_m=None)
    assert shot.converged
    scale = np.abs(shot.dx_m).max()
    for a, b, ref in ((coarse.dx_m, fine.dx_m, shot.dx_m), (coarse.dy_m, fine.dy_m, shot.dy_m)):
        richardson = (4 * b - a) / 3
        assert np.abs(richardson - ref).max() / scale < 1e-4
        assert np.abs(b - ref).max() / scale < 1e-3  # the plain fine mesh is close already


def test_single_segment_specimen_matches():
    scene = load_scene("single")
    for field in (-0.010, 0.004):
        shot = SHOOTING.solve(scene, [np.pi / 2], field)
        el = ELASTICA.solve(scene, [np.pi / 2], field, n_elements=192)
        assert shot.converged and el.valid
        assert abs(el.tip_dx_m - shot.centreline_m[-1, 0]) < 1e-3 * abs(shot.centreline_m[-1, 0])
        assert np.sign(shot.dx_m[0]) == -np.sign(field)  # +field bends phi = 90 deg towards -x


def test_shooting_reports_failure_instead_of_raising():
    scene = load_scene()
    shot = SHOOTING.solve(scene, np.radians([90, 90, 90]), 0.005, initial_moment_n_m=1e3)
    assert not shot.converged and shot.status == "not_converged" and np.isnan(shot.dx_m).all()
