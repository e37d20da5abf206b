"""A ControlTarget over the daemon's StateMachine and ServoMetrics: the glue the service wires between
the API thread and the servo loop. The loop is reached only through two callbacks, so the API never
touches the robot itself; `on_stop` must stop the arm (speedStop through the command channel)."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from vservo.daemon.api.metrics import ServoMetrics
from vservo.daemon.api.requests import GoalSpec, StartRequest
from vservo.daemon.state_machine import State, StateMachine, Transition, TransitionError
from vservo.servo.errors import HardwareError

_MOVING = (State.SERVOING, State.CONVERGED, State.HOLDING)


def bind_metrics(sm: StateMachine, metrics: ServoMetrics) -> None:
    """Keeps the state gauge current and counts every fault by its stop code (a bounded label set)."""
    metrics.set_state(sm.state.value)

    def on_transition(t: Transition) -> None:
        metrics.set_state(t.dst.value)
        if t.dst is State.FAULT and t.src is not State.FAULT:
            metrics.count_fault(t.code, t.reason)

    sm.add_listener(on_transition)


RESET_WAIT_S = 90.0  # the most a reset waits for the recovery's outcome: 2 connect timeouts and a camera


class DaemonControl:
    """`recovers`: a reset is followed by the daemon's recovery (FAULT → IDLE → … → READY or FAULT), and
    `reset` answers with its outcome, waiting at most `reset_wait_s`."""

    def __init__(self, sm: StateMachine, metrics: ServoMetrics, on_start: Callable[[StartRequest], None],
                 on_stop: Callable[[str], None], history: int = 10,
                 run_in_progress: Callable[[], bool] = lambda: False, *, recovers: bool = False,
                 reset_wait_s: float = RESET_WAIT_S) -> None:
        self.sm, self._metrics = sm, metrics
        self._on_start, self._on_stop = on_start, on_stop
        self._run_in_progress = run_in_progress  # a servo loop is running (it may be holding)
        self._history = history
        self._lock = threading.Lock()  # one API command at a time
        self._recovers, self._reset_wait_s = recovers, reset_wait_s
        self._settled = threading.Condition()  # notified at every transition
        self._seq = 0  # transitions so far
        self._recent: deque[tuple[int, Transition]] = deque(maxlen=64)
        sm.add_listener(self._on_transition)

    def _on_transition(self, t: Transition) -> None:
        with self._settled:
            self._seq += 1
            self._recent.append((self._seq, t))
            self._settled.notify_all()

    def status(self) -> dict[str, Any]:
        recent = self.sm.history[-self._history:]
        return {"state": self.sm.state.value, "fault_reason": self.sm.fault_reason,
                "fault_code": self.sm.fault_code, "loop": self._metrics.figures(),
                "transitions": [{"t": t.t, "from": t.src.value, "to": t.dst.value, "reason": t.reason}
                                for t in recent]}

    def start(self, target_id: int, goal: GoalSpec | None, law: str | None) -> dict[str, Any]:
        """READY (or converged/holding) → SERVOING, then hands the request to the loop; if the loop
        refuses it the state goes back to READY with that reason and the error reaches the client.
        HOLDING inside a run is refused like SERVOING (409): that run's loop would never take the
        request; HOLDING after a run ended (tag lost, late frames) starts a new one."""
        with self._lock:
            if self.sm.state is State.HOLDING and self._run_in_progress():
                raise TransitionError("cannot start while holding: a run is in progress; POST /stop first")
            self.sm.transition(State.SERVOING, f"api start: tag {target_id}, law {law or 'configured'}")
            self._metrics.start_run()
            try:
                self._on_start(StartRequest(target_id, goal, law))
            except Exception as exc:
                self._on_stop(f"start refused: {exc}")
                if self.sm.state in _MOVING:
                    self.sm.transition(State.READY, f"start refused: {exc}")
                raise
        return {"state": self.sm.state.value}

    def stop(self, reason: str) -> None:
        """Always stops the arm, whatever the state; leaves servoing for READY."""
        with self._lock:
            self._on_stop(reason)
            if self.sm.state in _MOVING:
                self.sm.transition(State.READY, reason)

    def reset(self) -> dict[str, Any]:
        """FAULT → IDLE. With a daemon that recovers, answers once the recovery ended: READY, or
        HardwareError with the fault it latched again (a protective stop that cannot be unlocked yet, a
        robot that does not answer), or when it took longer than reset_wait_s. /stop is never held up."""
        with self._lock:
            with self._settled:
                before = self._seq
            self.sm.reset("api reset")
        if not self._recovers:
            return {"state": self.sm.state.value}
        deadline = time.monotonic() + self._reset_wait_s
        with self._settled:
            while (end := self._settled_after(before)) is None:
                if not self._settled.wait(max(0.0, deadline - time.monotonic())):
                    raise HardwareError(f"reset: the recovery has not ended after {self._reset_wait_s:g} s "
                                        f"(state {self.sm.state}); see GET /status", reason="reset-timeout")
        if end.dst is State.FAULT:
            raise HardwareError(f"reset: the recovery failed, the fault is latched again: {end.reason}",
                                reason="reset-failed")
        return {"state": end.dst.value, "reason": end.reason}

    def _settled_after(self, seq: int) -> Transition | None:
        """The first READY or FAULT after transition number `seq` (under self._settled)."""
        return next((t for n, t in self._recent if n > seq and t.dst in (State.READY, State.FAULT)), None)

    def metrics(self) -> str:
        return self._metrics.render()
