"""The segment kernels' two paths (servo/collision/distance.py): up to SMALL pairs they run row by row on
Python floats, beyond it vectorised (the path the MuJoCo test checks on every model). Both must give
the same distances and witness points, on random segments and on the degenerate ones (points, parallel
and overlapping segments, segments in the plane or crossing it)."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.collision import distance as dist

# the two paths do the same IEEE operations but for the order of some three-term dot products: a few
# ulps of the 1 m coordinates, far below the 1e-6 m the vectorised kernels agree with MuJoCo to
TOL_M = 1e-12


def segments(n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    p1, q1, p2, q2 = (rng.uniform(-1.0, 1.0, (n, 3)) for _ in range(4))
    k = n // 6
    q1[:k] = p1[:k]  # a point against a segment
    q2[k:2 * k] = p2[k:2 * k]  # a segment against a point
    p2[2 * k:3 * k] = p1[2 * k:3 * k] + 0.3  # parallel: the same direction, shifted
    q2[2 * k:3 * k] = q1[2 * k:3 * k] + 0.3
    p2[3 * k:4 * k], q2[3 * k:4 * k] = q1[3 * k:4 * k], p1[3 * k:4 * k]  # the same segment, reversed
    p2[4 * k:5 * k] = 0.5 * (p1[4 * k:5 * k] + q1[4 * k:5 * k])  # touching at a midpoint
    return p1, q1, p2, q2


def by_rows(kernel, *args: np.ndarray) -> tuple[np.ndarray, ...]:
    """The kernel on chunks of at most SMALL rows (its row-by-row path), stacked."""
    parts = [kernel(*(a[i:i + dist.SMALL] for a in args)) for i in range(0, len(args[0]), dist.SMALL)]
    return tuple(np.concatenate(x) for x in zip(*parts, strict=True))


def on_segment(c: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Whether each point c lies on its segment pq (to TOL_M)."""
    d = q - p
    s = np.clip(((c - p) * d).sum(1) / np.maximum((d * d).sum(1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p + s[:, None] * d - c, axis=1) < TOL_M


def test_segment_segment_rows_match_the_vectorised_kernel():
    """The same distances; the same witness points where they are unique (segments not parallel), and
    where they are not (parallel segments: a rounding of the 2x2 determinant picks one), points on the
    two segments as far apart as the distance."""
    p1, q1, p2, q2 = args = segments(600, 1)
    d, c1, c2 = dist.segment_segment(*args)
    d_rows, c1_rows, c2_rows = by_rows(dist.segment_segment, *args)
    np.testing.assert_allclose(d_rows, d, rtol=0, atol=TOL_M)
    d1, d2 = q1 - p1, q2 - p2
    a, e, b = (d1 * d1).sum(1), (d2 * d2).sum(1), (d1 * d2).sum(1)
    unique = (a * e - b * b) > 1e-9 * a * e
    np.testing.assert_allclose(c1_rows[unique], c1[unique], rtol=0, atol=TOL_M)
    np.testing.assert_allclose(c2_rows[unique], c2[unique], rtol=0, atol=TOL_M)
    assert on_segment(c1_rows, p1, q1).all() and on_segment(c2_rows, p2, q2).all()
    np.testing.assert_allclose(np.linalg.norm(c1_rows - c2_rows, axis=1), d_rows, rtol=0, atol=TOL_M)
    assert np.count_nonzero(d < 1e-9) >= 100 and np.count_nonzero(~unique) >= 200  # the degenerate cases


@pytest.mark.parametrize("seed", [2, 3])
def test_segment_plane_rows_match_the_vectorised_kernel(seed):
    rng = np.random.default_rng(seed)
    p, q = rng.uniform(-1.0, 1.0, (600, 3)), rng.uniform(-1.0, 1.0, (600, 3))
    point = rng.uniform(-0.5, 0.5, (600, 3))
    normal = rng.normal(size=(600, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    q[:100] = p[:100] + np.cross(normal[:100], rng.normal(size=(100, 3)))  # parallel to the plane: midpoint
    whole, rows = dist.segment_plane(p, q, point, normal), by_rows(dist.segment_plane, p, q, point, normal)
    for a, b in zip(whole, rows, strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=TOL_M)
    assert (whole[0] < 0).any() and (whole[0] > 0).any()  # segments crossing the plane and apart


def test_no_rows_give_empty_arrays():
    empty = np.empty((0, 3))
    for d, c1, c2 in (dist.segment_segment(empty, empty, empty, empty),
                      dist.segment_plane(empty, empty, empty, empty)):
        assert d.shape == (0,) and c1.shape == c2.shape == (0, 3)
