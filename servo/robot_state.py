"""What a robot controller reports, as the pure core (the safety filter, the watchdog rules) reads it.
Drivers fill it in (vservo.drivers.interfaces re-exports it with the other seams)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

REST_RAD_S = 1e-3  # every joint slower than this (rad/s): the arm is at rest


@dataclass
class RobotState:
    """What the controller reports. `X_BE` is the TCP pose in the base frame; `timestamp` is the
    controller's own clock (s) and must advance while the link is alive."""

    q: Array
    qd: Array
    X_BE: Array
    V_B: Array  # actual TCP twist (v, ω) in the base frame
    timestamp: float
    t_received: float  # host-monotonic time this state was read
    safety_mode: int = 1  # 1 normal, 3 protective stop, 7 (or e-stop flag) emergency
    robot_mode: int = 7  # 7 running
    runtime_state: int = 2  # 2 playing
    protective_stopped: bool = False
    emergency_stopped: bool = False
    program_running: bool = True

    @property
    def stopped_by_safety(self) -> bool:
        return self.protective_stopped or self.emergency_stopped


def joints_at_rest(qd: Array) -> bool:
    """True when every joint speed (rad/s) is below REST_RAD_S."""
    return bool(np.max(np.abs(np.asarray(qd, dtype=float))) < REST_RAD_S)
