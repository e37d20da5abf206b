"""The pure pieces of the safety filter, each a function of arrays. Twists are (v, ω) in B (speedL form),
joint rates q̇ = J⁺ V. The filter (filter.py) composes them; tests check each against closed forms."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vservo.servo.twist import ratio_cap, safe_norm, speed_scale  # noqa: F401 (speed_scale: a stage)

Array = NDArray[np.float64]


def _min_ratio_cap(magnitudes: Array, caps: Array) -> float:
    """min over coordinates of ratio_cap(magnitude, cap), all at once (1 for none)."""
    if magnitudes.shape != caps.shape:
        raise ValueError(f"shapes differ: {magnitudes.shape} and {caps.shape}")
    over = magnitudes > caps
    if not over.any():
        return 1.0
    return min(1.0, float(np.min(caps[over] / magnitudes[over])))


def joint_speed_scale(qd: Array, qd_cap: Array) -> float:
    return _min_ratio_cap(np.abs(qd), np.asarray(qd_cap, dtype=float))


def allowed_rate_toward_bound(x: Array, rate: Array, lo: Array, hi: Array, tau: float) -> Array:
    """Per coordinate, the largest speed allowed in the direction of `rate` so that x + rate·tau does not
    pass the bound it moves toward (zero at or beyond that bound); inf when moving away or still."""
    room = np.where(rate > 0, hi - x, np.where(rate < 0, x - lo, np.inf))
    return np.maximum(room, 0.0) / tau


def bound_scale(x: Array, rate: Array, lo: Array, hi: Array, tau: float) -> float:
    """Largest s in [0, 1] such that every coordinate moving toward a bound keeps x + s·rate·tau inside
    it (coordinates already past the bound they move toward give s = 0); the prediction q + J⁺V·dt of
    issue 4 over the horizon tau."""
    return _min_ratio_cap(np.abs(rate), allowed_rate_toward_bound(x, rate, lo, hi, tau))


def clamp_toward_walls(v: Array, p: Array, lo: Array, hi: Array, tau: float) -> Array:
    """Linear velocity with each component toward a wall of the TCP box reduced to what keeps
    p + v·tau inside; components along or away from the walls are kept, so the TCP can slide."""
    allowed = allowed_rate_toward_bound(p, v, lo, hi, tau)
    return np.sign(v) * np.minimum(np.abs(v), allowed)


def singularity_scale(cond: float, dcond: float, slow: float, stop: float) -> float:
    """MoveIt Servo's rule: moving toward a singularity (dcond > 0), scale linearly from 1 at `slow` to 0
    at `stop`; moving away is not slowed."""
    if dcond <= 0.0 or cond <= slow:
        return 1.0
    return max(0.0, (stop - cond) / (stop - slow))


def _ball_interval(u: Array, w: Array, r: float) -> tuple[float, float] | None:
    """The α with |α·u − w| <= r: a quadratic inequality in α (None when empty)."""
    uu, uw, ww = float(u @ u), float(u @ w), float(w @ w)
    if uu == 0.0:
        return (-math.inf, math.inf) if ww <= r * r else None
    disc = uw * uw - uu * (ww - r * r)
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    return (uw - root) / uu, (uw + root) / uu


def dynamics_step(prev: Array, target: Array, accel_prev: Array, dt: float,
                  max_accel: tuple[float, float], max_jerk: tuple[float | None, float | None],
                  ) -> tuple[Array, bool]:
    """Moves from `prev` toward `target` along the segment between them (out = prev + α(target − prev),
    α ∈ [0, 1]) as far as the accel limits allow in dt, and as far as the jerk limits allow when they can
    be met. Staying on the segment keeps every convex limit both ends satisfy (speed caps, the
    workspace and joint-limit half-spaces). Returns (out, jerk_met)."""
    d = target - prev
    if dt <= 0.0:
        return prev.copy(), True
    alpha = 1.0
    for part, a_max in ((slice(0, 3), max_accel[0]), (slice(3, 6), max_accel[1])):
        alpha = min(alpha, ratio_cap(safe_norm(d[part]), a_max * dt))
    # jerk: |α·d/dt − a_prev| <= j·dt, solved for β = α/dt so that a tiny dt cannot overflow
    lo, hi = 0.0, alpha / dt
    for part, j_max in ((slice(0, 3), max_jerk[0]), (slice(3, 6), max_jerk[1])):
        if j_max is None or not math.isfinite(j_max):
            continue
        interval = _ball_interval(d[part], accel_prev[part], j_max * dt)
        if interval is None:
            return prev + alpha * d, False
        lo, hi = max(lo, interval[0]), min(hi, interval[1])
    if lo > hi:
        return prev + alpha * d, False
    out = prev + min(hi * dt, alpha) * d
    return out, _jerk_met(out, prev, accel_prev, dt, max_jerk)


def _jerk_met(out: Array, prev: Array, accel_prev: Array, dt: float,
              max_jerk: tuple[float | None, float | None]) -> bool:
    """Checks the jerk the output really implies (a tiny dt can round the planned step away)."""
    jerk_dt = (out - prev) / dt - accel_prev
    return all(j is None or not math.isfinite(j) or safe_norm(jerk_dt[part]) <= j * dt * (1 + 1e-9)
               for part, j in ((slice(0, 3), max_jerk[0]), (slice(3, 6), max_jerk[1])))
