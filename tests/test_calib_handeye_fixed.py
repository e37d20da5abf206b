"""Eye-to-hand calibration (calib/handeye.py, mount "fixed"): a camera fixed at a hidden X_BC sees a
target carried on the flange at a hidden X_EM (both drawn here, not known to the code); the calibration
recovers both exactly from exact data and, from noisy data, within its own covariance (the Mahalanobis
distance of the errors is χ² with 6 degrees of freedom); motion sets without rotation diversity are
refused as for the eye-in-hand case."""

import numpy as np
import pytest

from vservo.calib.handeye import HandEyeData, NoiseModel, calibrate_handeye
from vservo.calib.handeye_sim import synthetic_fixed
from vservo.servo.errors import InputError
from vservo.servo.se3 import exp_so3, make_pose, pose_distance, pose_from_rotvec, pose_to_rotvec

NOISE = NoiseModel(sigma_px=0.2, sigma_t_m=2e-4, sigma_r_rad=2e-4)


def hidden(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A camera 0.6–0.9 m above the work area looking roughly down, a marker within 10 cm of the flange."""
    X_BC = pose_from_rotvec(np.r_[rng.uniform(-0.6, -0.3), rng.uniform(-0.3, 0.0), rng.uniform(0.6, 0.9)],
                            np.r_[np.pi, 0.0, 0.0] + rng.normal(size=3) * 0.15)
    X_EM = pose_from_rotvec(rng.uniform(-0.1, 0.1, 3), rng.normal(size=3) * 0.5)
    return X_BC, X_EM


def vec(X):
    p, r = pose_to_rotvec(X)
    return np.concatenate([r, p])


def test_exact_data_recovers_the_hidden_camera_and_marker():
    X_BC, X_EM = hidden(np.random.default_rng(2701))
    _, exact = synthetic_fixed(12, np.random.default_rng(0), NOISE, X_BC, X_EM)
    r = calibrate_handeye(exact, NOISE)
    assert r.mount == "fixed"
    for est, true in ((r.X_BC, X_BC), (r.X_EM, X_EM)):
        dt, dr = pose_distance(est, true)
        assert dt < 1e-9 and dr < 1e-9
    assert set(r.seeds) >= {"tsai", "park", "horaud"}


def test_noisy_sessions_land_within_their_own_covariance():
    """40 sessions, each with its hidden poses: the mean Mahalanobis distance² of each estimate under
    the covariance it reports is 6 (χ²₆) when that covariance is right; its sampling spread over 40 is
    √(12/40) = 0.55, so 4..8 holds a correct covariance and refuses one off by a factor 1.4 in σ."""
    rng = np.random.default_rng(2702)
    d2 = {"X_BC": [], "X_EM": []}
    for _ in range(40):
        X_BC, X_EM = hidden(rng)
        meas, _ = synthetic_fixed(15, rng, NOISE, X_BC, X_EM, distance_m=(0.25, 0.45))
        r = calibrate_handeye(meas, NOISE)
        for name, est, true, cov in (("X_BC", r.X_BC, X_BC, r.cov), ("X_EM", r.X_EM, X_EM, r.cov_target)):
            e = vec(est) - vec(true)
            d2[name].append(float(e @ np.linalg.solve(cov, e)))
    for name, values in d2.items():
        print(f"{name}: mean Mahalanobis² {np.mean(values):.2f}")
        assert 4.0 < np.mean(values) < 8.0, (name, np.mean(values))


def test_refuses_motions_about_a_single_axis():
    X_BC, X_EM = hidden(np.random.default_rng(2703))
    meas, _ = synthetic_fixed(12, np.random.default_rng(3), NOISE, X_BC, X_EM)
    X_BE = np.array([make_pose(exp_so3([0, 0, a]) @ meas.X_BE[0][:3, :3], X[:3, 3])
                     for a, X in zip(np.linspace(-0.6, 0.6, 12), meas.X_BE, strict=True)])
    with pytest.raises(InputError, match="lack rotation diversity"):
        calibrate_handeye(HandEyeData(X_BE, meas.uv, meas.board, meas.camera, "fixed"), NOISE)
    with pytest.raises(InputError, match="at least 6 robot poses"):
        calibrate_handeye(HandEyeData(meas.X_BE[:5], meas.uv[:5], meas.board, meas.camera, "fixed"), NOISE)
