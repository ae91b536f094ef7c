"""The multi-fidelity model: its sample, the residual GP, and the shipped fem3d correction."""

import json
import math
import shutil

import numpy as np
import pytest

from tentacle_core.physics import InputError, get_model
from tentacle_core.physics.auto import predict
from tentacle_core.physics.base import STATUS_OUTSIDE_VALIDITY
from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.physics.multifidelity import (
    HELD_OUT_EVERY,
    DesignInputs,
    ModelDataError,
    MultiFidelityModel,
    ResidualGP,
    dataset_designs,
    dataset_path,
    fit_path,
    relative_errors,
    training_split,
)
from tentacle_core.scene import load_scene

FIELD_T = 0.005
MODEL = get_model("multifidelity")


@pytest.fixture(scope="module")
def scene():
    return load_scene()


@pytest.fixture(scope="module")
def shipped(scene):
    path = dataset_path(scene, FIELD_T)
    assert path.is_file(), (
        f"the fem3d dataset {path} is shipped (python -m tentacle_core.physics.multifidelity_build build)"
    )
    return BabbleDataset.load(path), json.loads(fit_path(path).read_text())


def test_the_sample_is_space_filling_periodic_and_prefix_stable():
    designs, held = dataset_designs(3, 56, 8, n_antiparallel=0)
    assert designs.shape == (64, 3) and np.all((designs >= 0) & (designs < 2 * math.pi))
    assert np.array_equal(np.flatnonzero(held), np.arange(HELD_OUT_EVERY - 1, 64, HELD_OUT_EVERY))
    longer, held_longer = dataset_designs(3, 112, 16, n_antiparallel=0)
    assert np.array_equal(longer[:64], designs) and np.array_equal(held_longer[:64], held)  # a cut build is a prefix
    # space-filling: every octant of the cube holds training designs
    octant = (designs[~held] // math.pi).astype(int) @ np.array([4, 2, 1])
    assert set(octant) == set(range(8))


def test_the_antiparallel_extension_appends_designs_near_antiparallel_and_keeps_the_prefix():
    base, held = dataset_designs(3, 112, 16, n_antiparallel=0)
    extended, held_ext = dataset_designs(3, 112, 16, n_antiparallel=40)
    assert extended.shape == (168, 3)
    assert np.array_equal(extended[:128], base) and np.array_equal(held_ext[:128], held)
    extra = extended[128:]
    off_deg = np.degrees(np.abs(np.angle(np.exp(1j * (extra - math.pi)))))
    assert np.all(off_deg[:, -1] <= 30.0)  # the tip core within the regime's window, the others anywhere
    assert np.ptp(extra[:, 0]) > 5.0 and np.ptp(extra[:, 1]) > 5.0
    assert np.array_equal(np.flatnonzero(held_ext[128:]), np.arange(HELD_OUT_EVERY - 1, 40, HELD_OUT_EVERY))
    longer, _ = dataset_designs(3, 112, 16, n_antiparallel=64)
    assert np.array_equal(longer[:168], extended)  # a larger extension starts with the smaller one


def test_a_build_extends_the_dataset_it_finds_and_solves_only_the_new_designs(scene, tmp_path, monkeypatch):
    from tentacle_core.physics import multifidelity_build as build
    from tentacle_core.physics.sweep import run_babble

    # the elastica stands in for fem3d here (the build's bookkeeping is under test, not the physics)
    monkeypatch.setattr(build, "TARGET_MODEL", "elastica")
    monkeypatch.setattr(build, "TARGET_OPTIONS", {})
    out = tmp_path / "data.npz"
    first = build.build_dataset(scene, FIELD_T, out, 16, 8, engine="serial", progress=False, n_antiparallel=0)
    assert first is not None and len(first) == 24
    solved: list[int] = []
    real = build.run_babble
    monkeypatch.setattr(build, "run_babble", lambda *a, **k: solved.append(len(k["phi_rad"])) or real(*a, **k))
    extended = build.build_dataset(scene, FIELD_T, out, 16, 8, engine="serial", progress=False, n_antiparallel=16)
    assert solved == [16]  # the 24 already on disk were kept
    designs, held = dataset_designs(3, 16, 8, n_antiparallel=16)
    assert extended is not None and np.array_equal(extended.phi_rad, designs)
    assert extended.header["held_out_index"] == np.flatnonzero(held).tolist()
    alone = run_babble(scene, FIELD_T, tmp_path / "alone.npz", phi_rad=designs, engine="serial", progress=False)
    assert alone is not None
    np.testing.assert_allclose(extended.dx_m, alone.dx_m, rtol=1e-12, atol=1e-15)  # batches round apart
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alone.npz", "data.npz"]  # no parts left behind


def test_residual_gp_learns_a_periodic_function_with_honest_uncertainty():
    rng = np.random.default_rng(3)
    train, _ = dataset_designs(3, 160, 0, n_antiparallel=0)
    test = rng.uniform(0, 2 * math.pi, (60, 3))

    def truth(phi):
        f = np.sin(phi[:, 0]) * np.cos(phi[:, 1]) + 0.3 * np.cos(2 * phi[:, 2] + phi[:, 0])
        g = np.cos(phi[:, 0] - phi[:, 2]) * np.sin(phi[:, 1])
        return 1e-5 * np.stack([f, 0.5 * g], axis=1)  # tens of micrometres, like the fem3d gap

    def inputs(phi):  # no elastica: its outputs and sensitivities all zero
        return DesignInputs(phi, np.zeros((len(phi), 2)), np.zeros((len(phi), 2)))

    gp = ResidualGP.fit(inputs(train), truth(train))
    mean, std = gp.predict(inputs(test))
    err = np.abs(mean - truth(test))
    assert np.max(err) < 0.05 * np.max(np.abs(truth(test)))
    assert np.all(std > 0) and np.mean(err <= 2 * std) > 0.8
    shifted, _ = gp.predict(inputs(test + 2 * math.pi))  # periodic in every angle
    assert np.allclose(shifted, mean, atol=1e-12)
    at_data, std_at_data = gp.predict(inputs(train[:5]))
    assert np.allclose(at_data, truth(train[:5]), atol=1e-7) and np.all(std_at_data < np.max(std))


def test_residual_gp_follows_a_gap_that_scales_with_the_sensitivity():
    """A gap proportional to a sensitivity that spikes over a few degrees (a core near buckling) is
    learned through the sensitivity input, where a kernel on the angles alone cannot follow it."""
    rng = np.random.default_rng(5)
    train, _ = dataset_designs(3, 128, 0, n_antiparallel=0)
    test = rng.uniform(0, 2 * math.pi, (80, 3))

    def physics(phi):
        off = np.angle(np.exp(1j * (phi[:, 2] - math.pi)))
        sens = 1e-3 / (0.05 + off**2)[:, None] * np.array([[0.3, 1.0]])  # sharp peak at antiparallel
        return DesignInputs(phi, np.zeros((len(phi), 2)), sens)

    def truth(phi):
        return -0.02 * physics(phi).sensitivity_m  # a 2 % stiffness error

    gp = ResidualGP.fit(physics(train), truth(train))
    mean, _ = gp.predict(physics(test))
    assert np.max(np.abs(mean - truth(test))) < 0.01 * np.max(np.abs(truth(test)))
    # the same gap with the sensitivity hidden: the angles alone
    hidden = DesignInputs(train, np.zeros((len(train), 2)), np.zeros((len(train), 2)))
    blind = ResidualGP.fit(hidden, truth(train))
    blind_mean, _ = blind.predict(DesignInputs(test, np.zeros((len(test), 2)), np.zeros((len(test), 2))))
    assert np.max(np.abs(blind_mean - truth(test))) > 3 * np.max(np.abs(mean - truth(test)))


def test_the_field_sensitivity_is_the_elastica_s_own_response_to_a_small_field_step(scene):
    """The analytic sensitivity (implicit function theorem, no Newton) against two elastica solves at
    +-0.1 % field, on designs away from and near antiparallel (the cross-validated worst one)."""
    from tentacle_core.physics.multifidelity import field_sensitivity

    elastica = get_model("elastica")
    phi = np.radians([[30.0, 200.0, 75.0], [272.7, 67.1, 189.6], [10.0, 100.0, 250.0]])
    base = elastica.solve_batch(scene, phi, FIELD_T)
    sens = field_sensitivity(scene, phi, FIELD_T, base.diagnostics["theta_rad"])
    step = 1e-3
    up, down = (elastica.solve_batch(scene, phi, FIELD_T * (1 + s)) for s in (step, -step))
    central = (np.concatenate([up.dx_m, up.dy_m], axis=1) - np.concatenate([down.dx_m, down.dy_m], axis=1)) / (
        math.log1p(step) - math.log1p(-step)
    )
    assert np.allclose(sens, central, rtol=0, atol=1e-4 * np.max(np.abs(central)))
    unsolved = field_sensitivity(scene, phi[:1], FIELD_T, np.full((1, base.diagnostics["theta_rad"].shape[1]), np.nan))
    assert np.all(np.isnan(unsolved))  # no equilibrium, no sensitivity


def test_shipped_dataset_is_bound_to_the_scene_and_field(scene, shipped):
    data, fit = shipped
    assert data.matches(scene, FIELD_T, "fem3d") and data.header["model_options"] == {"mesh_level": 1}
    assert "Sobol" in data.header["sampling"] and "multifidelity_build build" in data.header["rebuild"]
    assert fit["scene_fingerprint"] == scene.fingerprint() and fit["held_out"]["n_held_out"] >= 8


def test_held_out_designs_reproduce_the_reported_error(scene, shipped):
    data, fit = shipped
    _, held = training_split(data)
    batch = MODEL.solve_batch(scene, data.phi_rad[held], FIELD_T)
    err = relative_errors(batch.dx_m, data.dx_m[held])
    assert np.max(err) == pytest.approx(fit["held_out"]["held_out_max_rel_error"], rel=1e-6)
    elastica = get_model("elastica").solve_batch(scene, data.phi_rad[held], FIELD_T)
    assert np.max(err) < np.max(relative_errors(elastica.dx_m, data.dx_m[held]))  # the correction helps
    std = batch.diagnostics["residual_std_m"]
    assert std.shape == (int(held.sum()), 6) and np.all(np.isfinite(std) & (std > 0))
    assert batch.diagnostics["corrected"] and batch.model == "multifidelity"


@pytest.mark.slow
def test_the_cross_validation_reproduces_and_meets_the_target(scene, shipped):
    """The fit file's 8-fold cross-validation, recomputed (every fold refitted without its designs):
    the same worst case, within the 0.5 % target near antiparallel too (~2 min)."""
    from tentacle_core.physics.multifidelity import cross_validation, elastica_inputs

    data, fit = shipped
    train, held = training_split(data)
    inputs, ok = elastica_inputs(scene, data.phi_rad, FIELD_T)
    use = (train | held) & ok
    fem3d = np.concatenate([data.dx_m, data.dy_m], axis=1)[use]
    cv = cross_validation(scene, FIELD_T, inputs.take(use), fem3d)
    assert cv["cv8_n_designs"] == len(data) and cv["cv8_max_rel_error"] <= 0.005
    assert cv["cv8_max_rel_error"] == pytest.approx(fit["held_out"]["cv8_max_rel_error"], rel=0.05)
    assert max(cv["cv8_errors_by_regime"].values()) <= 0.005


def test_single_solve_reports_its_uncertainty_and_matches_the_batch(scene):
    phi = np.radians([30.0, 200.0, 75.0])
    one = MODEL.solve(scene, phi, FIELD_T)
    batch = MODEL.solve_batch(scene, phi[None, :], FIELD_T)
    assert one.valid and one.model == "multifidelity" and one.diagnostics["corrected"]
    assert np.allclose(one.dx_m, batch.dx_m[0]) and len(one.diagnostics["residual_std_m"]["dx"]) == 3
    plain = get_model("elastica").solve(scene, phi, FIELD_T)
    assert 0 < np.max(np.abs(one.dx_m - plain.dx_m)) < 0.05 * np.max(np.abs(plain.dx_m))
    assert np.allclose(one.poi_xy_m[:, 0] - plain.poi_xy_m[:, 0], one.dx_m - plain.dx_m)


def test_a_negative_field_is_the_flipped_design(scene):
    phi = np.radians([10.0, 100.0, 250.0])
    neg = MODEL.solve(scene, phi, -FIELD_T)
    pos = MODEL.solve(scene, phi + math.pi, FIELD_T)
    assert neg.diagnostics["corrected"] and np.allclose(neg.dx_m, pos.dx_m, atol=1e-9)
    from tentacle_core.physics.field import FieldVector

    turned = MODEL.solve(scene, phi, FieldVector(FIELD_T, 0.3))  # a field at an angle: phi - alpha
    assert turned.diagnostics["corrected"] and np.allclose(
        turned.dx_m, MODEL.solve(scene, phi - 0.3, FIELD_T).dx_m, atol=1e-9
    )


def test_elsewhere_it_says_it_has_no_correction(scene):
    result = MODEL.solve(scene, np.radians([10.0, 100.0, 250.0]), 0.004)
    assert result.status == STATUS_OUTSIDE_VALIDITY and "no fem3d correction" in result.message
    assert not result.diagnostics["corrected"]
    with pytest.raises(InputError, match="no options"):
        MODEL.solve(scene, [0.1, 0.2, 0.3], FIELD_T, n_elements=48)
    with pytest.raises(InputError):
        MODEL.solve(scene, [0.1, math.nan, 0.3], FIELD_T)


def test_a_dataset_of_another_scene_is_refused(scene, tmp_path):
    other = tmp_path / dataset_path(scene, FIELD_T).name
    shutil.copy(dataset_path(scene, FIELD_T), other)
    data = BabbleDataset.load(other)
    data.header["scene_fingerprint"] = "0" * 16
    data.save(other)
    with pytest.raises(ModelDataError, match="made for scene"):
        MultiFidelityModel(tmp_path).solve(scene, [0.1, 0.2, 0.3], FIELD_T)


def test_auto_answers_with_it_at_two_percent(scene):
    result, reason = predict(scene, np.radians([30.0, 100.0, 75.0]), FIELD_T, tolerance_fraction=0.02)
    assert result.model == "multifidelity" and "multifidelity: measured error" in reason


def test_the_command_line_refuses_bad_requests_with_a_reason(tmp_path, capsys):
    from tentacle_core.physics.multifidelity_build import main

    assert main(["build", "--n-train", "0"]) == 2 and "n_train >= 1" in capsys.readouterr().err
    assert main(["fit", "--dataset", str(tmp_path / "none.npz")]) == 2
    assert "not a babble dataset" in capsys.readouterr().err
