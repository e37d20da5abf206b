"""Interaction matrices against finite differences of the projection under a small camera twist, and the
image features of the partitioned and 3-D schemes against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo import features as F  # noqa: N812
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import exp_se3, exp_so3, inv, make_pose, transform_points

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

CAM = PinholeCamera(600.0, 650.0, 320.0, 240.0, 640, 480)
RNG = np.random.default_rng(7)


def _points(n: int = 5) -> np.ndarray:
    return np.column_stack([RNG.uniform(-0.3, 0.3, (n, 2)), RNG.uniform(0.8, 2.0, n)])


def _moved(p_C: np.ndarray, V: np.ndarray, dt: float) -> np.ndarray:
    """Points of a static target seen from the camera after it applied body twist V for dt."""
    return transform_points(inv(exp_se3(V, dt)), p_C)


def _fd(feature, p_C: np.ndarray, V: np.ndarray, dt: float = 1e-6) -> np.ndarray:
    return (feature(_moved(p_C, V, dt)) - feature(_moved(p_C, V, -dt))).ravel() / (2 * dt)


@pytest.mark.parametrize("k", range(6))
def test_point_interaction_matches_finite_differences(k: int) -> None:
    p_C = _points()
    V = np.eye(6)[k] * 0.7 + RNG.normal(0, 0.2, 6)
    L = F.point_interaction(p_C[:, :2] / p_C[:, 2:], p_C[:, 2])
    fd = _fd(lambda p: p[:, :2] / p[:, 2:], p_C, V)
    np.testing.assert_allclose(L @ V, fd, rtol=1e-6, atol=1e-8)


def test_pixel_interaction_matches_finite_differences() -> None:
    p_C = _points()
    V = RNG.normal(0, 0.5, 6)
    L = F.point_interaction_px(p_C[:, :2] / p_C[:, 2:], p_C[:, 2], CAM)
    fd = _fd(lambda p: CAM.project(p, distort=False), p_C, V)
    np.testing.assert_allclose(L @ V, fd, rtol=1e-6, atol=1e-5)


def test_interaction_at_desired_and_mean() -> None:
    La, Lb = RNG.normal(size=(8, 6)), RNG.normal(size=(8, 6))
    assert F.interaction_at(La, Lb, "current") is La
    assert F.interaction_at(La, Lb, "desired") is Lb
    np.testing.assert_allclose(F.interaction_at(La, Lb, "mean"), (La + Lb) / 2)
    with pytest.raises(ValueError, match="interaction"):
        F.interaction_at(La, Lb, "median")


@pytest.mark.parametrize("name", ["depth2d", "disparity", "points3d"])
def test_linear_3d_features_match_finite_differences(name: str) -> None:
    """s_i = A p_i with L = [−A, A[p_i]×]: 001 eqs. (4)–(5), (12)–(15), (16)."""
    b = 0.118
    A = {"depth2d": F.depth2d_matrix(CAM), "disparity": F.disparity_matrix(CAM, b),
         "points3d": np.eye(3)}[name]
    feature = {
        "depth2d": lambda p: np.column_stack([CAM.project(p, distort=False) * p[:, 2:], p[:, 2]]),
        "disparity": lambda p: F.disparity_feature(*F.stereo_pixels(p, CAM, b)),
        "points3d": lambda p: p,
    }[name]
    p_C = _points()
    np.testing.assert_allclose(feature(p_C), p_C @ A.T, rtol=1e-10)  # eqs. (4), (13)
    V = RNG.normal(0, 0.5, 6)
    L = F.linear_point_interaction(A, p_C)
    np.testing.assert_allclose(L @ V, _fd(feature, p_C, V), rtol=1e-5, atol=1e-6)


def test_segment_angle_rate_is_minus_omega_z() -> None:
    p_C = _points(4)
    pair = F.longest_segment(p_C[:, :2] / p_C[:, 2:])
    V = np.array([0, 0, 0, 0, 0, 0.3])
    theta = lambda p: np.array([F.segment_angle(p[:, :2] / p[:, 2:], pair)])  # noqa: E731
    np.testing.assert_allclose(_fd(theta, p_C, V), [-0.3], rtol=1e-6)


def test_longest_segment_angle_and_wrap() -> None:
    P = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, -3.0], [0.2, -0.2]])
    assert F.longest_segment(P) == (1, 2)
    assert F.segment_angle(P, (0, 2)) == pytest.approx(1.5 * np.pi)
    assert F.segment_angle(P, (0, 1)) == pytest.approx(0.0)
    assert F.wrap_angle(1.5 * np.pi) == pytest.approx(-0.5 * np.pi)
    assert F.wrap_angle(-0.5 * np.pi, "positive") == pytest.approx(1.5 * np.pi)
    assert F.wrap_angle(0.5 * np.pi, "negative") == pytest.approx(-1.5 * np.pi)
    assert F.wrap_angle(np.pi) == pytest.approx(np.pi)


def test_sqrt_area_of_rotated_square_and_unordered_points() -> None:
    sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * 50
    R = exp_so3([0, 0, 0.7])[:2, :2]
    shuffled = (sq @ R.T)[[0, 2, 1, 3]]  # a self-crossing order: the hull still has area 100²
    assert F.sqrt_area(shuffled) == pytest.approx(100.0)
    assert F.sqrt_area(np.vstack([sq, [[0.0, 0.0]]])) == pytest.approx(100.0)  # interior point ignored
    assert F.sqrt_area(sq[:2]) == 0.0


def test_pose_in_fp_is_zero_at_the_desired_pose() -> None:
    """001 eq. (25): F_p and F_o coincide at the goal, s* = 0."""
    X_DT = make_pose(exp_so3([0.1, -0.4, 0.9]), [0.1, 0.2, 0.6])
    np.testing.assert_allclose(F.pose_in_fp(X_DT, X_DT), np.zeros(6), atol=1e-12)
    X_CT = make_pose(exp_so3([0.0, 0.3, 0.0]) @ X_DT[:3, :3], X_DT[:3, 3] + [0.05, 0, 0])
    s = F.pose_in_fp(X_CT, X_DT)
    np.testing.assert_allclose(s[:3], X_DT[:3, :3].T @ [0.05, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s[3:]), 0.3, atol=1e-9)
