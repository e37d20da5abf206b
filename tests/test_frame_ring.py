"""sim_backends/frame_ring.py: the shared-memory frames between the render process and the loop. The
reader gets the newest frame, never a torn or overwritten one, and an error event once."""

from __future__ import annotations

import multiprocessing
import os
import time

import numpy as np
import pytest

from vservo.sim_backends.frame_ring import KIND_ERROR, KIND_FRAME, FrameRing

SHAPE = (48, 64, 3)


def _image(seq: int) -> np.ndarray:
    """Every pixel says which frame this is (so a torn or wrong image shows)."""
    return np.full(SHAPE, seq % 251, dtype=np.uint8)


@pytest.fixture
def ring():
    r = FrameRing.create(4, 1, SHAPE)
    yield r
    r.unlink()
    r.close()


def test_the_reader_gets_the_newest_frame_and_its_capture_time(ring):
    assert ring.newest() is None
    for seq in range(3):
        ring.put_frame(seq, 100.0 + seq, [_image(seq)])
    event = ring.newest()
    assert (event.number, event.kind, event.seq, event.t_capture) == (3, KIND_FRAME, 2, 102.0)
    (image,) = ring.images(event)
    assert np.array_equal(image, _image(2))


def test_a_frame_whose_slot_was_written_again_is_not_handed_out(ring):
    ring.put_frame(0, 0.0, [_image(0)])
    old = ring.newest()
    for seq in range(1, 5):  # four slots: frame 4 takes frame 0's
        ring.put_frame(seq, float(seq), [_image(seq)])
    assert ring.images(old) is None
    assert np.array_equal(ring.images(ring.newest())[0], _image(4))


def test_an_error_is_the_newest_event_until_a_frame_replaces_it(ring):
    ring.put_frame(0, 0.0, [_image(0)])
    ring.put_error("camera-timeout", "sim camera: no joint state ✗")
    event = ring.newest()
    assert event.kind == KIND_ERROR and event.error == "camera-timeout\tsim camera: no joint state ✗"
    ring.put_frame(1, 1.0, [_image(1)])
    assert ring.newest().kind == KIND_FRAME and ring.newest().seq == 1


def test_a_second_mapping_sees_the_writers_frames_and_the_name_can_go(ring):
    reader = FrameRing.attach(ring.path, 4, 1, SHAPE)
    ring.unlink()
    assert not os.path.exists(ring.path)
    ring.put_frame(7, 7.5, [_image(7)])
    event = reader.newest()
    assert event.seq == 7 and np.array_equal(reader.images(event)[0], _image(7))
    reader.close()


def test_a_stereo_ring_keeps_both_views_of_a_frame():
    ring = FrameRing.create(3, 2, SHAPE)
    try:
        ring.put_frame(5, 1.0, [_image(5), _image(6)])
        left, right = ring.images(ring.newest())
        assert np.array_equal(left, _image(5)) and np.array_equal(right, _image(6))
        with pytest.raises(ValueError, match="1 image"):
            ring.put_frame(6, 2.0, [_image(6)])
    finally:
        ring.unlink()
        ring.close()


def _write_fast(path: str, seconds: float) -> None:
    writer = FrameRing.attach(path, 2, 1, (480, 640, 3))
    seq, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        writer.put_frame(seq, float(seq), [np.full((480, 640, 3), seq % 251, dtype=np.uint8)])
        seq += 1
    writer.close()


def test_a_reader_racing_a_writer_in_another_process_never_gets_a_torn_or_wrong_image():
    """Two slots and a writer with no pause: the slot is rewritten while the reader copies it, often."""
    ring = FrameRing.create(2, 1, (480, 640, 3))
    writer = multiprocessing.get_context("spawn").Process(target=_write_fast, args=(ring.path, 3.0))
    writer.start()
    handed, refused = 0, 0
    try:
        deadline = time.monotonic() + 20.0
        while ring.newest() is None and time.monotonic() < deadline:
            time.sleep(0.001)
        while writer.is_alive():
            event = ring.newest()
            if event is None:  # the writer is mid-record
                continue
            images = ring.images(event)
            if images is None:
                refused += 1
                continue
            handed += 1
            values = np.unique(images[0])
            assert values.tolist() == [event.seq % 251], f"frame {event.seq} holds {values[:5]}"
    finally:
        writer.join(10)
        ring.unlink()
        ring.close()
    assert handed > 50
    print(f"handed out {handed}, refused {refused} (slot rewritten during the copy)")
