"""The limits the safety filter enforces: each declared once, with its bounds and the unit a config gives
it in (servo/schema.py), checked when a config is loaded and whenever limits are made in code."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from functools import cached_property

import numpy as np

from vservo.servo.kinematics import MODELS, URModel
from vservo.servo.schema import file_key, setting, validate

Vec = tuple[float, ...]
_DEFAULT_ARM = MODELS["ur5e"]  # the joint limits below are the model's: no second copy


@dataclass(frozen=True)
class SafetyLimits:
    """SI units; a config's `limits:` section gives them in its units (degrees). Accelerations may be
    math.inf (off) when set in code; jerks None (off).

    The position limits are enforced by prediction over `horizon_s`: a joint (TCP coordinate) moving
    toward its limit (wall) is slowed so that q + q̇·horizon stays `joint_margin_rad` inside the limit
    (p + v·horizon stays inside the box). Braking along that ramp needs |V|/horizon, so the horizon must
    be at least max_linear/max_linear_accel and max_angular/max_angular_accel.
    """

    max_linear_m_s: float = setting(default=0.25, gt=0.0, le=1.0, help="TCP speed cap")
    max_angular_rad_s: float = setting(default=math.radians(45.0), gt=0.0, le=180.0, unit="deg/s",
                                       help="TCP angular speed cap")
    max_linear_accel_m_s2: float = setting(default=0.5, gt=0.0, le=10.0, code_values=(math.inf,))
    max_angular_accel_rad_s2: float = setting(default=math.radians(90.0), gt=0.0, le=1000.0, unit="deg/s²",
                                              code_values=(math.inf,))
    max_linear_jerk_m_s3: float | None = setting(default=None, file=False)
    max_angular_jerk_rad_s3: float | None = setting(default=None, file=False)
    workspace_min_m: Vec = setting(length=3, default=(-0.85, -0.85, -0.05), help="TCP box in the base frame")
    workspace_max_m: Vec = setting(length=3, default=(0.85, 0.85, 1.0))
    joint_margin_rad: float = setting(default=0.1, ge=0.0, le=45.0, unit="deg",
                                      help="joints are slowed to stay this far inside their limits")
    horizon_s: float = setting(default=0.5, gt=0.0, le=5.0, help="joint and wall prediction")
    singularity_slow: float = setting(default=17.0, ge=1.0, help="Jacobian condition number where the "
                                      "slow-down starts (MoveIt Servo's lower_singularity_threshold)")
    singularity_stop: float = setting(default=30.0, ge=1.0, help="... and where motion toward the "
                                      "singularity stops (hard_stop_singularity_threshold)")
    joint_speed_fraction: float = setting(default=0.5, gt=0.0, le=1.0,
                                          help="of the datasheet joint speed limits")
    clearance_m: float = setting(default=0.01, ge=0.001, le=0.5, help="no link, tool or camera shape comes "
                                 "closer than this to an obstacle or to another link (MoveIt Servo's hard "
                                 "stop distance; the cell: section holds the shapes)")
    period_s: float = setting(default=1.0 / 30.0, file=False)  # nominal control period (first tick)
    max_dt_s: float = setting(default=0.1, file=False)  # a longer gap counts as this long (accel limit)
    q_min_rad: Vec = setting(default=_DEFAULT_ARM.q_min, file=False)  # the arm's joint limits
    q_max_rad: Vec = setting(default=_DEFAULT_ARM.q_max, file=False)
    qd_max_rad_s: Vec = setting(default=_DEFAULT_ARM.qd_max, file=False)

    def __post_init__(self) -> None:
        validate(self)

    def problems(self) -> Iterator[tuple[str, str]]:
        """What breaks the rules across fields (and the bounds of the fields code sets), by file key."""
        for f in fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if any(v is not None and (math.isnan(v) or (v < 0 and not f.name.startswith(("q_", "work"))))
                   for v in values):
                yield file_key(f), f"{value} is not a valid value"
        if not (len(self.workspace_min_m) == 3 == len(self.workspace_max_m)):
            yield "workspace_min_m", "workspace corners need 3 values"
        elif not all(lo < hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            yield "workspace_min_m", "must be below workspace_max_m on every axis"
        if not len(self.q_min_rad) == len(self.q_max_rad) == len(self.qd_max_rad_s) == 6:
            yield "", "the arm's limits need six joints"
        elif not all(lo + 2 * self.joint_margin_rad < hi
                     for lo, hi in zip(self.q_min_rad, self.q_max_rad, strict=True)):
            yield "joint_margin_deg", "leaves no room between the joint limits"
        for name in ("max_linear_m_s", "max_angular_rad_s", "max_linear_accel_m_s2",
                     "max_angular_accel_rad_s2", "horizon_s", "period_s", "max_dt_s", "joint_speed_fraction"):
            if not getattr(self, name) > 0:
                yield _key(name), "must be positive"
        if not (math.isfinite(self.max_linear_m_s) and math.isfinite(self.max_angular_rad_s)):
            yield "max_linear_m_s", "speed caps must be finite"
        if not 1.0 <= self.singularity_slow < self.singularity_stop:
            yield "singularity_slow", (f"{self.singularity_slow:g} must be below singularity_stop "
                                       f"{self.singularity_stop:g} (and at least 1)")
        if not self.period_s <= self.max_dt_s <= self.horizon_s:
            yield "horizon_s", (f"{self.horizon_s:g} s is shorter than the control period "
                                f"{self.period_s:g} s or its longest step {self.max_dt_s:g} s")
        brake = max(self.max_linear_m_s / self.max_linear_accel_m_s2,
                    self.max_angular_rad_s / self.max_angular_accel_rad_s2)
        if self.horizon_s < brake:
            yield "horizon_s", (f"{self.horizon_s:g} s is shorter than the braking time {brake:g} s "
                                "(max speed / max accel)")

    def for_arm(self, model: URModel, period_s: float) -> SafetyLimits:
        """These limits with `model`'s joint position and speed limits and the control period (s) of the
        camera rate (a longer gap between ticks counts as max(0.1 s, one period))."""
        return replace(self, q_min_rad=model.q_min, q_max_rad=model.q_max, qd_max_rad_s=model.qd_max,
                       period_s=period_s, max_dt_s=max(0.1, period_s))

    # the arrays the filter reads every tick: built once per (immutable) limits object, read-only
    @cached_property
    def lower_box(self) -> np.ndarray:
        return _frozen(self.workspace_min_m)

    @cached_property
    def upper_box(self) -> np.ndarray:
        return _frozen(self.workspace_max_m)

    @cached_property
    def q_lo(self) -> np.ndarray:
        return _frozen(self.q_min_rad)

    @cached_property
    def q_hi(self) -> np.ndarray:
        return _frozen(self.q_max_rad)

    @cached_property
    def q_lo_margin(self) -> np.ndarray:
        """The joint limits moved joint_margin_rad inwards: where the joint-limit slow-down aims."""
        return _frozen(self.q_lo + self.joint_margin_rad)

    @cached_property
    def q_hi_margin(self) -> np.ndarray:
        return _frozen(self.q_hi - self.joint_margin_rad)

    @cached_property
    def qd_cap(self) -> np.ndarray:
        return _frozen(self.joint_speed_fraction * np.asarray(self.qd_max_rad_s, dtype=float))


def _frozen(values: object) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.flags.writeable = False
    return a


def _key(name: str) -> str:
    return next(file_key(f) for f in fields(SafetyLimits) if f.name == name)
