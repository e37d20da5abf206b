"""The safety layer between the control law and the robot: a pure twist filter and pure watchdogs."""

from vservo.servo.safety.filter import FilterState, SafetyFilter, SafetyResult, safety_step
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.safety.status import SafetyStatus

__all__ = ["FilterState", "SafetyFilter", "SafetyLimits", "SafetyResult", "SafetyStatus", "safety_step"]
