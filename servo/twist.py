"""Direction-preserving speed limits on a twist (v, ω): the one implementation the control laws, the
safety filter and the calibration mover share. One factor scales the whole twist, so the screw (the
direction of V) is kept, as ViSP's vpServo saturation does."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def safe_norm(x: Array) -> float:
    """Euclidean norm without overflow for huge finite components (1e200 stays 1e200·√n, not inf);
    NaN when any component is NaN. math.hypot scales internally and is correctly rounded to within an
    ulp, at a tenth of the cost of the numpy calls on the 3- and 6-vectors the filter takes."""
    values = x.ravel().tolist()
    n = math.hypot(*values)
    if n == math.inf and any(v != v for v in values):  # hypot(inf, nan) is inf: keep NaN a NaN
        return math.nan
    return n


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
