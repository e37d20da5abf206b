"""Closest points between segments, boxes and planes, in closed form, compiled (servo/collision/compiled.py).

The `*_one` kernels measure one pair: they take the shapes as 3-vectors (a box as centre, axes R_B,box
(3x3) and half sizes), write the two witness points (the closest points, first shape's then second's)
into c1 and c2 and return the distance. The functions without `_one` take stacked arrays (one row per
pair, points and vectors as (N, 3)) and return (distance, c1, c2) per pair.

A capsule is a segment with a radius, so capsule distances are these less the radii. Distances are exact
(to rounding) while the shapes are apart; touching or overlapping shapes give 0 for a box (the witness
points then coincide) and the overlap as a negative number for segments' capsules.

Segment–segment: the closest points of two segments by the clamped solution of the 2x2 normal equations
(Ericson, *Real-Time Collision Detection*, 2005, sec. 5.1.9). Segment–box: the distance along the segment
is a convex piecewise quadratic, minimised exactly piece by piece. Box–box: two convex polyhedra apart
have closest features that include an edge of one of them, so the least distance of any edge of either
box to the other box (and 0 where they meet).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from vservo.servo.collision.compiled import kernel

Array = NDArray[np.float64]
_EPS = 1e-18  # squared length below which a segment is a point (m²)

# the eight corners of the box [-1, 1]³ as sign patterns, and its twelve edges as pairs of corners
CORNERS = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                  if np.count_nonzero(CORNERS[i] != CORNERS[j]) == 1])


@kernel
def _clamp01(x: float) -> float:
    return min(max(x, 0.0), 1.0)


@kernel
def segment_segment_one(p1: Array, q1: Array, p2: Array, q2: Array, c1: Array, c2: Array) -> float:
    """Segments p1q1 and p2q2: s on segment 1's line nearest to line 2 clamped to [0, 1], then t for that
    s clamped, then s again for that t (Ericson sec. 5.1.9 without branches: the last step changes s
    only where t was clamped). A segment of zero length is a point; parallel segments take s = 0."""
    a = b = c = e = f = 0.0
    for i in range(3):
        d1, d2, r = q1[i] - p1[i], q2[i] - p2[i], p1[i] - p2[i]
        a += d1 * d1
        b += d1 * d2
        c += d1 * r
        e += d2 * d2
        f += d2 * r
    s = _clamp01((b * f - c * e) / max(a * e - b * b, _EPS))
    t = _clamp01((b * s + f) / max(e, _EPS))
    s = _clamp01((b * t - c) / max(a, _EPS))
    g2 = 0.0
    for i in range(3):
        c1[i] = p1[i] + s * (q1[i] - p1[i])
        c2[i] = p2[i] + t * (q2[i] - p2[i])
        g = c1[i] - c2[i]
        g2 += g * g
    return math.sqrt(g2)


@kernel
def segment_plane_one(p: Array, q: Array, point: Array, normal: Array, c1: Array, c2: Array) -> float:
    """Signed distance of segment pq to the plane (unit normal, the free side along it): the nearer
    end (the midpoint when both are as near) and its foot on the plane."""
    dp = dq = 0.0
    for i in range(3):
        dp += (p[i] - point[i]) * normal[i]
        dq += (q[i] - point[i]) * normal[i]
    dist = min(dp, dq)
    for i in range(3):
        c1[i] = p[i] if dp < dq else q[i] if dq < dp else 0.5 * (p[i] + q[i])
        c2[i] = c1[i] - dist * normal[i]
    return dist


@kernel
def segment_box_one(p: Array, q: Array, center: Array, R: Array, half: Array, c1: Array, c2: Array) -> float:
    """Segment pq to the box (0 where they meet). In the box frame the squared distance of p + t·d to
    the box is Σ_k max(|p_k + t d_k| − h_k, 0)², convex and quadratic between the t where a coordinate
    crosses a face (±h_k): the least of its minima over those (at most seven) intervals is exact."""
    lp, ld = np.empty(3), np.empty(3)
    for k in range(3):
        lp[k] = R[0, k] * (p[0] - center[0]) + R[1, k] * (p[1] - center[1]) + R[2, k] * (p[2] - center[2])
        ld[k] = R[0, k] * (q[0] - p[0]) + R[1, k] * (q[1] - p[1]) + R[2, k] * (q[2] - p[2])
    T = np.empty(8)  # 0, the six face crossings in [0, 1] sorted, 1
    T[0], T[7] = 0.0, 1.0
    m = 1
    for k in range(3):
        for face in (-half[k], half[k]):
            x = _clamp01((face - lp[k]) / ld[k]) if ld[k] != 0.0 else 0.0  # parallel: no crossing
            j = m  # insertion sort
            while j > 1 and T[j - 1] > x:
                T[j] = T[j - 1]
                j -= 1
            T[j] = x
            m += 1
    best, best_t = math.inf, 0.0
    for i in range(7):
        lo, hi = T[i], T[i + 1]
        mid = 0.5 * (lo + hi)
        num = den = 0.0
        for k in range(3):  # the coordinates outside their slab on this interval
            x = lp[k] + mid * ld[k]
            if abs(x) > half[k]:
                num += ld[k] * (lp[k] - math.copysign(half[k], x))
                den += ld[k] * ld[k]
        t = min(max(-num / den if den > 0.0 else mid, lo), hi)
        d2 = 0.0
        for k in range(3):
            x = lp[k] + t * ld[k]
            g = x - min(max(x, -half[k]), half[k])
            d2 += g * g
        if d2 < best:
            best, best_t = d2, t
    on_seg, on_box = np.empty(3), np.empty(3)
    for k in range(3):
        on_seg[k] = lp[k] + best_t * ld[k]
        on_box[k] = min(max(on_seg[k], -half[k]), half[k])
    for i in range(3):
        c1[i] = center[i] + R[i, 0] * on_seg[0] + R[i, 1] * on_seg[1] + R[i, 2] * on_seg[2]
        c2[i] = center[i] + R[i, 0] * on_box[0] + R[i, 1] * on_box[1] + R[i, 2] * on_box[2]
    return math.sqrt(best)


@kernel
def box_corners_one(center: Array, R: Array, half: Array) -> Array:
    """The box's eight corners in the base frame, (8, 3), in CORNERS' order."""
    out = np.empty((8, 3))
    for c in range(8):
        for i in range(3):
            out[c, i] = center[i] + (R[i, 0] * half[0] * CORNERS[c, 0] + R[i, 1] * half[1] * CORNERS[c, 1]
                                     + R[i, 2] * half[2] * CORNERS[c, 2])
    return out


@kernel
def box_box_one(center1: Array, R1: Array, half1: Array, center2: Array, R2: Array, half2: Array,
                c1: Array, c2: Array) -> float:
    """Box 1 to box 2: the least distance of any edge of either to the other (box 1's edges first)."""
    best = math.inf
    e1, e2 = np.empty(3), np.empty(3)
    for first in (True, False):
        ca, Ra, ha = (center1, R1, half1) if first else (center2, R2, half2)
        cb, Rb, hb = (center2, R2, half2) if first else (center1, R1, half1)
        corners = box_corners_one(ca, Ra, ha)
        for e in range(12):
            r = segment_box_one(corners[EDGES[e, 0]], corners[EDGES[e, 1]], cb, Rb, hb, e1, e2)
            if r < best:
                best = r
                for i in range(3):  # c1 on box 1, c2 on box 2
                    c1[i], c2[i] = (e1[i], e2[i]) if first else (e2[i], e1[i])
    return best


@kernel
def box_plane_one(center: Array, R: Array, half: Array, point: Array, normal: Array, c1: Array,
                  c2: Array) -> float:
    """Signed distance of the box to the plane: its lowest corner (the first in CORNERS' order) and that
    corner's foot on the plane."""
    corners = box_corners_one(center, R, half)
    low, dist = 0, math.inf
    for c in range(8):
        h = 0.0
        for i in range(3):
            h += (corners[c, i] - point[i]) * normal[i]
        if h < dist:
            low, dist = c, h
    for i in range(3):
        c1[i] = corners[low, i]
        c2[i] = corners[low, i] - dist * normal[i]
    return dist


# ---------------------------------------------------------------- stacked: one row per pair
def stacked(one: Callable[..., float], *args: Array) -> tuple[Array, Array, Array]:
    """The one-pair kernel `one` over stacked rows of its arguments: (distance, c1, c2) per row."""
    n = len(args[0])
    d, c1, c2 = np.empty(n), np.empty((n, 3)), np.empty((n, 3))
    for k in range(n):
        d[k] = one(*(np.ascontiguousarray(a[k], dtype=np.float64) for a in args), c1[k], c2[k])
    return d, c1, c2


def segment_segment(p1: Array, q1: Array, p2: Array, q2: Array) -> tuple[Array, Array, Array]:
    return stacked(segment_segment_one, p1, q1, p2, q2)


def segment_plane(p: Array, q: Array, point: Array, normal: Array) -> tuple[Array, Array, Array]:
    return stacked(segment_plane_one, p, q, point, normal)


def segment_box(p: Array, q: Array, center: Array, R: Array, half: Array) -> tuple[Array, Array, Array]:
    return stacked(segment_box_one, p, q, center, R, half)


def box_box(center1: Array, R1: Array, half1: Array, center2: Array, R2: Array, half2: Array,
            ) -> tuple[Array, Array, Array]:
    return stacked(box_box_one, center1, R1, half1, center2, R2, half2)


def box_plane(center: Array, R: Array, half: Array, point: Array, normal: Array,
              ) -> tuple[Array, Array, Array]:
    return stacked(box_plane_one, center, R, half, point, normal)
