"""Frames from a camera process to its reader through shared memory (sim_backends/render_process.py).

The writer (one process) puts frame `seq` into slot seq mod `slots` and publishes it as the newest event;
an error (a frame that could not be made) is an event too. The reader takes the newest event it has not
taken: frames it was too slow for are never handed out (their numbers are gaps in Frame.seq, as with
drivers/frame_slot.py's one-frame slot in a process of its own). Nothing ever blocks the writer: a reader
that stops reading (an idle service) costs nothing, and its next read gets the newest frame.

Torn reads are caught by seqlocks: the newest-event record has a version word (odd while written), and
each image slot a word holding the seq of the frame in it (-1 while written), so a reader late by `slots`
frames retries on a newer one instead of returning an overwritten or half-written image. (Plain stores in
order: enough on x86's memory model, where the simulated cell runs.) The mapping is a file in /dev/shm
that the owner unlinks as soon as the writer has opened it: nothing outlives the two processes.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.sim_backends.shared_file import create_shared_file, map_shared_file

ERROR_TEXT_BYTES = 512
# the newest-event record: version, event number (1, 2, …), kind, seq, slot, t_capture, error length,
# and the reader's last read (host time)
_EVENT_WORDS = 8
KIND_FRAME, KIND_ERROR = 0, 1


@dataclass(frozen=True)
class Event:
    number: int  # 1 for the first event published, then +1 per event
    kind: int  # KIND_FRAME or KIND_ERROR
    seq: int
    slot: int
    t_capture: float
    error: str  # "reason\tmessage" for KIND_ERROR


def _size(slots: int, views: int, shape: tuple[int, ...]) -> int:
    return (_EVENT_WORDS + slots) * 8 + ERROR_TEXT_BYTES + slots * views * int(np.prod(shape))


class FrameRing:
    """`slots` image slots of `views` images (left, and right for a stereo pair) of `shape` uint8."""

    def __init__(self, path: str, slots: int, views: int, shape: tuple[int, ...], create: bool) -> None:
        """Maps the file at `path` (sized by `create`); `create`: this side initialises the slots."""
        if slots < 2 or views < 1:
            raise ValueError(f"frame ring: need slots >= 2 and views >= 1, got {slots}, {views}")
        self.path, self.slots, self.views, self.shape = path, int(slots), int(views), tuple(shape)
        header = (_EVENT_WORDS + self.slots) * 8 + ERROR_TEXT_BYTES
        self.size = _size(self.slots, self.views, self.shape)
        self._map = map_shared_file(path, self.size)
        words = np.frombuffer(self._map, dtype=np.int64, count=_EVENT_WORDS + self.slots)
        self._event = words[:_EVENT_WORDS]
        self._event_time = np.frombuffer(self._map, dtype=np.float64, count=1, offset=5 * 8)
        self._read_time = np.frombuffer(self._map, dtype=np.float64, count=1, offset=7 * 8)
        self._slot_seq = words[_EVENT_WORDS:]  # the seq of the frame in each slot
        if create:
            self._slot_seq[:] = -1
        self._error = np.frombuffer(self._map, dtype=np.uint8, count=ERROR_TEXT_BYTES,
                                    offset=(_EVENT_WORDS + self.slots) * 8)
        self._images = np.frombuffer(self._map, dtype=np.uint8, offset=header).reshape(
            self.slots, self.views, *self.shape)
        self._published = int(self._event[1])  # the writer's event count

    @classmethod
    def create(cls, slots: int, views: int, shape: tuple[int, ...]) -> FrameRing:
        """A new ring in the shared folder (/dev/shm), owned by the caller."""
        path = create_shared_file(_size(slots, views, tuple(shape)), prefix="vservo-frames-")
        try:
            return cls(path, slots, views, shape, create=True)
        except BaseException:
            os.unlink(path)
            raise

    @classmethod
    def attach(cls, path: str, slots: int, views: int, shape: tuple[int, ...]) -> FrameRing:
        return cls(path, slots, views, shape, create=False)

    def unlink(self) -> None:
        """Removes the file's name; both mappings stay valid. Harmless twice."""
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    # ------------------------------------------------------------ writer
    def put_frame(self, seq: int, t_capture: float, images: list[NDArray[np.uint8]]) -> None:
        """Frame `seq` into its slot, then published as the newest event."""
        if len(images) != self.views:
            raise ValueError(f"frame ring: {len(images)} image(s) for {self.views} view(s)")
        slot = seq % self.slots
        self._slot_seq[slot] = -1  # being written
        for view, image in enumerate(images):
            np.copyto(self._images[slot, view], image)
        self._slot_seq[slot] = seq
        self._publish(KIND_FRAME, seq, slot, t_capture, b"")

    def put_error(self, reason: str, message: str) -> None:
        """The newest event is an error: the reader raises it once (a later frame replaces it)."""
        self._publish(KIND_ERROR, -1, -1, 0.0, f"{reason}\t{message}".encode()[:ERROR_TEXT_BYTES])

    def _publish(self, kind: int, seq: int, slot: int, t_capture: float, error: bytes) -> None:
        self._event[0] += 1  # odd: the record is being written
        self._published += 1
        self._event[1:5] = (self._published, kind, seq, slot)
        self._event_time[0] = t_capture
        self._event[6] = len(error)
        self._error[:len(error)] = np.frombuffer(error, dtype=np.uint8)
        self._event[0] += 1

    def published(self) -> int:
        """How many events the writer has published."""
        return int(self._event[1])

    def last_read(self) -> float:
        """Host time of the reader's last read (0 before the first)."""
        return float(self._read_time[0])

    # ------------------------------------------------------------ reader
    def note_read(self, t: float) -> None:
        """The reader is reading now (the writer renders only for a reader: FrameRing.last_read)."""
        self._read_time[0] = t

    def newest(self) -> Event | None:
        """The newest event; None before the first one, and while the writer is mid-record (it wakes
        the reader when done: no spinning on a writer the scheduler preempted)."""
        version = int(self._event[0])
        number, kind, seq, slot = (int(v) for v in self._event[1:5])
        t_capture = float(self._event_time[0])
        error = bytes(self._error[:int(self._event[6])]).decode(errors="replace") if kind else ""
        if version % 2 or int(self._event[0]) != version or not number:
            return None
        return Event(number, kind, seq, slot, t_capture, error)

    def images(self, event: Event) -> list[NDArray[np.uint8]] | None:
        """Copies of the frame's images, or None when its slot holds another frame by now (or is being
        written)."""
        if int(self._slot_seq[event.slot]) != event.seq:
            return None
        copies = [self._images[event.slot, view].copy() for view in range(self.views)]
        return copies if int(self._slot_seq[event.slot]) == event.seq else None

    def close(self) -> None:
        self._event = self._event_time = self._read_time = self._slot_seq = self._error = self._images = None  # type: ignore[assignment]
        self._map.close()
