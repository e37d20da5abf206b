"""The only path by which twists reach the robot, with a keep-alive thread at robot rate.

ur-rtde's speedL repeats the last twist forever (docs/facts/ur-rtde-facts.md), so a stalled camera or
detector must never leave a twist latched: when no fresh command went out for `command_timeout_s`, the
keep-alive sends speedStop and records why (the pure rule is daemon/safety/watchdogs.py CommandTimeout).
Between commands it kicks the controller's RTDE watchdog, so only the death or hang of the whole process
(or of this thread) trips that watchdog; a slow or stalled loop is caught by the command timeout instead.

A robot call that does not return (ur-rtde blocks in speedL/speedStop when the controller's stream
freezes) holds the channel: the keep-alive then stops kicking, so the RTDE watchdog halts the arm, and
after `stuck_after_s` it takes the independent stop path (dashboard `stop`) and reports
"robot-link-stuck", a fault.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from daemon.safety.watchdogs import CommandTimeout
from drivers.interfaces import Robot

log = logging.getLogger(__name__)


class CommandChannel:
    def __init__(self, robot: Robot, command_timeout_s: float, stop_decel: float,
                 on_timeout: Callable[[str], None] | None = None, period_s: float = 0.01,
                 clock: Callable[[], float] = time.monotonic,
                 independent_stop: Callable[[], object] | None = None, stuck_after_s: float = 0.5) -> None:
        self.robot = robot
        self.command_timeout_s = command_timeout_s
        self.stop_decel = stop_decel
        self.on_timeout = on_timeout
        self.period_s = period_s
        self.clock = clock
        self._lock = threading.Lock()
        self._timeout = CommandTimeout(command_timeout_s)
        self._last_command_t = clock()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._keep_alive, name="vservo-keepalive", daemon=True)
        self.timeouts = 0
        self.independent_stop = independent_stop
        self.stuck_after_s = stuck_after_s
        self._call_started: float | None = None  # a robot call in flight since (host time)
        self._stuck_reported = False
        self.last_sent_t: float | None = None  # host time the last command (twist or stop) went out

    def start(self) -> None:
        self._thread.start()

    @property
    def moving(self) -> bool:
        """True while a twist is latched on the robot."""
        return self._timeout.armed

    def send(self, V_B: np.ndarray, accel: float) -> bool:
        """Sends a twist now; a zero twist is sent as a stop so nothing stays latched."""
        V_B = np.asarray(V_B, dtype=float)
        with self._lock:
            moving = bool(np.any(V_B))
            self._call_started = self.clock()
            try:
                ok = self.robot.command_twist(V_B, accel) if moving else self.robot.stop(self.stop_decel)
            finally:
                self._call_started = None
            self._note_sent(moving and bool(ok))
            return bool(ok)

    def hold(self) -> bool:
        """Brings the arm to rest without blocking: a zero twist at the stop deceleration (speedL ramps
        to it, nothing moving stays latched). speedStop blocks until standstill, and a brake longer than
        the RTDE watchdog period (no kick meanwhile) makes the controller stop the program; the loop
        holds this way while it keeps ticking, the keep-alive goes on kicking."""
        with self._lock:
            self._call_started = self.clock()
            try:
                ok = self.robot.command_twist(np.zeros(6), self.stop_decel)
            finally:
                self._call_started = None
            self._note_sent(False)
            return bool(ok)

    def stop(self, reason: str) -> bool:
        with self._lock:
            log.info("stopping the arm: %s", reason)
            self._call_started = self.clock()
            try:
                return bool(self.robot.stop(self.stop_decel))
            finally:
                self._call_started = None
                self._note_sent(False)

    def close(self) -> None:
        self._closed.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def _note_sent(self, moving: bool) -> None:
        now = self.clock()
        self._last_command_t = self.last_sent_t = now
        self._timeout.note_sent(now, moving)

    def _keep_alive(self) -> None:
        kick = getattr(self.robot, "kick_watchdog", None)
        while not self._closed.wait(self.period_s):
            if not self._lock.acquire(timeout=self.period_s):
                self._check_stuck()
                continue
            reason = None
            try:
                now = self.clock()
                expired = self._timeout.check(now)
                if expired is not None:
                    self.timeouts += 1
                    reason = f"{expired.reason} ({expired.message})"
                    log.warning("speedStop: %s", reason)
                    try:
                        self.robot.stop(self.stop_decel)
                    except Exception as exc:  # the independent stop path must not die
                        log.error("speedStop failed: %s", exc)
                elif kick is not None and now - self._last_command_t > self.period_s:
                    try:
                        kick()
                    except Exception as exc:
                        log.debug("watchdog kick failed: %s", exc)
            finally:
                self._lock.release()
            if reason and self.on_timeout:
                self.on_timeout(reason)

    def _check_stuck(self) -> None:
        """Runs while another thread holds the channel: a robot call blocked for stuck_after_s."""
        started = self._call_started
        if started is None or self._stuck_reported:
            return
        blocked = self.clock() - started
        if blocked <= self.stuck_after_s:
            return
        self._stuck_reported = True
        reason = f"robot-link-stuck (a robot call blocked for {blocked * 1000:.0f} ms)"
        log.error("%s: stopping through the independent path", reason)
        if self.independent_stop is not None:
            try:
                self.independent_stop()
            except Exception as exc:
                log.error("independent stop failed: %s", exc)
        if self.on_timeout:
            self.on_timeout(reason)
