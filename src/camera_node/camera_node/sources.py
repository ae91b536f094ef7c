"""Where camera_node's frames come from (no rclpy): a folder of images, a video file, a V4L2 device
or a Basler camera through pypylon. Every source gives numpy frames (mono8, mono16 or bgr8).

:func:`open_source` picks one from the ``source`` parameter: ``pylon`` / ``pylon:SERIAL``; a folder;
``/dev/videoN`` or a bare index (``0``); anything else is a video file.
"""

from __future__ import annotations

import os
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


class SourceError(RuntimeError):
    """A source cannot be opened or read; the message says which and what to check."""


@dataclass
class Frame:
    image: np.ndarray
    #: frames the source itself says were lost before this one (a camera's frame counter)
    lost_before: int = 0


class FrameSource(Protocol):
    #: True: frames come at the device's own pace (read blocks); False: files, paced by the node
    live: bool
    description: str

    def read(self) -> Frame | None:
        """The next frame; None at the end of a file source that does not loop."""

    def close(self) -> None:
        """Release the device or file."""


class FolderSource:
    """Image files of a folder, sorted by name, decoded ahead in a thread (PNG decode is the cost)."""

    live = False

    def __init__(self, folder: Path, loop: bool = True, prefetch: int = 4) -> None:
        self.files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise SourceError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        self.loop = loop
        self.description = f"folder {folder} ({len(self.files)} frames{', looped' if loop else ''})"
        self._queue: deque[Frame | None] = deque()
        self._space = threading.Semaphore(prefetch)
        self._ready = threading.Semaphore(0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._decode, daemon=True)
        self._thread.start()

    def _decode(self) -> None:
        index = 0
        while not self._stop.is_set():
            if index >= len(self.files):
                if not self.loop:
                    self._put(None)
                    return
                index = 0
            path = self.files[index]
            index += 1
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None:
                self._put(Frame(np.zeros((0, 0), np.uint8)))  # the node reports it and goes on
                continue
            if image.ndim == 3 and image.shape[2] == 4:
                image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
            self._put(Frame(image))

    def _put(self, frame: Frame | None) -> None:
        while not self._space.acquire(timeout=0.1):
            if self._stop.is_set():
                return
        self._queue.append(frame)
        self._ready.release()

    def read(self) -> Frame | None:
        while not self._ready.acquire(timeout=0.5):
            if self._stop.is_set() or not self._thread.is_alive():
                return None
        frame = self._queue.popleft()
        self._space.release()
        return frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class OpenCvSource:
    """A video file or a V4L2 device through OpenCV's VideoCapture."""

    def __init__(
        self,
        target: str | int,
        live: bool,
        loop: bool = False,
        fps: float = 0.0,
        exposure_us: float = -1.0,
        gain_db: float = -1.0,
    ) -> None:
        self.live, self.loop = live, loop
        backend = cv2.CAP_V4L2 if live else cv2.CAP_ANY
        self._capture = cv2.VideoCapture(target, backend)
        if not self._capture.isOpened():
            what = "V4L2 device" if live else "video file"
            raise SourceError(f"cannot open the {what} {target!r} (does it exist, and may this user read it?)")
        self.notes: list[str] = []
        if live:
            self._set(cv2.CAP_PROP_FPS, fps, "fps", fps > 0)
            if exposure_us >= 0:
                self._set(cv2.CAP_PROP_AUTO_EXPOSURE, 1, "manual exposure", True)  # V4L2: 1 = manual
                self._set(cv2.CAP_PROP_EXPOSURE, exposure_us / 100.0, "exposure_us", True)  # V4L2 units of 100 us
            # V4L2 gain is in the driver's own units, not dB: passed through as given
            self._set(cv2.CAP_PROP_GAIN, gain_db, "gain_db (device units)", gain_db >= 0)
        width = int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.description = f"{'V4L2 device' if live else 'video file'} {target} ({width}x{height})"
        self.source_fps = float(self._capture.get(cv2.CAP_PROP_FPS) or 0.0)

    def _set(self, prop: int, value: float, name: str, wanted: bool) -> None:
        if wanted and not self._capture.set(prop, value):
            self.notes.append(f"the device has no {name}: left as it is")

    def read(self) -> Frame | None:
        ok, image = self._capture.read()
        if not ok and self.loop and not self.live:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, image = self._capture.read()
        if not ok:
            if self.live:
                raise SourceError(f"{self.description}: no frame (unplugged?)")
            return None
        return Frame(image)

    def close(self) -> None:
        self._capture.release()


class PylonSource:
    """A Basler camera through pypylon (``pip install pypylon``, ``make setup EXTRAS=pylon``).

    ``emulator_images``: for pylon's camera emulator (``PYLON_CAMEMU=1``), a folder of images it
    serves instead of its test pattern (the emulator's ImageFileMode), so the whole pylon path can
    be tested with rendered frames.
    """

    live = True

    def __init__(
        self,
        serial: str = "",
        fps: float = 0.0,
        exposure_us: float = -1.0,
        gain_db: float = -1.0,
        emulator_images: str = "",
        timeout_s: float = 2.0,
    ) -> None:
        try:
            from pypylon import genicam, pylon
        except ImportError as exc:
            raise SourceError("source 'pylon' needs pypylon: make setup EXTRAS=pylon (or pip install pypylon)") from exc
        self._pylon, self._genicam = pylon, genicam
        self.timeout_ms = int(timeout_s * 1000)
        factory = pylon.TlFactory.GetInstance()
        devices = factory.EnumerateDevices()
        chosen = [d for d in devices if not serial or d.GetSerialNumber() == serial]
        if not chosen:
            found = ", ".join(f"{d.GetModelName()} {d.GetSerialNumber()}" for d in devices) or "none"
            raise SourceError(f"no Basler camera{' with serial ' + serial if serial else ''} found (found: {found})")
        device = chosen[0]
        self.camera: Any = pylon.InstantCamera(factory.CreateDevice(device))
        self.camera.Open()
        self.notes: list[str] = []
        emulated = device.GetDeviceClass() == "BaslerCamEmu"
        if emulator_images:
            if not emulated:
                self.notes.append("emulator_images ignored: this is a real camera")
            else:
                self._feed_emulator(Path(emulator_images))
        self._set(("ExposureTime", "ExposureTimeAbs"), exposure_us, exposure_us >= 0, "exposure_us")
        self._set(("Gain",), gain_db, gain_db >= 0, "gain_db")
        if fps > 0:
            self._set(("AcquisitionFrameRateEnable",), True, True, "frame-rate limit")
            self._set(("AcquisitionFrameRate", "AcquisitionFrameRateAbs"), fps, True, "fps")
        self._converter: Any = None
        if self.camera.PixelFormat.GetValue() not in ("Mono8", "Mono16", "Mono12", "Mono10"):
            self._converter = pylon.ImageFormatConverter()
            self._converter.OutputPixelFormat = pylon.PixelType_BGR8packed
        self.description = (
            f"pylon {device.GetModelName()} {device.GetSerialNumber()}{' (emulated)' if emulated else ''} "
            f"({self.camera.Width.GetValue()}x{self.camera.Height.GetValue()} {self.camera.PixelFormat.GetValue()})"
        )
        self._last_block: int | None = None
        self.camera.StartGrabbing(pylon.GrabStrategy_LatestImageOnly)

    def _feed_emulator(self, folder: Path) -> None:
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES) if folder.is_dir() else []
        if not files:
            raise SourceError(f"emulator_images {folder}: no image files in this folder")
        first = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
        if first is None:
            raise SourceError(f"emulator_images: cannot read {files[0]}")
        camera = self.camera
        camera.Width.SetValue(min(int(first.shape[1]), camera.Width.GetMax()))
        camera.Height.SetValue(min(int(first.shape[0]), camera.Height.GetMax()))
        camera.TestImageSelector.SetValue("Off")
        camera.ImageFileMode.SetValue("On")
        camera.ImageFilename.SetValue(str(folder))

    def _set(self, names: tuple[str, ...], value: Any, wanted: bool, label: str) -> None:
        if not wanted:
            return
        nodemap = self.camera.GetNodeMap()
        for name in names:
            node = nodemap.GetNode(name)
            if node is not None and self._genicam.IsWritable(node):
                node.SetValue(value)
                return
        self.notes.append(f"the camera has no writable {label}: left as it is")

    def read(self) -> Frame | None:
        result = self.camera.RetrieveResult(self.timeout_ms, self._pylon.TimeoutHandling_Return)
        if result is None or not result.IsValid():
            raise SourceError(f"{self.description}: no frame within {self.timeout_ms} ms (trigger, cable, power?)")
        try:
            if not result.GrabSucceeded():
                return Frame(np.zeros((0, 0), np.uint8), lost_before=1)
            block = int(result.BlockID)
            lost = 0 if self._last_block is None else max(0, block - self._last_block - 1)
            self._last_block = block
            image = self._converter.Convert(result).GetArray() if self._converter else result.GetArray()
            return Frame(np.array(image, copy=True), lost_before=lost)
        finally:
            result.Release()

    def close(self) -> None:
        try:
            self.camera.StopGrabbing()
            self.camera.Close()
        except Exception:  # a camera unplugged mid-run may fail to close; it is released either way
            pass


def open_source(
    source: str,
    fps: float = 0.0,
    loop: bool = True,
    exposure_us: float = -1.0,
    gain_db: float = -1.0,
    emulator_images: str = "",
) -> FolderSource | OpenCvSource | PylonSource:
    """The frame source ``source`` names (see the module docstring).

    Raises:
        SourceError: nothing of that name, or it does not open.
    """
    text = source.strip()
    if not text:
        raise SourceError("parameter source is empty: give a folder, a video file, /dev/videoN, an index or pylon")
    if text == "pylon" or text.startswith("pylon:"):
        serial = text.partition(":")[2]
        return PylonSource(serial, fps, exposure_us, gain_db, emulator_images)
    device = f"/dev/video{text}" if text.isdigit() else text
    if device.startswith("/dev/video"):
        if not Path(device).exists():  # asked before OpenCV, which logs a warning on every failed try
            raise SourceError(f"no V4L2 device {device} (is the camera plugged in? `ls /dev/video*`)")
        target: str | int = int(text) if text.isdigit() else text
        return OpenCvSource(target, live=True, fps=fps, exposure_us=exposure_us, gain_db=gain_db)
    path = Path(os.path.expanduser(text))
    if path.is_dir():
        return FolderSource(path, loop)
    if path.is_file():
        return OpenCvSource(str(path), live=False, loop=loop)
    raise SourceError(f"source {text!r}: no such folder, file or device")
