"""A child process that must not outlive its parent (the supervised robot link, the render process)."""

from __future__ import annotations

import ctypes
import signal

PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Linux: SIGTERM to this process when the parent thread that started it dies (callers also watch
    their pipe's EOF and getppid for the cases this misses)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        pass
