"""Classic IBVS: the commanded twist makes the feature error decrease exponentially (L V = −λ e when L is
square and invertible), saturation keeps the direction, and depth falls back as documented."""

from __future__ import annotations

import numpy as np
import pytest

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import ConfigError, InputError
from vservo.servo.features import point_interaction_px
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.laws.registry import LAW_NAMES, make_law
from vservo.servo.se3 import exp_so3, make_pose, transform_points

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

CAM = PinholeCamera(600.0, 600.0, 320.0, 240.0, 640, 480, dist=(-0.2, 0.05, 0.001, -0.001, 0.0))
P_T = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0.0]])


def _view(X_CT: np.ndarray, pts: np.ndarray = P_T) -> tuple[np.ndarray, np.ndarray]:
    p_C = transform_points(X_CT, pts)
    return CAM.project(p_C), p_C[:, 2]


X_DT = make_pose(np.eye(3), [0.0, 0.0, 0.4])
X_CT = make_pose(exp_so3([0.1, -0.05, 0.3]), [0.02, -0.01, 0.45])


def test_three_points_give_exact_exponential_decrease() -> None:
    pts = P_T[:3]
    uv, Z = _view(X_CT, pts)
    uv_s, Z_s = _view(X_DT, pts)
    law = make_law("ibvs", gain=0.7)
    out = law.step(Observation(uv, CAM, Z), Goal(uv_s, Z_s))
    xy = CAM.pixels_to_normalized(uv)
    ideal, ideal_s = CAM.undistort_pixels(uv), CAM.undistort_pixels(uv_s)
    L = point_interaction_px(xy, Z, CAM)
    np.testing.assert_allclose(L @ out.V_C, -0.7 * (ideal - ideal_s).ravel(), rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("name", ["ibvs", "ibvs-desired", "ibvs-mean"])
def test_error_descends_along_the_commanded_twist(name: str) -> None:
    uv, Z = _view(X_CT)
    uv_s, Z_s = _view(X_DT)
    law = make_law(name)
    out = law.step(Observation(uv, CAM, Z), Goal(uv_s, Z_s))
    e = (CAM.undistort_pixels(uv) - CAM.undistort_pixels(uv_s)).ravel()
    L = point_interaction_px(CAM.pixels_to_normalized(uv), Z, CAM)
    assert float(e @ (L @ out.V_C)) < 0  # d/dt ½|e|² < 0
    assert out.error_px == pytest.approx(np.sqrt(np.mean(np.sum((e.reshape(-1, 2)) ** 2, axis=1))))


def test_saturation_preserves_direction() -> None:
    uv, Z = _view(X_CT)
    uv_s, Z_s = _view(X_DT)
    free = make_law("ibvs").step(Observation(uv, CAM, Z), Goal(uv_s, Z_s)).V_C
    lim = make_law("ibvs", max_linear=1e-3, max_angular=1e-2).step(Observation(uv, CAM, Z), Goal(uv_s, Z_s))
    assert np.linalg.norm(lim.V_C[:3]) <= 1e-3 + 1e-12 and np.linalg.norm(lim.V_C[3:]) <= 1e-2 + 1e-12
    np.testing.assert_allclose(lim.V_C / np.linalg.norm(lim.V_C), free / np.linalg.norm(free), atol=1e-12)
    assert lim.diagnostics["saturation_scale"] < 1


def test_depth_fallbacks() -> None:
    uv, Z = _view(X_CT)
    uv_s, Z_s = _view(X_DT)
    law = make_law("ibvs")
    with_depth = law.step(Observation(uv, CAM, Z), Goal(uv_s, Z_s)).V_C
    from_pose = law.step(Observation(uv, CAM, None, X_CT=X_CT), Goal(uv_s, Z_s)).V_C
    np.testing.assert_allclose(from_pose, with_depth, atol=1e-9)  # planar tag: ray–plane depth is exact
    at_goal = law.step(Observation(uv, CAM), Goal(uv_s, Z_s)).V_C
    assert not np.allclose(at_goal, with_depth)
    with pytest.raises(InputError, match="depth"):
        law.step(Observation(uv, CAM), Goal(uv_s))


def test_registry() -> None:
    assert {"ibvs", "ibvs-desired", "ibvs-mean"} <= set(LAW_NAMES)
    with pytest.raises(ConfigError, match="unknown control law 'nope'"):
        make_law("nope")
    with pytest.raises(ConfigError, match="ibvs"):
        make_law("ibvs", colour="red")
    with pytest.raises(InputError, match="gain"):
        make_law("ibvs", gain=-1)
