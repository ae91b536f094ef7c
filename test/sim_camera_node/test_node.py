"""The simulated plant and camera in-process: it follows the field and the design, and tells the truth."""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, MagneticField

from sim_camera_node.node import SimCameraNode
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene
from tentacle_core.vision.segmentation import DeflectionMeter, SegmentationConfig
from tentacle_msgs.msg import SegmentDeflections, TentacleDesign, TentacleShape
from tentacle_ros.conversions import msg_to_image
from tentacle_ros.qos import LATCHED, SENSOR

SCENE = load_scene()


@pytest.fixture
def graph(request, ros):
    """The sim camera and a probe node on the shared ``ros`` fixture (test/conftest.py). The camera
    spins on an executor of its own, one thread, as ``spin_node`` spins it in the lab: on the
    multi-threaded one its render timer (always ready on a loaded machine) kept its design
    subscription, in the same callback group, from ever running."""
    params = [Parameter("rate_hz", value=30.0), Parameter("width_px", value=1280), Parameter("height_px", value=1024)]
    node = ros.add(
        SimCameraNode(context=ros.context, parameter_overrides=params + getattr(request, "param", [])),
        single_threaded=True,
    )
    probe = ros.node("sim_probe")
    return ros, node, probe


def _wait(ros, inbox, n=1, timeout_s=20.0, where=lambda m: True):
    """Spin until ``n`` messages matching ``where`` arrived (a deadline, not a count of spins)."""
    if not ros.spin_until(lambda: len([m for m in inbox if where(m)]) >= n, timeout_s):
        raise AssertionError("nothing arrived")
    return [m for m in inbox if where(m)][-1]


@pytest.mark.parametrize("graph", [[Parameter("phi_deg", value=[90.0, 90.0, 90.0])]], indirect=True)
def test_follows_the_field_and_tells_the_truth(graph):
    ros, node, probe = graph
    images, infos, truths, shapes = [], [], [], []
    probe.create_subscription(Image, "/camera/image_raw", images.append, SENSOR)
    probe.create_subscription(CameraInfo, "/camera/camera_info", infos.append, SENSOR)
    probe.create_subscription(SegmentDeflections, "/sim_camera/ground_truth", truths.append, 10)
    probe.create_subscription(TentacleShape, "/sim_camera/shape", shapes.append, 10)
    field_pub = probe.create_publisher(MagneticField, "/coil_driver/field", 10)
    reference = msg_to_image(_wait(ros, images))
    assert reference.shape == (1024, 1280, 3)
    assert _wait(ros, infos).k[0] > 0
    np.testing.assert_allclose(_wait(ros, truths).dx, 0.0, atol=1e-9)
    field = MagneticField()
    field.magnetic_field.y = -0.005  # +5 mT along -y
    for _ in range(20):
        field_pub.publish(field)
        ros.spin_until(lambda: False, timeout_s=0.02)
    truth = _wait(ros, truths, where=lambda m: m.dx[0] < -1e-4)
    expected = get_model("elastica").solve(SCENE, np.radians([90.0] * 3), 0.005)
    np.testing.assert_allclose(truth.dx, expected.dx_m, atol=1e-7)
    assert truth.valid and truth.source == "ground_truth"
    shape = _wait(ros, shapes, where=lambda m: abs(m.field_tesla - 0.005) < 1e-9)
    np.testing.assert_allclose(shape.phi, np.radians([90.0] * 3))
    # the frame shows the bent tentacle: the vision measures the truth
    n_before = len(images)
    bent = msg_to_image(_wait(ros, images, n=n_before + 2))
    meter = DeflectionMeter(SegmentationConfig.from_scene(SCENE), px_per_m=20000.0)
    assert meter.capture_reference(reference).valid
    measured = meter.measure(bent)
    assert measured.valid, measured.status
    np.testing.assert_allclose(measured.dx_m, expected.dx_m, atol=1e-4)


def test_takes_the_latched_design(graph):
    ros, node, probe = graph
    truths = []
    probe.create_subscription(SegmentDeflections, "/sim_camera/ground_truth", truths.append, 10)
    latched = LATCHED
    design_pub = probe.create_publisher(TentacleDesign, "/tentacle_design/current_design", latched)
    assert "no design" in _wait(ros, truths).status
    design = TentacleDesign()
    design.phi = list(np.radians([0.0, 90.0, 270.0]))
    design_pub.publish(design)
    truth = _wait(ros, truths, where=lambda m: "no design" not in m.status)
    np.testing.assert_allclose(truth.dx, 0.0, atol=1e-12)  # still no field


REALITY_GAP = [
    Parameter("phi_deg", value=[90.0, 90.0, 90.0]),
    Parameter("model", value="shooting"),
    Parameter("remanence_scale", value=0.78),
    Parameter("modulus_scale", value=1.1),
    Parameter("twist_deg", value=15.0),
    Parameter("field_gain", value=0.95),
    Parameter("angle_error_deg", value=1.0),
    Parameter("segment_length_mean_m", value=0.0074),
    Parameter("segment_length_sigma_m", value=0.00043),
    Parameter("initial_field_tesla", value=0.005),
]


@pytest.mark.parametrize("graph", [REALITY_GAP], indirect=True)
def test_the_plant_is_not_its_design(graph):
    ros, node, probe = graph
    truths, shapes = [], []
    probe.create_subscription(SegmentDeflections, "/sim_camera/ground_truth", truths.append, 10)
    probe.create_subscription(TentacleShape, "/sim_camera/shape", shapes.append, 10)
    truth = _wait(ros, truths)
    designed = get_model("elastica").solve(SCENE, np.radians([90.0] * 3), 0.005)
    ratio = np.asarray(truth.dx) / designed.dx_m
    assert truth.valid and np.all((ratio > 0.6) & (ratio < 0.9))  # weaker, stiffer, twisted: 25-40 % less
    shape = _wait(ros, shapes)
    assert shape.model == "plant:shooting"
    np.testing.assert_allclose(shape.phi, np.radians([90.0] * 3))  # the design it was asked to make
