"""The eye-to-hand twist (servo/mount.py) against finite differences of the forward model: a camera fixed
at X_BC, a marker on the flange at X_EM; the tool moves by the speedL twist the mapping makes of a law's
camera twist V_C, the marker is projected again, and the change of its pixels is L · V_C (what the law
asked for: ṡ = L V_C); the change of X_CM is −[V_C]^ X_CM, as a moving camera would have seen it."""

import numpy as np
import pytest

from vservo.servo.camera import PinholeCamera
from vservo.servo.features import ideal_pixels, point_interaction_px
from vservo.servo.mount import (
    eye_to_hand_interaction,
    fixed_camera_twist_to_speedl,
    speedl_to_fixed_camera_twist,
)
from vservo.servo.se3 import exp_so3, inv, make_pose, pose_from_rotvec, skew, transform_points
from vservo.servo.target import tag_corners_T

CAMERA = PinholeCamera.from_fovy(640, 480, np.deg2rad(60.0))


def _speedl_step(X_BP: np.ndarray, V_B: np.ndarray, dt: float) -> np.ndarray:
    """The TCP after dt of speedL V_B: its point moves at v, its frame rotates at ω, base axes."""
    return make_pose(exp_so3(V_B[3:] * dt) @ X_BP[:3, :3], X_BP[:3, 3] + V_B[:3] * dt)


def _cases(n: int = 12):
    rng = np.random.default_rng(27)
    X_BC = pose_from_rotvec([0.1, -0.6, 0.9], [np.pi * 0.97, 0.05, 0.0])  # above the table, looking down
    for _ in range(n):
        X_EM = pose_from_rotvec(rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.3)
        # the marker 0.5–0.8 m in front of the camera, facing it
        X_CM = pose_from_rotvec(np.r_[rng.uniform(-0.1, 0.1, 2), rng.uniform(0.5, 0.8)],
                                np.r_[np.pi, 0, 0] + rng.normal(size=3) * 0.2)
        X_BE = X_BC @ X_CM @ inv(X_EM)
        yield X_BC, X_EM, X_BE, rng.normal(size=6) * np.r_[0.05, 0.05, 0.05, 0.3, 0.3, 0.3]


def _pixels(X_BC, X_BE, X_EM):
    p_C = transform_points(inv(X_BC) @ X_BE @ X_EM, tag_corners_T(0.08))
    return CAMERA.project(p_C), p_C[:, 2]


@pytest.mark.parametrize("case", list(_cases()))
def test_marker_pixels_change_as_the_law_asked(case):
    X_BC, X_EM, X_BE, V_C = case
    uv, Z = _pixels(X_BC, X_BE, X_EM)
    xy, _ = ideal_pixels(uv, CAMERA)
    L = point_interaction_px(xy, Z, CAMERA)
    V_B = fixed_camera_twist_to_speedl(V_C, X_BE, X_BC)
    dt = 1e-6
    plus, _ = _pixels(X_BC, _speedl_step(X_BE, V_B, dt), X_EM)
    minus, _ = _pixels(X_BC, _speedl_step(X_BE, V_B, -dt), X_EM)
    s_dot = ((plus - minus) / (2 * dt)).ravel()
    # central differences: O(dt²) truncation, ~1e-10 px rounding over 2e-6 s: far below 1e-4 px/s
    np.testing.assert_allclose(s_dot, L @ V_C, atol=1e-4)
    np.testing.assert_allclose(s_dot, eye_to_hand_interaction(L, X_BC, X_BE) @ V_B, atol=1e-4)


@pytest.mark.parametrize("case", list(_cases()))
def test_marker_pose_in_camera_moves_as_for_a_moving_camera(case):
    X_BC, X_EM, X_BE, V_C = case
    V_B = fixed_camera_twist_to_speedl(V_C, X_BE, X_BC)
    X_CM = lambda X: inv(X_BC) @ X @ X_EM  # noqa: E731
    dt = 1e-6
    dX = (X_CM(_speedl_step(X_BE, V_B, dt)) - X_CM(_speedl_step(X_BE, V_B, -dt))) / (2 * dt)
    hat = np.zeros((4, 4))
    hat[:3, :3], hat[:3, 3] = skew(V_C[3:]), V_C[:3]
    np.testing.assert_allclose(dX, -hat @ X_CM(X_BE), atol=1e-6)  # Ẋ_CT = −[V_C]^ X_CT


@pytest.mark.parametrize("case", list(_cases(4)))
def test_inverse_mapping(case):
    X_BC, _, X_BE, V_C = case
    V_B = fixed_camera_twist_to_speedl(V_C, X_BE, X_BC)
    np.testing.assert_allclose(speedl_to_fixed_camera_twist(V_B, X_BE, X_BC), V_C, atol=1e-12)
