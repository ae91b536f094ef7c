"""Camera frames across processes under best effort (config/fastdds.xml makes them arrive)."""

import os
import subprocess
import sys

import pytest
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from tentacle_ros.dds import FASTDDS_PROFILE

PUBLISHER = r"""
import sys, time
import numpy as np
from tentacle_ros.dds import configure_environment
configure_environment()
import rclpy
from rclpy.qos import qos_profile_sensor_data
from tentacle_ros.conversions import image_to_msg
from sensor_msgs.msg import Image
width, height, n = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
rclpy.init()
node = rclpy.create_node("frame_publisher")
pub = node.create_publisher(Image, "/transport_test/image_raw", qos_profile_sensor_data)
frame = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
deadline = time.time() + 20.0
while pub.get_subscription_count() == 0 and time.time() < deadline:
    time.sleep(0.05)
time.sleep(0.5)
for i in range(n):
    msg = image_to_msg(frame, "bgr8", frame_id=str(i))
    pub.publish(msg)
    time.sleep(0.05)  # 20 Hz
time.sleep(0.5)
node.destroy_node()
rclpy.shutdown()
"""


def test_profile_is_applied():
    assert os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE") == str(FASTDDS_PROFILE)
    assert FASTDDS_PROFILE.is_file()


@pytest.mark.parametrize("width,height", [(1280, 720)])
def test_best_effort_frames_arrive_across_processes(ros, width, height):
    n_frames = 40
    node = ros.node("frame_subscriber")
    received = []
    node.create_subscription(
        Image, "/transport_test/image_raw", lambda m: received.append(m.header.frame_id), qos_profile_sensor_data
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, str(width), str(height), str(n_frames)],
        env=dict(os.environ),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        ros.spin_until(lambda: proc.poll() is not None, timeout_s=40.0)
        ros.spin_until(lambda: len(set(received)) >= n_frames, timeout_s=1.0)  # frames still in flight
    finally:
        if proc.poll() is None:
            proc.kill()
        output = proc.communicate()[0].decode(errors="replace")
    assert proc.returncode == 0, output
    assert len(set(received)) >= 0.9 * n_frames, f"{len(set(received))} of {n_frames} frames arrived"


def test_the_profile_loads_and_service_replies_wait_for_their_client():
    """Fast DDS parses the shipped profile without an error (one bad tag drops the whole file, with its
    transports), and the reply writers of services and actions (the profile named "service") wait
    seconds, not the default 100 ms, for a client's reply reader to match before dropping a reply."""
    import xml.etree.ElementTree as ET

    ns = {"dds": "http://www.eprosima.com"}
    root = ET.parse(FASTDDS_PROFILE).getroot()
    service = root.find(".//dds:data_writer[@profile_name='service']", ns)
    assert service is not None
    blocking = service.find("dds:qos/dds:reliability/dds:max_blocking_time", ns)
    assert blocking is not None
    seconds = float(blocking.findtext("dds:sec", "0", ns)) + 1e-9 * float(blocking.findtext("dds:nanosec", "0", ns))
    assert seconds >= 1.0
    script = "import rclpy; rclpy.init(); rclpy.create_node('profile_check'); rclpy.shutdown()"
    env = {**os.environ, "FASTDDS_DEFAULT_PROFILES_FILE": str(FASTDDS_PROFILE)}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "XMLPARSER" not in out.stdout + out.stderr, out.stderr[-2000:]
