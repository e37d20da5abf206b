"""The only path by which twists reach the robot, with a keep-alive thread at robot rate.

ur-rtde's speedL repeats the last twist forever (docs/facts/ur-rtde-facts.md), so a stalled camera or
detector must never leave a twist latched: when no fresh command went out for `command_timeout_s`, the
keep-alive sends speedStop and records why. Between commands it kicks the controller's RTDE watchdog,
so only the death or hang of the whole process (or of this thread) trips that watchdog; a slow or
stalled loop is caught by the command timeout instead.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from drivers.interfaces import Robot

log = logging.getLogger(__name__)


class CommandChannel:
    def __init__(self, robot: Robot, command_timeout_s: float, stop_decel: float,
                 on_timeout: Callable[[str], None] | None = None, period_s: float = 0.01,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.robot = robot
        self.command_timeout_s = command_timeout_s
        self.stop_decel = stop_decel
        self.on_timeout = on_timeout
        self.period_s = period_s
        self.clock = clock
        self._lock = threading.Lock()
        self._last_command_t = clock()
        self._moving = False
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._keep_alive, name="vservo-keepalive", daemon=True)
        self.timeouts = 0

    def start(self) -> None:
        self._thread.start()

    def send(self, V_B: np.ndarray, accel: float) -> bool:
        """Sends a twist now; a zero twist is sent as a stop so nothing stays latched."""
        V_B = np.asarray(V_B, dtype=float)
        with self._lock:
            self._last_command_t = self.clock()
            if not np.any(V_B):
                self._moving = False
                return bool(self.robot.stop(self.stop_decel))
            self._moving = True
            return bool(self.robot.command_twist(V_B, accel))

    def stop(self, reason: str) -> bool:
        with self._lock:
            self._moving = False
            self._last_command_t = self.clock()
            log.info("stopping the arm: %s", reason)
            return bool(self.robot.stop(self.stop_decel))

    def close(self) -> None:
        self._closed.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def _keep_alive(self) -> None:
        kick = getattr(self.robot, "kick_watchdog", None)
        while not self._closed.wait(self.period_s):
            reason = None
            with self._lock:
                age = self.clock() - self._last_command_t
                if self._moving and age > self.command_timeout_s:
                    self._moving = False
                    self.timeouts += 1
                    reason = f"command-timeout ({age * 1000:.0f} ms without a fresh command)"
                    log.warning("speedStop: %s", reason)
                    try:
                        self.robot.stop(self.stop_decel)
                    except Exception as exc:  # the independent stop path must not die
                        log.error("speedStop failed: %s", exc)
                elif kick is not None and age > self.period_s:
                    try:
                        kick()
                    except Exception as exc:
                        log.debug("watchdog kick failed: %s", exc)
            if reason and self.on_timeout:
                self.on_timeout(reason)
