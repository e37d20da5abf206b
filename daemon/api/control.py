"""A ControlTarget over the daemon's StateMachine and ServoMetrics: the glue the service wires between
the API thread and the servo loop. The loop is reached only through two callbacks, so the API never
touches the robot itself; `on_stop` must stop the arm (speedStop through the command channel)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from vservo.daemon.api.metrics import ServoMetrics
from vservo.daemon.api.requests import GoalSpec, StartRequest
from vservo.daemon.state_machine import State, StateMachine, Transition, TransitionError

_MOVING = (State.SERVOING, State.CONVERGED, State.HOLDING)


def bind_metrics(sm: StateMachine, metrics: ServoMetrics) -> None:
    """Keeps the state gauge current and counts every fault by its stop code (a bounded label set)."""
    metrics.set_state(sm.state.value)

    def on_transition(t: Transition) -> None:
        metrics.set_state(t.dst.value)
        if t.dst is State.FAULT and t.src is not State.FAULT:
            metrics.count_fault(t.code)

    sm.add_listener(on_transition)


class DaemonControl:
    def __init__(self, sm: StateMachine, metrics: ServoMetrics, on_start: Callable[[StartRequest], None],
                 on_stop: Callable[[str], None], history: int = 10,
                 run_in_progress: Callable[[], bool] = lambda: False) -> None:
        self.sm, self._metrics = sm, metrics
        self._on_start, self._on_stop = on_start, on_stop
        self._run_in_progress = run_in_progress  # a servo loop is running (it may be holding)
        self._history = history
        self._lock = threading.Lock()  # one API command at a time

    def status(self) -> dict[str, Any]:
        recent = self.sm.history[-self._history:]
        return {"state": self.sm.state.value, "fault_reason": self.sm.fault_reason,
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

    def reset(self) -> None:
        with self._lock:
            self.sm.reset("api reset")

    def metrics(self) -> str:
        return self._metrics.render()
