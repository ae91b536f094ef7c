"""The `tentacle_design` node: an rclpy context per test, the solver cached once per module."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
import yaml
from rclpy.parameter import Parameter

from tentacle_core.design.inverse import load_design_config
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene
from tentacle_design_node.node import TentacleDesignNode
from tentacle_msgs.msg import TentacleDesign
from tentacle_msgs.srv import DesignTentacle, PredictShape
from tentacle_ros.qos import LATCHED

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def solver_files(tmp_path_factory):
    """A cache folder and a small training config, shared by the module (built by the first test)."""
    folder = tmp_path_factory.mktemp("design")
    config = load_design_config()
    # a tiny, quick surrogate (seconds): the physics refinement does the accuracy
    config["surrogate"].update(hidden=[32, 32], epochs=60, threads=1)
    config["babble"]["engine"] = "serial"  # a process pool's start-up costs more than the 13,824 solves
    config_file = folder / "design.yaml"
    config_file.write_text(yaml.safe_dump(config))
    return folder / "cache", config_file


def start_lab(ros, solver_files, design_workers: int):
    cache_dir, config_file = solver_files
    node = ros.add(
        TentacleDesignNode(
            context=ros.context,
            parameter_overrides=[
                Parameter("cache_dir", value=str(cache_dir)),
                Parameter("design_config_file", value=str(config_file)),
                Parameter("design_workers", value=design_workers),
            ],
        ),
        events=True,
    )
    client_node = ros.node("design_test_client")
    ros.spin_in_background()
    ready = ros.spin_until(lambda: node.solver is not None or bool(node.solver_error), timeout_s=600.0)
    assert ready and node.solver is not None, node.solver_error or "solver not ready"
    return node, client_node


@pytest.fixture
def lab(ros, solver_files):
    """The node designing in its own process (worker processes cost seconds to start in every test)."""
    return start_lab(ros, solver_files, design_workers=0)


@pytest.fixture
def lab_with_workers(ros, solver_files):
    """The node with two design worker processes, up and loaded."""
    node, client_node = start_lab(ros, solver_files, design_workers=2)
    assert ros.spin_until(lambda: node.pool is not None, timeout_s=300.0), "design workers did not start"
    return node, client_node


def call(client_node, srv_type, name, request, timeout_s=60.0):
    client = client_node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=60.0), f"{name} not available"  # discovery is slow under load
    future = client.call_async(request)
    event = threading.Event()
    future.add_done_callback(lambda _f: event.set())
    assert event.wait(timeout_s), f"{name}: no answer within {timeout_s} s"
    client_node.destroy_client(client)
    return future.result()


def test_predict_with_physics_and_surrogate(lab):
    node, client = lab
    phi = [math.radians(a) for a in (60.0, 120.0, 90.0)]
    truth = get_model("elastica").solve(load_scene(), phi, 0.005)
    by_physics = call(
        client,
        PredictShape,
        "/tentacle_design/predict",
        PredictShape.Request(phi=phi, field_tesla=0.005, model="elastica"),
    )
    assert by_physics.success and by_physics.model == "elastica"
    np.testing.assert_allclose(by_physics.dx, truth.dx_m, rtol=1e-9)
    assert len(by_physics.centreline_x) == len(truth.s_m)
    by_surrogate = call(
        client, PredictShape, "/tentacle_design/predict", PredictShape.Request(phi=phi, field_tesla=0.005)
    )
    assert by_surrogate.success and by_surrogate.model == "surrogate"
    assert np.max(np.abs(np.subtract(by_surrogate.dx, truth.dx_m))) < 0.1 * np.max(np.abs(truth.dx_m))


def test_design_reachable_target_is_verified_and_latched(lab):
    node, client = lab
    phi_true = [math.radians(a) for a in (50.0, 130.0, 80.0)]
    target = get_model("elastica").solve(load_scene(), phi_true, 0.005).dx_m
    response = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(desired_dx=list(target), field_tesla=0.0, publish=True),
    )
    assert response.success, response.message
    assert response.feasible and response.stable
    assert response.verified_by == "elastica"
    verified = get_model("elastica").solve(load_scene(), list(response.phi), 0.005).dx_m
    np.testing.assert_allclose(response.verified_dx, verified, atol=1e-9)  # the response tells the truth
    assert np.sum(np.abs(verified - target)) / np.sum(np.abs(target)) < 0.01
    assert len(response.grid_phi) == 3 and len(response.grid_predicted_dx) == 3

    # a late joiner receives the latched design
    latched: list[TentacleDesign] = []
    qos = LATCHED
    client.create_subscription(TentacleDesign, "/tentacle_design/current_design", latched.append, qos)
    import time

    t0 = time.monotonic()
    while not latched and time.monotonic() - t0 < 10.0:
        time.sleep(0.05)
    assert latched and np.allclose(latched[0].phi, response.phi)
    assert latched[0].field_tesla == pytest.approx(0.005)


@pytest.mark.parametrize(
    "desired, field, method, expected",
    [
        ([0.001, 0.002], 0.0, "", "segment"),
        ([0.001, float("nan"), 0.0], 0.0, "", "nan"),
        ([0.001, float("inf"), 0.0], 0.0, "", "inf"),
        ([0.001, 0.002, 0.003], 0.05, "", "outside"),
        ([0.001, 0.002, 0.003], 0.0, "telepathy", "method"),
        ([1.0, 1.0, 1.0], 0.0, "", "reach"),
    ],
)
def test_bad_requests_are_refused_and_node_keeps_serving(lab, desired, field, method, expected):
    node, client = lab
    response = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(desired_dx=desired, field_tesla=field, method=method),
    )
    assert not response.success
    assert expected in response.message.lower(), response.message
    again = call(
        client,
        PredictShape,
        "/tentacle_design/predict",
        PredictShape.Request(phi=[1.0, 2.0, 3.0], field_tesla=0.005, model="elastica"),
    )
    assert again.success


def test_predict_is_not_blocked_by_concurrent_designs(lab):
    node, client = lab
    target = get_model("elastica").solve(load_scene(), [1.2, 2.0, 1.0], 0.005).dx_m
    results: list[bool] = []

    def design():
        r = call(client, DesignTentacle, "/tentacle_design/design", DesignTentacle.Request(desired_dx=list(target)))
        results.append(r.success)

    threads = [threading.Thread(target=design) for _ in range(3)]
    for t in threads:
        t.start()
    predictions = [
        call(
            client,
            PredictShape,
            "/tentacle_design/predict",
            PredictShape.Request(phi=[1.0, 2.0, 3.0], field_tesla=0.005),
        )
        for _ in range(20)
    ]
    for t in threads:
        t.join(timeout=120)
    assert all(p.success for p in predictions)
    assert results == [True, True, True]


def test_concurrent_designs_from_several_clients_are_each_answered_correctly(ros, lab_with_workers):
    """Four clients, four requests each, all in flight at once: every call answered, each answer the one
    the solver gives that request alone (the workers never mix requests up)."""
    from tentacle_core.design.multishape import design_one_shape
    from tentacle_core.physics.field import FieldVector

    node, _ = lab_with_workers
    scene = load_scene()
    rng = np.random.default_rng(7)
    targets = get_model("elastica").solve_batch(scene, rng.uniform(0.0, 2.0 * math.pi, (16, 3)), 0.005).dx_m
    clients = [ros.node(f"design_load_client_{i}") for i in range(4)]
    answers: dict[int, DesignTentacle.Response] = {}

    def one_client(index: int) -> None:
        for j in range(index, len(targets), len(clients)):
            answers[j] = call(
                clients[index],
                DesignTentacle,
                "/tentacle_design/design",
                DesignTentacle.Request(desired_dx=[float(v) for v in targets[j]]),
                timeout_s=120.0,
            )

    threads = [threading.Thread(target=one_client, args=(i,)) for i in range(len(clients))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert sorted(answers) == list(range(len(targets))), "a call was lost"
    for j, answer in answers.items():
        alone = design_one_shape(node.solver, [float(v) for v in targets[j]], FieldVector(0.005, 0.0))
        assert answer.success, answer.message
        assert answer.feasible == alone.feasible, (j, answer.message, alone.message)
        np.testing.assert_allclose(answer.phi, alone.phi_rad, atol=1e-9, err_msg=f"request {j}")
        np.testing.assert_allclose(answer.verified_dx, alone.verified_dx_m, atol=1e-12, err_msg=f"request {j}")
    assert len({tuple(np.round(a.phi, 9)) for a in answers.values()}) == len(targets)  # each its own answer


def test_predict_at_a_field_angle_by_physics_and_surrogate(lab):
    node, client = lab
    phi, angle = [0.3, 1.9, 3.6], math.radians(35.0)
    from tentacle_core.physics.field import FieldVector

    truth = get_model("elastica").solve(load_scene(), phi, FieldVector(0.005, angle))
    for model in ("elastica", ""):
        answer = call(
            client,
            PredictShape,
            "/tentacle_design/predict",
            PredictShape.Request(phi=phi, field_tesla=0.005, field_angle_rad=angle, model=model),
        )
        assert answer.success, answer.message
        np.testing.assert_allclose(answer.dx, truth.dx_m, atol=1e-9 if model else 0.1 * np.max(np.abs(truth.dx_m)))


def test_multishape_design_at_plus_and_minus_5_mT_is_verified_and_latched(lab):
    node, client = lab
    scene, phi_true = load_scene(), [1.0, 2.0, 4.0]
    fields = [0.005, -0.005]
    desired = [get_model("elastica").solve(scene, phi_true, b).dx_m for b in fields]
    response = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(desired_dx=list(np.concatenate(desired)), field_tesla_per_shape=fields, publish=True),
    )
    assert response.success and response.feasible and response.n_shapes == 2, response.message
    assert len(response.verified_dx) == 6 and len(response.error_max_per_shape) == 2
    assert response.limiting_shape == -1 and response.path_stable, response.path_message
    assert response.robust  # the least sensitive of the designs that reach both shapes, unless asked otherwise
    nearest = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(desired_dx=list(np.concatenate(desired)), field_tesla_per_shape=fields, no_robust=True),
    )
    assert nearest.success and not nearest.robust, nearest.message
    for j, b in enumerate(fields):  # the response tells the truth at each field
        check = get_model("elastica").solve(scene, list(response.phi), b).dx_m
        np.testing.assert_allclose(response.verified_dx[3 * j : 3 * j + 3], check, atol=1e-9)
        assert np.sum(np.abs(check - desired[j])) / np.sum(np.abs(desired[j])) < 0.02
    latched: list[TentacleDesign] = []
    client.create_subscription(TentacleDesign, "/tentacle_design/current_design", latched.append, LATCHED)
    assert node is not None
    import time

    t0 = time.monotonic()
    while not (latched and len(latched[-1].field_tesla_per_shape)) and time.monotonic() - t0 < 10.0:
        time.sleep(0.05)
    assert list(latched[-1].field_tesla_per_shape) == fields and len(latched[-1].verified_dx_per_shape) == 6


@pytest.mark.parametrize(
    "desired, fields, angles, method, expected",
    [
        ([0.001, 0.002, 0.003], [0.005, -0.005], [], "", "need 2 x 3"),
        ([0.001, 0.002, 0.003] * 2, [0.005, 0.05], [], "", "outside"),
        ([0.001, 0.002, 0.003] * 2, [0.005, -0.005], [0.0], "", "one per shape"),
        ([0.001, 0.002, 0.003] * 2, [0.005, float("nan")], [], "", "finite"),
        ([0.001, 0.002, 0.003] * 2, [0.005, -0.005], [], "paper_baseline", "designs one shape"),
    ],
)
def test_bad_multishape_requests_are_refused(lab, desired, fields, angles, method, expected):
    node, client = lab
    response = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(
            desired_dx=desired, field_tesla_per_shape=fields, field_angle_rad_per_shape=angles, method=method
        ),
    )
    assert not response.success and expected in response.message, response.message


def test_single_design_at_a_field_angle_is_the_one_axis_design_turned(lab):
    node, client = lab
    from tentacle_core.physics.field import FieldVector

    field = FieldVector(0.005, math.radians(60.0))
    target = get_model("elastica").solve(load_scene(), [0.9, 2.2, 3.9], field).dx_m
    response = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(desired_dx=list(target), field_tesla=0.005, field_angle_rad=field.angle_rad),
    )
    assert response.success and response.feasible and response.n_shapes == 1, response.message
    check = get_model("elastica").solve(load_scene(), list(response.phi), field).dx_m
    np.testing.assert_allclose(response.verified_dx, check, atol=1e-9)
    assert np.max(np.abs(check - target)) <= 5e-5 and "turned" in response.message


def test_design_at_fem3d_fidelity_through_the_service(lab):
    """method "fem3d": designed on the multi-fidelity model, which the response names; a field without
    fem3d data is refused with the reason, and the node keeps serving."""
    _, client = lab
    from tentacle_core.physics.dataset import BabbleDataset
    from tentacle_core.physics.multifidelity import dataset_path, training_split

    data = BabbleDataset.load(dataset_path(load_scene(), 0.005))
    target = data.dx_m[training_split(data)[1]][0]  # a shape fem3d makes (a held-out design)
    response = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(desired_dx=list(target), field_tesla=0.0, method="fem3d"),
    )
    assert response.success and response.feasible, response.message
    assert response.verified_by == "multifidelity" and "predicted fem3d error" in response.message
    np.testing.assert_allclose(
        response.verified_dx, get_model("multifidelity").solve(load_scene(), list(response.phi), 0.005).dx_m, atol=1e-9
    )
    refused = call(
        client,
        DesignTentacle,
        "/tentacle_design/design",
        DesignTentacle.Request(desired_dx=list(target), field_tesla=0.004, method="fem3d"),
    )
    assert not refused.success and "no fem3d data" in refused.message


def test_design_reports_its_expected_error_and_no_robust_returns_the_nearest(lab):
    """Issue 23's example request: several exact designs; the default is the least sensitive."""
    node, client = lab
    desired = [-0.479e-3, -1.474e-3, 1.424e-3]
    responses = {
        flag: call(
            client,
            DesignTentacle,
            "/tentacle_design/design",
            DesignTentacle.Request(desired_dx=desired, field_tesla=0.005, no_robust=flag),
        )
        for flag in (False, True)
    }
    robust, nearest = responses[False], responses[True]
    assert robust.success and robust.feasible and nearest.success and nearest.feasible
    assert robust.robust and not nearest.robust
    for r in (robust, nearest):
        assert r.expected_method == "linear"
        assert 0.0 < r.expected_raw_mape_p50 < r.expected_raw_mape_p90 < 1.0
        assert len(r.expected_dx_sigma_m) == 3 and all(s > 0 for s in r.expected_dx_sigma_m)
        assert list(r.expected_raw_mape_p50_per_shape) == pytest.approx([r.expected_raw_mape_p50])
    n_alt = len(robust.alternative_phi) // 3
    assert n_alt >= 3 and len(robust.alternative_expected_raw_mape_p50) == n_alt
    assert robust.expected_raw_mape_p50 <= 1.1 * min(robust.alternative_expected_raw_mape_p50)
    assert robust.expected_raw_mape_p50 <= nearest.expected_raw_mape_p50 * 1.001
    assert "expected on made tentacles" in robust.message
