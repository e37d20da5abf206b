"""Hand-eye calibration: exact recovery, efficiency against the errors-in-variables Cramér–Rao bound
at UR-like robot noise (0.2 mm, 0.2 mrad per axis; UR5e absolute accuracy is 0.2–2 mm per
calibration-notes), and refusal of motion sets without rotation diversity."""

import numpy as np
import pytest

from vservo.calib.handeye import (
    HandEyeData,
    NoiseModel,
    calibrate_handeye,
    check_rotation_diversity,
    handeye_crb,
    rotation_diversity_deg,
)
from vservo.calib.handeye_sim import X_BT_TRUE, X_EC_TRUE, synthetic
from vservo.servo.errors import InputError
from vservo.servo.se3 import exp_se3, exp_so3, inv, make_pose, pose_distance, pose_to_rotvec

NOISE = NoiseModel(sigma_px=0.2, sigma_t_m=2e-4, sigma_r_rad=2e-4)


def vec(X):
    p, r = pose_to_rotvec(X)
    return np.concatenate([r, p])


def test_exact_data_recovers_the_hand_eye_pose():
    _, exact = synthetic(12, np.random.default_rng(0), NOISE)
    r = calibrate_handeye(exact, NOISE)
    dt, dr = pose_distance(r.X_EC, X_EC_TRUE)
    assert dt < 1e-9 and dr < 1e-9
    dt, dr = pose_distance(r.X_BT, X_BT_TRUE)
    assert dt < 1e-9 and dr < 1e-9
    assert r.rms_px < 1e-6
    assert set(r.seeds) >= {"tsai", "park", "horaud"}


def test_refinement_reaches_its_bound_at_ur_like_robot_noise():
    """M = 60 trials on a fixed set of 15 poses; sampling error of the RMS ratio ≈ 1/√(2M) = ±9 %."""
    _, exact = synthetic(15, np.random.default_rng(1), NOISE)
    B = handeye_crb(exact, X_EC_TRUE, X_BT_TRUE, NOISE)
    rng = np.random.default_rng(5)
    w = np.array([NOISE.sigma_t_m] * 3 + [NOISE.sigma_r_rad] * 3)
    errs, covs = [], []
    for _ in range(60):
        X_meas = np.array([Xb @ inv(exp_se3(w * rng.standard_normal(6))) for Xb in exact.X_BE])
        uv = exact.uv + NOISE.sigma_px * rng.standard_normal(exact.uv.shape)
        r = calibrate_handeye(HandEyeData(X_meas, uv, exact.board, exact.camera), NOISE)
        errs.append(vec(r.X_EC) - vec(X_EC_TRUE))
        covs.append(np.diag(r.cov))
    ratio = np.sqrt(np.mean(np.square(errs), axis=0) / np.diag(B))
    assert np.all(ratio < 1.2), ratio
    assert np.all(ratio > 0.8), ratio
    # the covariance the result reports is the bound evaluated at the estimate
    np.testing.assert_allclose(np.mean(covs, axis=0), np.diag(B), rtol=0.05)


def test_bound_grows_with_robot_noise():
    _, exact = synthetic(15, np.random.default_rng(1), NOISE)
    small = handeye_crb(exact, X_EC_TRUE, X_BT_TRUE, NoiseModel(0.2, 2e-5, 2e-5))
    large = handeye_crb(exact, X_EC_TRUE, X_BT_TRUE, NoiseModel(0.2, 1e-3, 1e-3))
    assert np.all(np.diag(large) > 2 * np.diag(small))


def test_refuses_motions_about_a_single_axis():
    _, exact = synthetic(12, np.random.default_rng(2), NOISE)
    # every pose rotated about the base z axis only, translated around
    R0 = exact.X_BE[0][:3, :3]
    X_BE = np.array([make_pose(exp_so3([0, 0, a]) @ R0, [0.4 + 0.05 * np.cos(a), 0.05 * np.sin(a), 0.3])
                     for a in np.linspace(-0.8, 0.8, 12)])
    assert rotation_diversity_deg(X_BE) < 1e-6
    with pytest.raises(InputError, match="rotation diversity"):
        check_rotation_diversity(X_BE)
    with pytest.raises(InputError, match="rotation diversity"):
        calibrate_handeye(HandEyeData(X_BE, exact.uv, exact.board, exact.camera), NOISE)


def test_refuses_too_few_poses_and_accepts_a_diverse_set():
    _, exact = synthetic(5, np.random.default_rng(3), NOISE)
    with pytest.raises(InputError, match="at least 6"):
        check_rotation_diversity(exact.X_BE)
    _, exact = synthetic(12, np.random.default_rng(3), NOISE, tilt_deg=30)
    assert check_rotation_diversity(exact.X_BE) > 3.0
