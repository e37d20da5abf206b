"""A Camera that misbehaves on request, at the hardware boundary: wraps any Camera
(the rendered SimCamera in the fault suite) and, once a fault is injected, stalls, drops its frame rate,
shows an occluded view or delivers a depth image that is NaN everywhere. Thread-safe: the fault suite
injects from another thread while the servo loop reads."""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import replace

import numpy as np

from vservo.drivers.interfaces import Camera, Frame
from vservo.servo.errors import HardwareError

CAMERA_FAULTS = ("camera-stall", "frame-drop", "tag-occluded", "nan-depth")
# faults the run must ride through: "partial-occlusion" covers `cover_ids` (half a board's markers) of a
# camera that can hide markers (SimCamera.hide_markers)
CONTINUING_CAMERA_FAULTS = ("partial-occlusion",)


class FaultyCamera:
    """`FaultyCamera(camera, rate_hz).inject("camera-stall")`; `clear()` heals it."""

    def __init__(self, camera: Camera, rate_hz: float, drop_factor: int = 6,
                 cover_ids: list[int] | None = None) -> None:
        self.inner = camera
        self.cover_ids = list(cover_ids or [])
        self.camera = camera.camera
        self.period_s = 1.0 / rate_hz
        self.drop_factor = int(drop_factor)  # frame-drop: one frame in drop_factor gets through
        self._fault: str | None = None
        self._lock = threading.Lock()
        self._healed = threading.Event()

    @property
    def fault(self) -> str | None:
        return self._fault

    def inject(self, name: str) -> None:
        if name not in CAMERA_FAULTS + CONTINUING_CAMERA_FAULTS:
            known = ", ".join(CAMERA_FAULTS + CONTINUING_CAMERA_FAULTS)
            raise ValueError(f"unknown camera fault {name!r}; known: {known}")
        if name == "partial-occlusion":
            self.inner.hide_markers(self.cover_ids)  # type: ignore[attr-defined]
        with self._lock:
            self._fault = name
            self._healed.clear()

    def clear(self) -> None:
        with self._lock:
            if self._fault == "partial-occlusion":
                with contextlib.suppress(HardwareError):  # a closed camera has nothing to uncover
                    self.inner.hide_markers([])  # type: ignore[attr-defined]
            self._fault = None
            self._healed.set()

    def read(self, timeout: float) -> Frame:
        fault = self._fault
        if fault == "camera-stall":  # a driver whose device stopped sending: nothing until the timeout
            if not self._healed.wait(timeout):
                raise HardwareError(f"camera: no frame within {timeout:.3f} s (stalled)",
                                    reason="camera-stall")
            return self.inner.read(timeout)
        if fault == "frame-drop":  # only every drop_factor-th frame arrives
            time.sleep((self.drop_factor - 1) * self.period_s)
        frame = self.inner.read(timeout)
        if fault == "tag-occluded":  # something fills the view: a flat grey image
            return replace(frame, image=np.full_like(frame.image, 128))
        if fault == "nan-depth":
            h, w = frame.image.shape[:2]
            return replace(frame, depth_m=np.full((h, w), np.nan, dtype=np.float32))
        return frame

    def close(self) -> None:
        self.inner.close()
