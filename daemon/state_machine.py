"""The daemon's states: IDLE → CONNECTING → READY → SERVOING → CONVERGED / HOLDING,
and FAULT, latched with its reason until an explicit reset. Every transition is logged and kept with its
time and reason; listeners (the recorder, the metrics) see each one. Thread-safe: the servo loop, the
keep-alive and the control API all move it."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from vservo.servo.errors import InputError

log = logging.getLogger(__name__)


class State(StrEnum):
    IDLE = "idle"
    CONNECTING = "connecting"
    READY = "ready"
    SERVOING = "servoing"
    CONVERGED = "converged"
    HOLDING = "holding"  # servoing paused with the arm at rest (tag lost, safety halt)
    FAULT = "fault"


_MOTION_DONE = {State.READY, State.FAULT, State.IDLE}
ALLOWED: dict[State, frozenset[State]] = {
    State.IDLE: frozenset({State.CONNECTING}),
    State.CONNECTING: frozenset({State.READY, State.IDLE}),
    State.READY: frozenset({State.SERVOING, State.IDLE}),
    State.SERVOING: frozenset({State.CONVERGED, State.HOLDING} | _MOTION_DONE),
    State.CONVERGED: frozenset({State.SERVOING, State.HOLDING} | _MOTION_DONE),
    State.HOLDING: frozenset({State.SERVOING} | _MOTION_DONE),
    State.FAULT: frozenset(),  # only reset() leaves FAULT
}


class TransitionError(InputError):
    """A transition the state machine does not allow (the API answers 409 with this message)."""


@dataclass(frozen=True)
class Transition:
    t: float  # host-monotonic seconds
    src: State
    dst: State
    reason: str  # one line for the log, the recording and the API
    code: str | None = None  # the StopCode value of a stop (servo/stop_reason.py); metrics label by it


Listener = Callable[[Transition], None]


class StateMachine:
    def __init__(self, clock: Callable[[], float] = time.monotonic, history: int = 1000) -> None:
        self._clock = clock
        self._lock = threading.RLock()
        self._state = State.IDLE
        self._fault_reason: str | None = None
        self._fault_code: str | None = None  # the StopCode value of the latched fault, when it has one
        self._log: deque[Transition] = deque(maxlen=history)
        self._listeners: list[Listener] = []

    @property
    def state(self) -> State:
        return self._state

    @property
    def fault_reason(self) -> str | None:
        return self._fault_reason

    @property
    def fault_code(self) -> str | None:
        """The latched fault's StopCode value (servo/stop_reason.py), for machines; None without one."""
        return self._fault_code

    @property
    def history(self) -> list[Transition]:
        with self._lock:
            return list(self._log)

    def add_listener(self, listener: Listener) -> None:
        """Called with every Transition right after it happened, in order (under the lock: keep it short)."""
        with self._lock:
            self._listeners.append(listener)

    def can(self, dst: State) -> bool:
        return dst in ALLOWED[self._state] or (dst is State.FAULT)

    def transition(self, dst: State, reason: str, now: float | None = None, *,
                   code: str | None = None) -> Transition:
        """Moves to `dst`; TransitionError when not allowed (nothing changes then)."""
        if dst is State.FAULT:
            return self.fault(reason, now, code=code)
        with self._lock:
            if dst not in ALLOWED[self._state]:
                latched = self._state is State.FAULT
                detail = f" (latched: {self._fault_reason}; reset first)" if latched else ""
                raise TransitionError(f"cannot go from {self._state} to {dst}{detail}")
            record = self._record(dst, reason, now, code)
            self._notify(record)
        return record

    def fault(self, reason: str, now: float | None = None, *, code: str | None = None) -> Transition:
        """Latches FAULT with `reason`. A fault while already in FAULT keeps the first reason (the root
        cause) and is only logged and recorded."""
        with self._lock:
            if self._state is State.FAULT:
                record = Transition(self._now(now), State.FAULT, State.FAULT, f"also: {reason}", code)
                self._log.append(record)
                log.warning("further fault while latched on '%s': %s", self._fault_reason, reason)
            else:
                self._fault_reason, self._fault_code = reason, code
                record = self._record(State.FAULT, reason, now, code)
            self._notify(record)
        return record

    def reset(self, reason: str = "operator reset", now: float | None = None) -> Transition:
        """The only way out of FAULT, to IDLE (the daemon then reconnects)."""
        with self._lock:
            if self._state is not State.FAULT:
                raise TransitionError(f"nothing to reset: the daemon is {self._state}, not in fault")
            self._fault_reason = self._fault_code = None
            record = self._record(State.IDLE, reason, now)
            self._notify(record)
        return record

    def _now(self, now: float | None) -> float:
        return self._clock() if now is None else now

    def _record(self, dst: State, reason: str, now: float | None, code: str | None = None) -> Transition:
        record = Transition(self._now(now), self._state, dst, reason, code)
        self._state = dst
        self._log.append(record)
        level = logging.ERROR if dst is State.FAULT else logging.INFO
        log.log(level, "state %s -> %s: %s", record.src, record.dst, reason)
        return record

    def _notify(self, record: Transition) -> None:
        for listener in list(self._listeners):
            try:
                listener(record)
            except Exception as exc:  # a broken recorder must not break the safety path
                log.error("state listener failed: %s", exc)
