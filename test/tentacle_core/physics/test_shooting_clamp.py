"""The compliant clamp and the tip mass: shooting against the elastica and against analytic limits."""

import numpy as np
import pytest

from tentacle_core.physics import get_model
from tentacle_core.physics.elastica import MODEL as ELASTICA
from tentacle_core.physics.shooting import MODEL as SHOOTING
from tentacle_core.scene import SceneError, load_scene, scene_from_dict

SCENE = load_scene()
#: a clamp as compliant as 1.5 mm more of free host rod, and 5 mg at the tip (the issue's rig)
COMPLIANCE = 1.5e-3 / SCENE.bending_stiffness(False)
RIG = SCENE.with_changes(clamp_compliance_rad_per_nm=COMPLIANCE, tip_mass_kg=5e-6)


@pytest.mark.parametrize("phi_deg", [(90, 90, 90), (40, 50, 265), (45, -90, 135)])
def test_elastica_with_clamp_and_tip_mass_matches_shooting(phi_deg):
    phi = np.radians(phi_deg)
    shot = SHOOTING.solve(RIG, phi, 0.005)
    fine = ELASTICA.solve(RIG, phi, 0.005, n_elements=192)
    assert shot.converged and fine.valid
    scale = np.abs(np.concatenate([shot.dx_m, shot.dy_m])).max()
    assert np.abs(np.concatenate([fine.dx_m - shot.dx_m, fine.dy_m - shot.dy_m])).max() / scale < 1e-3
    # and the rig is not the rigid, massless rod: the difference is far above the tolerance
    rigid = SHOOTING.solve(SCENE, phi, 0.005)
    assert np.abs(rigid.dx_m - shot.dx_m).max() / scale > 1e-2


def test_clamp_condition_holds_at_the_clamp():
    phi = np.radians([90, 90, 90])
    shot = SHOOTING.solve(RIG, phi, 0.005)
    m0 = shot.diagnostics["clamp_moment_n_m"]
    chords = np.diff(shot.centreline_m[:3], axis=0)
    angles = np.arctan2(chords[:, 0], -chords[:, 1])  # each at its chord's middle (equal chords)
    theta0 = 1.5 * angles[0] - 0.5 * angles[1]  # extrapolated to s = 0
    assert theta0 == pytest.approx(COMPLIANCE * m0, rel=2e-3)


def test_weightless_small_field_matches_the_analytic_cantilever():
    """No gravity, a uniform couple q = m B on the whole rod (the single specimen): M(s) = q (L - s),
    theta(s) = c q L + q (L s - s^2 / 2) / EI; the centroid of x(s) over the rod follows in closed form."""
    scene = load_scene("single").with_changes(gravity_m_per_s2=0.0, clamp_compliance_rad_per_nm=COMPLIANCE)
    field = 1e-5  # small: first order
    q = scene.moment_per_length_a_m * field
    ei, length = scene.bending_stiffness(True), scene.length_m
    # x(s) = c q L s + q (L s^2 / 2 - s^3 / 6) / EI, averaged over [0, L]
    mean_x = COMPLIANCE * q * length**2 / 2 + q * (length**3 / 6 - length**3 / 24) / ei
    shot = SHOOTING.solve(scene, [np.pi / 2], -field)  # -y field on phi = 90 deg bends towards +x
    assert shot.dx_m[0] == pytest.approx(mean_x, rel=1e-3)


def test_tip_mass_equals_a_heavier_rod_end_in_the_linear_limit():
    """The linear model (its own operator on the elastica's mesh) sees the clamp and the tip mass too."""
    phi = np.radians([90, 90, 90])
    lin = get_model("linear").solve(RIG, phi, 0.0005)
    el = ELASTICA.solve(RIG, phi, 0.0005)
    assert np.abs(lin.dx_m - el.dx_m).max() < 5e-3 * np.abs(el.dx_m).max()
    heavier = ELASTICA.solve(RIG.with_changes(tip_mass_kg=20e-6), phi, 0.005)
    assert np.all(np.abs(heavier.dx_m) < np.abs(ELASTICA.solve(RIG, phi, 0.005).dx_m))  # gravity stiffens


def test_fems_refuse_a_compliant_clamp_or_a_tip_mass():
    from tentacle_core.physics.base import InputError

    for name in ("fem2d", "fem3d"):
        with pytest.raises(InputError, match="clamp"):
            get_model(name).solve(RIG, np.radians([90, 90, 90]), 0.005)


@pytest.mark.parametrize(("key", "value"), [("clamp_compliance_rad_per_nm", -1.0), ("tip_mass_kg", 1.0)])
def test_scene_refuses_absurd_clamp_or_tip(key, value):
    data = {**SCENE.to_dict(), key: value}
    with pytest.raises(SceneError, match=key):
        scene_from_dict(data)


def test_scene_round_trips_and_keeps_its_fingerprint_at_zero():
    assert scene_from_dict(RIG.to_dict()) == RIG
    assert "tip_mass_kg" not in SCENE.to_dict() and RIG.fingerprint() != SCENE.fingerprint()


def test_auto_passes_over_the_fems_that_refuse_the_rig():
    from tentacle_core.physics.auto import predict

    result, why = predict(RIG, np.radians([90, 90, 90]), 0.005)
    assert result.valid and result.model in ("elastica", "linear") and "refuses the scene" in why
