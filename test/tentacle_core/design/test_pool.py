"""The design pool: concurrent single-shape requests gathered into batches, each answered as alone."""

import threading
import time

import numpy as np
import pytest

from pool_probe import hold_until
from tentacle_core.design.inverse import DesignRequestError, DesignSolver, load_design_config
from tentacle_core.design.multishape import design_one_shape
from tentacle_core.design.pool import DesignPool, DesignPoolClosed, _describe
from tentacle_core.physics import get_model
from tentacle_core.physics.field import FieldVector
from tentacle_core.scene import load_scene

FIELD_T = 0.005


@pytest.fixture(scope="module")
def solver_and_cache(tmp_path_factory):
    config = load_design_config()
    config["babble"]["engine"] = "serial"
    cache = tmp_path_factory.mktemp("cache")
    return DesignSolver.load_or_build(load_scene(), FIELD_T, cache, config=config), cache


def test_concurrent_requests_are_gathered_and_each_answered_as_alone(solver_and_cache):
    solver, cache = solver_and_cache
    rng = np.random.default_rng(5)
    targets = get_model("elastica").solve_batch(solver.scene, rng.uniform(0.0, 2 * np.pi, (6, 3)), FIELD_T).dx_m
    fields = [FieldVector(FIELD_T, 0.0), FieldVector(-FIELD_T, 0.0), FieldVector(FIELD_T, 0.4)] * 2
    pool = DesignPool(solver, cache, workers=1, max_batch=8)  # one worker: the others must queue and batch
    answers: dict[int, object] = {}
    try:

        def ask(i: int) -> None:
            try:
                answers[i] = pool.run(design_one_shape, list(targets[i]), fields[i], "auto", i % 3 != 2)
            except DesignRequestError as exc:
                answers[i] = exc

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(6)]
        bad = threading.Thread(target=lambda: answers.__setitem__(6, _bad(pool)))
        for t in [*threads, bad]:
            t.start()
        for t in [*threads, bad]:
            t.join(timeout=300)
    finally:
        pool.close()
    assert sorted(answers) == list(range(7)), "a request was lost"
    assert isinstance(answers[6], DesignRequestError) and "3 desired deflections" in str(answers[6])
    for i in range(6):
        alone = design_one_shape(solver, list(targets[i]), fields[i], "auto", i % 3 != 2)
        got = answers[i]
        assert not isinstance(got, Exception), got
        np.testing.assert_allclose(got.phi_rad, alone.phi_rad, atol=1e-12)
        np.testing.assert_allclose(got.verified_dx_m, alone.verified_dx_m, atol=1e-15)
        assert got.message == alone.message
    with pytest.raises(DesignPoolClosed):
        pool.run(design_one_shape, list(targets[0]), fields[0], "auto", True)


def _bad(pool: DesignPool) -> object:
    try:
        return pool.run(design_one_shape, [1e-3, 2e-3], FieldVector(FIELD_T, 0.0), "auto", True)
    except DesignRequestError as exc:
        return exc


def test_one_client_at_a_time_is_served_by_the_same_worker(solver_and_cache):
    """The lowest-numbered free worker takes a request: a lone client's requests find warm caches."""
    solver, cache = solver_and_cache
    pool = DesignPool(solver, cache, workers=2)
    try:
        pids = {pool.run(_describe)["pid"] for _ in range(6)}
        seen: dict[str, int] = {}
        release = cache / "release"

        def busy() -> None:  # the first worker is held: the next request must go to the other one
            seen["held"] = pool.run(hold_until, str(release))["pid"]

        held = threading.Thread(target=busy)
        held.start()
        deadline = time.monotonic() + 60
        while not (cache / "started").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        seen["meanwhile"] = pool.run(_describe)["pid"]
        release.touch()
        held.join(timeout=60)
    finally:
        pool.close()
    assert len(pids) == 1, "one request at a time went to more than one worker"
    assert pids == {seen["held"]} and seen["meanwhile"] != seen["held"]
