"""Monte-Carlo efficiency against the Cramér–Rao bound (docs/facts/calibration-notes.md, "Proving
quality"). Ratio = RMS(θ̂ − θ*) / √(F⁻¹)_jj per intrinsic parameter over M trials with fixed seeds.
Sampling error of an RMS ratio is about 1/√(2M): ±4.1 % at M = 300, ±5 % at M = 200, so the 1.10×
threshold sits 2.4 standard errors above an efficient estimator's 1.0.
"""

import numpy as np

from vservo.calib.crb import crb, efficiency
from vservo.calib.eigen import DIVISION, calibrate_eigen
from vservo.calib.lattice import Lattice, default_view, grid_points, observe
from vservo.calib.montecarlo import outlier_efficiency
from vservo.calib.nonlinear import DEFAULT_MODEL, calibrate_nonlinear
from vservo.calib.projection import pack, project
from vservo.servo.camera import PinholeCamera

SIGMA = 0.2
CAM = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024, (-0.17, 0.07, 1e-3, -5e-4, 0.0))
X = grid_points((8, 8, 4))  # 256 points: fewer than the protocol's 405 to keep M = 300 fast
X_CW = default_view()
N_INT = DEFAULT_MODEL.n_intrinsics


def test_nonlinear_reaches_the_bound():
    theta = pack(DEFAULT_MODEL, CAM, X_CW)
    uv0, _ = observe(CAM, X_CW, X)
    B = crb(DEFAULT_MODEL, theta, X, SIGMA)
    rng = np.random.default_rng(2024)
    est = np.array([
        calibrate_nonlinear(Lattice(X, uv0 + SIGMA * rng.standard_normal(uv0.shape), 1280, 1024)).theta
        for _ in range(300)
    ])
    ratio, maha = efficiency(est[:, :N_INT], theta[:N_INT], B[:N_INT, :N_INT])
    assert np.all(ratio < 1.10), dict(zip(DEFAULT_MODEL.intrinsic_names, ratio, strict=True))
    assert np.all(ratio > 0.88)  # an estimator cannot beat the bound beyond sampling error
    assert 0.85 < maha < 1.15


def test_eigen_method_within_1_4_of_its_bound_without_a_guess():
    """The eigen method against the bound of its own model (division distortion): it is linear, not
    maximum likelihood, so it sits above the bound."""
    lam = -8.7e-8
    cam = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024)
    theta = pack(DIVISION, cam, X_CW, lam)
    uv0 = project(DIVISION, theta, X)
    B = crb(DIVISION, theta, X, SIGMA)
    rng = np.random.default_rng(99)
    est = np.array([
        calibrate_eigen(Lattice(X, uv0 + SIGMA * rng.standard_normal(uv0.shape), 1280, 1024)).theta
        for _ in range(300)
    ])
    n = DIVISION.n_intrinsics
    ratio, _ = efficiency(est[:, :n], theta[:n], B[:n, :n])
    assert np.all(ratio < 1.4), dict(zip(DIVISION.intrinsic_names, ratio, strict=True))
    assert np.all(ratio > 0.88)


def test_robust_loss_survives_outliers_that_break_cv2():
    """2 % gross outliers (5–30 px). The bound is that of the trial's true inliers (what an oracle
    that knew the outliers would reach)."""
    ours, theirs = outlier_efficiency(CAM, X_CW, X, SIGMA, 0.02, 200, np.random.default_rng(77))
    assert np.all(ours < 1.15), ours
    assert np.all(theirs >= 5.0), theirs
