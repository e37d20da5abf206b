"""The nonlinear method: exact recovery on noise-free data, agreement with cv2.calibrateCamera (an
independent implementation), and the CRB Jacobian against the pinhole closed form."""

import cv2
import numpy as np
import pytest

from vservo.calib.crb import crb, fisher_information
from vservo.calib.dlt import PINHOLE
from vservo.calib.lattice import Lattice, default_view, grid_points, observe
from vservo.calib.nonlinear import DEFAULT_MODEL, calibrate_nonlinear
from vservo.calib.projection import Model, jacobian, pack
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import transform_points

CAM = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024, (-0.17, 0.07, 1e-3, -5e-4, 0.0))
X = grid_points((9, 9, 5))
X_CW = default_view(0.62, 0.15)


def assert_recovered(theta, truth, n_pose=6):
    """Intrinsics to 1e-9 relative; the pose (whose true rotation components and lateral offsets are
    zero) to 1e-9 of its natural scale: 1 rad and the 0.62 m viewing distance."""
    n = theta.size - n_pose
    scale = np.concatenate([np.abs(truth[:n]), [1.0] * 3, [0.62] * 3])
    assert np.all(np.abs(theta - truth) <= 1e-9 * scale), (theta - truth) / scale


def test_noise_free_recovers_every_parameter():
    uv, _ = observe(CAM, X_CW, X)
    r = calibrate_nonlinear(Lattice(X, uv, 1280, 1024))
    truth = pack(DEFAULT_MODEL, CAM, X_CW)
    assert_recovered(r.theta, truth)
    assert r.inliers.all()


def test_full_opencv_model_with_k3_recovers_every_parameter():
    model = Model("opencv", ("k1", "k2", "p1", "p2", "k3"))
    cam = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024, (-0.17, 0.07, 1e-3, -5e-4, -0.02))
    uv, _ = observe(cam, X_CW, X)
    r = calibrate_nonlinear(Lattice(X, uv, 1280, 1024), model)
    truth = pack(model, cam, X_CW)
    assert_recovered(r.theta, truth)


def test_agrees_with_cv2_calibrate_camera_on_noisy_data():
    rng = np.random.default_rng(5)
    uv, _ = observe(CAM, X_CW, X, 0.2, rng)
    r = calibrate_nonlinear(Lattice(X, uv, 1280, 1024), robust=False)
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    rms, K, d, _, _ = cv2.calibrateCamera([X.astype(np.float32)], [uv.reshape(-1, 1, 2).astype(np.float32)],
                                          (1280, 1024), CAM.K.copy(), np.zeros(5), flags=flags, criteria=crit)
    ours = r.theta[:8]
    theirs = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.ravel()[:4]])
    std = np.sqrt(np.diag(r.cov)[:8])
    assert np.all(np.abs(ours - theirs) < 0.01 * std)  # same minimum, far inside the noise
    assert rms == pytest.approx(r.rms_px, rel=1e-3)  # cv2's RMS is per point


def test_crb_jacobian_matches_pinhole_closed_form():
    theta = pack(PINHOLE, CAM, X_CW)
    J = jacobian(PINHOLE, theta, X).reshape(len(X), 2, -1)
    p = transform_points(X_CW, X)
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    one, zero = np.ones_like(x), np.zeros_like(x)
    # u = fx x + cx, v = fy y + cy
    np.testing.assert_allclose(J[:, 0, :4], np.stack([x, zero, one, zero], 1), atol=1e-7)
    np.testing.assert_allclose(J[:, 1, :4], np.stack([zero, y, zero, one], 1), atol=1e-7)
    # translation: ∂u/∂tz = −fx X/Z², ∂u/∂tx = fx/Z
    np.testing.assert_allclose(J[:, 0, 7], CAM.fx / p[:, 2], rtol=1e-7)
    np.testing.assert_allclose(J[:, 0, 9], -CAM.fx * x / p[:, 2], rtol=1e-6, atol=1e-6)


def test_crb_scales_with_sigma_squared_and_robot_noise_only_adds():
    theta = pack(DEFAULT_MODEL, CAM, X_CW)
    b1 = crb(DEFAULT_MODEL, theta, X, 0.1)
    b2 = crb(DEFAULT_MODEL, theta, X, 0.2)
    np.testing.assert_allclose(b2, 4 * b1, rtol=1e-9)
    b3 = crb(DEFAULT_MODEL, theta, X, 0.2, sigma_X_m=1e-4)
    assert np.all(np.diag(b3) > np.diag(b2))
    J = jacobian(DEFAULT_MODEL, theta, X)
    cov = np.tile(0.04 * np.eye(2), (len(X), 1, 1))
    F = fisher_information(J, 0.2)
    assert np.abs(fisher_information(J, 0.2, cov) - F).max() < 1e-12 * np.abs(F).max()


def test_analytic_jacobian_matches_central_differences():
    from vservo.calib.projection import OPENCV_TERMS, jacobian_numeric, jacobian_opencv

    model = Model("opencv", OPENCV_TERMS)
    cam = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024, (-0.17, 0.07, 1e-3, -5e-4, 0.03))
    theta = pack(model, cam, default_view(0.6, 0.4))
    theta[-6:-3] += [0.3, -0.2, 0.1]  # a rotation far from the identity exercises J_l(r)
    Ja = jacobian_opencv(model, theta, X)
    Jn = jacobian_numeric(model, theta, X)
    assert np.all(np.abs(Ja - Jn).max(axis=0) < 1e-5 * np.abs(Jn).max(axis=0))


# --- issue 21 item 1: the robust fit's outcome does not hang on the last bits of its input -------------


@pytest.mark.numerics
@pytest.mark.parametrize("seed", [5, 13, 21])
def test_robust_fit_rejects_40_percent_outliers_whatever_the_last_bits(seed):
    """40 % gross outliers of 5–100 px on a 7×7×4 lattice: the fit rejects exactly the outliers and
    lands on one minimum. The input is perturbed by 1e-9 px (far below any detector's precision, far
    above what another CPU's rounding changes) to stand for another machine: the inliers must not change
    and the parameters stay on the same minimum (within 1e-3 of their standard deviation; the fit's own
    stopping tolerance moves them by about 1e-6 of it, another minimum by many). With the linear start
    computed from every point, outliers included, each of these seeds ended on a minimum at residuals
    near 1000 px for at least one of the perturbations."""
    cam = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024, (-0.17, 0.07, 0.0, 0.0, 0.0))
    X7 = grid_points((7, 7, 4))
    uv, truth = observe(cam, default_view(), X7, 0.2, np.random.default_rng(seed), outlier_fraction=0.4,
                        outlier_px=(5.0, 100.0))
    ref = calibrate_nonlinear(Lattice(X7, uv, 1280, 1024))
    assert np.array_equal(ref.inliers, truth)
    std = np.sqrt(np.diag(ref.cov))
    for k in range(3):
        nudged = uv + 1e-9 * np.random.default_rng(100 + k).standard_normal(uv.shape)
        r = calibrate_nonlinear(Lattice(X7, nudged, 1280, 1024))
        assert np.array_equal(r.inliers, ref.inliers), k
        assert np.all(np.abs(r.theta - ref.theta) < 1e-3 * std), (k, (r.theta - ref.theta) / std)
