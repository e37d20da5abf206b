"""Closest points between segments, boxes and planes, in closed form and vectorised over pairs.

Every function takes stacked arrays (one row per pair, points and vectors as (N, 3)) and returns the
distance of each pair with its two witness points (the closest points, first shape's then second's).
A capsule is a segment with a radius, so capsule distances are these less the radii. Distances are exact
(to rounding) while the shapes are apart; touching or overlapping shapes give 0 for a box (the witness
points then coincide) and the overlap as a negative number for segments' capsules.

Segment–segment: the closest points of two segments by the clamped solution of the 2x2 normal equations
(Ericson, *Real-Time Collision Detection*, 2005, sec. 5.1.9). Segment–box: the segment clipped against
the box's slabs (Ericson sec. 5.3.3) tells an intersection; otherwise the closest pair lies on an end of
the segment and the box, or on the segment and one of the box's twelve edges (the distance of a convex
polytope to a segment is reached at a vertex–face, vertex–edge or edge–edge pair of features).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
_EPS = 1e-18  # squared length below which a segment is a point (m²)

# the twelve edges of the box [-1, 1]³: (start corner, end corner) as sign patterns
_CORNERS = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                   if np.count_nonzero(_CORNERS[i] != _CORNERS[j]) == 1])


def _dot(a: Array, b: Array) -> Array:
    return np.einsum("...k,...k->...", a, b)


def segment_segment(p1: Array, q1: Array, p2: Array, q2: Array) -> tuple[Array, Array, Array]:
    """(distance, c1, c2) of the segments p1q1 and p2q2 (Ericson sec. 5.1.9, all branches at once)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    a_ok, e_ok = a > _EPS, e > _EPS
    a_safe, e_safe = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    # s on the line of segment 1 closest to line 2 (0 for parallel lines), clamped
    s = np.where(denom > _EPS * (a * e + _EPS), np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0),
                                                          0.0, 1.0), 0.0)
    t = (b * s + f) / e_safe
    # t outside [0, 1]: clamp it and recompute s for that end of segment 2
    s = np.where(t < 0.0, np.clip(-c / a_safe, 0.0, 1.0),
                 np.where(t > 1.0, np.clip((b - c) / a_safe, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate segments: a point against a segment, or two points
    s = np.where(a_ok, np.where(e_ok, s, np.clip(-c / a_safe, 0.0, 1.0)), 0.0)
    t = np.where(e_ok, np.where(a_ok, t, np.clip(f / e_safe, 0.0, 1.0)), 0.0)
    c1 = p1 + s[..., None] * d1
    c2 = p2 + t[..., None] * d2
    return np.linalg.norm(c1 - c2, axis=-1), c1, c2


def point_box(p: Array, center: Array, R: Array, half: Array) -> tuple[Array, Array]:
    """(distance, closest point of the box) of points p to boxes (centre, rotation R_B,box, half sizes);
    0 inside."""
    local = np.einsum("...ji,...j->...i", R, p - center)
    clamped = np.clip(local, -half, half)
    return np.linalg.norm(local - clamped, axis=-1), center + np.einsum("...ij,...j->...i", R, clamped)


def _slab_hit(p: Array, d: Array, half: Array) -> tuple[Array, Array]:
    """Whether the local segment p + t·d, t ∈ [0, 1], meets the box [-half, half] (slab clipping), and
    the t of its first point inside."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (-half - p) * inv, (half - p) * inv
    parallel = np.abs(d) < 1e-300
    inside_slab = np.abs(p) <= half
    lo = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
    t_in, t_out = np.maximum(lo.max(axis=-1), 0.0), np.minimum(hi.min(axis=-1), 1.0)
    return t_in <= t_out, t_in


def segment_box(p: Array, q: Array, center: Array, R: Array, half: Array) -> tuple[Array, Array, Array]:
    """(distance, point of the segment, point of the box) of segments pq to boxes (0 when they meet)."""
    n = p.shape[0]
    lp = np.einsum("nji,nj->ni", R, p - center)
    ld = np.einsum("nji,nj->ni", R, q - p)
    hit, t_in = _slab_hit(lp, ld, half)
    t_in = np.where(hit, t_in, 0.0)
    # the ends of the segment against the box
    ends = np.stack([lp, lp + ld], axis=1)  # (n, 2, 3)
    clamped = np.clip(ends, -half[:, None], half[:, None])
    d_ends = np.linalg.norm(ends - clamped, axis=-1)
    # the segment against each of the twelve edges
    corners = _CORNERS[None] * half[:, None]  # (n, 8, 3)
    ea, eb = corners[:, _EDGES[:, 0]], corners[:, _EDGES[:, 1]]  # (n, 12, 3)
    sp = np.broadcast_to(lp[:, None], ea.shape)
    d_edges, cs, ce = segment_segment(sp, sp + ld[:, None], ea, eb)
    best_edge = np.argmin(d_edges, axis=1)
    rows = np.arange(n)
    d_edge = d_edges[rows, best_edge]
    end = np.argmin(d_ends, axis=1)
    use_end = d_ends[rows, end] <= d_edge
    on_seg = np.where(use_end[:, None], ends[rows, end], cs[rows, best_edge])
    on_box = np.where(use_end[:, None], clamped[rows, end], ce[rows, best_edge])
    met = lp + t_in[:, None] * ld
    on_seg = np.where(hit[:, None], met, on_seg)
    on_box = np.where(hit[:, None], met, on_box)
    dist = np.where(hit, 0.0, np.minimum(d_ends[rows, end], d_edge))
    to_base = lambda x: center + np.einsum("nij,nj->ni", R, x)  # noqa: E731
    return dist, to_base(on_seg), to_base(on_box)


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
    dp, dq = _dot(p - point, normal), _dot(q - point, normal)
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
