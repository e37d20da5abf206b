"""Any UVC camera (or a video file) through OpenCV's VideoCapture, with intrinsics from a calibration file.

A capture thread grabs continuously and keeps only the newest frame, so `read` never hands out a frame
that waited in a driver buffer; `t_capture` is the host-monotonic time the grab returned. A camera
that stops delivering (unplugged, stream ended) is a HardwareError from `read`, never a hang.

Calibration files (YAML or JSON):
- ours: `fx, fy, cx, cy, width, height, dist` (servo.camera.PinholeCamera.to_dict), at the top level or
  under `camera:`;
- OpenCV's FileStorage output of calibrateCamera: `camera_matrix`, `distortion_coefficients`,
  `image_width`, `image_height`.
A calibration made at another resolution with the same aspect ratio is scaled (pixel-centre
convention: c' = (c + 0.5)·s − 0.5).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vservo.drivers import yaml_file
from vservo.drivers.frame_slot import NewestFrame
from vservo.drivers.interfaces import Frame
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import ConfigError, HardwareError


def _read_mapping(path: Path) -> dict:
    text = yaml_file.read_text(path, "camera calibration file", error=ConfigError)
    if path.suffix.lower() == ".json":
        return json.loads(text)
    if text.lstrip().startswith("%YAML"):  # OpenCV FileStorage: read it with OpenCV
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            K, D = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
            w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
        finally:
            fs.release()
        if K is None:
            raise ConfigError(f"{path}: camera_matrix: missing in the OpenCV calibration file")
        return {"camera_matrix": K, "distortion_coefficients": D, "image_width": w, "image_height": h}
    data = yaml_file.parse_yaml(text, str(path), error=ConfigError)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of calibration values")
    return data


def _camera_from_mapping(data: dict, path: Path) -> PinholeCamera:
    data = data.get("camera", data)
    try:
        if "camera_matrix" in data:
            K = np.asarray(data["camera_matrix"], dtype=float).reshape(3, 3)
            D = np.zeros(5) if data.get("distortion_coefficients") is None else np.asarray(
                data["distortion_coefficients"], dtype=float).ravel()
            return PinholeCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(data["image_width"]),
                                 int(data["image_height"]), tuple(D[:5]))
        return PinholeCamera.from_dict(data)
    except KeyError as exc:
        raise ConfigError(f"{path}: {exc.args[0]}: required calibration key is missing") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: not a camera calibration ({exc})") from None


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


def load_intrinsics(path: str | Path, width: int, height: int) -> PinholeCamera:
    path = Path(path)
    try:
        data = _read_mapping(path)
    except (OSError, ValueError, cv2.error) as exc:
        raise ConfigError(f"{path}: unreadable calibration file ({str(exc).splitlines()[0]})") from None
    camera = _camera_from_mapping(data, path)
    if not (camera.fx > 0 and camera.fy > 0):
        raise ConfigError(f"{path}: fx and fy must be positive")
    return scale_camera(camera, width, height, str(path))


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


def open_uvc_camera(cc: Any) -> UvcCamera:
    """From the daemon's camera config (driver uvc): `device`, `width`, `height`, `rate_hz`,
    `calibration_file`."""
    if not cc.calibration_file:
        raise ConfigError("camera.calibration_file: required for the uvc driver (intrinsics come from it)")
    camera = load_intrinsics(cc.calibration_file, int(cc.width), int(cc.height))
    return UvcCamera(cc.device, camera, float(cc.rate_hz))
