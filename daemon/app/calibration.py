"""The calibration capture's mover: the arm carries the camera through the grid with every twist through
the daemon's safety filter and command channel (calib/capture.py drives it)."""

from __future__ import annotations

import time

import numpy as np

from vservo.servo.errors import SafetyStopError


class SafeMover:
    """Twists through the daemon's safety filter and command channel."""

    def __init__(self, robot, channel, safety, accel: float) -> None:
        self.robot, self.channel, self.safety, self.accel = robot, channel, safety, accel

    def send(self, V_B: np.ndarray) -> None:
        res = self.safety.apply(V_B, self.robot.state(), time.monotonic())
        if res.stop:
            self.channel.stop(res.message)
            self.safety.reset()
            raise SafetyStopError(f"calibration capture stopped by the safety filter: {res.message}",
                                  reason=str(res.status))
        self.channel.send(res.V_B, self.accel)

    def stop(self, reason: str) -> None:
        self.channel.stop(reason)
        self.safety.reset()
