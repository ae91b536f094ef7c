"""The paper's baseline: redundancy removal, split, LM training, inverse network."""

import numpy as np
import pytest
import torch

from tentacle_core.design.levenberg_marquardt import LMConfig, lm_step, residual_function, train_lm
from tentacle_core.design.paper_baseline import (
    PaperBaseline,
    angles_from_vectors,
    build_network,
    magnetisation_vectors,
    mape,
    remove_redundant,
    split_indices,
)
from tentacle_core.physics import get_model
from tentacle_core.physics.sweep import run_babble
from tentacle_core.scene import load_scene


def test_mape_is_a_ratio_of_sums_not_a_mean_of_ratios():
    ref = np.array([1.0, 100.0])
    pred = np.array([2.0, 100.0])
    assert mape(pred, ref) == pytest.approx(1.0 / 101.0)  # a mean of ratios would give 0.5


def test_redundancy_removal_keeps_the_known_count():
    dx = (
        np.array(
            [
                [1.0, 0.0, 0.0],  # kept
                [1.0, 0.01, 0.0],  # 0.57 deg from the first: redundant
                [0.0, 1.0, 0.0],  # kept
                [2.0, 0.0, 0.0],  # same direction as the first, longer: redundant (angle rule)
                [0.0, 0.0, 0.0],  # no direction: the first such is kept
                [0.0, 0.0, 1e-9],  # also no direction: redundant
                [0.0, 0.0, 1.0],  # kept
                [0.0, 0.06, 1.0],  # 3.4 deg from the last kept: kept at theta_max = 2.5 deg
            ]
        )
        * 1e-3
    )
    assert remove_redundant(dx, np.deg2rad(2.5)).tolist() == [0, 2, 4, 6, 7]
    assert remove_redundant(dx, np.deg2rad(5.0)).tolist() == [0, 2, 4, 6]


def test_split_is_70_15_15_and_disjoint():
    train, val, test = split_indices(1000, seed=3)
    assert (train.size, val.size, test.size) == (700, 150, 150)
    assert np.unique(np.concatenate([train, val, test])).size == 1000


def test_magnetisation_vectors_round_trip():
    phi = np.random.default_rng(0).uniform(0, 2 * np.pi, (20, 3))
    vec = magnetisation_vectors(phi)
    assert (
        vec.shape == (20, 6) and np.allclose(vec[:, 0], np.cos(phi[:, 0])) and np.allclose(vec[:, 1], np.sin(phi[:, 0]))
    )
    assert np.allclose(angles_from_vectors(3.0 * vec), phi)


def _regression():
    torch.manual_seed(0)
    x = torch.linspace(-2, 2, 80, dtype=torch.float64)[:, None]
    return x, torch.sin(2 * x)


def test_lm_step_decreases_the_loss_on_a_known_regression():
    x, y = _regression()
    net = build_network(1, 1, layers=2, width=8)
    residual = residual_function(net, x, y)
    theta = torch.cat([p.detach().reshape(-1) for p in net.parameters()])
    r0 = residual(theta)
    new, loss, mu, accepted = lm_step(residual, theta, 1e-3, LMConfig())
    assert accepted and loss < 0.5 * float(r0 @ r0) and not torch.equal(new, theta)


def test_train_lm_fits_and_stops_early_on_validation():
    x, y = _regression()
    net = build_network(1, 1, layers=2, width=8)
    history = train_lm(net, x[::2], y[::2], x[1::2], y[1::2], LMConfig(max_epochs=200, max_fail=6))
    with torch.no_grad():
        rmse = float(torch.sqrt(torch.mean((net(x) - y) ** 2)))
    assert rmse < 0.02
    assert history.val_loss[history.best_epoch] == min(history.val_loss)
    assert history.stop_reason


@pytest.fixture(scope="module")
def small_babble(tmp_path_factory):
    scene = load_scene()
    data = run_babble(
        scene, 0.005, tmp_path_factory.mktemp("b") / "b.npz", step_deg=30.0, engine="serial", progress=None
    )
    return scene, data


def test_baseline_trains_inverts_and_round_trips(small_babble, tmp_path):
    scene, data = small_babble
    ok = data.valid
    baseline, report, split = PaperBaseline.train(
        data.phi_rad[ok], data.dx_m[ok], theta_max_deg=2.5, hidden_layers=2, hidden_width=8, lm=LMConfig(max_epochs=15)
    )
    assert report.n_unique < report.n_designs and report.n_train + report.n_val + report.n_test == report.n_unique
    assert 0.0 < report.val_mape_vectors < 1.0  # better than predicting zeros (which gives exactly 1)
    phi = baseline.predict_phi(data.dx_m[ok][split["val"][:5]])
    assert phi.shape == (5, 3) and np.all((phi >= 0) & (phi < 2 * np.pi))
    verified = get_model("elastica").solve_batch(scene, phi, 0.005)
    assert np.all(np.isfinite(verified.dx_m))
    back = PaperBaseline.load(baseline.save(tmp_path / "b.pt"))
    assert np.allclose(back.predict_phi(data.dx_m[ok][:7]), baseline.predict_phi(data.dx_m[ok][:7]))
