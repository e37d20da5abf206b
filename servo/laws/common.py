"""Pieces every law shares: undistorted features of observation and goal (the goal's cached), depth
resolution, the one-SVD solve (servo/linalg.py) and direction-preserving saturation (servo/twist.py)."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.estimation import depths_on_plane
from vservo.servo.features import ideal_pixels, point_interaction, sqrt_area
from vservo.servo.laws.base import Goal, LawOutput, Observation, rms_error_px
from vservo.servo.twist import saturate

Array = NDArray[np.float64]
T = TypeVar("T")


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
    goal: GoalViews


@dataclass(frozen=True)
class GoalViews:
    """What depends only on the goal and the camera: the desired points undistorted, their depths and
    (built on first use) their pixel interaction matrix."""

    xy: Array
    uv: Array
    Z: Array | None
    focal: tuple[float, float]  # (fx, fy) of the camera
    _derived: dict[Hashable, object] = field(default_factory=dict, compare=False, repr=False)

    def derived(self, key: Hashable, make: Callable[[], T]) -> T:
        """`make()`, computed once per goal and camera: what a law derives from the goal alone (its
        desired feature s*, the camera's A). `key` names it and the law's parameters it depends on;
        the result is shared between ticks, so `make` returns a fresh array, frozen here."""
        if key not in self._derived:
            value = make()
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
            self._derived[key] = value
        return self._derived[key]  # type: ignore[return-value]

    @cached_property
    def L_px(self) -> Array:
        """(2N, 6) pixel interaction matrix at the desired features and depths (features.py)."""
        if self.Z is None:
            raise InputError("no goal depths: the interaction matrix at the desired features needs them")
        L = point_interaction(self.xy, self.Z, self.focal)
        L.flags.writeable = False
        return L

    @cached_property
    def sqrt_area(self) -> float:
        """σ* = √area of the desired points' convex hull (000_95bdf1f8cc59db75.txt eq. (11))."""
        return sqrt_area(self.uv)


def _depths(given: Array | None, xy: Array, X: Array | None) -> Array | None:
    if given is not None:
        Z = np.asarray(given, dtype=float)
        if Z.shape == (xy.shape[0],) and all(0.0 < z < math.inf for z in Z.tolist()):  # finite, positive
            return Z
    if X is not None:
        return depths_on_plane(xy, X)
    return None


def _bytes(a: Array | None) -> bytes | None:
    return None if a is None else np.asarray(a, dtype=float).tobytes()


class GoalCache:
    """The last goal's GoalViews, recomputed only when the goal's numbers or the camera change (keyed
    on their values, not on object identity, so a goal edited in place is never served stale)."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._views: GoalViews | None = None

    def views(self, goal: Goal, camera: PinholeCamera) -> GoalViews:
        pts = np.asarray(goal.points_px, dtype=float)
        key = (camera, pts.shape, pts.tobytes(), _bytes(goal.depths_m), _bytes(goal.X_DT))
        if self._views is None or key != self._key:
            xy, uv = ideal_pixels(pts, camera)
            Z = _depths(goal.depths_m, xy, goal.X_DT)
            Z = None if Z is None else np.array(Z)  # a copy: the goal's own array stays writeable
            for a in (xy, uv) + ((Z,) if Z is not None else ()):
                a.flags.writeable = False  # shared between ticks: nobody may edit them
            self._key, self._views = key, GoalViews(xy, uv, Z, (camera.fx, camera.fy))
        return self._views


def point_views(obs: Observation, goal: Goal, cache: GoalCache | None = None) -> PointViews:
    """Undistorts both views with the observation's camera and resolves depths: the observation's own,
    else from its tag pose X_CT (ray–plane), else the goal depths (IBVS at the desired depth)."""
    if obs.points_px.shape != goal.points_px.shape:
        raise InputError(
            f"observation has {obs.points_px.shape[0]} points, the goal {goal.points_px.shape[0]}"
        )
    g = (cache or GoalCache()).views(goal, obs.camera)
    xy, uv = ideal_pixels(obs.points_px, obs.camera)
    Z = _depths(obs.depths_m, xy, obs.X_CT)
    if Z is None:
        Z = g.Z
    if Z is None or g.Z is None:
        raise InputError("no depth for the feature points: give depths, a tag pose or goal depths")
    return PointViews(xy, uv, Z, g.xy, g.uv, g.Z, rms_error_px(uv, g.uv), g)


class GainLaw:
    """Base of the laws: a gain λ and optional direction-preserving speed limits on the output, and the
    goal's cached views."""

    name = "law"

    def __init__(self, gain: float = 0.5, max_linear: float | None = None,
                 max_angular: float | None = None) -> None:
        if gain <= 0:
            raise InputError(f"{self.name}: gain must be positive, got {gain}")
        self.gain = float(gain)
        self.max_linear = max_linear
        self.max_angular = max_angular
        self.goal_cache = GoalCache()

    def reset(self) -> None:
        """Stateless by default (the goal cache is keyed on values: nothing to clear)."""

    def views(self, observation: Observation, goal: Goal) -> PointViews:
        return point_views(observation, goal, self.goal_cache)

    def pixel_error(self, observation: Observation, goal: Goal) -> float:
        """RMS distance between the undistorted (ideal) pixels of the observation and of the goal."""
        uv = observation.camera.undistort_pixels(observation.points_px)
        return rms_error_px(uv, self.goal_cache.views(goal, observation.camera).uv)

    def output(self, V_C: Array, error_px: float, **diagnostics: float) -> LawOutput:
        V, scale = saturate(np.asarray(V_C, dtype=float), self.max_linear, self.max_angular)
        diagnostics["saturation_scale"] = scale
        return LawOutput(V_C=V, error_px=error_px, diagnostics={k: float(v) for k, v in diagnostics.items()})
