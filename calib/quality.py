"""Quality gates for a calibration (docs/facts/calibration-notes.md, "Proving quality"): the χ²
residual test, a cross-validation difference between disjoint halves, a projection-uncertainty map
(mrcal's measures), and the rule that decides whether a new calibration may replace an old one."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import scipy.stats
from numpy.typing import NDArray

from vservo.calib.lattice import Lattice
from vservo.calib.projection import jacobian, project
from vservo.calib.result import IntrinsicsResult
from vservo.servo.se3 import inv, transform_points

Array = NDArray[np.float64]


@dataclass
class Chi2Result:
    rss_over_sigma2: float
    dof: int
    p_value: float  # two-sided
    rms_px: float  # per-coordinate RMS of the residuals
    expected_rms_px: float  # σ √(1 − p/2N)
    interval_px: tuple[float, float]  # the (1 − α) interval of the per-coordinate RMS
    passed: bool

    def to_dict(self) -> dict:
        return asdict(self)


def chi2_test(residuals: Array, sigma_px: float, n_params: int, alpha: float = 0.01) -> Chi2Result:
    """RSS/σ² ~ χ²(2N − p) when the model is right and the noise is σ per coordinate."""
    r = np.asarray(residuals, float).ravel()
    dof = r.size - n_params
    stat = float(np.sum(r * r) / sigma_px**2)
    cdf = float(scipy.stats.chi2.cdf(stat, dof))
    lo, hi = scipy.stats.chi2.ppf([alpha / 2, 1 - alpha / 2], dof)
    n = r.size
    return Chi2Result(
        stat, dof, 2 * min(cdf, 1 - cdf), float(np.sqrt(np.mean(r * r))), sigma_px * np.sqrt(dof / n),
        (float(sigma_px * np.sqrt(lo / n)), float(sigma_px * np.sqrt(hi / n))), bool(lo <= stat <= hi),
    )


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


def gate_failures(result: IntrinsicsResult, quality: dict) -> list[str]:
    """Why a calibration must not be used (empty when it passes): a camera that is not one (a degenerate
    lattice), fewer residual degrees of freedom than parameters, the χ² test's upper tail,
    cross-validation."""
    c, fails = result.camera, []
    size = max(c.width, c.height)
    values = np.array([c.fx, c.fy, c.cx, c.cy], dtype=float)
    if not (np.all(np.isfinite(values)) and 0.05 * size <= min(c.fx, c.fy) and max(c.fx, c.fy) <= 100 * size):
        fails.append(f"fx = {c.fx:.3g} px, fy = {c.fy:.3g} px is not the focal length of a "
                     f"{c.width}x{c.height} camera (a degenerate lattice?)")
    elif not (0 <= c.cx <= c.width and 0 <= c.cy <= c.height):
        fails.append(f"principal point ({c.cx:.4g}, {c.cy:.4g}) px is outside the {c.width}x{c.height} image")
    chi2 = quality["chi2"]
    if chi2["dof"] < result.n_params:
        fails.append(f"too few points: {chi2['dof'] + result.n_params} residuals for {result.n_params} "
                     "parameters")
    elif chi2["rms_px"] > chi2["interval_px"][1]:
        # only the upper tail rejects: residuals the noise cannot explain. Residuals below the interval
        # mean the assumed σ is pessimistic; the covariance is then conservative, the result usable.
        lo, hi = chi2["interval_px"]
        fails.append(f"χ² test failed: residual RMS {chi2['rms_px']:.3g} px per coordinate, expected "
                     f"{lo:.3g}–{hi:.3g} px at σ = {quality['sigma_px_assumed']:g} px (outliers, a model "
                     "without distortion, or a wrong --sigma-px)")
    ratio = quality.get("cross_validation", {}).get("ratio", 1.0)
    if ratio > CV_RATIO_MAX:
        fails.append(f"cross-validation failed: the two halves differ {ratio:.3g}× more than their "
                     f"uncertainty explains (at most {CV_RATIO_MAX:g}×)")
    return fails


def quality_score(quality: dict) -> float:
    """One number to rank calibrations of the same camera (lower is better): the median projection
    uncertainty, times a penalty when the χ² test failed or cross-validation disagrees."""
    score = float(quality.get("uncertainty", {}).get("median_px", np.inf))
    if not quality.get("chi2", {}).get("passed", False):
        score *= 10.0
    if quality.get("cross_validation", {}).get("ratio", 1.0) > CV_RATIO_MAX:
        score *= 10.0
    return score


def is_better(new_quality: dict, old_quality: dict) -> bool:
    return quality_score(new_quality) <= quality_score(old_quality)
