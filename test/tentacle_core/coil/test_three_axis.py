"""The three-axis coil of config/coil_3axis.yaml: vector goals, per-axis and total limits, the sim's truth."""

import math

import numpy as np
import pytest

from tentacle_core.coil.backends import create_backend
from tentacle_core.coil.controller import SUCCEEDED, CoilController
from tentacle_core.coil.helmholtz import CONFIG_DIR, load_coil_config
from tentacle_core.coil.limits import CoilLimits, GoalRejected, validate_goal

CONFIG = load_coil_config(CONFIG_DIR / "coil_3axis.yaml")
LIMITS = CoilLimits.from_config(CONFIG)
DT = 0.01


def in_plane(magnitude_tesla, angle_deg):
    """The contract: the in-plane field at an angle counter-clockwise from -y (90 deg points along +x)."""
    a = math.radians(angle_deg)
    return [magnitude_tesla * math.sin(a), -magnitude_tesla * math.cos(a), 0.0]


class Clock:
    t = 50.0

    def __call__(self):
        return self.t


@pytest.fixture
def rig():
    clock = Clock()
    backend = create_backend("sim", CONFIG)
    controller = CoilController(CONFIG, backend, clock=clock)
    controller.activate()
    return controller, backend, clock


def run_goal(controller, clock, vectors, dwell=0.2, limit_s=30.0):
    flat = [x for v in vectors for x in v]
    run = controller.start(controller.reserve([], dwell, 0.0, flat))
    samples = []
    t_end = clock.t + limit_s
    while not run.done and clock.t < t_end:
        clock.t += DT
        controller.step()
        samples.append((run.index, run.settled, controller.backend.true_field_vector_tesla.copy()))
    return run, samples


def test_the_config_reads_three_axes_with_their_constants():
    assert CONFIG.axis_names == ("x", "y", "z")
    a = CONFIG.calibration_matrix()
    np.testing.assert_allclose(np.abs(a).max(axis=0), [0.542e-3, 1.07e-3, 0.633e-3])
    assert a[1, 1] < 0  # y: a positive current points the field along -y (docs/contract.md)
    assert [x.max_current_a for x in LIMITS.axes] == [41.0, 21.0, 35.0] and LIMITS.max_field_tesla == 0.022


def test_vector_ramps_reach_every_setpoint_within_one_percent_of_the_true_field(rig):
    """Judged on the sim's own truth (Biot–Savart over the tentacle, pairs tilted as built), not A @ I."""
    controller, backend, clock = rig
    vectors = [in_plane(0.010, 0.0), in_plane(0.015, 90.0), in_plane(0.005, 225.0), [0.004, -0.012, 0.009]]
    run, samples = run_goal(controller, clock, vectors, dwell=0.2)
    assert run.phase == SUCCEEDED, run.message
    for i, target in enumerate(vectors):
        settled = [b for index, ok, b in samples if index == i and ok][-10:]
        assert settled, f"setpoint {i} never settled"
        errors = [np.linalg.norm(b - target) / np.linalg.norm(target) for b in settled]
        assert max(errors) < 0.01, (i, errors)
        assert max(errors) > 1e-4  # the truth is not the driver's own model: the tilt shows
    snap = controller.snapshot()
    np.testing.assert_allclose(snap.field_vector_tesla, vectors[-1], atol=2e-5)
    assert len(snap.currents_a) == 3 and snap.total_power_w > 0.0


def test_the_scalar_goal_means_the_field_along_minus_y(rig):
    controller, backend, clock = rig
    run = controller.start(controller.reserve([0.006], 0.1, 0.0))
    while not run.done:
        clock.t += DT
        controller.step()
    assert run.phase == SUCCEEDED
    np.testing.assert_allclose(backend.true_field_vector_tesla, [0.0, -0.006, 0.0], atol=0.006 * 0.01)


def check(vectors, dwell=0.1, rate=0.0, **kw):
    return validate_goal([], dwell, rate, LIMITS, CONFIG, setpoint_vectors_tesla=[x for v in vectors for x in v], **kw)


def test_per_axis_and_total_limits():
    check([[0.0, -0.022, 0.0]])  # 22 mT on y alone: fine
    with pytest.raises(GoalRejected, match=r"\|B\| = 22.52 mT exceeds the field limit of ±22 mT"):
        check([[0.013, -0.013, 0.013]])
    # 22 mT along x needs 40.6 A (< 41 A) but 1019 W in the hot winding: fine alone...
    check([[0.022, 0.0, 0.0]], dwell=0.0)
    # ... and in a tighter power budget it is the total power that refuses it
    from dataclasses import replace

    tight = replace(LIMITS, max_total_power_w=900.0)
    with pytest.raises(GoalRejected, match="total power limit of 900 W"):
        validate_goal([], 0.1, 0.0, tight, CONFIG, setpoint_vectors_tesla=[0.022, 0.0, 0.0])
    lower = replace(LIMITS, axes=(replace(LIMITS.axes[0], max_field_tesla=0.010), *LIMITS.axes[1:]))
    with pytest.raises(GoalRejected, match="axis x would make 15 mT, beyond its field limit of ±10 mT"):
        validate_goal([], 0.1, 0.0, lower, CONFIG, setpoint_vectors_tesla=in_plane(0.015, 90.0))


def test_the_thermal_plan_covers_every_axis():
    """22 mT along x may be held for ~586 s from cold (settles at 116 degC): with the 300 s hold, dwell 200 s is fine."""
    check([[0.022, 0.0, 0.0]], dwell=200.0)
    with pytest.raises(GoalRejected, match="would heat axis x"):
        check([[0.022, 0.0, 0.0]], dwell=400.0)
    with pytest.raises(GoalRejected, match="would heat axis z"):
        check([[0.0, 0.0, 0.022]], dwell=100.0, temperatures_c=[25.0, 25.0, 70.0])
    check([[0.0, -0.022, 0.0]], dwell=3000.0)  # y is continuous-rated at 22 mT (74 degC)
