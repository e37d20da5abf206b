"""The one-frame slot between a camera that runs on its own clock (a capture thread: UVC, the simulated
camera with `sim.camera_timing: free-running`) and its reader: the newest frame, never one handed out
before, never a queue of old ones (frames the reader was too busy to take are gone; their numbers are
gaps in Frame.seq)."""

from __future__ import annotations

import threading

from vservo.drivers.interfaces import Frame
from vservo.servo.errors import HardwareError, VservoError


class NewestFrame:
    def __init__(self, name: str) -> None:
        self.name = name  # the camera, for the timeout's message
        self._cond = threading.Condition()
        self._frame: Frame | None = None  # the newest frame not handed out yet
        self._error: VservoError | None = None  # raised by the next take, once
        self._end: VservoError | None = None  # the stream ended: raised by every take once drained

    def put(self, frame: Frame) -> None:
        """The newest frame, in place of one not taken (and of an error it came after)."""
        with self._cond:
            self._frame, self._error = frame, None
            self._cond.notify_all()

    def fail(self, error: VservoError) -> None:
        """This slot's frame could not be made: the next take raises `error`, once."""
        with self._cond:
            self._frame, self._error = None, error
            self._cond.notify_all()

    def end(self, error: VservoError) -> None:
        """No frame will come again: a frame not taken yet is still handed out, then every take raises
        `error`."""
        with self._cond:
            self._end = error
            self._cond.notify_all()

    def take(self, timeout: float) -> Frame:
        """The newest frame not handed out yet, waiting up to `timeout` s for it."""
        with self._cond:
            ready = self._cond.wait_for(
                lambda: self._frame is not None or self._error is not None or self._end is not None, timeout)
            if not ready:
                raise HardwareError(f"{self.name}: no frame within {timeout:.3g} s", reason="camera-timeout")
            frame, error = self._frame, self._error or self._end
            self._frame, self._error = None, None
        if frame is None:
            assert error is not None
            raise error
        return frame
