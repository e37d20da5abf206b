"""When a package reached this host: the kernel's receive time of each read (SO_TIMESTAMPNS, CLOCK_REALTIME)
and the same clock now, so that the emulator can judge the RTDE watchdog as a controller on its own
machine would, whatever this process's own scheduling delays (rtde_watchdog.py)."""

from __future__ import annotations

import array
import fcntl
import socket
import struct
import termios
import time

# asm-generic/socket.h: SO_TIMESTAMPNS_OLD, also the cmsg type SCM_TIMESTAMPNS; a struct timespec of longs
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@ll")


def kernel_now() -> float:
    """The clock the kernel stamps received packages with (CLOCK_REALTIME), in s."""
    return time.clock_gettime(time.CLOCK_REALTIME)


def enable_arrival_stamps(sock: socket.socket) -> bool:
    """Ask the kernel to stamp every read on `sock` with its receive time; False where it cannot."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def recv_stamped(sock: socket.socket, size: int = 65536) -> tuple[bytes, float | None]:
    """One non-blocking read: (data, kernel receive time of its newest segment, or None without a stamp).
    b"" at end of stream; BlockingIOError when nothing is queued."""
    data, ancdata, _, _ = sock.recvmsg(size, socket.CMSG_SPACE(_TIMESPEC.size), socket.MSG_DONTWAIT)
    for level, kind, payload in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(payload)
            return data, sec + nsec * 1e-9
    return data, None


def queued_bytes(sock: socket.socket) -> int:
    """Bytes received by the kernel and not yet read (FIONREAD); 0 for a socket that is gone."""
    buf = array.array("i", [0])
    try:
        fcntl.ioctl(sock.fileno(), termios.FIONREAD, buf, True)
    except (OSError, ValueError):
        return 0
    return int(buf[0])
