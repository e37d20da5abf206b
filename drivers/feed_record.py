"""A robot link's own record of when it fed the controller's RTDE watchdog: the host-monotonic time of
every write that updates the watched register (a kick, any command), so that when the controller stops
the program the link can show whether its feed was late (its longest gap between two feeds) or not."""

from __future__ import annotations

import itertools
import threading
import time
from collections import deque

WINDOW_S = 10.0  # how far back the record reaches


class FeedRecord:
    def __init__(self, window_s: float = WINDOW_S, clock=time.monotonic) -> None:
        self.window_s = window_s
        self.clock = clock
        self._times: deque[float] = deque()
        self._lock = threading.Lock()

    def fed(self, at: float | None = None) -> None:
        """A write that updates the watched register was handed to the kernel `at` (host-monotonic; None:
        just now)."""
        now = self.clock() if at is None else at
        with self._lock:
            self._times.append(now)
            while self._times and self._times[0] < now - self.window_s:
                self._times.popleft()

    @property
    def last(self) -> float | None:
        with self._lock:
            return self._times[-1] if self._times else None

    def longest_gap_s(self) -> float | None:
        """The longest time between two feeds within the window, counting the one still open up to now;
        None before two."""
        now = self.clock()
        with self._lock:
            times = [*self._times, now]
        if len(times) < 2:
            return None
        return max(b - a for a, b in itertools.pairwise(times))

    def describe(self, period_s: float) -> str:
        """One line of evidence for a program the controller stopped."""
        last, gap = self.last, self.longest_gap_s()
        if last is None or gap is None:
            return "this link has not fed the RTDE watchdog yet"
        ago_ms = (self.clock() - last) * 1e3
        return (f"this link fed the RTDE watchdog {ago_ms:.0f} ms before, never more than {gap * 1e3:.0f} ms "
                f"apart over the last {self.window_s:.0f} s (the controller stops the program after "
                f"{period_s * 1e3:.0f} ms)")
