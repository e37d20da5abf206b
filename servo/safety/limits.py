"""The limits the safety filter enforces, validated once when the daemon loads its config."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property

import numpy as np

from vservo.servo.errors import ConfigError
from vservo.servo.kinematics import MODELS, URModel

Vec = tuple[float, ...]
_DEFAULT_ARM = MODELS["ur5e"]  # the joint limits below are the model's: no second copy


@dataclass(frozen=True)
class SafetyLimits:
    """SI units. Accelerations and jerks may be math.inf (off); jerks None (off).

    The position limits are enforced by prediction over `horizon_s`: a joint (TCP coordinate) moving
    toward its limit (wall) is slowed so that q + q̇·horizon stays `joint_margin_rad` inside the limit
    (p + v·horizon stays inside the box). Braking along that ramp needs |V|/horizon, so the horizon must
    be at least max_linear/max_linear_accel and max_angular/max_angular_accel.
    """

    max_linear_m_s: float = 0.25
    max_angular_rad_s: float = math.radians(45.0)
    max_linear_accel_m_s2: float = 0.5
    max_angular_accel_rad_s2: float = math.radians(90.0)
    max_linear_jerk_m_s3: float | None = None
    max_angular_jerk_rad_s3: float | None = None
    workspace_min_m: Vec = (-0.85, -0.85, -0.05)  # TCP box in B
    workspace_max_m: Vec = (0.85, 0.85, 1.0)
    joint_margin_rad: float = 0.1  # MoveIt Servo's default margin
    horizon_s: float = 0.5
    singularity_slow: float = 17.0  # MoveIt Servo: lower_singularity_threshold
    singularity_stop: float = 30.0  # MoveIt Servo: hard_stop_singularity_threshold
    joint_speed_fraction: float = 0.5  # of the datasheet joint speed limits
    period_s: float = 1.0 / 30.0  # nominal control period (first tick after reset)
    max_dt_s: float = 0.1  # a longer gap between ticks counts as this long for the accel limit
    q_min_rad: Vec = _DEFAULT_ARM.q_min  # the arm's joint limits: set by from_config(model=...)
    q_max_rad: Vec = _DEFAULT_ARM.q_max
    qd_max_rad_s: Vec = _DEFAULT_ARM.qd_max

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if any(v is not None and (math.isnan(v) or (v < 0 and not f.name.startswith(("q_", "work"))))
                   for v in values):
                raise ConfigError(f"safety limits: {f.name} = {value} is not a valid value")
        _require(len(self.workspace_min_m) == 3 == len(self.workspace_max_m),
                 "workspace corners need 3 values")
        _require(all(lo < hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)),
                 "workspace_min_m must be below workspace_max_m on every axis")
        _require(len(self.q_min_rad) == len(self.q_max_rad) == len(self.qd_max_rad_s) == 6, "six joints")
        _require(all(lo + 2 * self.joint_margin_rad < hi
                     for lo, hi in zip(self.q_min_rad, self.q_max_rad, strict=True)),
                 "joint_margin_rad leaves no room between the joint limits")
        for name in ("max_linear_m_s", "max_angular_rad_s", "max_linear_accel_m_s2",
                     "max_angular_accel_rad_s2", "horizon_s", "period_s", "max_dt_s", "joint_speed_fraction"):
            _require(getattr(self, name) > 0, f"{name} must be positive")
        _require(math.isfinite(self.max_linear_m_s) and math.isfinite(self.max_angular_rad_s),
                 "speed caps must be finite")
        _require(1.0 <= self.singularity_slow < self.singularity_stop,
                 "need 1 <= singularity_slow < singularity_stop")
        _require(self.period_s <= self.max_dt_s <= self.horizon_s, "need period_s <= max_dt_s <= horizon_s")
        brake = max(self.max_linear_m_s / self.max_linear_accel_m_s2,
                    self.max_angular_rad_s / self.max_angular_accel_rad_s2)
        _require(self.horizon_s >= brake,
                 f"horizon_s = {self.horizon_s:g} s is shorter than the braking time {brake:g} s "
                 "(max speed / max accel)")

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

    @classmethod
    def from_config(cls, cfg: object, model: URModel | None = None, **extra: object) -> SafetyLimits:
        """From the daemon's `limits:` config section (config units: degrees, m), the arm `model`'s joint
        position and speed limits, plus `extra` values in SI (e.g. the control period, which comes from
        the camera rate). Keys the section does not have keep their defaults, so the config can grow one
        key at a time."""
        given: dict[str, object] = {}
        if model is not None:
            given.update(q_min_rad=model.q_min, q_max_rad=model.q_max, qd_max_rad_s=model.qd_max)
        for f in fields(cls):
            deg_name = f.name.replace("_rad", "_deg")
            if deg_name != f.name and hasattr(cfg, deg_name):
                value = getattr(cfg, deg_name)
                given[f.name] = None if value is None else _deg2rad(value)
            elif hasattr(cfg, f.name):
                value = getattr(cfg, f.name)
                given[f.name] = tuple(float(v) for v in value) if isinstance(value, list | tuple) else value
        given.update(extra)
        return cls(**given)  # type: ignore[arg-type]


def _frozen(values: object) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.flags.writeable = False
    return a


def _deg2rad(value: object) -> object:
    if isinstance(value, list | tuple):
        return tuple(math.radians(float(v)) for v in value)
    return math.radians(float(value))  # type: ignore[arg-type]


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(f"safety limits: {message}")
