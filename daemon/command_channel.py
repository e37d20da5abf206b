"""The only path by which twists reach the robot, with a keep-alive thread at robot rate.

ur-rtde's speedL repeats the last twist forever (docs/facts/ur-rtde-facts.md), so a stalled camera or
detector must never leave a twist latched: when no fresh command went out for `command_timeout_s`, the
keep-alive stops the arm and records why (the pure rule is servo/safety/watchdogs.py CommandTimeout).
Between commands it kicks the controller's RTDE watchdog, so only the death or hang of the whole process
(or of this thread) trips that watchdog; a slow or stalled loop is caught by the command timeout instead.

How the arm is stopped: speedStop blocks until standstill, and nothing kicks the RTDE watchdog during a
blocking call, so a brake longer than the watchdog period (0.26 rad/s at 2 rad/s² is 130 ms > 100 ms)
makes the controller stop the program mid-brake. Every stop therefore first sends a zero twist at the
stop deceleration (speedL ramps to it without blocking, the keep-alive kicks on), and speedStop follows
once the arm is at rest (or after `brake_s`), when it returns at once.

A robot call that does not return (ur-rtde blocks in speedL when the controller's stream freezes) holds
the channel: the keep-alive then stops kicking, so the RTDE watchdog halts the arm, and after
`stuck_after_s` it takes the independent stop path (dashboard `stop`) and reports "robot-link-stuck".
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from vservo.drivers.interfaces import Robot
from vservo.servo.robot_state import joints_at_rest
from vservo.servo.safety.watchdogs import CommandTimeout
from vservo.servo.stop_reason import StopCode, StopReason

log = logging.getLogger(__name__)


class CommandChannel:
    def __init__(self, robot: Robot, command_timeout_s: float, stop_decel: float,
                 on_timeout: Callable[[StopReason], None] | None = None, period_s: float = 0.01,
                 clock: Callable[[], float] = time.monotonic,
                 independent_stop: Callable[[], object] | None = None, stuck_after_s: float = 0.5,
                 brake_s: float = 0.5) -> None:
        self.robot = robot
        self.command_timeout_s = command_timeout_s
        self.stop_decel = stop_decel
        self.on_timeout = on_timeout
        self.period_s = period_s
        self.clock = clock
        # the path that stops the arm when the RTDE link itself is in doubt (dashboard `stop`)
        self.independent_stop = independent_stop or robot.independent_stop
        self.stuck_after_s = stuck_after_s
        self.brake_s = brake_s  # longest wait for standstill before speedStop is sent anyway
        self._lock = threading.Lock()
        self._timeout = CommandTimeout(command_timeout_s)
        self._last_command_t = clock()
        self._confirm_by: float | None = None  # braking: speedStop due at rest or by then
        self._call_started: float | None = None  # a robot call in flight since (host time)
        self._stuck_reported = False
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._keep_alive, name="vservo-keepalive", daemon=True)
        self.timeouts = 0
        self.last_sent_t: float | None = None  # host time the last command (twist or stop) went out

    def start(self) -> None:
        self._thread.start()

    @property
    def moving(self) -> bool:
        """True while a non-zero twist is latched on the robot."""
        return self._timeout.armed

    # ------------------------------------------------------------ commands (any thread)
    def send(self, V_B: np.ndarray, accel: float) -> bool:
        """Sends a twist now; a zero twist is sent as a stop so nothing stays latched."""
        V_B = np.asarray(V_B, dtype=float)
        with self._lock:
            moving = bool(np.any(V_B))
            self._confirm_by = None
            ok = self._call(lambda: self.robot.command_twist(V_B, accel) if moving
                            else self.robot.stop(self.stop_decel))
            self._note_sent(moving and bool(ok))
            return bool(ok)

    def hold(self) -> bool:
        """Brakes to rest without blocking (zero twist at the stop deceleration); the loop holds this
        way while it keeps ticking. No speedStop follows: the next tick may resume."""
        with self._lock:
            self._confirm_by = None
            return self._brake()

    def stop(self, reason: str) -> bool:
        """Brakes, waits for standstill (the keep-alive kicks meanwhile), then speedStop."""
        log.info("stopping the arm: %s", reason)
        with self._lock:
            ok = self._brake()
            self._confirm_by = None
        deadline = self.clock() + self.brake_s
        while self.clock() < deadline and not self._at_rest():
            time.sleep(self.period_s)
        with self._lock:
            try:
                return bool(self._call(lambda: self.robot.stop(self.stop_decel))) and ok
            finally:
                self._note_sent(False)

    def close(self) -> None:
        self._closed.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    # ------------------------------------------------------------ internals (lock held)
    def _call(self, fn: Callable[[], object]) -> object:
        self._call_started = self.clock()
        try:
            return fn()
        finally:
            self._call_started = None

    def _brake(self) -> bool:
        ok = self._call(lambda: self.robot.command_twist(np.zeros(6), self.stop_decel))
        self._note_sent(False)
        return bool(ok)

    def _note_sent(self, moving: bool) -> None:
        now = self.clock()
        self._last_command_t = self.last_sent_t = now
        self._timeout.note_sent(now, moving)

    def _at_rest(self) -> bool:
        try:
            return joints_at_rest(self.robot.state().qd)
        except Exception:
            return False

    # ------------------------------------------------------------ keep-alive thread
    def _keep_alive(self) -> None:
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
                    reason = expired
                    log.warning("stopping: %s", reason)
                    self._guarded(self._brake)
                    self._confirm_by = now + self.brake_s
                elif self._confirm_by is not None and (now >= self._confirm_by or self._at_rest()):
                    self._confirm_by = None
                    self._guarded(lambda: self._call(lambda: self.robot.stop(self.stop_decel)))
                    self._note_sent(False)
                elif now - self._last_command_t > self.period_s:
                    try:
                        self.robot.kick_watchdog()
                    except Exception as exc:
                        log.debug("watchdog kick failed: %s", exc)
            finally:
                self._lock.release()
            if reason and self.on_timeout:
                self.on_timeout(reason)

    @staticmethod
    def _guarded(fn: Callable[[], object]) -> None:
        try:
            fn()
        except Exception as exc:  # the keep-alive must not die
            log.error("stop command failed: %s", exc)

    def _check_stuck(self) -> None:
        """Runs while another thread holds the channel: a robot call blocked for stuck_after_s."""
        started = self._call_started
        if started is None or self._stuck_reported:
            return
        blocked = self.clock() - started
        if blocked <= self.stuck_after_s:
            return
        self._stuck_reported = True
        reason = StopReason(StopCode.ROBOT_LINK_STUCK, f"a robot call blocked for {blocked * 1000:.0f} ms")
        log.error("%s: stopping through the independent path", reason)
        self._guarded(self.independent_stop)
        if self.on_timeout:
            self.on_timeout(reason)
