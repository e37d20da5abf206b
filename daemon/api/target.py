"""What the control API needs of the daemon. The daemon implements it; tests use a fake."""

from __future__ import annotations

from typing import Any, Protocol

from vservo.daemon.api.requests import GoalSpec


class ControlTarget(Protocol):
    def status(self) -> dict[str, Any]:
        """JSON-able; at least "state" (daemon.state_machine.State value) and "fault_reason"."""
        ...

    def start(self, target_id: int, goal: GoalSpec | None, law: str | None) -> dict[str, Any] | None:
        """Starts servoing (None: configured goal / law). Raises TransitionError when the state does not
        allow it (→ 409), InputError for an unknown law or target (→ 422), HardwareError (→ 503)."""
        ...

    def stop(self, reason: str) -> None:
        """Stops the arm (speedStop) and leaves servoing; always allowed."""
        ...

    def reset(self) -> dict[str, Any] | None:
        """Clears a latched fault and returns once the recovery ended (JSON-able: its state); TransitionError
        when there is none (→ 409), HardwareError when the recovery failed (→ 503)."""
        ...

    def metrics(self) -> str:
        """Prometheus text (daemon.api.metrics.ServoMetrics.render())."""
        ...
