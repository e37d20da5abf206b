"""Files in shared memory that the processes of a simulated cell map on one host: the render process's
frames (frame_ring.py) and the emulator's joint angles (ur_emulator/joint_mirror.py)."""

from __future__ import annotations

import mmap
import os
import tempfile


def shared_folder() -> str:
    """/dev/shm (memory, not disk), or the temp folder where there is none."""
    return "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()


def create_shared_file(size: int, prefix: str, name: str | None = None) -> str:
    """A new file of `size` zero bytes in the shared folder, for this user only (0600): `name`, or a name
    of its own starting with `prefix`. Its blocks are reserved now (posix_fallocate): a folder with too
    little space is an OSError (ENOSPC) here, not a SIGBUS in whichever process first writes a page of
    the mapping. Removed again when it cannot be sized."""
    folder = shared_folder()
    if name is None:
        fd, path = tempfile.mkstemp(prefix=prefix, dir=folder)
    else:
        path = os.path.join(folder, name)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.ftruncate(fd, size)
        os.posix_fallocate(fd, 0, size)
    except BaseException:
        os.unlink(path)
        raise
    finally:
        os.close(fd)
    return path


def map_shared_file(path: str, size: int) -> mmap.mmap:
    """The first `size` bytes of the file, mapped read-write and shared with every process mapping it."""
    fd = os.open(path, os.O_RDWR)
    try:
        return mmap.mmap(fd, size)
    finally:
        os.close(fd)
