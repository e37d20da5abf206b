"""The rendered stereo pair (sim camera with a baseline, the OAK's 7.5 cm by default in the daemon):
corners detected in both real rendered views, matched by id and order, triangulate to the true depth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from vservo.sim_backends import ur5e_mjcf

# isort: split

from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.servo.errors import InputError
from vservo.servo.se3 import exp_so3, make_pose, transform_points
from vservo.servo.stereo import triangulate
from vservo.servo.target import tag_corners_T
from vservo.sim_backends.sim_camera import SettableJoints, SimCamera

pytestmark = pytest.mark.sim

R_FACING = np.diag([1.0, -1.0, -1.0])  # tag facing the camera


@pytest.fixture(scope="module")
def rig():
    joints = SettableJoints(ur5e_mjcf.Q_VIEW)
    camera = SimCamera(joints, tag_size_m=0.1, rate_hz=1000.0, stereo_baseline_m=0.075)
    yield camera, joints
    camera.close()


def test_stereo_frames_carry_the_right_view_and_its_calibration(rig) -> None:
    cam, _ = rig
    frame = cam.read(timeout=1.0)
    assert frame.right is not None and frame.right.image.shape == frame.image.shape
    assert frame.right.t_capture == frame.t_capture and frame.right.seq == frame.seq
    np.testing.assert_allclose(frame.X_RL, make_pose(None, [-0.075, 0.0, 0.0]))
    with pytest.raises(InputError, match="stereo_baseline_m"):
        SimCamera(lambda: ur5e_mjcf.Q_VIEW, stereo_baseline_m=-0.1)


def test_triangulated_corner_depths_on_rendered_frames_within_half_a_percent(rig) -> None:
    """Tags at 0.3–1 m, tilted up to ±17°, in the overlap of the two views: the triangulated depth of
    every corner within 0.5 % of the true one. (Measured on these 96 corners: all ≤ 0.14 %. With the
    bilinear edge fit of before, one right-view corner at 1 m was 0.22 px off, 0.67 %: a disparity of
    31 px there makes 0.5 % a 0.16 px budget.)"""
    cam, joints = rig
    det = ArucoTagDetector(tag_size_m=0.1, compute_pose=False)
    rng = np.random.default_rng(0)
    errors = []
    for z in np.linspace(0.3, 1.0, 8):
        for _ in range(3):
            t = [0.037 + rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), z]
            R = R_FACING @ exp_so3(rng.uniform(-0.3, 0.3, 3))
            cam.set_tag_pose_from_camera(make_pose(R, t), joints.q)
            frame = cam.read(timeout=1.0)
            left, right = det.detect(frame).find(0), det.detect(frame.right).find(0)
            assert left is not None and right is not None, z
            P, _ = triangulate(left.corners, frame.camera, right.corners, frame.right.camera, frame.X_RL)
            Z_true = transform_points(cam.true_X_CT(joints.q), tag_corners_T(0.1))[:, 2]
            errors.extend(np.abs(P[:, 2] / Z_true - 1.0).tolist())
    assert len(errors) == 96
    assert max(errors) < 0.005, sorted(errors)[-3:]


def test_depth_covariance_is_consistent_on_rendered_frames_chi2() -> None:
    """200 rendered stereo frames with sensor noise (8 grey levels), tag at 0.3–1 m: the corner pixel
    noise σ (u, v) is measured on the first 100 (RMS residual to the true projections, both views;
    ≈ (0.015, 0.017) px: the edge fit averages the grey noise), and on the other 100 the triangulated
    depths' errors against the reported variance follow χ²(400) (two-sided 0.1 %). Measured: χ²/dof 0.89."""
    joints = SettableJoints(ur5e_mjcf.Q_VIEW)
    cam = SimCamera(joints, tag_size_m=0.1, rate_hz=1000.0, stereo_baseline_m=0.075, noise_std=8.0, seed=5)
    det = ArucoTagDetector(tag_size_m=0.1, compute_pose=False)
    rng = np.random.default_rng(1)
    views = []
    try:
        for _ in range(200):
            t = [0.037 + rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), rng.uniform(0.3, 1.0)]
            R = R_FACING @ exp_so3(rng.uniform(-0.3, 0.3, 3))
            cam.set_tag_pose_from_camera(make_pose(R, t), joints.q)
            frame = cam.read(timeout=1.0)
            left, right = det.detect(frame).find(0), det.detect(frame.right).find(0)
            assert left is not None and right is not None
            views.append((left.corners, right.corners, transform_points(cam.true_X_CT(joints.q),
                                                                        tag_corners_T(0.1))))
    finally:
        cam.close()
    residuals = np.concatenate([np.concatenate([uv_l - cam.camera.project(p),
                                                uv_r - cam.camera.project(transform_points(cam.X_RL, p))])
                                for uv_l, uv_r, p in views[:100]])
    sigma = np.sqrt(np.mean(residuals**2, axis=0))
    chi2 = []
    for uv_l, uv_r, p in views[100:]:
        P, C = triangulate(uv_l, cam.camera, uv_r, cam.camera, cam.X_RL, sigma)
        chi2.extend(((P[:, 2] - p[:, 2]) ** 2 / C[:, 2, 2]).tolist())
    dof = len(chi2)
    assert dof == 400
    assert stats.chi2.ppf(0.0005, dof) < sum(chi2) < stats.chi2.ppf(0.9995, dof), sum(chi2) / dof
