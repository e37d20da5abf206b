"""The fast core (issue 12, item 2) computes what the plain implementations compute: undistortion
against a plain 20-iteration loop and OpenCV's iterative undistortPoints, the one-SVD solve against
np.linalg.pinv and np.linalg.cond, the goal cache against a goal edited in place, the ROI window
against full-frame detection on rendered frames (tests/test_law_reference.py covers every law)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vservo.servo.camera import PinholeCamera
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.laws.common import GoalCache
from vservo.servo.laws.registry import make_law
from vservo.servo.linalg import pinv_solve
from vservo.servo.se3 import exp_so3, make_pose, transform_points
from vservo.servo.twist import saturate

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

DIST = (-0.28, 0.09, 1.2e-3, -8e-4, -0.012)
CAM = PinholeCamera(610.0, 605.0, 321.3, 238.7, 640, 480, dist=DIST)
# radial terms only: the undistortion then iterates one real scale factor per point (camera.py)
RADIAL = PinholeCamera(610.0, 605.0, 321.3, 238.7, 640, 480, dist=(-0.28, 0.09, 0.0, 0.0, -0.012))


def plain_undistort(cam: PinholeCamera, uv: np.ndarray, iterations: int = 20) -> np.ndarray:
    """The textbook fixed-point iteration, all 20 iterations, written independently."""
    k1, k2, p1, p2, k3 = cam.dist
    xd = (uv[:, 0] - cam.cx) / cam.fx
    yd = (uv[:, 1] - cam.cy) / cam.fy
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return np.stack([x, y], axis=1)


@pytest.mark.parametrize("cam", [CAM, RADIAL], ids=["radial-tangential", "radial"])
@pytest.mark.parametrize("n", [1, 4, 16, 17, 500])
def test_undistortion_equals_twenty_plain_iterations_and_opencv(n: int, cam: PinholeCamera) -> None:
    uv = np.random.default_rng(n).uniform([0, 0], [640, 480], (n, 2))
    xy = cam.pixels_to_normalized(uv)
    np.testing.assert_allclose(xy, plain_undistort(cam, uv), rtol=0, atol=1e-12)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-16)
    ocv = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, np.array(cam.dist), R=np.eye(3),
                              P=np.eye(3), criteria=criteria)
    np.testing.assert_allclose(xy, ocv.reshape(-1, 2), rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.normalized_to_pixels(xy), uv, rtol=0, atol=1e-7)  # the round trip


@pytest.mark.parametrize("cam", [CAM, RADIAL], ids=["radial-tangential", "radial"])
def test_few_and_many_points_take_paths_with_the_same_numbers(cam: PinholeCamera) -> None:
    uv = np.random.default_rng(1).uniform([0, 0], [640, 480], (64, 2))
    many = cam.pixels_to_normalized(uv)  # the array path
    few = np.vstack([cam.pixels_to_normalized(uv[k : k + 4]) for k in range(0, 64, 4)])  # Python numbers
    np.testing.assert_allclose(few, many, rtol=0, atol=1e-15)


@pytest.mark.parametrize("cam", [CAM, RADIAL], ids=["radial-tangential", "radial"])
@pytest.mark.parametrize("bad", [(0.0, np.nan), (0.0, np.inf), (np.inf, -np.inf), (1e308, 1e308)])
def test_non_finite_pixels_undistort_to_non_finite_numbers_on_both_paths(cam: PinholeCamera,
                                                                         bad: tuple[float, float]) -> None:
    uv = np.random.default_rng(2).uniform([0, 0], [640, 480], (40, 2))
    uv[3] = bad
    few, many = cam.pixels_to_normalized(uv[:4]), cam.pixels_to_normalized(uv)
    assert not np.isfinite(few[3]).all() and not np.isfinite(many[3]).all()
    np.testing.assert_allclose(few[:3], many[:3], rtol=0, atol=1e-15)


@pytest.mark.parametrize("shape,rcond", [((8, 6), 1e-15), ((8, 4), 1e-3), ((12, 6), 1e-15)])
def test_one_svd_solve_is_numpys_pinv_bit_for_bit(shape, rcond) -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        L = rng.normal(size=shape)
        L[:, -1] *= 10.0 ** rng.uniform(-6, 0)  # badly conditioned too
        e = rng.normal(size=shape[0])
        x, sv = pinv_solve(L, e, rcond)
        assert np.array_equal(x, np.linalg.pinv(L, rcond=rcond) @ e)
        assert sv[0] / sv[-1] == pytest.approx(np.linalg.cond(L), rel=1e-10)


def _view(angle: float):
    tag = np.array([[-0.05, 0.05, 0], [0.05, 0.05, 0], [0.05, -0.05, 0], [-0.05, -0.05, 0]])
    X_CT = make_pose(exp_so3([0.1, -0.2, angle]), [0.03, -0.02, 0.5])
    X_DT = make_pose(np.eye(3), [0.0, 0.0, 0.4])
    p, p_s = transform_points(X_CT, tag), transform_points(X_DT, tag)
    return Observation(CAM.project(p), CAM, p[:, 2], X_CT), Goal(CAM.project(p_s), p_s[:, 2], X_DT)


@pytest.mark.parametrize("law_name", ["ibvs", "ibvs-desired", "partitioned", "depth2d", "points3d",
                                      "disparity", "pose"])
def test_a_goal_edited_in_place_is_not_served_from_the_cache(law_name: str) -> None:
    obs, goal = _view(0.6)
    edited = Goal(goal.points_px + 7.0, goal.depths_m * 1.1, goal.X_DT)
    law, twin = make_law(law_name), make_law(law_name)  # the same history, one through the cache
    law.step(obs, goal)
    twin.step(obs, Goal(goal.points_px.copy(), goal.depths_m.copy(), goal.X_DT))
    goal.points_px[:], goal.depths_m[:] = edited.points_px, edited.depths_m  # the same object, new numbers
    cached, fresh = law.step(obs, goal), twin.step(obs, edited)
    np.testing.assert_array_equal(cached.V_C, fresh.V_C)
    assert cached.error_px == fresh.error_px


def test_the_cached_desired_feature_follows_the_laws_parameters() -> None:
    obs, goal = _view(0.6)
    law = make_law("disparity")
    law.step(obs, goal)  # s* cached for the default baseline
    law.baseline_m = 0.3
    fresh = make_law("disparity")
    fresh.baseline_m = 0.3
    np.testing.assert_array_equal(law.step(obs, goal).V_C, fresh.step(obs, goal).V_C)


def test_goal_cache_keeps_the_callers_arrays_writeable() -> None:
    _, goal = _view(0.6)
    GoalCache().views(goal, CAM)
    goal.depths_m[0] = 0.41  # would raise if the cache had frozen the caller's array
    assert goal.points_px.flags.writeable


def test_one_saturation_keeps_the_direction_and_meets_both_caps() -> None:
    V = np.array([0.3, -0.4, 0.0, 0.0, 2.0, 0.0])
    out, s = saturate(V, 0.25, 1.0)
    assert s == pytest.approx(0.5)  # |v| = 0.5 > 0.25 and |ω| = 2 > 1: the angular cap binds
    np.testing.assert_allclose(out, 0.5 * V)
    assert np.linalg.norm(out[:3]) <= 0.25 and np.linalg.norm(out[3:]) <= 1.0 + 1e-15
    np.testing.assert_array_equal(saturate(V, None, None)[0], V)
