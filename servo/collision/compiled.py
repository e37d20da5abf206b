"""How the collision kernels are compiled: numba's `njit`, with IEEE float semantics (a division by zero
gives ±inf or NaN, as numpy's does, instead of raising) and no fast-math (no reassociation, no fused
multiply-add: the kernels round as their source reads).

Compiled machine code is cached on disk (numba's cache: the `__pycache__` beside the source, else the
user's cache directory, else $NUMBA_CACHE_DIR), so a process loads it instead of compiling again. Where
no cache directory is writable (a read-only install run by a user without a home) the kernels are
compiled in the process, once, when the collision model is made (CollisionModel warms them), never on
a control tick.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(f: F) -> F:
    """`f` compiled (nopython), cached on disk when a cache directory is writable."""
    try:
        return cast(F, numba.njit(cache=True, error_model="numpy")(f))
    except RuntimeError:  # numba: "cannot cache function …: no locator available"
        return cast(F, numba.njit(error_model="numpy")(f))
