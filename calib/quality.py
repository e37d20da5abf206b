"""Quality gates for a calibration (docs/facts/calibration-notes.md, "Proving quality"): the χ²
residual test, a cross-validation difference between disjoint halves, a projection-uncertainty map
(mrcal's measures), and the rule that decides whether a new calibration may replace an old one."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import scipy.stats
from numpy.typing import NDArray

from vservo.calib.handeye import HandEyeResult, NoiseModel
from vservo.calib.lattice import Lattice
from vservo.calib.projection import jacobian, project
from vservo.calib.result import IntrinsicsResult
from vservo.servo.se3 import inv, transform_points

Array = NDArray[np.float64]


INSIDE, BELOW, ABOVE, NOT_FINITE = "inside", "below", "above", "not finite"


@dataclass
class Chi2Result:
    rss_over_sigma2: float
    dof: int
    p_value: float  # two-sided
    rms_px: float  # per-coordinate RMS of the residuals
    expected_rms_px: float  # σ √(1 − p/2N)
    interval_px: tuple[float, float]  # the (1 − α) interval of the per-coordinate RMS
    passed: bool  # inside the interval (the two-sided test)
    outcome: str  # INSIDE, BELOW (σ pessimistic), ABOVE (residuals the noise cannot explain), NOT_FINITE

    def to_dict(self) -> dict:
        return asdict(self)


def chi2_outcome(rms: float, interval: tuple[float, float]) -> str:
    """Where the residual RMS lies against its interval; any NaN makes it NOT_FINITE (fails closed)."""
    lo, hi = interval
    if lo <= rms <= hi:
        return INSIDE
    if rms < lo <= hi:
        return BELOW
    if lo <= hi < rms:
        return ABOVE
    return NOT_FINITE


def chi2_test(residuals: Array, sigma_px: float, n_params: int, alpha: float = 0.01) -> Chi2Result:
    """RSS/σ² ~ χ²(2N − p) when the model is right and the noise is σ per coordinate."""
    r = np.asarray(residuals, float).ravel()
    dof = r.size - n_params
    stat = float(np.sum(r * r) / sigma_px**2)
    cdf = float(scipy.stats.chi2.cdf(stat, dof))
    lo, hi = scipy.stats.chi2.ppf([alpha / 2, 1 - alpha / 2], dof)
    n = r.size
    rms = float(np.sqrt(np.mean(r * r)))
    interval = (float(sigma_px * np.sqrt(lo / n)), float(sigma_px * np.sqrt(hi / n)))
    outcome = chi2_outcome(rms, interval)
    return Chi2Result(stat, dof, 2 * min(cdf, 1 - cdf), rms, sigma_px * np.sqrt(dof / n), interval,
                      outcome == INSIDE, outcome)


def _outcome_of(chi2: dict) -> str:
    """The outcome of a stored χ² result, from its figures and its recorded outcome: NOT_FINITE when
    they disagree (one written before `outcome` existed: from its figures, or from `passed` alone)."""
    stored = chi2.get("outcome")
    if "rms_px" in chi2 and "interval_px" in chi2:
        try:
            lo, hi = (float(v) for v in chi2["interval_px"])
            computed = chi2_outcome(float(chi2["rms_px"]), (lo, hi))
        except (TypeError, ValueError):  # not numbers, or not two of them
            return NOT_FINITE
        return computed if stored in (None, computed) else NOT_FINITE
    if stored is not None:
        return str(stored)
    return INSIDE if chi2.get("passed") is True else NOT_FINITE


def chi2_accepts(chi2: dict) -> bool:
    """Only the upper tail (and figures that are not numbers) rejects: residuals below the interval mean
    the assumed σ is pessimistic, not that the result is wrong."""
    return _outcome_of(chi2) in (INSIDE, BELOW)


def _figures(chi2: dict, unit: str, sigma: str) -> str:
    lo, hi = chi2["interval_px"]
    rms = chi2["rms_px"]
    return f"residual RMS {rms:.3g}{unit} per coordinate, expected {lo:.3g}–{hi:.3g}{unit} at {sigma}"


def chi2_failure(chi2: dict, unit: str, sigma: str, causes: str) -> str | None:
    """The gate's one-line reason (None when it accepts). `unit` is the residuals' (" px", or "" for
    whitened ones), `sigma` names the assumed noise, `causes` the likely reasons."""
    if chi2_accepts(chi2):
        return None
    return f"χ² test failed: {_figures(chi2, unit, sigma)} ({causes})"


def chi2_warning(chi2: dict, unit: str, sigma: str, suggest: Callable[[float], str]) -> str | None:
    """The lower tail's one-line warning (None otherwise): `suggest(s)` names the assumed noise scaled
    by s, the factor that puts the RMS at its expected value."""
    if _outcome_of(chi2) != BELOW:
        return None
    hint = suggest(chi2["rms_px"] / chi2["expected_rms_px"])
    return f"χ² below the interval (σ pessimistic): {_figures(chi2, unit, sigma)}; pass {hint} next time"


def chi2_label(chi2: dict, short: bool = False) -> str:
    """How the test reads in a summary line (short: in a table)."""
    below = "below (σ pessimistic)" if short else "below the interval (σ pessimistic)"
    return {INSIDE: "pass" if short else "passed", BELOW: below}.get(_outcome_of(chi2), "FAIL" if short else
                                                                      "FAILED")


def image_grid(width: int, height: int, step_px: float) -> tuple[Array, Array]:
    """Pixel grid (gu, gv) covering the image, and the points (M, 2)."""
    half = step_px / 2
    gu, gv = np.meshgrid(np.arange(0, width, step_px) + half, np.arange(0, height, step_px) + half)
    return gu, np.stack([gu.ravel(), gv.ravel()], axis=1)


def rays_to_world(result: IntrinsicsResult, uv: Array, depth_m: float) -> Array:
    """World points that `result` images at uv, at depth `depth_m` in its camera frame."""
    c = result.camera
    xy = (result.undistort(uv) - [c.cx, c.cy]) / [c.fx, c.fy]
    p_C = np.hstack([xy * depth_m, np.full((len(uv), 1), depth_m)])
    return transform_points(inv(result.X_CW), p_C)


def projection_std(result: IntrinsicsResult, X_W: Array) -> Array:
    """Worst-direction standard deviation (px) of the projection of fixed world points, propagated from
    the parameter covariance: Σ_uv = J Σ_θ Jᵀ."""
    J = jacobian(result.model, result.theta, X_W).reshape(len(X_W), 2, -1)
    S = np.einsum("nip,pq,njq->nij", J, result.cov, J)
    return np.sqrt(np.linalg.eigvalsh(S)[:, -1])


@dataclass
class UncertaintyMap:
    step_px: float
    depth_m: float
    std_px: Array  # (rows, cols)

    def summary(self) -> dict[str, float]:
        return {"median_px": float(np.median(self.std_px)), "max_px": float(np.max(self.std_px)),
                "depth_m": self.depth_m, "step_px": self.step_px}


def median_depth(result: IntrinsicsResult, X_W: Array) -> float:
    return float(np.median(transform_points(result.X_CW, X_W)[:, 2]))


def uncertainty_map(result: IntrinsicsResult, depth_m: float, step_px: float = 64.0) -> UncertaintyMap:
    """Projection uncertainty over the image for points at `depth_m` (e.g. the lattice's median depth),
    as mrcal reports it."""
    gu, uv = image_grid(result.camera.width, result.camera.height, step_px)
    std = projection_std(result, rays_to_world(result, uv, depth_m))
    return UncertaintyMap(step_px, depth_m, std.reshape(gu.shape))


@dataclass
class CrossValidation:
    diff_rms_px: float  # RMS over the image grid of |projection_A − projection_B|
    diff_max_px: float
    expected_rms_px: float  # the same RMS predicted from the two halves' covariances
    ratio: float  # √mean(d²/σ_d²): ≈ 1 when the model explains the data, ≫ 1 when it does not
    diff_px: Array  # (rows, cols)

    def summary(self) -> dict[str, float]:
        return {"diff_rms_px": self.diff_rms_px, "diff_max_px": self.diff_max_px,
                "expected_rms_px": self.expected_rms_px, "ratio": self.ratio}


def split_halves(lattice: Lattice, how: str = "random", seed: int = 0) -> NDArray[np.bool_]:
    """Mask of the first of two disjoint halves: a random half, or the left half of the image."""
    n = len(lattice.uv)
    if how == "image-halves":
        return lattice.uv[:, 0] < np.median(lattice.uv[:, 0])
    mask = np.zeros(n, dtype=bool)
    mask[np.random.default_rng(seed).permutation(n)[: n // 2]] = True
    return mask


def cross_validation(lattice: Lattice, method: Callable[[Lattice], IntrinsicsResult], how: str = "random",
                     step_px: float = 64.0, seed: int = 0) -> CrossValidation:
    """Calibrate each half, image the same world points (rays of A at the lattice's median depth)
    with both; compare the difference with the uncertainty the covariances predict for it."""
    mask = split_halves(lattice, how, seed)
    a, b = method(lattice.subset(mask)), method(lattice.subset(~mask))
    depth = median_depth(a, lattice.X_W)
    gu, uv = image_grid(lattice.width, lattice.height, step_px)
    X_W = rays_to_world(a, uv, depth)
    d = np.linalg.norm(project(b.model, b.theta, X_W) - uv, axis=1)
    JA = jacobian(a.model, a.theta, X_W).reshape(len(X_W), 2, -1)
    JB = jacobian(b.model, b.theta, X_W).reshape(len(X_W), 2, -1)
    var = (np.einsum("nip,pq,niq->n", JA, a.cov, JA) + np.einsum("nip,pq,niq->n", JB, b.cov, JB))
    rms, expected = float(np.sqrt(np.mean(d**2))), float(np.sqrt(np.mean(var)))
    # per-pixel normalised: E[d²/var] = 1 when the difference is what the noise explains
    ratio = float(np.sqrt(np.mean(d**2 / var)))
    return CrossValidation(rms, float(d.max()), expected, ratio, d.reshape(gu.shape))


CV_RATIO_MAX = 3.0  # halves differing by more than 3× what their uncertainty explains disagree


def positive_definite(cov: Array) -> bool:
    """A covariance the data determine: finite, every variance > 0, and its correlation matrix (free of
    the parameters' units, whose variances span 20 orders of magnitude) positive definite."""
    c = np.asarray(cov, float)
    if not (np.all(np.isfinite(c)) and np.all(np.diag(c) > 0)):
        return False
    d = np.sqrt(np.diag(c))
    r = c / np.outer(d, d)
    return bool(np.linalg.eigvalsh((r + r.T) / 2).min() > 0)


INTRINSICS_CAUSES = "outliers, a model without distortion, or a wrong --sigma-px"


def intrinsics_warnings(quality: dict) -> list[str]:
    """What a user should know about a calibration the gates accept: the χ² lower tail."""
    sigma = quality["sigma_px_assumed"]
    w = chi2_warning(quality["chi2"], " px", f"σ = {sigma:g} px", lambda s: f"--sigma-px {s * sigma:.3g}")
    return [w] if w else []


def gate_failures(result: IntrinsicsResult, quality: dict) -> list[str]:
    """Why a calibration must not be used (empty when it passes): a camera that is not one (a degenerate
    lattice), parameters the data do not determine, fewer residual degrees of freedom than parameters,
    the χ² test's upper tail, cross-validation. Every test is written so that a NaN fails it."""
    c, fails = result.camera, []
    size = max(c.width, c.height)
    if not (0.05 * size <= min(c.fx, c.fy) and max(c.fx, c.fy) <= 100 * size):
        fails.append(f"fx = {c.fx:.3g} px, fy = {c.fy:.3g} px is not the focal length of a "
                     f"{c.width}x{c.height} camera (a degenerate lattice, or u,v not in pixels?)")
    elif not (0 <= c.cx <= c.width and 0 <= c.cy <= c.height):
        fails.append(f"principal point ({c.cx:.4g}, {c.cy:.4g}) px is outside the {c.width}x{c.height} image")
    if not np.all(np.isfinite(result.theta)) or not positive_definite(result.cov):
        fails.append("the lattice does not determine every parameter (its covariance is not finite and "
                     "positive)")
    chi2 = quality["chi2"]
    if not chi2["dof"] >= result.n_params:
        fails.append(f"too few points: {chi2['dof'] + result.n_params} residuals for {result.n_params} "
                     "parameters")
    else:
        failure = chi2_failure(chi2, " px", f"σ = {quality['sigma_px_assumed']:g} px", INTRINSICS_CAUSES)
        if failure:
            fails.append(failure)
    ratio = quality.get("cross_validation", {}).get("ratio", 1.0)
    if not ratio <= CV_RATIO_MAX:
        fails.append(f"cross-validation failed: the two halves differ {ratio:.3g}× more than their "
                     f"uncertainty explains (at most {CV_RATIO_MAX:g}×)")
    return fails


HANDEYE_CAUSES = ("a wrong tag_size_m or intrinsics, robot poses worse than --robot-sigma-mm/-deg, or "
                  "a wrong --sigma-px")


def handeye_chi2(result: HandEyeResult, noise: NoiseModel, model_robot: bool) -> Chi2Result:
    """χ² of the refinement's whitened residuals: the image residuals over σ_px and, with robot errors
    modelled, the priors δᵢ over σ_robot. RSS ~ χ²(count − parameters): 12 for X_EC and X_BT, 6 per view
    for δᵢ."""
    seen = np.all(np.isfinite(result.residuals_px), axis=2)
    white = [result.residuals_px[seen].ravel() / noise.sigma_px]
    n_params = 12
    if model_robot:
        w = np.array([noise.sigma_t_m] * 3 + [noise.sigma_r_rad] * 3)
        white.append((result.robot_corrections / w).ravel())
        n_params += result.robot_corrections.size
    return chi2_test(np.concatenate(white), 1.0, n_params)


def _noise_text(noise: NoiseModel, model_robot: bool) -> str:
    robot = (f", {1e3 * noise.sigma_t_m:g} mm, {np.rad2deg(noise.sigma_r_rad):.3g}°" if model_robot
             else " (robot poses trusted)")
    return f"σ = {noise.sigma_px:g} px{robot}"


def handeye_gate_failures(result: HandEyeResult, quality: dict, noise: NoiseModel,
                          model_robot: bool) -> list[str]:
    """Why a hand-eye result must not be used: X_EC (a fixed camera's X_BC and X_EM) or its covariance not
    finite, the χ² upper tail of the whitened residuals (its image RMS in px alongside)."""
    fails = []
    if result.mount == "fixed":  # the camera in the base and the target on the flange, both
        if not (np.all(np.isfinite(result.X_EC)) and np.all(np.isfinite(result.X_BT))
                and positive_definite(result.cov) and result.cov_target is not None
                and positive_definite(result.cov_target)):
            fails.append("the views do not determine X_BC and X_EM (their covariance is not finite and "
                         "positive)")
    elif not (np.all(np.isfinite(result.X_EC)) and positive_definite(result.cov)):
        fails.append("the views do not determine X_EC (its covariance is not finite and positive)")
    sigma = f"{_noise_text(noise, model_robot)} (image RMS {result.rms_px:.3g} px per point)"
    failure = chi2_failure(quality["chi2"], " σ", sigma, HANDEYE_CAUSES)
    if failure:
        fails.append(failure)
    return fails


def handeye_warnings(quality: dict, noise: NoiseModel, model_robot: bool) -> list[str]:
    def suggest(s: float) -> str:
        flags = f"--sigma-px {s * noise.sigma_px:.3g}"
        if model_robot:
            flags += (f" --robot-sigma-mm {s * 1e3 * noise.sigma_t_m:.3g} --robot-sigma-deg "
                      f"{s * np.rad2deg(noise.sigma_r_rad):.3g}")
        return flags

    w = chi2_warning(quality["chi2"], " σ", _noise_text(noise, model_robot), suggest)
    return [w] if w else []


def quality_score(quality: dict) -> float:
    """One number to rank calibrations of the same camera (lower is better): the median projection
    uncertainty, times a penalty when the χ² test rejected it or cross-validation disagrees. Figures
    that are not numbers, or quality that is not this mapping (a file edited by hand), rank last (inf)."""
    try:
        score = float(quality.get("uncertainty", {}).get("median_px", np.inf))
        chi2 = quality.get("chi2")
        if not (chi2 and chi2_accepts(chi2)):
            score *= 10.0
        if not float(quality.get("cross_validation", {}).get("ratio", 1.0)) <= CV_RATIO_MAX:
            score *= 10.0
    except (AttributeError, TypeError, ValueError):
        return float(np.inf)
    return score if score == score else float(np.inf)


def is_better(new_quality: dict, old_quality: dict) -> bool:
    return quality_score(new_quality) <= quality_score(old_quality)
