"""When a simulated camera's frames are due (sim_backends/sim_camera.py, and its render process
sim_backends/render_process.py): on demand at most at the rate (`FramePacer`), or on the sensor's own
clock whatever the reader does (`CameraClock`, `run_on_clock`). No MuJoCo here: the render process imports
this before it may touch the GL backend."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from vservo.drivers.interfaces import Frame
from vservo.servo.errors import HardwareError, VservoError


class FramePacer:
    """Frame times one period apart: each frame is due one period after the previous one was handed
    out, so frames never come closer than a period, not even after a stall (no catching up). The rate
    is rate_hz less the sleep overshoot (≈ 0.1 ms per frame on an idle machine)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._t_last: float | None = None  # monotonic time the previous frame was handed out

    def wait(self, timeout: float) -> None:
        """Sleeps until the next frame is due; HardwareError when that is more than `timeout` away."""
        now = time.monotonic()
        wait = 0.0 if self._t_last is None else self._t_last + self.period_s - now
        if wait > timeout:
            raise HardwareError(f"sim camera: no frame within {timeout:.3f} s (next in {wait:.3f} s)")
        if wait > 0:
            time.sleep(wait)
        self._t_last = time.monotonic()


class CameraClock:
    """A free-running sensor's clock: frame k is due at t0 + k·period. After a stall the missed slots are
    skipped (dropped), never caught up."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._t0: float | None = None
        self._k = 0

    def slot_time(self, k: int) -> float:
        """Host-monotonic time slot k opens (the clock starts at its first wait)."""
        if self._t0 is None:
            raise RuntimeError("the camera clock has not started")
        return self._t0 + k * self.period_s

    def wait(self, stop: threading.Event) -> int | None:
        """Sleeps until the next slot and returns its number k (the frame's seq), or None when `stop` was
        set meanwhile."""
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now
        else:
            self._k = max(self._k + 1, int((now - self._t0) / self.period_s) + 1)
        if stop.wait(max(0.0, self._t0 + self._k * self.period_s - time.monotonic())):
            return None
        return self._k


def run_on_clock(clock: CameraClock, stop: threading.Event, capture: Callable[[int], Frame],
                 put: Callable[[Frame], None], fail: Callable[[VservoError], None],
                 wanted: Callable[[], bool] | None = None) -> None:
    """A free-running camera: `capture(slot)` at every clock slot, the frame to `put` (or the error
    instead of it to `fail`) until `stop`. A frame is numbered by its slot, so slots a stalled render
    missed count as dropped frames too (a sensor exposes on its clock whatever the host does). Slots
    when `wanted()` is false are skipped (nobody reads: no rendering for nobody)."""
    while (slot := clock.wait(stop)) is not None:
        if wanted is not None and not wanted():
            continue
        try:
            frame = capture(slot)
        except VservoError as exc:
            fail(exc)
        except Exception as exc:  # a bug must reach the reader as a fault, not end the producer silently
            fail(HardwareError(f"sim camera: frame failed: {type(exc).__name__}: {exc}"))
        else:
            if not stop.is_set():
                put(frame)
