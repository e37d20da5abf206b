"""Direction-preserving speed limits on a twist (v, ω): the one implementation the control laws, the
safety filter and the calibration mover share. One factor scales the whole twist, so the screw (the
direction of V) is kept, as ViSP's vpServo saturation does."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def safe_norm(x: Array) -> float:
    """Euclidean norm without overflow for huge finite components (1e200 stays 1e200·√n, not inf)."""
    m = float(np.abs(x).max()) if x.size else 0.0
    if m == 0.0 or not math.isfinite(m):
        return m
    y = x / m
    return m * math.sqrt(float(y @ y))  # np.linalg.norm's own sum (x·x) and a correctly rounded sqrt


def ratio_cap(magnitude: float, cap: float) -> float:
    """Largest s in [0, 1] with s·magnitude <= cap."""
    return 1.0 if magnitude <= cap else cap / magnitude


def speed_scale(V: Array, max_linear: float | None, max_angular: float | None) -> float:
    """The factor s in [0, 1] that brings |v| within max_linear and |ω| within max_angular (None: no
    cap on that part)."""
    s = 1.0
    if max_linear is not None:
        s = min(s, ratio_cap(safe_norm(V[:3]), max_linear))
    if max_angular is not None:
        s = min(s, ratio_cap(safe_norm(V[3:]), max_angular))
    return s


def saturate(V: Array, max_linear: float | None, max_angular: float | None) -> tuple[Array, float]:
    """(s·V, s) with s = speed_scale(V, max_linear, max_angular)."""
    s = speed_scale(V, max_linear, max_angular)
    return V * s, s
