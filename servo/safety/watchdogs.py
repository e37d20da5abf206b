"""Pure watchdog checks: every freshness rule of the servo loop lives here, once. Each takes explicit
times (host-monotonic seconds) and returns None or a StopReason (servo/stop_reason.py); none reads a
clock, so tests and replay drive them tick by tick.

Why each exists (docs/facts/ur-rtde-facts.md): speedL latches the last twist forever, the controller
removes its RTDE watchdog whenever the script stops, and a frozen receive stream still answers with the
last values — so the age of everything the next command is built from must be checked.
"""

from __future__ import annotations

from typing import ClassVar

from vservo.servo.robot_state import RobotState
from vservo.servo.stop_reason import StopCode, StopReason


class _MaxAge:
    """Stop when the newest `what` is older than max_age_s, or stamped in the future by more than that
    (a clock mix-up between device and host, which would make every age look fine)."""

    code: ClassVar[StopCode]
    what: ClassVar[str]

    def __init__(self, max_age_s: float) -> None:
        if not max_age_s > 0:
            raise ValueError("max_age_s must be positive")
        self.max_age_s = max_age_s

    def check(self, t_newest: float | None, now: float) -> StopReason | None:
        if t_newest is None:
            return StopReason(self.code, f"no {self.what} yet")
        age = now - t_newest
        if age > self.max_age_s:
            return StopReason(self.code, f"{self.what} is {age * 1e3:.0f} ms old "
                              f"(limit {self.max_age_s * 1e3:.0f} ms)")
        if age < -self.max_age_s:
            return StopReason(self.code, f"{self.what} is stamped {-age * 1e3:.0f} ms in the future")
        return None


class FrameAge(_MaxAge):
    """Capture time of the frame the command is built from, to now."""

    code = StopCode.FRAME_STALE
    what = "camera frame"


class FrameInterval:
    """Two frames further apart (capture times) than max_interval_s: the camera dropped frames or
    stalled in between, so the view the next command is built from is late."""

    code = StopCode.FRAME_INTERVAL

    def __init__(self, max_interval_s: float) -> None:
        if not max_interval_s > 0:
            raise ValueError("max_interval_s must be positive")
        self.max_interval_s = max_interval_s
        self._prev: float | None = None

    def reset(self) -> None:
        self._prev = None

    def check(self, t_capture: float) -> StopReason | None:
        prev, self._prev = self._prev, t_capture
        if prev is None or t_capture - prev <= self.max_interval_s:
            return None
        return StopReason(self.code, f"{(t_capture - prev) * 1e3:.0f} ms between frames "
                          f"(limit {self.max_interval_s * 1e3:.0f} ms)")


class TargetLoss:
    """The grace period of a target that is not usable (lost, an outlier, no depth): the arm holds, and
    after timeout_s without a usable view the run stops with the cause. Judged on frame capture times
    (not the host clock), so replay decides the same; the period starts with the first frame."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._last_seen: float | None = None

    def reset(self) -> None:
        self._last_seen = None

    def seen(self, t_capture: float) -> None:
        self._last_seen = t_capture

    def check(self, t_capture: float, code: StopCode, what: str) -> StopReason | None:
        if self._last_seen is None:
            self._last_seen = t_capture
        lost_for = t_capture - self._last_seen
        if lost_for <= self.timeout_s:
            return None
        return StopReason(code, f"{what} for {lost_for * 1e3:.0f} ms (limit {self.timeout_s * 1e3:.0f} ms)")


class LoopOverrun:
    """A tick longer than overrun_factor × period is an overrun; max_consecutive in a row stop the arm
    (one late frame is normal, a loop that cannot keep up is not)."""

    code = StopCode.LOOP_OVERRUN

    def __init__(self, period_s: float, overrun_factor: float = 2.0, max_consecutive: int = 3,
                 min_budget_s: float = 0.0) -> None:
        self.budget_s = max(period_s * overrun_factor, min_budget_s)  # as age_limit_s, on the period
        self.max_consecutive = max_consecutive
        self.consecutive = 0
        self.total = 0

    def check(self, t_tick_start: float, now: float) -> StopReason | None:
        took = now - t_tick_start
        if took <= self.budget_s:
            self.consecutive = 0
            return None
        self.consecutive += 1
        self.total += 1
        if self.consecutive < self.max_consecutive:
            return None
        return StopReason(self.code, f"{self.consecutive} ticks in a row over {self.budget_s * 1e3:.0f} ms "
                          f"(last {took * 1e3:.0f} ms)")


def age_limit_s(periods: float, rate_hz: float, floor_s: float) -> float:
    """The loop's age limits (frame age and interval, tick time, a frozen controller timestamp): so many
    loop periods, never below `floor_s` (the time after which the arm has been stopped anyway): at
    30 Hz the periods decide, a 120 Hz loop is not held for ages a 30 Hz one accepts."""
    return max(periods / rate_hz, floor_s)


STATE_STALE_FLOOR_S = 0.1  # the RTDE watchdog period: a controller silent that long stopped the program
MIN_RTDE_RATE_HZ = 2.0 / STATE_STALE_FLOOR_S  # two robot states within the floor: one late is no stop


def robot_state_max_stale_s(rate_hz: float) -> float:
    """How long the controller's timestamp may stand still: 3 loop periods, STATE_STALE_FLOOR_S at least.
    One value for the loop's check and the robot link child's own (drivers/robot_link/child.py). The RTDE
    stream must be at least MIN_RTDE_RATE_HZ for it (robot.frequency_hz)."""
    return age_limit_s(3.0, rate_hz, STATE_STALE_FLOOR_S)


class RobotStateFreshness:
    """The controller's own timestamp must advance: a receive stream that froze keeps returning the last
    state with a fresh host read time. Also stops when the host has not read a state for max_stale_s."""

    code = StopCode.ROBOT_STATE_STALE

    def __init__(self, max_stale_s: float) -> None:
        self.max_stale_s = max_stale_s
        self._last_stamp: float | None = None
        self._advanced_at: float | None = None

    def check(self, state: RobotState, now: float) -> StopReason | None:
        frozen = self.check_stamp(float(state.timestamp), now)
        if frozen is not None:
            return frozen
        read_age = now - state.t_received
        if read_age > self.max_stale_s:
            return StopReason(self.code, f"robot state was read {read_age * 1e3:.0f} ms ago")
        return None

    def check_stamp(self, stamp: float, now: float) -> StopReason | None:
        """The timestamp rule alone, for a caller that reads nothing but the controller's timestamp."""
        if self._last_stamp is not None and stamp < self._last_stamp:
            return StopReason(self.code, f"controller timestamp went back from {self._last_stamp:.3f} s "
                              f"to {stamp:.3f} s (controller restarted?)")
        if self._last_stamp is None or stamp > self._last_stamp:
            self._last_stamp, self._advanced_at = stamp, now
        frozen = now - (self._advanced_at if self._advanced_at is not None else now)
        if frozen > self.max_stale_s:
            return StopReason(self.code, f"controller timestamp has not advanced for {frozen * 1e3:.0f} ms")
        return None


class CommandTimeout:
    """speedL latches the last twist forever: when the arm was told to move and no fresh command went out
    for timeout_s, stop it (MoveIt Servo's incoming_command_timeout, UR ExternalControl's read timeout).
    Fires once per latched twist; the next moving command re-arms it."""

    code = StopCode.COMMAND_TIMEOUT

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._last_sent: float | None = None
        self._moving = False

    @property
    def armed(self) -> bool:
        return self._moving

    def note_sent(self, now: float, moving: bool) -> None:
        """Call for every command that reached the robot; moving=False for a stop or a zero twist."""
        self._last_sent, self._moving = now, moving

    def check(self, now: float) -> StopReason | None:
        if not self._moving or self._last_sent is None:
            return None
        age = now - self._last_sent
        if age <= self.timeout_s:
            return None
        self._moving = False  # the caller sends speedStop now; nothing is latched after that
        return StopReason(self.code, f"{age * 1e3:.0f} ms without a fresh command "
                          f"(limit {self.timeout_s * 1e3:.0f} ms)")
