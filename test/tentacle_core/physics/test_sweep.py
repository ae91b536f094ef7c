"""Virtual motor babble: grid, dataset file format, resumption, engines, CLI."""

import json

import numpy as np
import pytest

from tentacle_core.physics import get_model
from tentacle_core.physics.dataset import FORMAT_VERSION, BabbleDataset, BabbleError, grid_designs
from tentacle_core.physics.sweep import load_or_run_babble, main, run_babble
from tentacle_core.scene import load_scene

FIELD_T = 0.005


@pytest.fixture(scope="module")
def scene():
    return load_scene()


def test_grid_is_the_paper_sweep():
    phi = grid_designs(3, 15.0)
    assert phi.shape == (13824, 3)
    assert np.allclose(np.unique(phi[:, 0]), np.deg2rad(np.arange(0, 360, 15)))
    assert np.array_equal(phi[1], np.deg2rad([0, 0, 15]))  # last segment varies fastest
    with pytest.raises(ValueError, match="divide 360"):
        grid_designs(3, 7.0)


def test_dataset_matches_the_forward_model(scene, tmp_path):
    data = run_babble(scene, FIELD_T, tmp_path / "b.npz", step_deg=90.0, chunk_size=16, engine="serial", progress=None)
    direct = get_model("elastica").solve_batch(scene, grid_designs(3, 90.0), FIELD_T)
    assert np.allclose(data.dx_m, direct.dx_m) and np.allclose(data.dy_m, direct.dy_m)
    h = data.header
    assert h["format_version"] == FORMAT_VERSION and h["model"] == "elastica"
    assert h["scene_fingerprint"] == scene.fingerprint() and h["field_tesla"] == FIELD_T
    assert "created_utc" in h and h["n_designs"] == 64
    assert not (tmp_path / "b.npz.parts").exists()


def test_interrupted_run_resumes_and_skips_done_chunks(scene, tmp_path):
    out = tmp_path / "b.npz"
    assert (
        run_babble(scene, FIELD_T, out, step_deg=45.0, chunk_size=128, engine="serial", progress=None, max_chunks=2)
        is None
    )
    parts = sorted((tmp_path / "b.npz.parts").glob("chunk_*.npz"))
    assert len(parts) == 2 and not out.exists()
    seen = []
    data = run_babble(
        scene, FIELD_T, out, step_deg=45.0, chunk_size=128, engine="serial", progress=lambda d, t: seen.append(d)
    )
    assert seen[0] == 256 and seen[-1] == 512  # the first report already counts the two done chunks
    fresh = run_babble(
        scene, FIELD_T, tmp_path / "fresh.npz", step_deg=45.0, chunk_size=128, engine="serial", progress=None
    )
    assert np.array_equal(data.dx_m, fresh.dx_m) and np.array_equal(data.phi_rad, fresh.phi_rad)


def test_chunks_of_another_field_are_not_reused(scene, tmp_path):
    out = tmp_path / "b.npz"
    run_babble(scene, FIELD_T, out, step_deg=90.0, chunk_size=16, engine="serial", progress=None, max_chunks=1)
    seen = []
    data = run_babble(
        scene, 2 * FIELD_T, out, step_deg=90.0, chunk_size=16, engine="serial", progress=lambda d, t: seen.append(d)
    )
    assert seen[0] == 0 and data.field_tesla == 2 * FIELD_T


def test_file_round_trip_and_checks(scene, tmp_path):
    out = tmp_path / "b.npz"
    data = run_babble(scene, FIELD_T, out, step_deg=90.0, chunk_size=64, engine="serial", progress=None)
    back = BabbleDataset.load(out)
    assert np.array_equal(back.dx_m, data.dx_m) and back.header == data.header
    assert back.matches(scene, FIELD_T, "elastica") and not back.matches(scene, 0.004)
    assert load_or_run_babble(scene, FIELD_T, out, step_deg=90.0, engine="serial", progress=None).header == data.header
    # another format version must be refused, not misread
    with np.load(out) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays.pop("header")))
    header["format_version"] = FORMAT_VERSION + 1
    np.savez(tmp_path / "old.npz", header=np.array(json.dumps(header)), **arrays)
    with pytest.raises(BabbleError, match="format version"):
        BabbleDataset.load(tmp_path / "old.npz")
    (tmp_path / "junk.npz").write_text("not a dataset")
    with pytest.raises(BabbleError, match="rebuild"):
        BabbleDataset.load(tmp_path / "junk.npz")


def test_valid_excludes_failed_designs():
    data = BabbleDataset(
        phi_rad=np.zeros((3, 3)),
        dx_m=np.array([[0.0] * 3, [np.nan] * 3, [0.0] * 3]),
        dy_m=np.zeros((3, 3)),
        converged=np.array([True, True, False]),
        stable=np.array([True, True, True]),
    )
    assert data.valid.tolist() == [True, False, False]


def test_process_pool_equals_serial(scene, tmp_path):
    pool = run_babble(
        scene, FIELD_T, tmp_path / "p.npz", step_deg=60.0, chunk_size=54, engine="local", workers=2, progress=None
    )
    serial = run_babble(
        scene, FIELD_T, tmp_path / "s.npz", step_deg=60.0, chunk_size=54, engine="serial", progress=None
    )
    assert np.array_equal(pool.dx_m, serial.dx_m) and pool.header["engine"] == "local"


def test_dask_local_cluster_resumes_chunk_by_chunk_with_progress(scene, tmp_path):
    """A real LocalCluster (2 in-process workers): the same numbers as serial, a stopped run resumes."""
    out = tmp_path / "d.npz"
    designs = grid_designs(3, 90.0)[:12]
    kwargs = dict(phi_rad=designs, chunk_size=4, engine="dask", workers=2, dask_processes=False)
    assert run_babble(scene, FIELD_T, out, progress=None, max_chunks=1, **kwargs) is None
    assert len(list((tmp_path / "d.npz.parts").glob("chunk_*.npz"))) == 1
    seen = []
    data = run_babble(scene, FIELD_T, out, progress=lambda done, total: seen.append((done, total)), **kwargs)
    assert seen == [(4, 12), (8, 12), (12, 12)]  # the chunk on disk counted first, then one per chunk
    serial = get_model("elastica").solve_batch(scene, designs, FIELD_T)
    assert np.array_equal(data.phi_rad, designs) and np.allclose(data.dx_m, serial.dx_m)
    assert data.header["engine"] == "dask" and not (tmp_path / "d.npz.parts").exists()


def test_dask_scheduler_address_and_other_designs_never_reuse_chunks(scene, tmp_path):
    """A cluster given by its scheduler address (as a lab's); chunks of other designs are recomputed."""
    from dask.distributed import LocalCluster

    out = tmp_path / "a.npz"
    first = grid_designs(3, 90.0)[:8]
    assert (
        run_babble(scene, FIELD_T, out, phi_rad=first, chunk_size=4, engine="serial", progress=None, max_chunks=1)
        is None
    )
    assert (tmp_path / "a.npz.parts" / "chunk_00000.npz").exists()
    other = first + 0.1
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:
        data = run_babble(
            scene,
            FIELD_T,
            out,
            phi_rad=other,
            chunk_size=4,
            engine="dask",
            dask_address=cluster.scheduler_address,
            progress=None,
            header_extra={"sampling": "test"},
        )
    assert np.array_equal(data.phi_rad, other) and data.header["sampling"] == "test"
    assert np.allclose(data.dx_m, get_model("elastica").solve_batch(scene, other, FIELD_T).dx_m)


def test_unknown_engine(scene, tmp_path):
    with pytest.raises(ValueError, match="unknown engine"):
        run_babble(scene, FIELD_T, tmp_path / "d.npz", step_deg=90.0, engine="mpi", progress=None)


def test_cli_writes_a_dataset(tmp_path, capsys):
    out = tmp_path / "cli.npz"
    assert main(["--field-mt", "5", "--out", str(out), "--step-deg", "90", "--engine", "serial"]) == 0
    assert "64 designs" in capsys.readouterr().out
    assert BabbleDataset.load(out).field_tesla == pytest.approx(0.005)
