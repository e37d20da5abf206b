"""The service's life around the servo loop: READY once the cell is up, WATCHDOG while the loop ticks,
STOPPING then a safe stop of the arm on SIGTERM/SIGINT, and exit 0."""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator

from vservo.daemon.service.sdnotify import Notifier
from vservo.daemon.service.signals import StopSignals
from vservo.servo.stop_reason import StopReason

log = logging.getLogger(__name__)


class ServiceLifecycle:
    """`tick()` from the loop (any rate): pings the systemd watchdog at half its interval, so a hung
    loop — not a slow camera — is what makes systemd restart the service."""

    def __init__(self, notifier: Notifier | None = None, signals: StopSignals | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.notifier = notifier or Notifier.from_environ()
        self.signals = signals or StopSignals()
        self.clock = clock
        self._last_ping: float | None = None
        self._ping_lock = threading.Lock()

    @property
    def stop_event(self) -> threading.Event:
        """The event the loop polls (ServoLoop(stop_event=...))."""
        return self.signals.event

    def ready(self, status: str = "") -> None:
        self.notifier.ready(status)
        self._last_ping = self.clock()

    def tick(self, now: float | None = None) -> bool:
        """True when a watchdog ping went out."""
        interval = self.notifier.watchdog_s
        if interval is None:
            return False
        with self._ping_lock:
            now = self.clock() if now is None else now
            if self._last_ping is not None and now - self._last_ping < interval / 2:
                return False
            self._last_ping = now
            return self.notifier.watchdog()

    @contextlib.contextmanager
    def pinging(self) -> Iterator[None]:
        """Feeds the watchdog from a thread while a slow but bounded step runs in the main thread: a
        reconnect or an operator reset takes 5–10 s (the link child's spawn, ur-rtde's connect) against
        WatchdogSec=2 s. Each of those steps has its own timeouts, so this cannot hide a hang for long."""
        interval = self.notifier.watchdog_s
        if interval is None:
            yield
            return
        done = threading.Event()

        def feed() -> None:
            while not done.wait(interval / 4):
                self.tick()

        pinger = threading.Thread(target=feed, name="watchdog-pinger", daemon=True)
        pinger.start()
        try:
            yield
        finally:
            done.set()
            pinger.join()


def run_service(main: Callable[[ServiceLifecycle], None], safe_stop: Callable[[str], None],
                lifecycle: ServiceLifecycle | None = None) -> int:
    """Runs `main(lifecycle)` (it returns when lifecycle.stop_event is set or its work is done) with the
    stop signals installed; whatever happens, STOPPING=1 goes out and `safe_stop(reason)` stops the arm.
    Returns 0 after a signal or a normal return; exceptions propagate after the safe stop (the CLI
    turns them into one line and an exit code, and systemd restarts on failure)."""
    lc = lifecycle or ServiceLifecycle()
    reason = "finished"
    with lc.signals:
        try:
            main(lc)
        except BaseException as exc:
            reason = StopReason.from_error(exc).label
            raise
        finally:
            if lc.signals.received:
                reason = lc.signals.received
            lc.notifier.stopping(f"stopping: {reason}")
            try:
                safe_stop(reason)
            finally:
                lc.notifier.close()
    return 0
