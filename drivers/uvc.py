"""Any UVC camera (or a video file) through OpenCV's VideoCapture, with the intrinsics it is given (the
daemon reads them from `camera.calibration_file` with calib/calibration_file.py `load`, the one reader of
calibration files, and scales them to the configured size with `scale_camera`).

A capture thread grabs continuously and keeps only the newest frame, so `read` never hands out a frame
that waited in a driver buffer; `t_capture` is the host-monotonic time the grab returned. A camera
that stops delivering (unplugged, stream ended) is a HardwareError from `read`, never a hang.

A calibration made at another resolution with the same aspect ratio is scaled (pixel-centre
convention: c' = (c + 0.5)·s − 0.5).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import cv2

from vservo.drivers.frame_slot import NewestFrame
from vservo.drivers.interfaces import Frame
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import ConfigError, HardwareError


def scale_camera(camera: PinholeCamera, width: int, height: int, source: str) -> PinholeCamera:
    """The same lens at another resolution of the same aspect ratio."""
    if (camera.width, camera.height) == (width, height):
        return camera
    sx, sy = width / camera.width, height / camera.height
    if abs(sx - sy) > 1e-3 * max(sx, sy):
        raise ConfigError(f"{source}: calibrated at {camera.width}x{camera.height}, which does not scale to "
                          f"{width}x{height} (another aspect ratio): calibrate at this resolution")
    return PinholeCamera(camera.fx * sx, camera.fy * sy, (camera.cx + 0.5) * sx - 0.5,
                         (camera.cy + 0.5) * sy - 0.5, width, height, camera.dist)


def _device(device: int | str) -> int | str:
    text = str(device).strip()
    return int(text) if text.isdigit() else text


class UvcCamera:
    """`Camera` for a V4L2 device index or path, or a video file (tests, offline runs)."""

    def __init__(self, device: int | str, camera: PinholeCamera, rate_hz: float = 30.0) -> None:
        self.device = _device(device)
        self.camera = camera
        self.name = f"UVC camera {self.device}"
        if isinstance(self.device, str) and not Path(self.device).exists():
            raise HardwareError(f"{self.name}: no such device or file", reason="camera-unavailable")
        self._cap = self._open(rate_hz)
        self._latest = NewestFrame(self.name)
        self._seq = 0
        self._running = True
        self._thread = threading.Thread(target=self._grab_loop, name="uvc-capture", daemon=True)
        self._thread.start()

    def _open(self, rate_hz: float) -> Any:
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # no WARN lines on stderr
        try:
            cap = cv2.VideoCapture(self.device)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not cap.isOpened():
            cap.release()
            raise HardwareError(f"{self.name}: cannot open (not connected, busy, or no permission on "
                                f"/dev/video*)", reason="camera-unavailable")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.camera.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.camera.height)
        cap.set(cv2.CAP_PROP_FPS, rate_hz)
        got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if got != (self.camera.width, self.camera.height):
            cap.release()
            raise HardwareError(f"{self.name}: delivers {got[0]}x{got[1]}, not the configured "
                                f"{self.camera.width}x{self.camera.height}", reason="camera-mode")
        return cap

    def _grab_loop(self) -> None:
        while self._running:
            ok, bgr = self._cap.read()
            t = time.monotonic()
            if not ok or bgr is None:
                self._latest.end(HardwareError(f"{self.name}: stopped delivering frames (unplugged or end of "
                                               "stream)", reason="camera-lost"))
                return
            image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else bgr
            self._latest.put(Frame(image=image, t_capture=t, seq=self._seq, camera=self.camera))
            self._seq += 1

    def read(self, timeout: float) -> Frame:
        """The newest frame not handed out before, waiting at most `timeout` seconds for it."""
        return self._latest.take(timeout)

    def close(self) -> None:
        self._running = False
        self._thread.join(2.0)
        self._cap.release()


def open_uvc_camera(cc: Any, calibrated: PinholeCamera | None) -> UvcCamera:
    """From the daemon's camera config (driver uvc: `device`, `width`, `height`, `rate_hz`) and the
    intrinsics of its `calibration_file` (None: there is none), scaled to width x height."""
    if calibrated is None:
        raise ConfigError("camera.calibration_file: required for the uvc driver (intrinsics come from it)")
    camera = scale_camera(calibrated, int(cc.width), int(cc.height), str(cc.calibration_file))
    return UvcCamera(cc.device, camera, float(cc.rate_hz))
