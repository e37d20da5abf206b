"""The compiled collision kernels (servo/collision/distance.py, kernels.py) against independent checks:
each distance is the least over the two shapes (sampled densely, with the sampling's own error bound)
and its witness points lie on the shapes, on random and degenerate inputs (points, parallel and
overlapping segments, segments in a plane or crossing it, segments through a box); the screen's lower
bound is below every pair's distance and its reach above every pair's closing speed, for the twists
given and every convex combination of them; and the kernels compile where nothing can cache them."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.collision import distance as dist
from vservo.servo.collision.model import CollisionModel
from vservo.servo.collision.shapes import Body, BoxShape, CapsuleShape, CellShapes, Obstacle, PlaneShape
from vservo.servo.kinematics import MODELS

TOL_M = 1e-12  # a few ulps of the 1 m coordinates
GRID = 401  # samples along a segment: the sampled minimum is within |segment| / (2 (GRID − 1)) of it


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


def on_segment(c: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Whether each point c lies on its segment pq (to TOL_M)."""
    d = q - p
    s = np.clip(((c - p) * d).sum(1) / np.maximum((d * d).sum(1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p + s[:, None] * d - c, axis=1) < TOL_M


def along(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """GRID points along each segment, (n, GRID, 3)."""
    s = np.linspace(0.0, 1.0, GRID)[None, :, None]
    return p[:, None] + s * (q - p)[:, None]


def test_segment_segment_is_the_least_distance_between_the_segments():
    p1, q1, p2, q2 = args = segments(300, 1)
    d, c1, c2 = dist.segment_segment(*args)
    assert on_segment(c1, p1, q1).all() and on_segment(c2, p2, q2).all()
    np.testing.assert_allclose(np.linalg.norm(c1 - c2, axis=1), d, rtol=0, atol=TOL_M)
    # sampled: every sampled pair of points is at least d apart, and the nearest within the grid's step
    A, B = along(p1, q1), along(p2, q2)
    sampled = np.array([np.linalg.norm(a[:, None] - b[None], axis=2).min()
                        for a, b in zip(A, B, strict=True)])
    step = (np.linalg.norm(q1 - p1, axis=1) + np.linalg.norm(q2 - p2, axis=1)) / (2 * (GRID - 1))
    assert np.all(d <= sampled + TOL_M)
    assert np.all(sampled - d <= step + TOL_M)
    assert np.count_nonzero(d < 1e-9) >= 100  # the overlapping and touching cases were exercised


@pytest.mark.parametrize("seed", [2, 3])
def test_segment_plane_is_the_lower_end(seed):
    rng = np.random.default_rng(seed)
    p, q = rng.uniform(-1.0, 1.0, (600, 3)), rng.uniform(-1.0, 1.0, (600, 3))
    point = rng.uniform(-0.5, 0.5, (600, 3))
    normal = rng.normal(size=(600, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    normal[:100] = [0.0, 0.0, 1.0]  # parallel to the plane, exactly: the midpoint
    q[:100, 2] = p[:100, 2]
    d, c1, c2 = dist.segment_plane(p, q, point, normal)
    heights = np.stack([((p - point) * normal).sum(1), ((q - point) * normal).sum(1)])
    np.testing.assert_allclose(d, heights.min(0), rtol=0, atol=TOL_M)
    assert on_segment(c1, p, q).all()
    np.testing.assert_allclose(((c1 - point) * normal).sum(1), d, rtol=0, atol=TOL_M)  # c1 at that height
    np.testing.assert_allclose(((c2 - point) * normal).sum(1), 0.0, rtol=0, atol=TOL_M)  # c2 in the plane
    np.testing.assert_allclose(c1[:100], 0.5 * (p[:100] + q[:100]), rtol=0, atol=TOL_M)
    assert (d < 0).any() and (d > 0).any()  # segments crossing the plane and apart


def rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    Q, R = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    return Q * np.sign(np.diagonal(R, axis1=1, axis2=2))[:, None, :]


def point_box(x: np.ndarray, center: np.ndarray, R: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Distance of points x (n, m, 3) to boxes (n): clamp in the box frame (independent of the kernel)."""
    local = np.einsum("nji,nmj->nmi", R, x - center[:, None])
    return np.linalg.norm(local - np.clip(local, -half[:, None], half[:, None]), axis=2)


def test_segment_box_is_the_least_distance_along_the_segment():
    rng = np.random.default_rng(4)
    n = 400
    p, q = rng.uniform(-1.0, 1.0, (n, 3)), rng.uniform(-1.0, 1.0, (n, 3))
    center, R, half = rng.uniform(-0.3, 0.3, (n, 3)), rotations(n, rng), rng.uniform(0.05, 0.4, (n, 3))
    q[:40] = p[:40]  # points
    d, c_seg, c_box = dist.segment_box(p, q, center, R, half)
    sampled = point_box(along(p, q), center, R, half).min(1)
    step = np.linalg.norm(q - p, axis=1) / (2 * (GRID - 1))
    assert np.all(d <= sampled + TOL_M) and np.all(sampled - d <= step + TOL_M)
    assert on_segment(c_seg, p, q).all()
    on_box = point_box(c_box[:, None], center, R, half)[:, 0]
    np.testing.assert_allclose(on_box, 0.0, atol=TOL_M)
    np.testing.assert_allclose(np.linalg.norm(c_seg - c_box, axis=1), d, rtol=0, atol=TOL_M)
    assert np.count_nonzero(d == 0.0) >= 40 and np.count_nonzero(d > 0.1) >= 50  # through boxes and apart


def test_boxes_a_known_gap_apart():
    """Two boxes turned about z, one beside the other: their distance and witness points in closed form;
    a box against a plane by its lowest corner."""
    turn = np.array([[np.cos(0.3), -np.sin(0.3), 0.0], [np.sin(0.3), np.cos(0.3), 0.0], [0.0, 0.0, 1.0]])
    R = np.stack([turn, turn])
    h = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]])
    c1 = np.zeros((2, 3))
    c2 = np.stack([turn @ [0.25, 0.0, 0.0], turn @ [0.25, 0.05, 0.7]])  # 5 cm apart along x; far above
    d, w1, w2 = dist.box_box(c1, R, h, c2, R, h)
    np.testing.assert_allclose(d, [0.05, np.hypot(0.05, 0.1)], rtol=0, atol=TOL_M)
    np.testing.assert_allclose((w2 - w1)[0] @ turn[:, 1:], [0.0, 0.0], atol=TOL_M)  # along the boxes' x
    normal = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    d, low, foot = dist.box_plane(c1, R, h, np.array([[0.0, 0.0, -0.5], [0.0, 0.0, 0.1]]), normal)
    np.testing.assert_allclose(d, [0.2, -0.4], rtol=0, atol=TOL_M)
    np.testing.assert_allclose(low[:, 2], -0.3, atol=TOL_M)
    np.testing.assert_allclose(foot[:, 2], [-0.5, 0.1], atol=TOL_M)


def test_no_rows_give_empty_arrays():
    empty, empty_R = np.empty((0, 3)), np.empty((0, 3, 3))
    for d, c1, c2 in (dist.segment_segment(empty, empty, empty, empty),
                      dist.segment_plane(empty, empty, empty, empty),
                      dist.segment_box(empty, empty, empty, empty_R, empty),
                      dist.box_box(empty, empty_R, empty, empty, empty_R, empty),
                      dist.box_plane(empty, empty_R, empty, empty, empty)):
        assert d.shape == (0,) and c1.shape == c2.shape == (0, 3)


def test_the_screen_bounds_every_pair():
    """lower ≤ d for every pair, and reach(U) ≥ |ḋ| under every twist of U and every convex combination
    of them (ḋ from the model's rates, checked against finite differences in test_safety_collision)."""
    arm = MODELS["ur5e"]
    cell = CellShapes(
        obstacles=(Obstacle("table", plane=PlaneShape((0.0, 0.0, -0.05), (0.1, 0.0, 1.0))),
                   Obstacle("fixture", box=BoxShape((-0.35, 0.25, 0.2), (0.1, 0.12, 0.3), (0.0, 0.0, 30.0))),
                   Obstacle("post", capsule=CapsuleShape((0.3, 0.3, 0.0), (0.3, 0.25, 0.6), 0.03))),
        tool=Body(capsule=CapsuleShape((0.0, 0.0, 0.0), (0.0, 0.0, 0.12), 0.025)),
        camera_body=Body(box=BoxShape((0.0, 0.05, 0.02), (0.09, 0.03, 0.03), (10.0, 0.0, 0.0))))
    model = CollisionModel(arm, cell, 0.01)
    rng = np.random.default_rng(5)
    tight = 0
    for q in rng.uniform(-np.pi, np.pi, (300, 6)):
        frames = model.frames(q)
        g = model.geometry(frames)
        J_pinv = np.linalg.pinv(arm.jacobian(q))
        L = model.link_jacobians(frames, J_pinv)
        U = rng.normal(size=(2, 6)) * [0.2, 0.2, 0.2, 0.5, 0.5, 0.5]
        lower, reach = model.screen(g, L, U)
        D = model.distances(q, frames, g)
        A = model.rates(D, L)
        assert np.all(lower <= D.d + TOL_M)
        np.testing.assert_array_equal(model.reach(g, L, U), reach)
        for w in (0.0, 0.3, 0.5, 1.0):
            u = w * U[0] + (1 - w) * U[1]
            assert np.all(np.abs(A @ u) <= reach * (1 + 1e-12) + TOL_M)
        tight += int(np.count_nonzero(np.abs(A @ U[0]) > 0.5 * reach))
    assert tight > 100  # not a bound that holds by being huge


def test_kernels_compile_where_no_cache_directory_is_writable(monkeypatch):
    """A read-only install run by a user without a writable home: numba finds no cache directory (no
    locator), and the kernel is compiled in the process instead of failing at import."""
    from numba.core.caching import CacheImpl

    from vservo.servo.collision.compiled import kernel

    monkeypatch.setattr(CacheImpl, "_locator_classes", [])

    def twice(x: float) -> float:
        return 2.0 * x

    compiled = kernel(twice)
    assert compiled(1.5) == 3.0
    assert compiled.signatures  # compiled, not run as Python
