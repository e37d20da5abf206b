"""A servo that cannot make progress because the safety filter holds its twist down: which stage (a
workspace wall, a joint limit, a singularity, a pair near the clearance), by how much, and for how long.

The filter's slow-downs are meant to act for a moment (servo/safety/filter.py); a goal the arm cannot
reach (beyond its reach, behind a wall, through a singularity) makes one of them act for good, and the
run then sits still until its time is up. `BlockageMonitor` sees that from each tick's asked and passed
twists, so the loop can log it after BLOCKED_AFTER_S and name it in the run's end reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vservo.servo.safety import stages
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.safety.status import SafetyStatus, most_severe

Array = np.ndarray

HELD_FRACTION = 0.25  # the filter passes less than this of the asked twist (after the speed cap)
BLOCKED_AFTER_S = 1.0  # held that long without a break: blocked
BLOCKING = (SafetyStatus.WORKSPACE_LIMIT, SafetyStatus.JOINT_LIMIT, SafetyStatus.SINGULARITY_SLOWDOWN,
            SafetyStatus.COLLISION_SLOWDOWN)
_NAMES = {SafetyStatus.WORKSPACE_LIMIT: "workspace wall", SafetyStatus.JOINT_LIMIT: "joint limit",
          SafetyStatus.SINGULARITY_SLOWDOWN: "singularity", SafetyStatus.COLLISION_SLOWDOWN: "collision"}


@dataclass(frozen=True)
class Blockage:
    """The twist held down by one stage since `since` (host monotonic s); `passed` is the fraction of the
    asked twist the filter let through on the latest tick, `detail` what holds it (the condition number,
    the joint and its limit, the wall)."""

    stage: SafetyStatus
    since: float
    passed: float
    detail: str

    def describe(self, now: float) -> str:
        """`singularity (cond 30) for 58 s`."""
        return f"{_NAMES[self.stage]} ({self.detail}) for {now - self.since:.0f} s"


def passed_fraction(V_asked: Array, V_out: Array, limits: SafetyLimits) -> float:
    """How much of the asked twist (capped to the speed limits) the filter let through: the larger of
    the linear and angular parts' norm ratios (1 when nothing was asked)."""
    V_asked = np.asarray(V_asked, dtype=float)
    capped = stages.speed_scale(V_asked, limits.max_linear_m_s, limits.max_angular_rad_s) * V_asked
    ratios = [float(np.linalg.norm(V_out[s]) / n) for s in (slice(0, 3), slice(3, 6))
              if (n := float(np.linalg.norm(capped[s]))) > 1e-9]
    return max(ratios, default=1.0)


def _detail(stage: SafetyStatus, limits: SafetyLimits, q: Array, p: Array, cond: float, pair: str) -> str:
    if stage is SafetyStatus.COLLISION_SLOWDOWN:
        return pair
    if stage is SafetyStatus.SINGULARITY_SLOWDOWN:
        return (f"cond {cond:.0f}, slowed from {limits.singularity_slow:g}, stopped at "
                f"{limits.singularity_stop:g}")
    if stage is SafetyStatus.JOINT_LIMIT:
        to_lo, to_hi = q - limits.q_lo, limits.q_hi - q
        j = int(np.argmin(np.minimum(to_lo, to_hi)))
        end, limit = ("lower", limits.q_lo[j]) if to_lo[j] <= to_hi[j] else ("upper", limits.q_hi[j])
        return (f"joint {j + 1} at {math.degrees(q[j]):.1f}°, {math.degrees(abs(q[j] - limit)):.1f}° from "
                f"its {end} limit {math.degrees(limit):.1f}°")
    to_lo, to_hi = p - limits.lower_box, limits.upper_box - p
    axis = int(np.argmin(np.minimum(to_lo, to_hi)))
    lower = to_lo[axis] <= to_hi[axis]
    end, wall = ("lower", limits.lower_box[axis]) if lower else ("upper", limits.upper_box[axis])
    return (f"TCP {'xyz'[axis]} = {p[axis]:.3f} m, {abs(p[axis] - wall) * 1000:.0f} mm from the {end} "
            f"wall {wall:g} m")


class BlockageMonitor:
    """Fed every filtered tick; `current` is the blockage lasting BLOCKED_AFTER_S or more, else None."""

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        self._since: float | None = None
        self.current: Blockage | None = None

    def update(self, now: float, V_asked: Array, V_out: Array, reasons: tuple[SafetyStatus, ...],
               q: Array, p: Array, cond: float, pair: str = "") -> None:
        """One filtered tick: the asked and passed twists (B, m/s and rad/s), the stages that acted, the
        joint angles (rad), the TCP position in B (m), the Jacobian's condition number and the pair the
        collision stage slowed (SafetyResult.collision)."""
        held = [r for r in reasons if r in BLOCKING]
        passed = passed_fraction(V_asked, V_out, self.limits)
        if not held or passed >= HELD_FRACTION:
            self.current, self._since = None, None
            return
        if self._since is None:
            self._since = now
        if now - self._since >= BLOCKED_AFTER_S:
            detail = _detail(most_severe(held), self.limits, np.asarray(q, float), np.asarray(p, float), cond,
                             pair)
            self.current = Blockage(most_severe(held), self._since, passed, detail)

    def reset(self) -> None:
        self._since, self.current = None, None
