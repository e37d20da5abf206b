"""How every vservo process logs: one record a line on stderr, `LEVEL logger: message`, the time in
front unless journald records the stream (it stamps each line itself).

Under journald (stderr is the stream $JOURNAL_STREAM names, as systemd sets it for a unit) every line
starts with its syslog priority as sd-daemon(3) defines the prefixes: `<3>` error, `<4>` warning, `<6>`
info, `<7>` debug (`<2>` critical). journald takes the prefix off and files the line at that priority,
so `journalctl -u vservo -p warning` shows warnings and worse.

Other libraries' INFO and DEBUG records (OpenGL, foxglove, ...) are left out unless the level is DEBUG
(`vservo -v`); their warnings and errors always show.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

OWN_LOGGERS = ("vservo", "ur_emulator")  # the top-level logger names of our own code
BODY_FORMAT = "%(levelname)s %(name)s: %(message)s"
TIMED_FORMAT = "%(asctime)s " + BODY_FORMAT

# sd-daemon(3): <2> SD_CRIT, <3> SD_ERR, <4> SD_WARNING, <6> SD_INFO, <7> SD_DEBUG
_PRIORITIES = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6))


def syslog_priority(levelno: int) -> int:
    """The syslog priority of a logging level (a level between two named ones takes the lower's)."""
    return next((p for level, p in _PRIORITIES if levelno >= level), 7)


def on_journal(stream: TextIO) -> bool:
    """True when `stream` is the journal stream systemd named in $JOURNAL_STREAM ("DEVICE:INODE", in
    decimal): a child whose stderr was redirected elsewhere inherits the variable but is not on it."""
    device, _, inode = os.environ.get("JOURNAL_STREAM", "").partition(":")
    if not (device.isdecimal() and inode.isdecimal()):
        return False
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError, AttributeError):  # closed, or not a real file descriptor
        return False
    return (st.st_dev, st.st_ino) == (int(device), int(inode))


def default_format(body: str = BODY_FORMAT, stream: TextIO | None = None) -> str:
    """`body` with the time in front, unless the stream is the journal."""
    return body if on_journal(stream or sys.stderr) else "%(asctime)s " + body


class JournalFormatter(logging.Formatter):
    """Each line of a record (a traceback's too) with the record's syslog priority in front."""

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{syslog_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in (super().format(record).splitlines() or [""]))


class OwnOrWarning(logging.Filter):
    """Our records at any level; other libraries' only from WARNING up."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING or record.name.split(".", 1)[0] in OWN_LOGGERS


def stderr_handler(level: int, fmt: str | None = None) -> logging.Handler:
    """A stderr handler in the format above (`fmt` None: default_format()); below DEBUG level it
    drops other libraries' INFO records."""
    handler = logging.StreamHandler(sys.stderr)
    fmt = fmt or default_format()
    handler.setFormatter(JournalFormatter(fmt) if on_journal(sys.stderr) else logging.Formatter(fmt))
    if level > logging.DEBUG:
        handler.addFilter(OwnOrWarning())
    return handler


def log_to_stderr(level: int, fmt: str | None = None, *, force: bool = False) -> None:
    """The root logger at `level` through stderr_handler (force: replace the handlers already there)."""
    logging.basicConfig(level=level, handlers=[stderr_handler(level, fmt)], force=force)
