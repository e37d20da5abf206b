"""Keeping the cyclic garbage collector's long pauses out of the servo loop.

A full (generation-2) collection walks every tracked object of the process: with numpy, OpenCV, MuJoCo
and ur-rtde loaded that can hold the GIL for longer than the RTDE watchdog's 100 ms
(bench/bench_gil_pause.py measures it).
The start-up heap lives as long as the process, so it is frozen (gc.freeze: moved to the permanent
generation, which no collection walks) when the cell is open and before the robot connects (the one
full collection that walks it runs before the RTDE watchdog is armed).
Full collections are made rare while the loop runs; young collections (generations 0 and 1) walk only
recent objects and stay short. Between runs a full collection walks only what is not frozen."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator

# generation-1 collections before a full one: a service run has no end, so full collections are made
# rare (every 10 000 × 10 × 700 net allocations), not switched off (cycles would pile up)
RARE_FULL = 10_000


def freeze_heap() -> None:
    """Collect what is garbage now, then freeze every surviving object (no collection walks it again)."""
    gc.collect()
    gc.freeze()


@contextlib.contextmanager
def no_full_collections() -> Iterator[None]:
    """For one servo run: the heap so far frozen, full collections made rare; on exit the thresholds
    come back and a full collection runs (the arm is at rest by then)."""
    freeze_heap()
    saved = gc.get_threshold()
    gc.set_threshold(saved[0], saved[1], max(saved[2], RARE_FULL))
    try:
        yield
    finally:
        gc.set_threshold(*saved)
        gc.collect()
