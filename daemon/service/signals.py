"""SIGTERM (systemctl stop) and SIGINT (Ctrl-C) become a stop request the servo loop polls, so the arm
is always stopped by the normal path (speedStop, then exit 0) instead of dying mid-command."""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType, TracebackType

log = logging.getLogger(__name__)

class StopSignals:
    def __init__(self, signums: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT),
                 event: threading.Event | None = None) -> None:
        self.signums = signums
        self.event = event or threading.Event()
        self.received: str | None = None  # name of the first signal
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.received is None:
            self.received = name
            log.info("%s received: stopping the arm and exiting", name)
        else:
            log.warning("%s received again: still stopping", name)
        self.event.set()

    def install(self) -> StopSignals:
        """Must be called from the main thread (Python delivers signals there)."""
        for signum in self.signums:
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def restore(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)  # type: ignore[arg-type]
        self._previous.clear()

    def __enter__(self) -> StopSignals:
        return self.install()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.restore()
