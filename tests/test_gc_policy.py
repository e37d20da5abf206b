"""The garbage-collector policy of the servo loop (issue 9 item 1): no full collection, which walks the
whole heap while holding the GIL, runs during a run; the start-up heap is frozen; the interpreter's
thresholds come back afterwards and the deferred full collection runs then."""

from __future__ import annotations

import gc

from vservo.daemon.app.gc_policy import no_full_collections


class _Cycle:
    def __init__(self) -> None:
        self.me = self


def _collections_by_generation(work) -> dict[int, int]:
    seen = {0: 0, 1: 0, 2: 0}

    def count(phase: str, info: dict) -> None:
        if phase == "start":
            seen[info["generation"]] += 1

    gc.callbacks.append(count)
    try:
        work()
    finally:
        gc.callbacks.remove(count)
    return seen


def _churn() -> None:
    """Cyclic garbage enough for many generation-1 collections (with default thresholds: many full
    ones too); kept objects make the long-lived share grow, as a servo run's recordings and logs do."""
    kept = []
    for i in range(400_000):
        c = _Cycle()
        if i % 20 == 0:
            kept.append(c)


def test_a_servo_run_has_no_full_collection_and_the_thresholds_come_back():
    saved = gc.get_threshold()
    # whatever the process holds so far frozen: CPython runs a full collection only when the objects
    # that survived since the last one exceed 25 % of the long-lived heap, which a large test process
    # (all tests of the suite in it) would otherwise make too big for the churn to reach
    gc.freeze()
    gc.collect()
    baseline = _collections_by_generation(_churn)
    assert baseline[2] > 0  # the churn does trigger full collections without the policy

    def run() -> None:
        with no_full_collections():
            assert gc.get_freeze_count() > 0  # the heap so far is frozen
            _churn()

    try:
        seen = _collections_by_generation(run)
        assert seen[0] > 0  # young collections go on
        assert seen[2] == 2  # only the policy's own: before the run (freeze) and after it
        assert gc.get_threshold() == saved
    finally:
        gc.unfreeze()
        gc.set_threshold(*saved)
