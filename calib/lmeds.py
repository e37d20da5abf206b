"""A start for the robust fit that outliers cannot drag: least median of squares (Rousseeuw, "Least
median of squares regression", JASA 1984) over minimal DLT samples.

Each sample of 6 lattice points gives an exact projection P (12 equations, 11 unknowns; the DLT of
docs/facts/calibration-notes.md); the sample whose P images the lattice with the smallest median
reprojection distance wins, and the points within 3 robust standard deviations of it are the start's
inliers. The median ignores up to half the points, so a start computed from those inliers lies in the
basin of the right minimum however far the outliers are; the samples come from a fixed seed, so the
start is the same on every run and every machine.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vservo.calib.dlt import homogeneous, normalising_transform
from vservo.calib.lattice import Lattice

Array = NDArray[np.float64]

MINIMAL = 6  # points per sample: 12 equations for the 11 degrees of freedom of P
SAMPLES = 500  # P(no sample free of outliers) = (1 − (1 − ε)⁶)^500: 4e-4 at ε = 50 %, 1e-6 at 45 %
POOL = 2000  # medians are taken over at most this many points (a fixed random subset)
CUTOFF = 3.0  # inliers: within 3 robust σ of the best sample's projection (the χ²(2) 98.9 % point)


def minimal_projections(Xh: Array, un: Array, samples: NDArray[np.intp]) -> Array:
    """P̃ (S, 3, 4) of each sample of normalised homogeneous points Xh (N, 4) and pixels un (N, 2): the
    null vector of its 12×12 DLT system."""
    Xs, us = Xh[samples], un[samples]
    z = np.zeros_like(Xs)
    A = np.concatenate([np.concatenate([Xs, z, -us[..., :1] * Xs], axis=-1),
                        np.concatenate([z, Xs, -us[..., 1:] * Xs], axis=-1)], axis=1)
    return np.linalg.svd(A)[2][:, -1].reshape(len(samples), 3, 4)


def distances_px(P: Array, Xh: Array, un: Array, scale: float) -> Array:
    """Reprojection distance (S, N) in pixels of every point under every P̃ (inf behind a degenerate P)."""
    q = np.einsum("sij,nj->sni", P, Xh)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.linalg.norm(q[..., :2] / q[..., 2:] - un, axis=2) / scale
    return np.where(np.isfinite(d), d, np.inf)


def lmeds_inliers(lattice: Lattice, seed: int = 0) -> NDArray[np.bool_]:
    """Mask of the points the least-median-of-squares projection explains (all points when the lattice
    is too small to sample)."""
    X, uv = lattice.X_W, lattice.uv
    n = len(X)
    if n <= 2 * MINIMAL:
        return np.ones(n, dtype=bool)
    Tw, Tq = normalising_transform(X), normalising_transform(uv)
    Xh = homogeneous(X) @ Tw.T
    un = (homogeneous(uv) @ Tq.T)[:, :2]
    rng = np.random.default_rng(seed)
    pool = np.sort(rng.choice(n, min(n, POOL), replace=False))
    samples = pool[np.argsort(rng.random((SAMPLES, len(pool))), axis=1)[:, :MINIMAL]]
    P = minimal_projections(Xh, un, samples)
    medians = np.median(distances_px(P, Xh[pool], un[pool], Tq[0, 0]), axis=1)
    best = int(np.argmin(medians))
    d = distances_px(P[best:best + 1], Xh, un, Tq[0, 0])[0]
    # σ per coordinate from the median distance (median of a 2-D Gaussian's norm: σ √(2 ln 2)), with
    # Rousseeuw's small-sample correction
    sigma = (1 + 5 / (n - MINIMAL)) * float(medians[best]) / np.sqrt(2 * np.log(2))
    return d <= CUTOFF * sigma
