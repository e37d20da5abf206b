"""The linear methods on noise-free lattices: exact recovery (closed forms), the division model's
inverse, Nelson's eigenvalue derivatives against finite differences, and refusals."""

import numpy as np
import pytest

from vservo.calib.dlt import calibrate_dlt, solve_dlt
from vservo.calib.eigen import DIVISION, Pencil, calibrate_eigen, division_as_opencv, system
from vservo.calib.lattice import Lattice, default_view, grid_points, observe
from vservo.calib.projection import division_distort, division_undistort, pack, project
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError

CAM = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024)
X = grid_points((9, 9, 5))
X_CW = default_view(0.62, 0.2)
LAMBDA = -8.7e-8  # per px², ≈ k1 = −0.17 at f = 1400 px


def rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)) / np.maximum(np.abs(np.asarray(b)), 1e-300)


def test_dlt_recovers_pinhole_exactly():
    uv, _ = observe(CAM, X_CW, X)
    r = calibrate_dlt(Lattice(X, uv, 1280, 1024))
    truth = pack(r.model, CAM, X_CW)
    assert np.all(rel(r.theta[:4], truth[:4]) < 1e-9)
    assert np.abs(r.X_CW - X_CW).max() < 1e-9
    assert r.rms_px < 1e-8


def test_dlt_projection_reproduces_pixels_up_to_scale():
    uv, _ = observe(CAM, X_CW, X)
    P = solve_dlt(X, uv)
    h = np.hstack([X, np.ones((len(X), 1))]) @ P.T
    assert np.abs(h[:, :2] / h[:, 2:] - uv).max() < 1e-8


def test_coplanar_lattice_is_refused():
    flat = X.copy()
    flat[:, 2] = 0.0
    uv, _ = observe(CAM, X_CW, flat)
    with pytest.raises(InputError, match="coplanar"):
        calibrate_dlt(Lattice(flat, uv, 1280, 1024))
    with pytest.raises(InputError, match="coplanar"):
        calibrate_eigen(Lattice(flat, uv, 1280, 1024))


def test_division_model_round_trip():
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [1280, 1024], (200, 2))
    d = division_distort(uv, (651.5, 501.5), LAMBDA)
    assert np.abs(division_undistort(d, (651.5, 501.5), LAMBDA) - uv).max() < 1e-9


def test_eigen_recovers_division_camera_exactly_without_a_guess():
    theta = pack(DIVISION, CAM, X_CW, LAMBDA)
    uv = project(DIVISION, theta, X)
    r = calibrate_eigen(Lattice(X, uv, 1280, 1024))
    assert np.all(rel(r.theta[:5], theta[:5]) < 1e-9), r.theta[:5] - theta[:5]
    assert np.abs(r.X_CW - X_CW).max() < 1e-9


def test_nelson_derivatives_match_finite_differences():
    """μ(λ) = λ_min(M(λ)); Newton converges to a stationary point of μ, where the central difference
    of μ vanishes, and μ' there (first-order Nelson term) matches finite differences elsewhere."""
    rng = np.random.default_rng(1)
    theta = pack(DIVISION, CAM, X_CW, LAMBDA)
    uv = project(DIVISION, theta, X) + 0.3 * rng.standard_normal((len(X), 2))
    c = np.array([651.5, 501.5])
    s = np.sqrt(2) / np.sqrt(np.mean(np.sum((uv - c) ** 2, axis=1)))
    Xn = (X - X.mean(0)) / np.sqrt(np.mean(np.sum((X - X.mean(0)) ** 2, axis=1))) * np.sqrt(3)
    pen = Pencil(*system(Xn, s * (uv - c)))
    lam1 = 1.5 * LAMBDA / s**2
    h = 1e-3 * abs(lam1)
    mu = lambda lam: pen.smallest(lam)[0]  # noqa: E731
    d1_fd = (mu(lam1 + h) - mu(lam1 - h)) / (2 * h)
    d2_fd = (mu(lam1 + h) - 2 * mu(lam1) + mu(lam1 - h)) / h**2
    d1, d2 = pen.derivatives(lam1)
    assert d1 == pytest.approx(d1_fd, rel=1e-5)
    assert d2 == pytest.approx(d2_fd, rel=1e-4)
    lam_star = pen.newton(lam1)
    g = (mu(lam_star + h) - mu(lam_star - h)) / (2 * h)
    assert abs(g) < 1e-6 * abs(d1_fd)


def test_division_as_opencv_matches_the_division_model():
    k = division_as_opencv(CAM, LAMBDA)
    cam_cv = PinholeCamera(CAM.fx, CAM.fy, CAM.cx, CAM.cy, 1280, 1024, k)
    p_C = np.array([[x, y, 1.0] for x in np.linspace(-0.4, 0.4, 9) for y in np.linspace(-0.3, 0.3, 7)])
    ours = division_distort(CAM.project(p_C, distort=False), (CAM.cx, CAM.cy), LAMBDA)
    assert np.abs(cam_cv.project(p_C) - ours).max() < 0.05  # px over the image
    assert k[0] == pytest.approx(LAMBDA * CAM.fx**2, rel=0.05)  # first order: k1 ≈ λ f²


def test_eigen_needs_no_guess_even_far_from_the_image_centre():
    """The first distortion centre is the image centre; a principal point 60 px away is still found
    exactly (re-centring converges to the fixed point where the model is exact)."""
    cam = PinholeCamera(1400.0, 1398.0, 700.0, 450.0, 1280, 1024)
    theta = pack(DIVISION, cam, X_CW, 1.5 * LAMBDA)
    uv = project(DIVISION, theta, X)
    r = calibrate_eigen(Lattice(X, uv, 1280, 1024))
    assert np.all(rel(r.theta[:5], theta[:5]) < 1e-9)
    assert r.extra["iterations"] > 3
