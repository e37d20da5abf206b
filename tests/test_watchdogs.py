"""Watchdogs driven tick by tick with explicit times: each limit at, just under and just over."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vservo.drivers.interfaces import RobotState
from vservo.servo.safety.watchdogs import (
    CommandTimeout,
    FrameAge,
    FrameInterval,
    LoopOverrun,
    RobotStateFreshness,
    TargetLoss,
)
from vservo.servo.stop_reason import StopCode, first_reason


def robot_state(stamp: float, t_received: float) -> RobotState:
    return RobotState(q=np.zeros(6), qd=np.zeros(6), X_BE=np.eye(4), V_B=np.zeros(6), timestamp=stamp,
                      t_received=t_received)


def test_age_limits() -> None:
    w = FrameAge(0.1)
    assert w.check(10.0, 10.1) is None  # exactly at the limit is still fine
    late = w.check(10.0, 10.1001)
    assert late is not None and late.code is StopCode.FRAME_STALE and "100 ms" in late.message
    assert w.check(10.0, 9.95) is None  # 50 ms "in the future": clock jitter
    future = w.check(10.0, 9.8)
    assert future is not None and "future" in future.message
    assert w.check(None, 10.0) is not None


def test_loop_overrun_needs_consecutive_overruns() -> None:
    w = LoopOverrun(period_s=0.033, overrun_factor=2.0, max_consecutive=3)
    ticks = [0.01, 0.07, 0.07, 0.01, 0.07, 0.07, 0.07]  # tick durations in s; budget 66 ms
    results = [w.check(0.0, took) for took in ticks]
    assert [r is not None for r in results] == [False] * 6 + [True]
    assert w.total == 5 and results[-1].code is StopCode.LOOP_OVERRUN


def test_robot_state_must_advance() -> None:
    w = RobotStateFreshness(max_stale_s=0.05)
    assert w.check(robot_state(100.0, 0.0), 0.0) is None
    assert w.check(robot_state(100.002, 0.01), 0.01) is None
    # frozen stream: same controller stamp, fresh host reads
    assert w.check(robot_state(100.002, 0.05), 0.05) is None  # frozen 40 ms
    frozen = w.check(robot_state(100.002, 0.07), 0.07)  # frozen 60 ms
    assert frozen is not None and "not advanced for 60 ms" in frozen.message
    assert w.check(robot_state(100.1, 0.08), 0.08) is None  # it moves again
    back = w.check(robot_state(3.0, 0.09), 0.09)
    assert back is not None and "went back" in back.message


def test_robot_state_read_too_long_ago() -> None:
    w = RobotStateFreshness(max_stale_s=0.05)
    r = w.check(robot_state(1.0, t_received=0.0), now=0.2)
    assert r is not None and "read 200 ms ago" in r.message


def test_command_timeout_fires_once_per_latched_twist() -> None:
    w = CommandTimeout(0.1)
    assert w.check(5.0) is None  # nothing sent yet
    w.note_sent(1.0, moving=True)
    assert w.armed and w.check(1.099) is None
    fired = w.check(1.15)
    assert fired is not None and fired.code is StopCode.COMMAND_TIMEOUT and "150 ms" in fired.message
    assert w.check(2.0) is None and not w.armed  # speedStop went out: nothing latched any more
    w.note_sent(3.0, moving=False)  # a stop command never arms it
    assert w.check(9.0) is None
    w.note_sent(10.0, moving=True)
    assert w.check(10.2) is not None


def test_frame_interval_judges_consecutive_capture_times() -> None:
    w = FrameInterval(0.125)
    assert w.check(1.0) is None  # the first frame has no predecessor
    assert w.check(1.125) is None  # exactly at the limit
    gap = w.check(1.3)
    assert gap is not None and gap.code is StopCode.FRAME_INTERVAL and "175 ms between frames" in gap.message
    assert w.check(1.375) is None  # judged against the frame before, not the first one
    w.reset()
    assert w.check(9.0) is None


def test_target_loss_grace_period_starts_with_the_first_frame_and_restarts_when_seen() -> None:
    w = TargetLoss(0.5)
    assert w.check(10.0, StopCode.TAG_LOST, "tag not seen") is None  # the grace period starts here
    assert w.check(10.5, StopCode.TAG_LOST, "tag not seen") is None  # at the limit
    lost = w.check(10.51, StopCode.DETECTION_OUTLIER, "outlier")
    assert lost is not None and lost.code is StopCode.DETECTION_OUTLIER and "510 ms" in lost.message
    w.seen(11.0)
    assert w.check(11.4, StopCode.TAG_LOST, "tag not seen") is None
    assert w.check(11.6, StopCode.TAG_LOST, "tag not seen").code is StopCode.TAG_LOST


def test_first_reason_keeps_order() -> None:
    a, b = FrameAge(0.1).check(0.0, 1.0), FrameAge(0.2).check(0.0, 1.0)
    assert first_reason(None, a, b) is a and first_reason(None, None) is None
    assert str(replace(a, message="x")) == "frame-stale: x"
