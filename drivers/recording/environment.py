"""The numeric environment a run is computed in: what decides the last bits of its floating-point results.

The same code on the same inputs gives the same bits only with the same library builds taking the same
code paths: numpy's and OpenCV's SIMD dispatch (the CPU features they use, which the environment
variables NPY_DISABLE_CPU_FEATURES and OPENCV_CPU_DISABLE can narrow), the BLAS and the kernel set it
picked for the CPU (its core type, OPENBLAS_CORETYPE), the CPU numba compiles the collision kernels for
(NUMBA_CPU_NAME narrows it), and the C library's maths. A recording stores
this (the MCAP metadata record `vservo.environment`) so that replay knows whether a bit-for-bit
comparison is a promise it can keep.
"""

from __future__ import annotations

import platform
from functools import lru_cache

METADATA_NAME = "vservo.environment"


def _numpy_simd() -> str:
    """The CPU feature groups numpy dispatches to here: its baseline and the dispatched ones found."""
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
    except ImportError:  # a numpy without the dispatch tables
        return "unknown"
    found = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    return " ".join([*__cpu_baseline__, *found])


def _opencv_simd(cv2) -> str:
    """OpenCV's baseline and the dispatched features it uses here (`*F` in its feature line, `*F?` when
    not available or disabled)."""
    return " ".join(f.lstrip("*") for f in cv2.getCPUFeaturesLine().split() if not f.endswith("?"))


def _blas() -> str:
    """Every BLAS loaded by numpy and scipy, with its version and the core type it picked."""
    import numpy  # noqa: F401  (loads numpy's BLAS)
    import scipy.linalg  # noqa: F401  (loads scipy's)
    from threadpoolctl import threadpool_info

    libs = sorted({f"{i.get('internal_api')} {i.get('version')} {i.get('architecture', '?')}"
                   for i in threadpool_info() if i.get("user_api") == "blas"})
    return "; ".join(libs) or "none"


def _numba_cpu() -> str:
    """numba's version and the CPU it compiles for here (NUMBA_CPU_NAME, else this host's)."""
    import numba
    from numba.core import config

    if config.CPU_NAME:
        return f"{numba.__version__} {config.CPU_NAME}"
    import llvmlite.binding as llvm

    return f"{numba.__version__} {llvm.get_host_cpu_name()}"


@lru_cache(maxsize=1)
def numeric_environment() -> dict[str, str]:
    """The environment of this process, as strings (MCAP metadata holds a string map)."""
    import cv2
    import numpy
    import scipy

    from vservo import __version__

    libc, libc_version = platform.libc_ver()
    return {
        "vservo": __version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "libc": f"{libc} {libc_version}".strip(),
        "numpy": numpy.__version__,
        "numpy_simd": _numpy_simd(),
        "scipy": scipy.__version__,
        "blas": _blas(),
        "opencv": cv2.__version__,
        "opencv_simd": _opencv_simd(cv2),
        "numba": _numba_cpu(),
    }


def differences(recorded: dict[str, str] | None, current: dict[str, str]) -> list[str]:
    """What differs between a recorded environment and this one, one `key: recorded -> current` each;
    a recording without one (made before environments were recorded) differs in everything."""
    if not recorded:
        return ["environment: not recorded"]
    keys = sorted(set(recorded) | set(current))
    return [f"{k}: {recorded.get(k, '?')} -> {current.get(k, '?')}" for k in keys
            if recorded.get(k) != current.get(k)]
