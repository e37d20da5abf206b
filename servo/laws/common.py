"""Pieces every law shares: undistorted features of observation and goal, depth resolution and
direction-preserving saturation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.servo.errors import InputError
from vservo.servo.estimation import depths_on_plane
from vservo.servo.features import ideal_pixels
from vservo.servo.laws.base import Goal, LawOutput, Observation, rms_error_px

Array = NDArray[np.float64]


@dataclass
class PointViews:
    """Current and desired points: normalised (xy), ideal pixels (uv) and depths (Z)."""

    xy: Array
    uv: Array
    Z: Array
    xy_star: Array
    uv_star: Array
    Z_star: Array
    error_px: float


def _depths(given: Array | None, xy: Array, X: Array | None) -> Array | None:
    if given is not None:
        Z = np.asarray(given, dtype=float)
        if Z.shape == (xy.shape[0],) and np.all(np.isfinite(Z)) and np.all(Z > 0):
            return Z
    if X is not None:
        return depths_on_plane(xy, X)
    return None


def point_views(obs: Observation, goal: Goal) -> PointViews:
    """Undistorts both views with the observation's camera and resolves depths: the observation's own,
    else from its tag pose X_CT (ray–plane), else the goal depths (IBVS at the desired depth)."""
    if obs.points_px.shape != goal.points_px.shape:
        raise InputError(
            f"observation has {obs.points_px.shape[0]} points, the goal {goal.points_px.shape[0]}"
        )
    xy, uv = ideal_pixels(obs.points_px, obs.camera)
    xy_s, uv_s = ideal_pixels(goal.points_px, obs.camera)
    Z_s = _depths(goal.depths_m, xy_s, goal.X_DT)
    Z = _depths(obs.depths_m, xy, obs.X_CT)
    if Z is None:
        Z = Z_s
    if Z is None or Z_s is None:
        raise InputError("no depth for the feature points: give depths, a tag pose or goal depths")
    return PointViews(xy, uv, Z, xy_s, uv_s, Z_s, rms_error_px(uv, uv_s))


def saturate(V_C: Array, max_linear: float | None, max_angular: float | None) -> tuple[Array, float]:
    """Scales the whole twist so that |v| ≤ max_linear and |ω| ≤ max_angular (direction kept)."""
    scale = 1.0
    nv, nw = float(np.linalg.norm(V_C[:3])), float(np.linalg.norm(V_C[3:]))
    if max_linear is not None and nv > max_linear:
        scale = min(scale, max_linear / nv)
    if max_angular is not None and nw > max_angular:
        scale = min(scale, max_angular / nw)
    return V_C * scale, scale


class GainLaw:
    """Base of the laws: a gain λ and optional direction-preserving speed limits on the output."""

    name = "law"

    def __init__(self, gain: float = 0.5, max_linear: float | None = None,
                 max_angular: float | None = None) -> None:
        if gain <= 0:
            raise InputError(f"{self.name}: gain must be positive, got {gain}")
        self.gain = float(gain)
        self.max_linear = max_linear
        self.max_angular = max_angular

    def reset(self) -> None:
        """Stateless by default."""

    def output(self, V_C: Array, error_px: float, **diagnostics: float) -> LawOutput:
        V, scale = saturate(np.asarray(V_C, dtype=float), self.max_linear, self.max_angular)
        diagnostics["saturation_scale"] = scale
        return LawOutput(V_C=V, error_px=error_px, diagnostics={k: float(v) for k, v in diagnostics.items()})
