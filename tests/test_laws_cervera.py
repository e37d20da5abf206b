"""Cervera's 3-D-feature laws and PBVS against the paper's closed forms (001_fe7eab1d737ac024.txt)."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.laws.registry import make_law
from vservo.servo.se3 import exp_se3, exp_so3, inv, log_so3, make_pose, skew, transform_points

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

CAM = PinholeCamera(600.0, 620.0, 320.0, 240.0, 640, 480)
# regular tetrahedron centred on T's origin: Σ b_i b_iᵀ ∝ I, so M (eq. 19) is diagonal
TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) * 0.04
X_DT = make_pose(exp_so3(np.deg2rad([10.0, -20.0, 30.0])), [0.03, -0.02, 0.45])
X_CT = make_pose(exp_so3(np.deg2rad([-40.0, 70.0, 100.0])), [-0.06, 0.05, 0.6])  # a large rotation


def _obs_goal(points: np.ndarray = TETRA) -> tuple[Observation, Goal]:
    p, p_s = transform_points(X_CT, points), transform_points(X_DT, points)
    return (Observation(CAM.project(p), CAM, p[:, 2], X_CT), Goal(CAM.project(p_s), p_s[:, 2], X_DT))


def _velocity_in_C(V: np.ndarray, p_C: np.ndarray) -> np.ndarray:
    """ṗ of a static point seen from a camera moving with twist V: −v − ω × p."""
    return -V[:3] - np.cross(V[3:], p_C)


@pytest.mark.parametrize("law", ["depth2d", "disparity", "points3d"])
def test_centroid_moves_straight_for_any_rotation(law: str) -> None:
    """001 eq. (11): ṗ = λ (p* − p) for the centroid, exactly, whatever the rotation."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.06, 0.06, (6, 3))  # an arbitrary (non-symmetric) target
    obs, goal = _obs_goal(pts)
    V = make_law(law, gain=0.7).step(obs, goal).V_C
    c, c_star = transform_points(X_CT, pts).mean(0), transform_points(X_DT, pts).mean(0)
    np.testing.assert_allclose(_velocity_in_C(V, c), 0.7 * (c_star - c), atol=1e-9)


def test_points3d_exact_screw_for_diagonal_m() -> None:
    """001 eq. (20): ω = −λ R u sin θ, v = −λ((p* − p) + [p]× R u sin θ), R(uθ) = ᶜR_oᵀ ᵈR_o."""
    obs, goal = _obs_goal()
    lam = 0.5
    V = make_law("points3d", gain=lam).step(obs, goal).V_C
    R, p, p_star = X_CT[:3, :3], X_CT[:3, 3], X_DT[:3, 3]
    u_theta = log_so3(R.T @ X_DT[:3, :3])
    theta = np.linalg.norm(u_theta)
    assert theta > np.pi / 2  # the regime where sin θ decreases
    Ru_sin = R @ (u_theta / theta) * np.sin(theta)
    np.testing.assert_allclose(V[3:], -lam * Ru_sin, atol=1e-10)
    np.testing.assert_allclose(V[:3], -lam * ((p_star - p) + skew(p) @ Ru_sin), atol=1e-10)


def test_pose_law_gives_straight_object_path_and_constant_axis() -> None:
    """001 eqs. (26)–(27) in differential form: ᶜṗ_o = λ(ᵈp_o − ᶜp_o) and d/dt R(uθ) = −λ[uθ]× R(uθ)."""
    obs, goal = _obs_goal()
    lam = 0.5
    V = make_law("pose", gain=lam).step(obs, goal).V_C
    p = X_CT[:3, 3]
    np.testing.assert_allclose(_velocity_in_C(V, p), lam * (X_DT[:3, 3] - p), atol=1e-12)
    R_rel = X_DT[:3, :3].T @ X_CT[:3, :3]  # eq. (32)
    R_dot = -skew(V[3:]) @ X_CT[:3, :3]  # ᶜṘ_o of a static object
    np.testing.assert_allclose(X_DT[:3, :3].T @ R_dot, -lam * skew(log_so3(R_rel)) @ R_rel, atol=1e-12)


def test_pose_law_trajectory_matches_eq_26_27() -> None:
    """Integrated with small steps, the object pose follows eqs. (26)–(27) in closed form."""
    lam, dt, steps = 0.5, 0.002, 1000
    law = make_law("pose", gain=lam)
    X_TC = inv(X_CT)
    for _ in range(steps):
        obs = Observation(np.zeros((4, 2)), CAM, X_CT=inv(X_TC))
        goal = Goal(np.zeros((4, 2)), X_DT=X_DT)
        X_TC = X_TC @ exp_se3(law.step(obs, goal).V_C, dt)
    t = steps * dt
    X = inv(X_TC)
    p_expect = (X_CT[:3, 3] - X_DT[:3, 3]) * np.exp(-lam * t) + X_DT[:3, 3]
    R_expect = X_DT[:3, :3] @ exp_so3(log_so3(X_DT[:3, :3].T @ X_CT[:3, :3]) * np.exp(-lam * t))
    np.testing.assert_allclose(X[:3, 3], p_expect, atol=1e-4)
    np.testing.assert_allclose(X[:3, :3], R_expect, atol=1e-3)


def test_pbvs_moves_the_camera_on_a_straight_line() -> None:
    obs, goal = _obs_goal()
    V = make_law("pbvs", gain=0.5).step(obs, goal).V_C
    X_DC = X_DT @ inv(X_CT)
    np.testing.assert_allclose(X_DC[:3, :3] @ V[:3], -0.5 * X_DC[:3, 3], atol=1e-12)  # ᵈṫ_c = −λ ᵈt_c
    np.testing.assert_allclose(V[3:], 0.5 * log_so3(X_DC[:3, :3].T), atol=1e-12)


def test_pose_laws_need_poses() -> None:
    obs, goal = _obs_goal()
    for name in ("pose", "pbvs"):
        with pytest.raises(InputError, match="X_CT"):
            make_law(name).step(Observation(obs.points_px, CAM, obs.depths_m), goal)
