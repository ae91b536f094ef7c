"""camera_node: frames from a folder, a video file and pylon's camera emulator, with camera_info.

The frames are rendered tentacles (tentacle_core.sim.render) written to disk; what arrives over
DDS is compared with what was written, pixel for pixel.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image

from camera_node.node import CameraNode
from tentacle_core.scene import load_scene
from tentacle_core.sim.render import Appearance, CameraConfig, arc_centreline, render_frame
from tentacle_core.vision.camera_info import CameraInfo as CameraInfoData
from tentacle_core.vision.camera_info import write_camera_info
from tentacle_ros.conversions import msg_to_image
from tentacle_ros.qos import SENSOR

pytestmark = pytest.mark.ros
BIN = Path(sys.executable).parent


def render(folder: Path, n: int, width=640, height=512, colour=True) -> list[np.ndarray]:
    """``n`` rendered tentacles bending more and more, as frame_000.png, frame_001.png, ..."""
    folder.mkdir(parents=True, exist_ok=True)
    scene, rng = load_scene(), np.random.default_rng(0)
    camera = CameraConfig(width, height, px_per_m=10000.0)
    frames = []
    for i in range(n):
        s, xy = arc_centreline(scene.length_m, 5.0 * i)
        image, _ = render_frame(scene, s, xy, camera, Appearance(colour=colour), rng)
        cv2.imwrite(str(folder / f"frame_{i:03d}.png"), image)
        frames.append(image)
    return frames


def info_file(tmp_path: Path, width=640, height=512) -> Path:
    info = CameraInfoData(width, height, (2000.0, 0.0, 319.5, 0.0, 2000.0, 255.5, 0.0, 0.0, 1.0), (-0.1, 0.01, 0, 0, 0))
    path = tmp_path / "lens.yaml"
    write_camera_info(path, info)
    return path


class Listener:
    def __init__(self, ros):
        self.images, self.infos, self.diagnostics = [], [], []
        node = ros.node("camera_listener")
        node.create_subscription(Image, "/camera/image_raw", self.images.append, SENSOR)
        node.create_subscription(CameraInfo, "/camera/camera_info", self.infos.append, SENSOR)
        node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)

    def camera_status(self):
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name.startswith("camera:"):
                    return status, {kv.key: kv.value for kv in status.values}
        return None, {}


def camera(ros, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return ros.add(CameraNode(context=ros.context, parameter_overrides=overrides))


def test_folder_frames_in_name_order_with_camera_info(ros, tmp_path):
    frames = render(tmp_path / "frames", 4)
    listener = Listener(ros)
    camera(
        ros,
        source=str(tmp_path / "frames"),
        fps=20.0,
        loop=False,
        camera_info_file=str(info_file(tmp_path)),
        frame_id="lab_camera",
    )
    assert ros.spin_until(lambda: len(listener.images) >= 4 and len(listener.infos) >= 4, 30.0)
    received = [msg_to_image(m) for m in listener.images[:4]]
    for got, sent in zip(received, frames):
        assert got.shape == sent.shape and np.array_equal(got, sent)  # lossless, in name order
    first = listener.images[0]
    assert first.encoding == "bgr8" and first.header.frame_id == "lab_camera"
    info = listener.infos[0]
    assert info.width == 640 and info.height == 512 and info.k[0] == 2000.0 and info.d[0] == -0.1
    assert info.header.stamp == first.header.stamp
    assert ros.spin_until(lambda: listener.camera_status()[1].get("frames_published") == "4", 10.0)
    status, values = listener.camera_status()
    assert "end of the source" in status.message and values["camera_info"].startswith("from ")


def test_mono_conversion_and_uncalibrated_camera_info(ros, tmp_path):
    frames = render(tmp_path / "frames", 2)
    listener = Listener(ros)
    camera(ros, source=str(tmp_path / "frames"), fps=30.0, encoding="mono8")
    assert ros.spin_until(lambda: len(listener.images) >= 3 and listener.infos, 30.0)
    assert listener.images[0].encoding == "mono8"
    assert np.array_equal(msg_to_image(listener.images[0]), cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY))
    assert list(listener.infos[0].k) == [0.0] * 9  # the ROS convention for an uncalibrated camera
    assert ros.spin_until(lambda: listener.camera_status()[0] is not None, 10.0)
    assert "uncalibrated" in listener.camera_status()[0].message


def test_video_file_plays_every_frame_once(ros, tmp_path):
    frames = render(tmp_path / "frames", 5, 320, 256)
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 256))
    for frame in frames:
        writer.write(frame)
    writer.release()
    listener = Listener(ros)
    camera(ros, source=str(video), fps=50.0, loop=False)
    assert ros.spin_until(lambda: listener.camera_status()[1].get("frames_published") == "5", 30.0)
    assert len(listener.images) <= 5
    got = msg_to_image(listener.images[-1]).astype(float)
    assert np.abs(got - frames[len(listener.images) - 1]).mean() < 3.0  # MJPG is lossy, a little


def test_a_missing_source_is_an_error_on_diagnostics_and_the_node_stays_up(ros, tmp_path):
    listener = Listener(ros)
    node = camera(ros, source=str(tmp_path / "nothing_here"), camera_info_file=str(tmp_path / "missing.yaml"))
    assert ros.spin_until(lambda: listener.camera_status()[0] is not None, 10.0)
    status, values = listener.camera_status()
    assert status.level == b"\x02" and "no such folder, file or device" in status.message
    assert "unusable" in values["camera_info"]
    render(tmp_path / "nothing_here", 2)  # the source appears: it is opened within REOPEN_PERIOD_S
    assert ros.spin_until(lambda: len(listener.images) >= 1, 15.0)
    assert node.source_status == "ok"


def test_pylon_camera_emulator_serves_rendered_frames(tmp_path):
    pytest.importorskip("pypylon", reason="pypylon is not installed: make setup EXTRAS=pylon (CI installs it)")
    frames = render(tmp_path / "frames", 3, 640, 480, colour=False)
    script = f"""
import rclpy, sys, time
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from tentacle_ros.conversions import msg_to_image
import numpy as np, cv2, glob
rclpy.init()
node = rclpy.create_node("pylon_listener")
got = []
node.create_subscription(Image, "/camera/image_raw", got.append, qos_profile_sensor_data)
end = time.monotonic() + 60
while time.monotonic() < end and len(got) < 6:
    rclpy.spin_once(node, timeout_sec=0.1)
sent = [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in sorted(glob.glob("{tmp_path / "frames"}/*.png"))]
images = [msg_to_image(m) for m in got]
matched = sum(any(np.array_equal(i, s) for s in sent) for i in images)
print("received", len(images), "matched", matched, images[0].shape if images else None, got[0].encoding if got else None)
"""
    env = dict(os.environ, PYLON_CAMEMU="1")
    cam = subprocess.Popen(
        [
            str(BIN / "camera_node"),
            "--ros-args",
            "-p",
            "source:=pylon",
            "-p",
            "fps:=10.0",
            "-p",
            f"pylon_emulator_images:={tmp_path / 'frames'}",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        listener = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=90, env=env)
    finally:
        cam.send_signal(signal.SIGINT)
        log, _ = cam.communicate(timeout=15)
    assert cam.returncode == 0, log
    assert "pylon Emulation" in log and "(emulated)" in log, log
    words = listener.stdout.split()
    assert words[:1] == ["received"], listener.stdout + listener.stderr + log
    received, matched = int(words[1]), int(words[3])
    assert received >= 6 and matched == received, listener.stdout + log
    assert "(480, 640)" in listener.stdout and "mono8" in listener.stdout
    assert frames[0].shape == (480, 640)


@pytest.mark.parametrize("source", ["/dev/video97", "97", "", "/no/such/file.avi"])
def test_sources_that_are_not_there_say_so(source):
    from camera_node.sources import SourceError, open_source

    with pytest.raises(SourceError, match="no V4L2 device|empty|no such folder"):
        open_source(source)


def test_an_empty_folder_is_refused(tmp_path):
    from camera_node.sources import SourceError, open_source

    (tmp_path / "notes.txt").write_text("not an image")
    with pytest.raises(SourceError, match="no image files"):
        open_source(str(tmp_path))
