"""Closest points between segments, boxes and planes, in closed form and vectorised over pairs.

Every function takes stacked arrays (one row per pair, points and vectors as (N, 3)) and returns the
distance of each pair with its two witness points (the closest points, first shape's then second's).
A capsule is a segment with a radius, so capsule distances are these less the radii. Distances are exact
(to rounding) while the shapes are apart; touching or overlapping shapes give 0 for a box (the witness
points then coincide) and the overlap as a negative number for segments' capsules.

Segment–segment: the closest points of two segments by the clamped solution of the 2x2 normal equations
(Ericson, *Real-Time Collision Detection*, 2005, sec. 5.1.9). Segment–box: the distance along the segment
is a convex piecewise quadratic, minimised exactly piece by piece.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
_EPS = 1e-18  # squared length below which a segment is a point (m²)
# up to this many pairs the segment kernels run on Python floats, row by row (the same operations in the
# same order): numpy's fixed cost of each of their thirty-odd calls is more than the arithmetic
SMALL = 8

# the twelve edges of the box [-1, 1]³: (start corner, end corner) as sign patterns
_CORNERS = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                   if np.count_nonzero(_CORNERS[i] != _CORNERS[j]) == 1])


def _clamp01(x: Array) -> Array:
    return np.minimum(np.maximum(x, 0.0), 1.0)


def segment_segment(p1: Array, q1: Array, p2: Array, q2: Array) -> tuple[Array, Array, Array]:
    """(distance, c1, c2) of the segments p1q1 and p2q2: s on segment 1's line nearest to line 2 clamped
    to [0, 1], then t for that s clamped, then s again for that t (Ericson sec. 5.1.9 without branches:
    the last step changes s only where t was clamped). A segment of zero length is a point."""
    if len(p1) <= SMALL:
        return _rows(_segment_segment, p1, q1, p2, q2)
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    S = np.stack([d1, d2, r])
    G = np.einsum("ani,bni->abn", S, S)  # every dot product at once
    a, b, c, e, f = G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2]
    denom = a * e - b * b  # >= 0; 0 for parallel segments (s = 0 then, any s is as near)
    s = _clamp01((b * f - c * e) / np.maximum(denom, _EPS))
    t = _clamp01((b * s + f) / np.maximum(e, _EPS))
    s = _clamp01((b * t - c) / np.maximum(a, _EPS))
    c1 = p1 + s[:, None] * d1
    c2 = p2 + t[:, None] * d2
    g = c1 - c2
    return np.sqrt((g * g).sum(1)), c1, c2


def segment_box(p: Array, q: Array, center: Array, R: Array, half: Array) -> tuple[Array, Array, Array]:
    """(distance, point of the segment, point of the box) of segments pq to boxes (centre, axes R_B,box,
    half sizes; 0 where they meet). In the box frame the squared distance of p + t·d to the box is
    Σ_k max(|p_k + t d_k| − h_k, 0)², convex and quadratic between the t where a coordinate crosses a
    face (±h_k): the least of its minima over those (at most seven) intervals is exact."""
    lp = np.einsum("nji,nj->ni", R, p - center)
    ld = np.einsum("nji,nj->ni", R, q - p)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.concatenate([(-half - lp) / ld, (half - lp) / ld], axis=1)
    cross = np.sort(_clamp01(np.nan_to_num(cross, nan=0.0, posinf=1.0, neginf=0.0)), axis=1)
    n = len(p)
    T = np.concatenate([np.zeros((n, 1)), cross, np.ones((n, 1))], axis=1)
    lo, hi = T[:, :-1], T[:, 1:]
    mid = 0.5 * (lo + hi)
    h = half[:, None, :]
    x = lp[:, None, :] + mid[..., None] * ld[:, None, :]
    out = np.abs(x) > h  # the coordinates outside their slab on each interval
    off = lp[:, None, :] - np.copysign(h, x) * out
    dd = ld[:, None, :] * out
    num, den = (dd * off).sum(-1), (dd * dd).sum(-1)
    t = np.minimum(np.maximum(np.where(den > 0, -num / np.where(den > 0, den, 1.0), mid), lo), hi)
    x = lp[:, None, :] + t[..., None] * ld[:, None, :]
    near = np.minimum(np.maximum(x, -h), h)
    g = x - near
    d2 = (g * g).sum(-1)
    k = d2.argmin(1)
    rows = np.arange(n)
    on_seg, on_box = x[rows, k], near[rows, k]
    return (np.sqrt(d2[rows, k]), center + np.einsum("nij,nj->ni", R, on_seg),
            center + np.einsum("nij,nj->ni", R, on_box))


def box_edges(center: Array, R: Array, half: Array) -> tuple[Array, Array]:
    """The twelve edges of each box as segments in the base frame: starts and ends, (n, 12, 3)."""
    corners = box_corners(center, R, half)
    return corners[:, _EDGES[:, 0]], corners[:, _EDGES[:, 1]]


def box_corners(center: Array, R: Array, half: Array) -> Array:
    """The eight corners of each box in the base frame, (n, 8, 3)."""
    return center[:, None] + np.einsum("nij,kj->nki", R * half[:, None, :], _CORNERS)


def box_box(c1: Array, R1: Array, h1: Array, c2: Array, R2: Array, h2: Array) -> tuple[Array, Array, Array]:
    """(distance, point of box 1, point of box 2): the least distance of any edge of either box to the
    other box (two convex polyhedra meet iff an edge of one meets the other or one holds the other's
    corners, and apart their closest features include an edge of one of them)."""
    n = c1.shape[0]
    a1, b1 = box_edges(c1, R1, h1)
    a2, b2 = box_edges(c2, R2, h2)
    rep = lambda x: np.repeat(x, 12, axis=0)  # noqa: E731
    d12, e1, w2 = segment_box(a1.reshape(-1, 3), b1.reshape(-1, 3), rep(c2), rep(R2), rep(h2))
    d21, e2, w1 = segment_box(a2.reshape(-1, 3), b2.reshape(-1, 3), rep(c1), rep(R1), rep(h1))
    d12, d21 = d12.reshape(n, 12), d21.reshape(n, 12)
    i12, i21 = np.argmin(d12, axis=1), np.argmin(d21, axis=1)
    rows = np.arange(n)
    first = d12[rows, i12] <= d21[rows, i21]
    k12, k21 = rows * 12 + i12, rows * 12 + i21
    p1 = np.where(first[:, None], e1[k12], w1[k21])
    p2 = np.where(first[:, None], w2[k12], e2[k21])
    return np.minimum(d12[rows, i12], d21[rows, i21]), p1, p2


def segment_plane(p: Array, q: Array, point: Array, normal: Array) -> tuple[Array, Array, Array]:
    """(signed distance, point of the segment, its foot on the plane) of segments to planes (unit
    normals, the free side along them): the nearer end (the midpoint when both are as near)."""
    if len(p) <= SMALL:
        return _rows(_segment_plane, p, q, point, normal)
    dp, dq = ((p - point) * normal).sum(1), ((q - point) * normal).sum(1)
    near = np.where((dp < dq)[:, None], p, np.where((dq < dp)[:, None], q, 0.5 * (p + q)))
    dist = np.minimum(dp, dq)
    return dist, near, near - dist[:, None] * normal


def box_plane(center: Array, R: Array, half: Array, point: Array, normal: Array,
              ) -> tuple[Array, Array, Array]:
    """(signed distance, lowest corner of the box, its foot on the plane) of boxes to planes."""
    corners = box_corners(center, R, half)
    heights = np.einsum("nkj,nj->nk", corners - point[:, None], normal)
    low = np.argmin(heights, axis=1)
    rows = np.arange(center.shape[0])
    dist = heights[rows, low]
    near = corners[rows, low]
    return dist, near, near - dist[:, None] * normal


Vec = tuple[float, float, float]
Row = tuple[float, Vec, Vec]


def _rows(kernel: Callable[..., Row], *args: Array) -> tuple[Array, Array, Array]:
    """A row kernel (on Python floats) over stacked (N, 3) arguments, stacked as the vectorised ones."""
    out = [kernel(*row) for row in zip(*(a.tolist() for a in args), strict=True)]
    if not out:
        return np.empty(0), np.empty((0, 3)), np.empty((0, 3))
    d, c1, c2 = zip(*out, strict=True)
    return np.array(d), np.array(c1), np.array(c2)


def _clamp(x: float) -> float:
    return min(max(x, 0.0), 1.0)


def _segment_segment(p1: list[float], q1: list[float], p2: list[float], q2: list[float]) -> Row:
    """segment_segment of one pair, on floats."""
    (x1, y1, z1), (x2, y2, z2) = p1, p2
    d1 = (q1[0] - x1, q1[1] - y1, q1[2] - z1)
    d2 = (q2[0] - x2, q2[1] - y2, q2[2] - z2)
    r = (x1 - x2, y1 - y2, z1 - z2)
    a = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
    b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
    c = d1[0] * r[0] + d1[1] * r[1] + d1[2] * r[2]
    e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]
    f = d2[0] * r[0] + d2[1] * r[1] + d2[2] * r[2]
    s = _clamp((b * f - c * e) / max(a * e - b * b, _EPS))
    t = _clamp((b * s + f) / max(e, _EPS))
    s = _clamp((b * t - c) / max(a, _EPS))
    c1 = (x1 + s * d1[0], y1 + s * d1[1], z1 + s * d1[2])
    c2 = (x2 + t * d2[0], y2 + t * d2[1], z2 + t * d2[2])
    g = (c1[0] - c2[0], c1[1] - c2[1], c1[2] - c2[2])
    return math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]), c1, c2


def _segment_plane(p: list[float], q: list[float], point: list[float], normal: list[float]) -> Row:
    """segment_plane of one pair, on floats."""
    n0, n1, n2 = normal
    dp = (p[0] - point[0]) * n0 + (p[1] - point[1]) * n1 + (p[2] - point[2]) * n2
    dq = (q[0] - point[0]) * n0 + (q[1] - point[1]) * n1 + (q[2] - point[2]) * n2
    near = p if dp < dq else q if dq < dp else [0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]), 0.5 * (p[2] + q[2])]
    dist = min(dp, dq)
    return dist, (near[0], near[1], near[2]), (near[0] - dist * n0, near[1] - dist * n1, near[2] - dist * n2)
