"""A child process that must not outlive its parent (the supervised robot link, the render process), and
the parent's logging handed on to it."""

from __future__ import annotations

import ctypes
import logging
import os
import signal
from dataclasses import dataclass

from vservo.drivers.stderr_logging import log_to_stderr

PR_SET_PDEATHSIG = 1
DEFAULT_LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def die_with_parent() -> None:
    """Linux: SIGTERM to this process when the parent thread that started it dies (callers also watch
    their pipe's EOF and getppid for the cases this misses)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def raise_priority(nice: int) -> bool:
    """Run this process at `nice` (below 0: ahead of ordinary work on a busy host) where the system
    allows it (CAP_SYS_NICE, or RLIMIT_NICE: systemd's LimitNICE=); False, unchanged, elsewhere. Linux
    keeps a nice value per thread and a new thread takes its creator's: call it before starting threads
    (those an import started already, a BLAS pool's, are set here too)."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) > nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
        except (OSError, AttributeError):
            return False
    return True


def parent_exited(parent_pid: int) -> bool:
    """True once `parent_pid` is no longer this process's parent (it died: we were re-parented)."""
    return os.getppid() != parent_pid


@dataclass(frozen=True)
class LogSetup:
    """The parent's logging, level and line format, for a spawned child: a fresh interpreter has no
    handler, and Python's last-resort one prints a bare message without time, level or logger."""

    level: int
    fmt: str

    @classmethod
    def of_this_process(cls) -> LogSetup:
        root = logging.getLogger()
        formats = [getattr(h.formatter, "_fmt", None) for h in root.handlers if h.formatter is not None]
        return cls(root.getEffectiveLevel(), next((f for f in formats if f), DEFAULT_LOG_FORMAT))

    def apply(self) -> None:
        """Log to stderr as the parent does (in the child, before anything logs): the same line format,
        the journal's priority prefixes when stderr is the journal (drivers/stderr_logging.py)."""
        log_to_stderr(self.level, self.fmt, force=True)
