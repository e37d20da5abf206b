"""Fisher information and the Cramér–Rao bound of single-view calibration parameters
(docs/facts/calibration-notes.md, "Proving quality"): F = Jᵀ Σ⁻¹ J with J = ∂q̂/∂θ at the true
parameters; the bound is F⁻¹ (σ²(JᵀJ)⁻¹ for i.i.d. pixel noise). Robot position noise σ_X folds into
a 2×2 covariance per point, Σᵢ = σ² I + σ_X² J_X J_Xᵀ.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vservo.calib.projection import Model, jacobian, project

Array = NDArray[np.float64]


def fisher_information(J: Array, sigma_px: float, point_cov: Array | None = None) -> Array:
    """F = Jᵀ Σ⁻¹ J for J (2N, p); `point_cov` (N, 2, 2) replaces σ² I per point when given."""
    if point_cov is None:
        return J.T @ J / sigma_px**2
    n = point_cov.shape[0]
    Jp = J.reshape(n, 2, -1)
    W = np.linalg.inv(point_cov)  # (N, 2, 2)
    return np.einsum("nip,nij,njq->pq", Jp, W, Jp)


def bound(F: Array) -> Array:
    """F⁻¹, via a pseudo-inverse-free solve (F must be positive definite: no gauge freedom)."""
    return np.linalg.inv(F)


def point_covariances(model: Model, theta: Array, X_W: Array, sigma_px: float,
                      sigma_X_m: float = 0.0) -> Array:
    """Σᵢ = σ² I + σ_X² J_X J_Xᵀ with J_X = ∂uvᵢ/∂Xᵢ = ∂uv/∂p_C · R_CW (per point, by central
    differences along each world axis)."""
    n = len(X_W)
    JX = np.zeros((n, 2, 3))
    h = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        JX[:, :, k] = (project(model, theta, X_W + d) - project(model, theta, X_W - d)) / (2 * h)
    return sigma_px**2 * np.eye(2) + sigma_X_m**2 * np.einsum("nik,njk->nij", JX, JX)


def crb(model: Model, theta: Array, X_W: Array, sigma_px: float, sigma_X_m: float = 0.0) -> Array:
    """The Cramér–Rao bound (p, p) of all parameters (intrinsics then pose) at θ."""
    J = jacobian(model, theta, X_W)
    cov = point_covariances(model, theta, X_W, sigma_px, sigma_X_m) if sigma_X_m > 0 else None
    return bound(fisher_information(J, sigma_px, cov))


def efficiency(estimates: Array, truth: Array, bound_cov: Array) -> tuple[Array, float]:
    """Per-parameter RMS(θ̂ − θ*) / √(F⁻¹)_jj over M trials (M, p), and mean Mahalanobis² / p."""
    err = estimates - truth
    ratio = np.sqrt(np.mean(err**2, axis=0)) / np.sqrt(np.diag(bound_cov))
    maha = np.einsum("mi,ij,mj->m", err, np.linalg.inv(bound_cov), err)
    return ratio, float(np.mean(maha) / truth.size)
