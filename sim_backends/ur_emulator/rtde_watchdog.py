"""The controller's RTDE watchdog (setWatchdog, docs/facts/ur-rtde-facts.md): the program stops when the
watched input register was not updated within 1/f s.

A controller reads its socket every period on a machine of its own; an emulator on the client's host can
be kept off the CPU for longer than that period, and would then blame the client for its own delay. So it
judges by when the updates *arrived* and by moments it knows nothing more had arrived, both on one clock:

- `fed(newest, count)`: `count` updates were read together, the newest having arrived at `newest`. Read
  one at a time (an emulator keeping up) each arrival is exact. Read together (they queued while the
  emulator did not read) only the newest arrival is known, so the watchdog expires only when even evenly
  spaced they could not all have come within a period of the one before: never for the emulator's delay.
- `quiet(at)`: nothing had arrived that was not read by `at` (the socket was found empty, everything
  read applied). It expires when that leaves more than a period since the last update, which is how a
  feed that truly stopped is caught, a period after its last update, while the emulator keeps running.

The clock is the kernel's receive clock in the emulator (arrival.py) and controller time for a
controller driven directly (tests), where every write arrives at the controller's current time.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RtdeWatchdog:
    register: str  # the watched input, e.g. input_int_register_0
    min_hz: float
    fed_at: float  # arrival of the newest update (or the arming)
    quiet_until: float = float("-inf")  # nothing arrived in (fed_at, quiet_until] but what was read

    def __post_init__(self) -> None:
        self.quiet_until = max(self.quiet_until, self.fed_at)

    @property
    def period_s(self) -> float:
        return 1.0 / self.min_hz

    def fed(self, newest: float, count: int = 1) -> float | None:
        """`count` updates read together, the newest arrived at `newest`: the time the watchdog expired
        before them, or None."""
        expired = self._expired(self.quiet_until)
        if expired is None and (newest - self.fed_at) / max(1, count) > self.period_s:
            expired = self.fed_at + self.period_s
        self.fed_at = max(self.fed_at, newest)
        self.quiet_until = max(self.quiet_until, self.fed_at)
        return expired

    def quiet(self, at: float) -> float | None:
        """Nothing unread had arrived by `at`: the time the watchdog expired, or None."""
        self.quiet_until = max(self.quiet_until, at)
        return self._expired(self.quiet_until)

    def _expired(self, known_until: float) -> float | None:
        return self.fed_at + self.period_s if known_until - self.fed_at > self.period_s else None
