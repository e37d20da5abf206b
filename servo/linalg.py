"""The pseudo-inverse from one SVD, shared by the control laws (L⁺) and the safety filter (J⁺): the same
factorisation also gives the condition number, so no second SVD is needed for it."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def pinv_svd(A: Array, rcond: float = 1e-15) -> tuple[Array, Array]:
    """(A⁺, singular values of A, largest first). A⁺ is formed exactly as np.linalg.pinv forms it
    (singular values at most rcond·σ_max dropped, the same products), so the numbers are the same: that
    matters where A is nearly singular and rounding decides the result."""
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    large = sv > rcond * sv[0]
    inv_sv = np.divide(1.0, sv, out=np.zeros_like(sv), where=large)
    return Vt.T @ (inv_sv[:, None] * U.T), sv


def pinv_solve(A: Array, b: Array, rcond: float = 1e-15) -> tuple[Array, Array]:
    """(A⁺ b, singular values of A)."""
    A_pinv, sv = pinv_svd(A, rcond)
    return A_pinv @ b, sv


def condition(sv: Array) -> float:
    """cond₂ from singular values (largest first), as np.linalg.cond: inf when singular."""
    largest, smallest = float(sv[0]), float(sv[-1])
    if smallest == 0.0:  # (np.errstate would cost more than the division)
        return math.inf if largest != 0.0 else math.nan
    return largest / smallest
