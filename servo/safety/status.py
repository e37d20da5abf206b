"""Why the safety filter changed or refused a command: one code per reason, like MoveIt Servo's status
codes (docs/facts/ur-rtde-facts.md, "How the anchors stop a robot"), plus the reasons MoveIt lacks."""

from __future__ import annotations

from collections.abc import Iterable
from enum import StrEnum


class SafetyStatus(StrEnum):
    """Values are the machine-readable reasons recorded with every stop ("safety:<value>")."""

    OK = "ok"
    ACCEL_LIMITED = "accel-limited"
    JERK_RELAXED = "jerk-relaxed"  # the jerk limit could not be met on the way to the target twist
    SPEED_CAPPED = "speed-capped"
    JOINT_SPEED_CAPPED = "joint-speed-capped"
    WORKSPACE_LIMIT = "workspace-limit"  # motion toward a wall of the TCP box slowed (zero at the wall)
    JOINT_LIMIT = "joint-limit"  # motion toward a joint limit slowed (zero inside the margin)
    SINGULARITY_SLOWDOWN = "singularity-slowdown"
    COLLISION_SLOWDOWN = "collision-slowdown"  # a pair closing too fast: that part taken out
    # the statuses below always come with stop=True (speedStop, no twist sent)
    SINGULARITY_HALT = "singularity-halt"
    COLLISION_AHEAD = "collision-ahead"  # motion closing a pair at the clearance
    CANNOT_BRAKE = "cannot-brake"  # the accel limit does not allow to respect a position limit
    ROBOT_NOT_READY = "robot-not-ready"  # protective or emergency stop reported by the controller
    CLOCK_ERROR = "clock-error"  # `now` went backwards
    INVALID_ROBOT_STATE = "invalid-robot-state"
    INVALID_COMMAND = "invalid-command"  # NaN, Inf or wrong shape

    @property
    def severity(self) -> int:
        return _ORDER.index(self)

    @property
    def stops(self) -> bool:
        return self.severity >= _ORDER.index(SafetyStatus.SINGULARITY_HALT)


_ORDER = list(SafetyStatus)


def most_severe(statuses: Iterable[SafetyStatus]) -> SafetyStatus:
    return max(statuses, key=lambda s: s.severity, default=SafetyStatus.OK)
