"""SE(3) helpers and the pinhole camera against closed forms, finite differences and OpenCV."""

import cv2
import numpy as np
import pytest

from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import (
    adjoint,
    exp_se3,
    exp_so3,
    inv,
    log_se3,
    log_so3,
    matrix_to_ur_pose,
    pose_from_rotvec,
    transform_points,
    ur_pose_to_matrix,
)

rng = np.random.default_rng(7)


def random_pose() -> np.ndarray:
    axis = rng.normal(size=3)
    return pose_from_rotvec(rng.normal(size=3), axis / np.linalg.norm(axis) * rng.uniform(0, np.pi))


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.3, 2.0, np.pi - 1e-6, np.pi])
def test_log_exp_so3_round_trip(angle):
    u = np.array([0.2, -0.5, 0.84])
    u /= np.linalg.norm(u)
    R = exp_so3(angle * u)
    np.testing.assert_allclose(exp_so3(log_so3(R)), R, atol=1e-9)
    np.testing.assert_allclose(R, cv2.Rodrigues(angle * u)[0], atol=1e-12)


def test_exp_log_se3_round_trip_and_inverse():
    for _ in range(20):
        X = random_pose()
        np.testing.assert_allclose(exp_se3(log_se3(X)), X, atol=1e-9)
        np.testing.assert_allclose(X @ inv(X), np.eye(4), atol=1e-12)
        np.testing.assert_allclose(ur_pose_to_matrix(matrix_to_ur_pose(X)), X, atol=1e-9)


def test_adjoint_matches_finite_motion():
    """A body twist of B, re-expressed in A by the adjoint, moves frame B identically."""
    X_AB = random_pose()
    V_B = rng.normal(size=6)
    dt = 1e-6
    moved_body = X_AB @ exp_se3(V_B, dt)
    moved_spatial = exp_se3(adjoint(X_AB) @ V_B, dt) @ X_AB
    np.testing.assert_allclose(moved_spatial, moved_body, atol=1e-11)


def test_projection_and_undistortion_match_opencv():
    cam = PinholeCamera(610.0, 605.0, 322.5, 241.0, 640, 480, (-0.21, 0.08, 0.001, -0.0007, -0.01))
    p_C = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50), rng.uniform(0.5, 2.0, 50)])
    uv_cv, _ = cv2.projectPoints(p_C, np.zeros(3), np.zeros(3), cam.K, np.array(cam.dist))
    uv = cam.project(p_C)
    np.testing.assert_allclose(uv, uv_cv.reshape(-1, 2), atol=1e-9)
    xy = cam.pixels_to_normalized(uv)
    np.testing.assert_allclose(xy, p_C[:, :2] / p_C[:, 2:], atol=1e-7)


def test_from_fovy_and_border_margin():
    cam = PinholeCamera.from_fovy(640, 480, np.deg2rad(60))
    assert cam.fy == pytest.approx(240 / np.tan(np.deg2rad(30)))
    assert (cam.cx, cam.cy) == (319.5, 239.5)
    np.testing.assert_allclose(cam.border_margin([[319.5, 239.5], [-10.0, 100.0]]), [240.0, -9.5])
    assert cam.in_image([[0, 0], [640, 0]]).tolist() == [True, False]


def test_transform_points_is_matrix_action():
    X = random_pose()
    p = rng.normal(size=(5, 3))
    expected = (X @ np.column_stack([p, np.ones(5)]).T).T[:, :3]
    np.testing.assert_allclose(transform_points(X, p), expected, atol=1e-12)


def test_rotation_angle_is_the_angle_of_exp_so3_at_every_angle() -> None:
    """θ = atan2(|w|, tr R − 1) recovers |θu| to rounding, also near 0 and π where arccos of the trace
    loses half the digits; pose_distance's angle is that of R_Aᵀ R_B and its distance |p_B − p_A|."""
    from vservo.servo.se3 import exp_so3, make_pose, pose_distance, rotation_angle

    rng = np.random.default_rng(5)
    for theta in [0.0, 1e-12, 1e-7, 0.3, 2.0, np.pi - 1e-9, np.pi]:
        u = rng.normal(size=3)
        w = theta * u / np.linalg.norm(u)
        assert abs(rotation_angle(exp_so3(w)) - theta) < 2e-15
        X_A = make_pose(exp_so3(rng.normal(size=3)), rng.normal(size=3))
        X_B = X_A @ make_pose(exp_so3(w), [0.3, -0.4, 1.2])
        dist, angle = pose_distance(X_A, X_B)
        assert abs(dist - 1.3) < 1e-14 and abs(angle - theta) < 1e-14
