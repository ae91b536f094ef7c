"""The forward surrogate: periodic inputs, accuracy on held-out designs, Jacobian, files."""

import numpy as np
import pytest
import torch

from tentacle_core.design.surrogate import Surrogate, SurrogateMismatchError
from tentacle_core.physics.dataset import BabbleDataset
from tentacle_core.physics.sweep import run_babble
from tentacle_core.scene import load_scene

FIELD_T = 0.005


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    scene = load_scene()
    data = run_babble(
        scene, FIELD_T, tmp_path_factory.mktemp("s") / "b.npz", step_deg=30.0, engine="serial", progress=None
    )
    surrogate, report = Surrogate.train(
        data, hidden=(64, 64), epochs=300, batch_size=512, learning_rate=1e-2, seed=0, threads=1
    )  # two threads contend badly on a loaded 2-core machine
    return scene, data, surrogate, report


def test_held_out_accuracy(trained):
    _, data, surrogate, report = trained
    assert report.n_valid == len(data) and report.n_test > 200
    assert report.test_mape_dx < 0.06  # a small net, briefly trained; the benchmark reaches < 1 %
    dx, dy = surrogate.predict(data.phi_rad[:4])
    assert dx.shape == (4, 3) and dy.shape == (4, 3)


def test_exactly_periodic_in_each_angle(trained):
    _, _, surrogate, _ = trained
    phi = np.array([0.3, 2.0, 5.0])
    dx, _ = surrogate.predict(phi)
    for k in range(3):
        shifted = phi.copy()
        shifted[k] += 2 * np.pi
        assert np.allclose(surrogate.predict(shifted)[0], dx, atol=1e-12)


def test_jacobian_matches_autograd(trained):
    _, _, surrogate, _ = trained
    phi = np.random.default_rng(1).uniform(0, 2 * np.pi, (5, 3))
    dx, jac = surrogate.dx_and_jacobian(phi)
    auto = torch.func.vmap(torch.func.jacrev(lambda p: surrogate.torch_forward(p)[:3]))(torch.from_numpy(phi))
    assert np.allclose(jac, auto.detach().numpy(), rtol=1e-9, atol=1e-12)
    assert np.allclose(dx, surrogate.predict(phi)[0])


def test_unconverged_and_unstable_designs_are_excluded(trained):
    _, data, _, _ = trained
    converged, stable = data.converged.copy(), data.stable.copy()
    converged[:100] = False
    stable[100:150] = False
    broken = BabbleDataset(data.phi_rad, data.dx_m, data.dy_m, converged, stable, dict(data.header))
    _, report = Surrogate.train(broken, hidden=(8,), epochs=1, threads=1)
    assert report.n_excluded == 150 and report.n_valid == len(data) - 150


def test_save_load_checks_scene_and_field(trained, tmp_path):
    scene, data, surrogate, _ = trained
    path = surrogate.save(tmp_path / "s.pt")
    back = Surrogate.load(path, scene.fingerprint(), FIELD_T)
    assert np.allclose(back.predict(data.phi_rad[:9])[0], surrogate.predict(data.phi_rad[:9])[0])
    assert back.meta["report"]["test_mape_dx"] == pytest.approx(surrogate.meta["report"]["test_mape_dx"])
    with pytest.raises(SurrogateMismatchError, match="scene"):
        Surrogate.load(path, "0000000000000000", FIELD_T)
    with pytest.raises(SurrogateMismatchError, match="T"):
        Surrogate.load(path, scene.fingerprint(), 0.004)
