"""The emulated arm's joint angles in shared memory, for the simulated camera (sim-only, like the sim
channel): the emulator writes them at every controller period, a camera process reads them with no
request, no socket and no wait on the emulator's threads (a sim-channel `state` request costs both
processes a wake-up at every frame).

The file (/dev/shm) holds the number of the newest write and two slots that writes alternate between,
each with the number of the write in it (-1 while written), the host-monotonic time of the write, the
controller time and the six angles: a writer preempted halfway through one slot leaves the other one
whole, so a reader never waits on the emulator's scheduling. Its path comes from the sim channel
(`{"cmd": "mirror"}`); the emulator removes it when it closes. A reader refuses angles older than
`max_age_s`: a camera must not go on showing an arm whose emulator stopped.
"""

from __future__ import annotations

import contextlib
import os
import time

import numpy as np
from numpy.typing import NDArray

from vservo.servo.errors import HardwareError
from vservo.sim_backends.shared_file import create_shared_file, map_shared_file, shared_folder

Array = NDArray[np.float64]
_PREFIX, _SUFFIX = "vservo-emulator-", ".joints"
_SLOT_WORDS = 9  # write number, host time, controller time, q[6]
_SIZE = 8 + 2 * _SLOT_WORDS * 8


class JointMirror:
    def __init__(self, path: str, create: bool) -> None:
        """Maps the mirror file at `path`; `create`: this side (the emulator's) initialises it."""
        self.path = path
        self._map = map_shared_file(path, _SIZE)
        self._newest = np.frombuffer(self._map, dtype=np.int64, count=1)
        words = np.frombuffer(self._map, dtype=np.int64, count=2 * _SLOT_WORDS, offset=8)
        self._slot_write = words[::_SLOT_WORDS]  # the write number in each slot
        self._slots = np.frombuffer(self._map, dtype=np.float64, count=2 * _SLOT_WORDS, offset=8).reshape(
            2, _SLOT_WORDS)
        if create:
            self._newest[0] = -1
            self._slot_write[:] = -1
        self._writes = 0

    @classmethod
    def create(cls, host: str) -> JointMirror:
        """The emulator's side: a new file named after the emulator's host and process (and the files of
        emulators that were killed before they could remove theirs, removed)."""
        folder = shared_folder()
        _remove_orphans(folder)
        name = f"{_PREFIX}{host}-{os.getpid()}{_SUFFIX}"
        try:
            path = create_shared_file(_SIZE, _PREFIX, name=name)
        except OSError as exc:
            raise HardwareError(f"emulator joint mirror: no shared memory in {folder} for the arm's joint "
                                f"angles: {exc.strerror}", reason="camera-unavailable") from None
        try:
            return cls(path, create=True)
        except BaseException:
            os.unlink(path)
            raise

    @classmethod
    def attach(cls, path: str) -> JointMirror:
        try:
            return cls(path, create=False)
        except OSError as exc:
            raise HardwareError(f"emulator joint mirror {path}: {exc.strerror}") from None

    def publish(self, t_controller: float, q: Array) -> None:
        k = self._writes
        slot = k % 2
        self._slot_write[slot] = -1  # being written
        self._slots[slot, 1] = time.monotonic()
        self._slots[slot, 2] = t_controller
        self._slots[slot, 3:] = q
        self._slot_write[slot] = k
        self._newest[0] = k
        self._writes = k + 1

    def q(self, max_age_s: float = 0.1) -> Array:
        """The newest joint angles; HardwareError when they are older than `max_age_s` (the emulator
        stopped, or never started its controller)."""
        for _ in range(100):  # a retry only when the writer lapped this reader during its copy
            k = int(self._newest[0])
            values = self._slots[k % 2].copy()
            if k >= 0 and int(self._slot_write[k % 2]) == k:
                break
        else:
            raise HardwareError(f"emulator joint mirror {self.path}: no whole write to read")
        age = time.monotonic() - values[1]
        if age > max_age_s:
            raise HardwareError(f"emulator joint mirror: joint angles {age:.3g} s old (the emulator stopped)",
                                reason="camera-unavailable")
        return values[3:]

    def close(self, unlink: bool = False) -> None:
        self._newest = self._slot_write = self._slots = None  # type: ignore[assignment]
        self._map.close()
        if unlink:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)


def _remove_orphans(folder: str) -> None:
    """Mirror files whose emulator process no longer exists (a SIGKILL leaves its file behind)."""
    for name in os.listdir(folder):
        if not (name.startswith(_PREFIX) and name.endswith(_SUFFIX)):
            continue
        pid = name[:-len(_SUFFIX)].rpartition("-")[2]
        if pid.isdigit() and not os.path.exists(f"/proc/{pid}"):
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(folder, name))
