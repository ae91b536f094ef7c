"""The rig's errors of another form: the plant's compliant clamp and tip mass against independent solutions."""

import math

import numpy as np
import pytest

from tentacle_core.physics.elastica import MODEL as ELASTICA
from tentacle_core.physics.shooting import MODEL as SHOOTING
from tentacle_core.scene import load_scene
from tentacle_core.sim.plant import Fabrication, PlantSolver, fabricate

SCENE = load_scene()
#: a clamp as compliant as 1.5 mm more of free host rod (c = 1.5e-3 m / EI_host), 5 mg at the tip
COMPLIANCE = 1.5e-3 / SCENE.bending_stiffness(False)
RIG = Fabrication(
    remanence_scale=0.78,
    modulus_scale=1.1,
    twist_rad=math.radians(15.0),
    field_gain=0.95,
    segment_length_mean_m=0.0074,
    clamp_compliance_rad_per_nm=COMPLIANCE,
    tip_mass_kg=5e-6,
)


def _gap(a, b):
    """The largest difference of the core deflections over the largest deflection of ``b``."""
    scale = np.abs(np.concatenate([b.dx_m, b.dy_m])).max()
    return np.abs(np.concatenate([a.dx_m - b.dx_m, a.dy_m - b.dy_m])).max() / scale


@pytest.mark.parametrize("phi_deg", [(90, 90, 90), (40, 50, 265), (60, 120, 200)])
def test_plant_truth_within_2_percent_of_independent_solutions(phi_deg):
    """The plant (each core as made, the rig's clamp and tip mass) against shooting and the elastica on the
    scene with the same clamp compliance and tip mass (what the calibration's model can represent)."""
    phi = np.radians(phi_deg)
    tentacle = fabricate(SCENE, phi, RIG, np.random.default_rng(0))  # no random deviation: cores alike
    truth = PlantSolver(tentacle).solve(0.005)
    scene = tentacle.mean_scene()
    assert scene.clamp_compliance_rad_per_nm == COMPLIANCE and scene.tip_mass_kg == 5e-6
    field = tentacle.actual_field(0.005)
    assert truth.valid and "shooting failed" not in truth.message
    assert _gap(SHOOTING.solve(scene, phi, field), truth) < 0.02
    assert _gap(ELASTICA.solve(scene, phi, field, n_elements=96), truth) < 0.02
    # the clamp and the tip mass matter far beyond that tolerance: a rigid, massless model misses
    rigid = scene.with_changes(clamp_compliance_rad_per_nm=0.0, tip_mass_kg=0.0)
    assert _gap(ELASTICA.solve(rigid, phi, field), truth) > 0.03


def test_rig_parameters_are_validated_and_reported():
    with pytest.raises(ValueError, match="clamp_compliance"):
        Fabrication(clamp_compliance_rad_per_nm=-1.0)
    with pytest.raises(ValueError, match="tip_mass"):
        Fabrication(tip_mass_kg=math.nan)
    truth = RIG.truth(SCENE)
    assert truth["clamp_compliance_rad_per_nm"] == COMPLIANCE and truth["tip_mass_kg"] == 5e-6


def test_tip_mass_pulls_the_tip_down_and_the_clamp_lets_it_swing():
    phi = np.radians([90, 90, 90])
    make = lambda fab: PlantSolver(fabricate(SCENE, phi, fab, np.random.default_rng(0))).solve(0.005)  # noqa: E731
    plain = make(Fabrication())
    heavy = make(Fabrication(tip_mass_kg=20e-6))
    loose = make(Fabrication(clamp_compliance_rad_per_nm=COMPLIANCE))
    assert abs(heavy.dx_m[-1]) < abs(plain.dx_m[-1]) < abs(loose.dx_m[-1])
