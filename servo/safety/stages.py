"""The pure pieces of the safety filter, each a function of arrays. Twists are (v, ω) in B (speedL form),
joint rates q̇ = J⁺ V. The filter (filter.py) composes them; tests check each against closed forms."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vservo.servo.twist import ratio_cap, safe_norm, speed_scale  # noqa: F401 (speed_scale: a stage)

Array = NDArray[np.float64]
Vector = Array | tuple[float, ...]  # a filter vector, or one of SafetyLimits' own tuples


# The stages below take arrays (3- or 6-vectors) and loop over their numbers as Python floats: on six
# numbers that is a few times cheaper than numpy's calls, with the same IEEE operations (NaN handling as
# numpy's: a NaN compares false, np.maximum/np.minimum would return it).


def _floats(a: Vector) -> list[float]:
    if type(a) is np.ndarray and a.ndim == 1 and a.dtype == np.float64:  # the filter's vectors: no copy
        return a.tolist()
    if type(a) is tuple and all(type(v) is float for v in a):  # SafetyLimits' own figures
        return list(a)
    return np.asarray(a, dtype=float).ravel().tolist()


def _min_ratio_cap(magnitudes: list[float], caps: list[float]) -> float:
    """min over coordinates of ratio_cap(magnitude, cap) (1 for none)."""
    if len(magnitudes) != len(caps):
        raise ValueError(f"shapes differ: {len(magnitudes)} and {len(caps)} values")
    s = 1.0
    for m, c in zip(magnitudes, caps, strict=True):
        if m > c:
            s = min(s, c / m)
    return s


def joint_speed_scale(qd: Array, qd_cap: Vector) -> float:
    return _min_ratio_cap([abs(v) for v in _floats(qd)], _floats(qd_cap))


def _allowed(x: Array, rate: Array, lo: Vector, hi: Vector, tau: float) -> list[float]:
    """allowed_rate_toward_bound as Python floats."""
    out = []
    for xi, ri, l, h in zip(_floats(x), _floats(rate), _floats(lo), _floats(hi), strict=True):
        room = h - xi if ri > 0 else (xi - l if ri < 0 else math.inf)
        out.append((room if room > 0.0 or room != room else 0.0) / tau)  # np.maximum(room, 0) keeps NaN
    return out


def allowed_rate_toward_bound(x: Array, rate: Array, lo: Vector, hi: Vector, tau: float) -> Array:
    """Per coordinate, the largest speed allowed in the direction of `rate` so that x + rate·tau does not
    pass the bound it moves toward (zero at or beyond that bound); inf when moving away or still."""
    return np.array(_allowed(x, rate, lo, hi, tau))


def bound_scale(x: Array, rate: Array, lo: Vector, hi: Vector, tau: float) -> float:
    """Largest s in [0, 1] such that every coordinate moving toward a bound keeps x + s·rate·tau inside
    it (coordinates already past the bound they move toward give s = 0); the prediction q + J⁺V·dt over
    the horizon tau."""
    return _min_ratio_cap([abs(v) for v in _floats(rate)], _allowed(x, rate, lo, hi, tau))


def clamp_toward_walls(v: Array, p: Array, lo: Vector, hi: Vector, tau: float) -> Array:
    """Linear velocity with each component toward a wall of the TCP box reduced to what keeps
    p + v·tau inside; components along or away from the walls are kept, so the TCP can slide."""
    out = []
    for vi, allowed in zip(_floats(v), _allowed(p, v, lo, hi, tau), strict=True):
        m = abs(vi)
        m = allowed if allowed < m or allowed != allowed else m  # np.minimum(|v|, allowed)
        out.append(math.copysign(m, vi) if vi != 0.0 else 0.0 * m)  # np.sign(v)·m
    return np.array(out)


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
    if not any(j is not None and math.isfinite(j) for j in max_jerk):
        return True  # no jerk limit set: nothing to check
    jerk_dt = (out - prev) / dt - accel_prev
    return all(j is None or not math.isfinite(j) or safe_norm(jerk_dt[part]) <= j * dt * (1 + 1e-9)
               for part, j in ((slice(0, 3), max_jerk[0]), (slice(3, 6), max_jerk[1])))
