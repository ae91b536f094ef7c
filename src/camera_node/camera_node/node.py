"""The ``camera`` node: a real camera (or recorded frames) as ``/camera/image_raw`` and ``/camera/camera_info``.

Parameters (``config/camera_node.yaml``):

* ``source``: a folder of image files (sorted by name), a video file, a V4L2 device (``/dev/video0``
  or an index ``0``), or ``pylon`` / ``pylon:SERIAL`` for a Basler camera through pypylon;
* ``fps``: frames per second (files: the playback rate; cameras: the rate asked of the device;
  0: as fast as the source gives them); ``loop``: start a file source again at its end;
* ``exposure_us``, ``gain_db``: set on the device where it has them (-1: leave as it is);
* ``frame_id``; ``encoding`` ("" as the source gives, ``mono8`` or ``bgr8``);
* ``camera_info_file``: the camera_info YAML that ``tentacle measure --calibrate ... --calibrate-out
  FILE.yaml`` writes ("" publishes the ROS convention for an uncalibrated camera: K all zero);
* ``pylon_emulator_images``: a folder that pylon's camera emulator serves (tests, CI).

Frames are read in a thread of their own and published with sensor-data QoS, each with its
camera_info (same stamp). ``/diagnostics`` ("camera: <source>") counts frames, the measured rate,
frames the camera's own counter says were lost (``dropped_frames``), frames published more than
half a period late (``late_frames``) and unreadable files. A source that fails (unplugged, missing)
is reported there and opened again every 2 s; the node stays up.
"""

from __future__ import annotations

import array
import threading
import time
from collections import deque
from typing import Any

import cv2
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from camera_node.sources import FolderSource, OpenCvSource, PylonSource, SourceError, open_source
from tentacle_core.vision.camera_info import CameraInfo as CameraInfoData
from tentacle_core.vision.camera_info import CameraInfoError, read_camera_info
from tentacle_ros.diagnostics import ERROR, OK, WARN, DiagnosticsPublisher, build_status
from tentacle_ros.params import declare
from tentacle_ros.qos import SENSOR
from tentacle_ros.spin import spin_node

REOPEN_PERIOD_S = 2.0
ENCODINGS = ("", "mono8", "bgr8")


def convert(image: np.ndarray, encoding: str) -> tuple[np.ndarray, str]:
    """The frame in ``encoding`` ("" keeps the source's: mono8, mono16 or bgr8) and its name."""
    if encoding == "mono8" and image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif encoding == "bgr8" and image.ndim == 2:
        image = cv2.cvtColor(image if image.dtype == np.uint8 else (image >> 8).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    if image.ndim == 3:
        return image, "bgr8"
    return image, "mono16" if image.dtype == np.uint16 else "mono8"


def image_message(image: np.ndarray, encoding: str, frame_id: str, stamp: Any) -> Image:
    """sensor_msgs/Image of a contiguous frame with one copy (the frame is 1.3-3.9 MB at 1280x1024)."""
    frame = np.ascontiguousarray(image)
    if frame.dtype == np.uint16 and frame.dtype.byteorder == ">":
        frame = frame.astype("<u2")
    msg = Image()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.height, msg.width = int(frame.shape[0]), int(frame.shape[1])
    msg.encoding, msg.is_bigendian = encoding, 0
    msg.step = int(frame.strides[0])
    data = array.array("B")
    data.frombytes(frame.data.cast("B"))
    msg.data = data
    return msg


def camera_info_message(info: CameraInfoData, frame_id: str, stamp: Any) -> CameraInfo:
    msg = CameraInfo()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.width, msg.height = info.width_px, info.height_px
    msg.distortion_model = info.distortion_model
    msg.d = [float(v) for v in info.d]
    msg.k = [float(v) for v in info.k]
    msg.r = [float(v) for v in info.r]
    msg.p = [float(v) for v in info.projection]
    return msg


class CameraNode(Node):
    """Publishes a frame source as a ROS camera."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("camera", **kwargs)
        d = self._declare
        self.source_name = str(d("source", "", "folder, video file, /dev/videoN, index, pylon or pylon:SERIAL"))
        self.fps = float(d("fps", 15.0, "frames per second (0: as fast as the source gives them)", (0.0, 1000.0)))
        self.loop = bool(d("loop", True, "file sources: start again at the end"))
        self.exposure_us = float(d("exposure_us", -1.0, "exposure, us (-1: leave the device's)", (-1.0, 1e7)))
        self.gain_db = float(d("gain_db", -1.0, "gain, dB (-1: leave the device's)", (-1.0, 100.0)))
        self.frame_id = str(d("frame_id", "camera", "frame of the images"))
        self.encoding = str(d("encoding", "", "'' (as the source gives), mono8 or bgr8"))
        self.camera_info_file = str(d("camera_info_file", "", "camera_info YAML ('' = uncalibrated)"))
        self.emulator_images = str(d("pylon_emulator_images", "", "folder served by pylon's camera emulator"))
        if self.encoding not in ENCODINGS:
            self.get_logger().error(f"encoding {self.encoding!r} is not one of {ENCODINGS}: using the source's")
            self.encoding = ""
        self.info_file_status = "uncalibrated (no camera_info_file)"
        self.info: CameraInfoData | None = None
        if self.camera_info_file:
            try:
                self.info = read_camera_info(self.camera_info_file)
                self.info_file_status = f"from {self.camera_info_file}"
            except CameraInfoError as exc:
                self.info_file_status = f"unusable: {exc}"
                self.get_logger().error(f"camera_info_file: {exc}; publishing an uncalibrated camera_info")
        self._image_pub = self.create_publisher(Image, "camera/image_raw", SENSOR)
        self._info_pub = self.create_publisher(CameraInfo, "camera/camera_info", SENSOR)
        self.diag = DiagnosticsPublisher(self, hardware_id="camera")
        self.frames = self.dropped = self.late = self.unreadable = 0
        self.source_status = "opening"
        self.notes: list[str] = []
        self.size_note = ""
        self._times: deque[float] = deque(maxlen=120)
        self._source: FolderSource | OpenCvSource | PylonSource | None = None
        self._stop = threading.Event()
        self.create_timer(1.0, self._publish_diagnostics)
        self._thread = threading.Thread(target=self._capture_loop, name="camera_capture", daemon=True)
        self._thread.start()

    def _declare(self, name: str, default: Any, text: str, bounds: tuple[float, float] | None = None) -> Any:
        return declare(self, name, default, text, bounds)

    # -- capture ---------------------------------------------------------------------------------
    def _open(self) -> bool:
        try:
            self._source = open_source(
                self.source_name, self.fps, self.loop, self.exposure_us, self.gain_db, self.emulator_images
            )
        except SourceError as exc:
            if self.source_status != str(exc):
                self.get_logger().error(f"{exc}; trying again every {REOPEN_PERIOD_S:.0f} s")
            self.source_status = str(exc)
            return False
        self.source_status = "ok"
        self.notes = list(getattr(self._source, "notes", []))
        for note in self.notes:
            self.get_logger().warning(note)
        self.get_logger().info(
            f"camera: {self._source.description} at {self.fps:g} fps, camera_info {self.info_file_status}"
        )
        return True

    def _capture_loop(self) -> None:
        period = 1.0 / self.fps if self.fps > 0 else 0.0
        due = time.monotonic()
        last = None
        while not self._stop.is_set():
            if self._source is None:
                if not self._open():
                    self._stop.wait(REOPEN_PERIOD_S)
                    continue
                due = time.monotonic()
            source = self._source
            assert source is not None
            try:
                frame = source.read()
            except SourceError as exc:
                self.get_logger().error(str(exc))
                self.source_status = str(exc)
                source.close()
                self._source = None
                continue
            if frame is None:
                self.source_status = "end of the source (loop is off)"
                self._stop.wait(0.5)
                continue
            if frame.image.size == 0:
                self.unreadable += 1
                continue
            now = time.monotonic()
            if period and not source.live:  # files: paced here, never in a burst to catch up
                if now < due:
                    self._stop.wait(due - now)
                    now = time.monotonic()
                if now - due > 0.5 * period:
                    self.late += 1
                due = max(due + period, now - period)
            elif period and last is not None and now - last > 1.5 * period:
                self.late += 1  # a live camera that delivered later than its rate
            last = now
            self.dropped += frame.lost_before
            self._publish(frame.image)

    def _publish(self, image: np.ndarray) -> None:
        if not self.context.ok():
            return
        frame, encoding = convert(image, self.encoding)
        height, width = frame.shape[:2]
        info = self.info or CameraInfoData.uncalibrated(width, height)
        if (info.width_px, info.height_px) != (width, height):
            self.size_note = f"camera_info is {info.width_px}x{info.height_px} but frames are {width}x{height}"
        stamp = self.get_clock().now().to_msg()
        self._image_pub.publish(image_message(frame, encoding, self.frame_id, stamp))
        self._info_pub.publish(camera_info_message(info, self.frame_id, stamp))
        self.frames += 1
        self._times.append(time.monotonic())

    # -- diagnostics -----------------------------------------------------------------------------
    def measured_fps(self) -> float:
        times = [t for t in self._times if t > time.monotonic() - 5.0]
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else 0.0

    def _publish_diagnostics(self) -> None:
        problems = [p for p in (self.size_note, *self.notes) if p]
        if self.source_status != "ok":
            level, message = ERROR, self.source_status
        elif self.info is None or problems:
            level, message = WARN, "; ".join(problems) or self.info_file_status
        else:
            level, message = OK, "ok"
        source = self._source
        values = {
            "source": self.source_name,
            "device": source.description if source is not None else "",
            "frames_published": self.frames,
            "fps": self.measured_fps(),
            "fps_asked": self.fps,
            "dropped_frames": self.dropped,
            "late_frames": self.late,
            "unreadable_frames": self.unreadable,
            "camera_info": self.info_file_status,
        }
        self.diag.publish([build_status(f"camera: {self.source_name}", level, message, values)])

    def destroy_node(self) -> None:
        """Stop the capture thread and release the device."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=3.0)
        if self._source is not None:
            self._source.close()
            self._source = None
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Console script ``camera_node``: publish until SIGINT/SIGTERM."""
    spin_node(CameraNode, args)


if __name__ == "__main__":
    main()
