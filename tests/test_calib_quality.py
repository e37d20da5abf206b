"""Quality gates: χ² against its closed form and a robot error field, cross-validation, the projection
uncertainty map against Monte-Carlo scatter, and the replacement rule."""

import numpy as np
import pytest

from vservo.calib.dlt import calibrate_dlt
from vservo.calib.lattice import Lattice, default_view, grid_points, observe, smooth_error_field
from vservo.calib.nonlinear import DEFAULT_MODEL, calibrate_nonlinear
from vservo.calib.projection import project
from vservo.calib.quality import (
    CV_RATIO_MAX,
    chi2_test,
    cross_validation,
    is_better,
    median_depth,
    projection_std,
    rays_to_world,
    uncertainty_map,
)
from vservo.servo.camera import PinholeCamera

CAM = PinholeCamera(1400.0, 1402.0, 651.5, 501.5, 1280, 1024, (-0.17, 0.07, 1e-3, -5e-4, 0.0))
X_CW = default_view()


def test_chi2_interval_matches_the_notes():
    """N = 405, p = 12, σ = 0.2 px: expected RMS 0.1985 px, 99 % interval about [0.186, 0.211]."""
    r = np.random.default_rng(0).standard_normal((405, 2)) * 0.2
    c = chi2_test(r, 0.2, 12)
    assert c.expected_rms_px == pytest.approx(0.2 * np.sqrt(1 - 12 / 810), rel=1e-12)
    assert c.expected_rms_px == pytest.approx(0.1985, abs=5e-4)
    assert c.interval_px[0] == pytest.approx(0.186, abs=1e-3)
    assert c.interval_px[1] == pytest.approx(0.211, abs=1e-3)
    assert c.dof == 798


@pytest.mark.numerics
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chi2_passes_clean_data_and_flags_a_robot_error_field(seed, gate_margin):
    """The smallest field the notes say the test catches (0.3 mm): 1.5–1.7x over the interval."""
    X = grid_points((9, 9, 5))
    rng = np.random.default_rng(seed)
    clean, _ = observe(CAM, X_CW, X, 0.2, rng)
    r = calibrate_nonlinear(Lattice(X, clean, 1280, 1024))
    c = chi2_test(r.residuals[r.inliers], 0.2, r.n_params)
    assert c.passed
    field = smooth_error_field(X, 3e-4, rng)  # the arm reports X, the target is at X + e(X)
    bent, _ = observe(CAM, X_CW, X + field, 0.2, rng)
    r = calibrate_nonlinear(Lattice(X, bent, 1280, 1024))
    b = chi2_test(r.residuals[r.inliers], 0.2, r.n_params)
    assert not b.passed
    assert b.rms_px > 1.3 * b.expected_rms_px
    gate_margin(f"chi2 pass, clean, seed {seed} (upper end)", c.interval_px[1] / c.rms_px, 1.02)
    gate_margin(f"chi2 pass, clean, seed {seed} (lower end)", c.rms_px / c.interval_px[0], 1.02)
    gate_margin(f"chi2 fail, 0.3 mm robot error field, seed {seed}", b.rms_px / b.interval_px[1], 1.4)


@pytest.mark.numerics
def test_cross_validation_is_explained_by_noise_when_the_model_is_right(gate_margin):
    X = grid_points((6, 6, 4))
    ratios = []
    for seed in range(8):
        uv, _ = observe(CAM, X_CW, X, 0.2, np.random.default_rng(seed))
        ratios.append(cross_validation(Lattice(X, uv, 1280, 1024), calibrate_nonlinear, seed=seed).ratio)
    assert 0.6 < np.sqrt(np.mean(np.square(ratios))) < 1.5
    gate_margin("cross-validation pass, worst of 8 seeds", CV_RATIO_MAX / max(ratios), 1.5)


@pytest.mark.numerics
def test_cross_validation_exposes_a_model_without_distortion(gate_margin):
    X = grid_points((6, 6, 4))
    uv, _ = observe(CAM, X_CW, X, 0.2, np.random.default_rng(0))
    cv = cross_validation(Lattice(X, uv, 1280, 1024), calibrate_dlt, how="image-halves")
    assert cv.ratio > 5
    gate_margin("cross-validation fail, linear (no distortion)", cv.ratio / CV_RATIO_MAX, 1.5)


def test_uncertainty_map_predicts_monte_carlo_scatter():
    """Projection scatter of fixed world points over 150 calibrations against J Σ Jᵀ (sampling error
    of a standard deviation at M = 150: ±6 %)."""
    X = grid_points((6, 6, 4))
    uv0, _ = observe(CAM, X_CW, X)
    rng = np.random.default_rng(42)
    ref = calibrate_nonlinear(Lattice(X, uv0 + 0.2 * rng.standard_normal(uv0.shape), 1280, 1024))
    probe_uv = np.array([[640.0, 512.0], [300.0, 250.0], [1000.0, 800.0], [100.0, 900.0]])
    X_probe = rays_to_world(ref, probe_uv, median_depth(ref, X))
    predicted = projection_std(ref, X_probe)
    proj = np.array([
        project(DEFAULT_MODEL, calibrate_nonlinear(
            Lattice(X, uv0 + 0.2 * rng.standard_normal(uv0.shape), 1280, 1024)).theta, X_probe)
        for _ in range(150)
    ])
    # worst-direction std of the empirical 2×2 covariance per probe
    emp = np.array([np.sqrt(np.linalg.eigvalsh(np.cov(proj[:, k, :].T))[-1]) for k in range(len(X_probe))])
    np.testing.assert_allclose(emp, predicted, rtol=0.2)
    umap = uncertainty_map(ref, median_depth(ref, X), step_px=128)
    assert umap.std_px.shape == (8, 10)
    corner, centre = umap.std_px[0, 0], umap.std_px[4, 5]
    assert corner > 3 * centre  # extrapolation outside the lattice's image is uncertain


def test_replacement_rule():
    good = {"uncertainty": {"median_px": 0.03}, "chi2": {"passed": True}, "cross_validation": {"ratio": 1.1}}
    worse = {"uncertainty": {"median_px": 0.05}, "chi2": {"passed": True}, "cross_validation": {"ratio": 0.9}}
    failed = {"uncertainty": {"median_px": 0.01}, "chi2": {"passed": False}, "cross_validation": {"ratio": 1}}
    assert is_better(good, worse) and not is_better(worse, good)
    assert not is_better(failed, good)  # a failed χ² test costs a factor 10
    assert is_better(good, {})  # anything beats a file without quality figures


# --- issue 22 item 2: every gate fails closed: a figure that is not a number is a failure --------------


def test_chi2_outcomes_cover_both_tails_and_nan():
    r = np.random.default_rng(0).standard_normal((405, 2)) * 0.2
    assert chi2_test(r, 0.2, 12).outcome == "inside"
    assert chi2_test(r, 0.4, 12).outcome == "below"
    assert chi2_test(r, 0.1, 12).outcome == "above"
    bad = r.copy()
    bad[7, 1] = np.nan
    c = chi2_test(bad, 0.2, 12)
    assert c.outcome == "not finite" and not c.passed
    assert chi2_test(r, np.nan, 12).outcome == "not finite"


@pytest.fixture(scope="module")
def accepted():
    """A calibration every gate accepts, and its quality figures."""
    from vservo.calib.pipeline import assess

    X = grid_points((6, 6, 4))
    lattice = Lattice(X, observe(CAM, X_CW, X, 0.2, np.random.default_rng(0))[0], 1280, 1024)
    result = calibrate_nonlinear(lattice)
    return result, assess(result, lattice, 0.2)[0]


@pytest.mark.parametrize(("figure", "message"), [
    (("chi2", "rms_px"), "χ² test failed: residual RMS nan px"),
    (("chi2", "interval_px"), "χ² test failed"),
    (("chi2", "outcome"), "χ² test failed"),
    (("cross_validation", "ratio"), "cross-validation failed: the two halves differ nan×"),
    (("sigma_px_assumed",), "χ² test failed"),
])
def test_a_nan_in_any_gate_figure_is_a_failure(accepted, figure, message):
    import copy

    from vservo.calib.quality import gate_failures

    result, quality = accepted
    assert gate_failures(result, quality) == []
    q = copy.deepcopy(quality)
    where = q
    for key in figure[:-1]:
        where = where[key]
    where[figure[-1]] = {"interval_px": (np.nan, np.nan), "outcome": "not finite"}.get(figure[-1], np.nan)
    if figure == ("sigma_px_assumed",):  # a NaN σ makes every χ² figure NaN, as chi2_test computes them
        from vservo.calib.quality import chi2_test as test

        q["chi2"] = test(result.residuals[result.inliers], np.nan, result.n_params).to_dict()
    fails = gate_failures(result, q)
    assert any(message in f for f in fails), fails
    assert not is_better(q, quality)  # and it never replaces a calibration that passed


@pytest.mark.parametrize("param", ["fx", "cx", "theta", "cov"])
def test_a_nan_camera_or_covariance_is_a_failure(accepted, param):
    import dataclasses

    from vservo.calib.quality import gate_failures

    result, quality = accepted
    if param in ("fx", "cx"):
        r = dataclasses.replace(result, camera=dataclasses.replace(result.camera, **{param: np.nan}))
    else:
        bad = getattr(result, param).copy()
        bad.flat[3] = np.nan
        r = dataclasses.replace(result, **{param: bad})
    assert gate_failures(r, quality), param


@pytest.mark.parametrize("stored", [
    "abc", {"uncertainty": "x"}, {"uncertainty": {"median_px": "x"}}, {"chi2": {"rms_px": None,
                                                                               "interval_px": [0.1]}},
    {"uncertainty": {"median_px": 0.01}, "chi2": {"passed": True}, "cross_validation": {"ratio": "x"}},
])
def test_quality_of_a_hand_edited_file_ranks_last(stored):
    good = {"uncertainty": {"median_px": 0.03}, "chi2": {"passed": True}, "cross_validation": {"ratio": 1.1}}
    assert is_better(good, stored) and not is_better(stored, good)
