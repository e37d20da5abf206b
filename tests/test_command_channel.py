"""The command channel never leaves a twist latched: a stale command is followed by speedStop."""

import threading
import time

import numpy as np

from vservo.daemon.command_channel import CommandChannel
from vservo.servo.stop_reason import StopCode, StopReason
from vservo.sim_backends.ur_emulator.link import wait_until


class RecordingRobot:
    """A robot at the hardware boundary that only records what it was told."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, float]] = []
        self.lock = threading.Lock()

    def _log(self, name: str) -> bool:
        with self.lock:
            self.calls.append((name, time.monotonic()))
        return True

    def command_twist(self, V_B, accel) -> bool:
        return self._log("speedL")

    def stop(self, decel) -> bool:
        return self._log("speedStop")

    def kick_watchdog(self) -> bool:
        return self._log("kick")

    def restart_control_script(self) -> None:
        self._log("restart")

    def independent_stop(self) -> str:
        self._log("dashboard-stop")
        return "Stopped"

    def names(self) -> list[str]:
        with self.lock:
            return [n for n, _ in self.calls]


def test_stale_twist_is_stopped_and_reported():
    robot = RecordingRobot()
    reasons: list[StopReason] = []
    channel = CommandChannel(robot, command_timeout_s=0.05, stop_decel=2.0, on_timeout=reasons.append)
    channel.start()
    try:
        assert channel.send(np.array([0.1, 0, 0, 0, 0, 0]), 0.5)
        assert wait_until(lambda: "speedStop" in robot.names())
        assert reasons and reasons[0].code is StopCode.COMMAND_TIMEOUT
        sent = dict((n, t) for n, t in robot.calls if n in ("speedL", "speedStop"))
        assert sent["speedStop"] - sent["speedL"] >= 0.05
        assert channel.timeouts == 1
    finally:
        channel.close()


def test_fresh_commands_are_not_stopped_and_watchdog_is_kicked_between_them():
    robot = RecordingRobot()
    channel = CommandChannel(robot, command_timeout_s=0.2, stop_decel=2.0)
    channel.start()
    try:
        for _ in range(10):
            channel.send(np.array([0.0, 0.05, 0, 0, 0, 0]), 0.5)
            time.sleep(0.03)
        names = robot.names()
        assert "speedStop" not in names
        assert "kick" in names
    finally:
        channel.close()


def test_zero_twist_is_sent_as_a_stop():
    robot = RecordingRobot()
    channel = CommandChannel(robot, command_timeout_s=0.2, stop_decel=2.0)
    assert channel.send(np.zeros(6), 0.5)
    assert robot.names() == ["speedStop"]
