"""A servo held still by the safety filter says so: after a second the loop logs which stage holds the
twist down and by how much, and a run that times out so names it (`blocked: singularity (cond 30 …)
for 8 s`), instead of a bare max-duration."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from vservo.servo.kinematics import get_model
from vservo.servo.safety.blockage import BLOCKED_AFTER_S, BlockageMonitor, passed_fraction
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.safety.status import SafetyStatus

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.103"
LIMITS = SafetyLimits()
ASKED = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.2])
Q = np.deg2rad([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
P = np.array([-0.4, -0.1, 0.4])


def _feed(monitor: BlockageMonitor, ticks: int, passed: float, reasons, dt: float = 0.1, t0: float = 0.0):
    for k in range(ticks):
        monitor.update(t0 + k * dt, ASKED, passed * ASKED, reasons, Q, P, 29.5)
    return t0 + ticks * dt


def test_passed_fraction_is_the_larger_part_after_the_speed_cap():
    assert passed_fraction(ASKED, 0.1 * ASKED, LIMITS) == pytest.approx(0.1)
    V = np.array([1.0, 0, 0, 0, 0, 0])  # 1 m/s asked, capped at 0.25 m/s: 0.25 passes it all
    assert passed_fraction(V, 0.25 * V, LIMITS) == pytest.approx(1.0)
    assert passed_fraction(np.zeros(6), np.zeros(6), LIMITS) == 1.0  # nothing asked: nothing held


def test_a_twist_held_down_for_a_second_is_a_blockage_naming_its_stage():
    monitor = BlockageMonitor(LIMITS)
    held = (SafetyStatus.SINGULARITY_SLOWDOWN, SafetyStatus.ACCEL_LIMITED)
    t = _feed(monitor, 10, 0.02, held)  # 0.0 … 0.9 s: not yet
    assert monitor.current is None
    t = _feed(monitor, 3, 0.02, held, t0=t)
    assert monitor.current is not None and monitor.current.stage is SafetyStatus.SINGULARITY_SLOWDOWN
    assert monitor.current.since == 0.0 and monitor.current.passed == pytest.approx(0.02)
    assert monitor.current.describe(58.2) == ("singularity (cond 30, slowed from 17, stopped at 30) for 58 s")
    _feed(monitor, 1, 0.9, held, t0=t)  # it lets go: no blockage
    assert monitor.current is None


@pytest.mark.parametrize(("reasons", "passed"), [
    ((SafetyStatus.SPEED_CAPPED, SafetyStatus.ACCEL_LIMITED), 0.02),  # not a limiting stage
    ((SafetyStatus.JOINT_LIMIT,), 0.5),  # slowed, but moving
])
def test_what_is_not_a_blockage(reasons, passed):
    monitor = BlockageMonitor(LIMITS)
    _feed(monitor, 30, passed, reasons)
    assert monitor.current is None


def test_a_break_in_the_hold_restarts_the_clock():
    monitor = BlockageMonitor(LIMITS)
    t = _feed(monitor, 8, 0.0, (SafetyStatus.WORKSPACE_LIMIT,))
    t = _feed(monitor, 1, 1.0, (SafetyStatus.WORKSPACE_LIMIT,), t0=t)
    _feed(monitor, 8, 0.0, (SafetyStatus.WORKSPACE_LIMIT,), t0=t)
    assert monitor.current is None  # 0.8 s, a break, 0.8 s: never a second in a row


def test_the_joint_and_the_wall_are_named_with_their_distance():
    arm = get_model("ur5e")
    limits = SafetyLimits(q_min_rad=arm.q_min, q_max_rad=arm.q_max, qd_max_rad_s=arm.qd_max,
                          workspace_max_m=(0.85, 0.85, 0.41))
    monitor = BlockageMonitor(limits)
    q = Q.copy()
    q[2] = limits.q_hi[2] - np.deg2rad(4.0)
    for k in range(12):
        monitor.update(0.1 * k, ASKED, 0.0 * ASKED, (SafetyStatus.JOINT_LIMIT,), q, P, 5.0)
    assert monitor.current.detail == f"joint 3 at {np.degrees(q[2]):.1f}°, 4.0° from its upper limit " \
                                     f"{np.degrees(limits.q_hi[2]):.1f}°"
    monitor.reset()
    for k in range(12):
        monitor.update(0.1 * k, ASKED, 0.0 * ASKED, (SafetyStatus.WORKSPACE_LIMIT,), Q, P, 5.0)
    assert monitor.current.detail == "TCP z = 0.400 m, 10 mm from the upper wall 0.41 m"
    assert BLOCKED_AFTER_S == 1.0


@pytest.mark.sim
def test_a_ur3e_whose_goal_is_beyond_reach_ends_blocked_at_the_singularity(caplog):
    """config/sim.yaml with a UR3e: the tag is beyond its reach, the arm stretches out until the
    singularity slow-down holds it; the run says so in the log after a second and in its end reason."""
    from vservo.daemon.app.run import run_once
    from vservo.daemon.config import load_config

    config = load_config(REPO / "config" / "sim.yaml", [
        "robot.model=ur3e", f"robot.host={HOST}", "loop.max_duration_s=6", "camera.width=320",
        "camera.height=240"])
    with caplog.at_level(logging.INFO, logger="vservo.daemon.loop"):
        summary = run_once(config)
    assert not summary.converged and summary.stop_reason == "blocked", summary
    assert summary.stop_message.startswith("singularity (cond 30") and "no convergence within 6 s" in \
        summary.stop_message, summary.stop_message
    warned = [r.getMessage() for r in caplog.records if r.getMessage().startswith("blocked: singularity")]
    assert len(warned) == 1 and "the safety filter passes" in warned[0], warned
