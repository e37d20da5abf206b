"""The pseudo-inverse from one SVD, shared by the control laws (L⁺) and the safety filter (J⁺): the same
factorisation also gives the condition number, so no second SVD is needed for it."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def _lapack(name: str) -> Callable[..., Any] | None:
    """The gufunc np.linalg calls for a float64 SVD (LAPACK gesdd): `svd_s` for the thin (U, σ, Vᵀ),
    `svd` for σ alone; None when this numpy has no such name. Calling it directly skips np.linalg's type
    dispatch and error-state context (a third of an 8x6 SVD); the factorisation is the same call."""
    try:
        from numpy.linalg import _umath_linalg
    except ImportError:  # pragma: no cover (numpy without the private module)
        return None
    return getattr(_umath_linalg, name, None)


_SVD_THIN, _SVD_VALUES = _lapack("svd_s"), _lapack("svd")


def all_finite(a: Array) -> bool:
    """np.isfinite(a).all() of a float array, by its sum first (one reduction instead of two numpy
    calls): a finite sum has no NaN or inf in it; a sum that is not finite (or overflowed) is checked
    entry by entry."""
    return math.isfinite(float(np.add.reduce(a, axis=None))) or bool(np.isfinite(a).all())


def _fast(A: object) -> bool:
    """Whether A may go to a LAPACK gufunc: a 2-D float64 array with only finite entries (its sum is
    finite). Anything else goes through np.linalg, which raises LinAlgError on NaN or inf."""
    return (isinstance(A, np.ndarray) and A.dtype == np.float64 and A.ndim == 2
            and math.isfinite(float(np.add.reduce(A, axis=None))))


def svd(A: Array) -> tuple[Array, Array, Array]:
    """(U, σ, Vᵀ), the thin SVD: np.linalg.svd(A, full_matrices=False), bit for bit."""
    if _SVD_THIN is not None and _fast(A):
        U, sv, Vt = _SVD_THIN(A, signature="d->ddd")
        if sv[0] == sv[0]:  # NaN: LAPACK did not converge; np.linalg.svd raises its LinAlgError
            return U, sv, Vt
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    return U, sv, Vt


def singular_values(A: Array) -> Array:
    """σ of A, largest first: np.linalg.svd(A, compute_uv=False), bit for bit (what np.linalg.cond uses)."""
    if _SVD_VALUES is not None and _fast(A):
        sv = _SVD_VALUES(A, signature="d->d")
        if sv[0] == sv[0]:
            return sv
    return cast(Array, np.linalg.svd(A, compute_uv=False))


def pinv_svd(A: Array, rcond: float = 1e-15) -> tuple[Array, Array]:
    """(A⁺, singular values of A, largest first). A⁺ is formed exactly as np.linalg.pinv forms it
    (singular values at most rcond·σ_max dropped, the same products), so the numbers are the same: that
    matters where A is nearly singular and rounding decides the result."""
    U, sv, Vt = svd(A)
    if sv.shape[0] and float(sv[-1]) > rcond * float(sv[0]):  # none dropped (σ sorted): one division
        inv_sv = 1.0 / sv
    else:
        large = sv > rcond * sv[0]
        inv_sv = np.divide(1.0, sv, out=np.zeros_like(sv), where=large)
    return Vt.T @ (inv_sv[:, None] * U.T), sv


def pinv_solve(A: Array, b: Array, rcond: float = 1e-15) -> tuple[Array, Array]:
    """(A⁺ b, singular values of A)."""
    A_pinv, sv = pinv_svd(A, rcond)
    return A_pinv @ b, sv


def condition(sv: Array) -> float:
    """cond₂ from singular values (largest first), as np.linalg.cond: inf when singular.
    (np.linalg.cond(A) is condition(singular_values(A)) for any finite A.)"""
    largest, smallest = float(sv[0]), float(sv[-1])
    if smallest == 0.0:  # (np.errstate would cost more than the division)
        return math.inf if largest != 0.0 else math.nan
    return largest / smallest
