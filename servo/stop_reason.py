"""Why a servo run stopped, held or ended: one typed value from every source (the pipeline, the command
channel, the watchdogs, the controller's flags, hardware errors), so that no code ever parses a reason
string. The code says what happened and is the only label the metrics use (a bounded set); the
outcome decides the state the run ends in; the message is the one line for the operator.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from vservo.servo.errors import VservoError
from vservo.servo.safety.status import SafetyStatus


class Outcome(StrEnum):
    """What a stop means for the run (daemon/loop.py end state)."""

    HOLD = "hold"  # the arm brakes to rest; the run resumes on fresh data or ends in HOLDING
    FAULT = "fault"  # latched until an operator resets
    CONVERGED = "converged"
    ENDED = "ended"  # an orderly end asked for by a person or a signal: back to READY


class StopCode(StrEnum):
    """Every reason a run can stop. The values are the labels recorded with the stop, printed in the
    run summary (`stop_reason`) and used as metric label values."""

    CONVERGED = "converged"
    STOP_REQUESTED = "stop-requested"  # SIGTERM / SIGINT
    API_STOP = "api-stop"  # the control API's POST /stop, or a service stopping
    MAX_DURATION = "max-duration"
    BLOCKED = "blocked"  # max-duration while the safety filter held the twist down (servo/safety/blockage.py)
    TAG_LOST = "tag-lost"
    DETECTION_OUTLIER = "detection-outlier"
    DEPTH_INVALID = "depth-invalid"
    FRAME_STALE = "frame-stale"
    FRAME_INTERVAL = "frame-interval"
    LOOP_OVERRUN = "loop-overrun"
    COMMAND_TIMEOUT = "command-timeout"
    NAN_COMMAND = "nan-command"
    ROBOT_STATE_STALE = "robot-state-stale"
    ROBOT_LINK_STUCK = "robot-link-stuck"
    ROBOT_LINK_LOST = "robot-link-lost"
    ROBOT_REFUSED_COMMAND = "robot-refused-command"
    EMERGENCY_STOP = "emergency-stop"
    PROTECTIVE_STOP = "protective-stop"
    CONTROL_SCRIPT_NOT_RUNNING = "control-script-not-running"
    SAFETY_SINGULARITY_HALT = "safety:singularity-halt"
    SAFETY_COLLISION_AHEAD = "safety:collision-ahead"  # the message names the pair and its distance
    SAFETY_CANNOT_BRAKE = "safety:cannot-brake"
    SAFETY_ROBOT_NOT_READY = "safety:robot-not-ready"
    SAFETY_CLOCK_ERROR = "safety:clock-error"
    SAFETY_INVALID_ROBOT_STATE = "safety:invalid-robot-state"
    SAFETY_INVALID_COMMAND = "safety:invalid-command"
    SAFETY_HOLD = "safety:hold"  # the filter brought the twist to zero without a stop (at a wall or limit)
    PLAN_REFUSED = "plan-refused"  # no admissible path (the reason is the detail); nothing moved
    PLAN_PENDING = "plan-pending"  # the arm holds while the plan is being made (daemon/plan_worker.py)
    RECORDING_FAILED = "recording-failed"  # the run's recording cannot be written (a full disk)
    HARDWARE = "hardware"  # any other HardwareError / VservoError (its own reason is the detail)
    EXCEPTION = "exception"  # a bug: any other exception (its type is the detail)

    @property
    def outcome(self) -> Outcome:
        return _OUTCOME.get(self, Outcome.HOLD)


_OUTCOME: dict[StopCode, Outcome] = {
    StopCode.CONVERGED: Outcome.CONVERGED,
    StopCode.STOP_REQUESTED: Outcome.ENDED,
    StopCode.API_STOP: Outcome.ENDED,
    **{code: Outcome.FAULT for code in (
        StopCode.EMERGENCY_STOP, StopCode.PROTECTIVE_STOP, StopCode.CONTROL_SCRIPT_NOT_RUNNING,
        StopCode.ROBOT_STATE_STALE, StopCode.ROBOT_REFUSED_COMMAND, StopCode.ROBOT_LINK_STUCK,
        StopCode.ROBOT_LINK_LOST, StopCode.NAN_COMMAND, StopCode.SAFETY_ROBOT_NOT_READY,
        StopCode.SAFETY_INVALID_ROBOT_STATE, StopCode.RECORDING_FAILED, StopCode.HARDWARE,
        StopCode.EXCEPTION)},
}

# the safety filter's statuses that stop the arm, each with its own code: a status renamed or added
# without a code here fails at import (below), never turns a fault into a hold
_SAFETY_CODES: dict[SafetyStatus, StopCode] = {
    SafetyStatus.SINGULARITY_HALT: StopCode.SAFETY_SINGULARITY_HALT,
    SafetyStatus.COLLISION_AHEAD: StopCode.SAFETY_COLLISION_AHEAD,
    SafetyStatus.CANNOT_BRAKE: StopCode.SAFETY_CANNOT_BRAKE,
    SafetyStatus.ROBOT_NOT_READY: StopCode.SAFETY_ROBOT_NOT_READY,
    SafetyStatus.CLOCK_ERROR: StopCode.SAFETY_CLOCK_ERROR,
    SafetyStatus.INVALID_ROBOT_STATE: StopCode.SAFETY_INVALID_ROBOT_STATE,
    SafetyStatus.INVALID_COMMAND: StopCode.SAFETY_INVALID_COMMAND,
}
_missing = [s for s in SafetyStatus if s.stops and s not in _SAFETY_CODES]
if _missing:  # pragma: no cover - a programming error caught by any import
    raise RuntimeError(f"stopping safety statuses without a StopCode: {_missing}")

# HardwareError reasons with a code of their own: the RTDE link in doubt (drivers/robot_link), the
# recording
_ERROR_CODES: dict[str, StopCode] = {
    "robot-link-lost": StopCode.ROBOT_LINK_LOST,
    "robot-link-stuck": StopCode.ROBOT_LINK_STUCK,
    "robot-state-stale": StopCode.ROBOT_STATE_STALE,  # the robot link child found the stream frozen
    "recording-failed": StopCode.RECORDING_FAILED,  # drivers/recording/recorder.py RecordingError
}
_LINK_DOUBT = frozenset({StopCode.ROBOT_STATE_STALE, StopCode.ROBOT_LINK_STUCK, StopCode.ROBOT_LINK_LOST})


@dataclass(frozen=True)
class StopReason:
    code: StopCode
    message: str = ""  # one line for the operator
    detail: str | None = None  # HARDWARE: the error's own reason; EXCEPTION: the exception type
    pair: tuple[str, str] | None = None  # SAFETY_COLLISION_AHEAD: the two shapes (`camera`, `table`)

    @property
    def outcome(self) -> Outcome:
        return self.code.outcome

    @property
    def label(self) -> str:
        """What the summary and the recording show: the code, with the detail for hardware errors and
        exceptions ("hardware:camera-stall", "exception:ValueError")."""
        return f"{self.code.value}:{self.detail}" if self.detail else self.code.value

    @property
    def link_in_doubt(self) -> bool:
        """The RTDE link cannot be trusted to carry the stop: take the independent path first."""
        return self.code in _LINK_DOUBT

    def __str__(self) -> str:
        return f"{self.label}: {self.message}" if self.message else self.label

    @classmethod
    def from_safety(cls, status: SafetyStatus, message: str = "", pair: tuple[str, str] | None = None,
                    ) -> StopReason:
        return cls(_SAFETY_CODES[status], message, pair=pair)

    @classmethod
    def from_error(cls, exc: BaseException) -> StopReason:
        """A VservoError by its machine-readable reason; anything else is an exception (a bug)."""
        if isinstance(exc, VservoError):
            if exc.stop_code is not None:  # an error that names its own code (PlanningError)
                return cls(StopCode(exc.stop_code), exc.message, detail=exc.reason)
            code = _ERROR_CODES.get(exc.reason)
            return cls(code, exc.message) if code else cls(StopCode.HARDWARE, exc.message, detail=exc.reason)
        return cls(StopCode.EXCEPTION, str(exc), detail=type(exc).__name__)


def first_reason(*reasons: StopReason | None) -> StopReason | None:
    return next((r for r in reasons if r is not None), None)
