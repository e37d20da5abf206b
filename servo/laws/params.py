"""The keyword parameters each control law takes (`law.params` in a config), with types and bounds, so that
a wrong one is refused when the config is loaded, not on the first tick: `{max_linear: abc}` would raise in
the law, `.nan` would switch the speed cap off, `gain_tz: -5` would drive the camera away."""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass

from vservo.servo.errors import shown


@dataclass(frozen=True)
class Param:
    """One parameter: its type (float, bool or str), optional bounds or choices; `optional`: null allowed
    (the law's default)."""

    kind: type
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    choices: tuple[str, ...] = ()
    optional: bool = False

    def check(self, value: object) -> str | None:
        """What is wrong with `value`, or None."""
        if value is None:
            return None if self.optional else "must be given (null is not allowed)"
        if self.kind is bool:
            return None if isinstance(value, bool) else f"expected true or false, got {shown(value)}"
        if self.kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                return f"expected one of {', '.join(self.choices)}, got {shown(value)}"
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"expected a number, got {shown(value)}"
        if self.kind is int and not isinstance(value, int):
            return f"expected a whole number, got {shown(value)}"
        try:
            x = float(value)
        except OverflowError:
            return "out of range"
        if not math.isfinite(x):
            return f"must be finite, got {shown(value)}"
        checks = ((self.gt, ">", operator.gt), (self.ge, ">=", operator.ge), (self.lt, "<", operator.lt),
                  (self.le, "<=", operator.le))
        for bound, op, holds in checks:
            if bound is not None and not holds(x, bound):
                return f"must be {op} {bound:g}, got {x:g}"
        return None




# every law's output cap (servo/laws/common.py GainLaw): m/s and rad/s, null for none
_CAPS = {"max_linear": Param(float, gt=0.0, le=10.0, optional=True),
         "max_angular": Param(float, gt=0.0, le=10.0, optional=True)}
# Corke & Hutchinson's partitioned scheme (000_95bdf1f8cc59db75.txt eqs. 9–16; servo/laws/partitioned.py)
_PARTITIONED = {
    **_CAPS,
    "gain_wz": Param(float, gt=0.0, le=20.0, optional=True),  # γ of ω_z, 1/s (default: law.gain)
    "gain_tz": Param(float, gt=0.0, le=20.0, optional=True),  # γ of T_z, 1/s (default: law.gain)
    "rotation_direction": Param(str, choices=("shortest", "positive", "negative")),
    "eta": Param(float, ge=0.0, le=1e12),  # boundary potential gain, eq. (13)
    "rho0": Param(float, gt=0.0, le=1e4),  # potential's range, px
    "mu": Param(float, ge=0.0, lt=1.0, optional=True),  # T_z smoothing, eq. (15)
    "approach_rate": Param(float, gt=0.0, le=10.0),  # |T_z| bounds, Z̄ per second
    "retreat_rate": Param(float, gt=0.0, le=10.0),
    "pair_hysteresis": Param(float, ge=1.0, le=10.0),
    "rcond": Param(float, gt=0.0, lt=1.0),
}

# the planner of Mezouar & Chaumette (002_26c9a03aa09f40ed.txt) takes its keys from the config's `planner:`
# section (daemon/config.py PlannerSection, defaults and checks of servo/planning/planner.py PlannerConfig)
_PLANNER_KEYS = ("waypoints", "target", "d_star_m", "margin_px", "influence_px", "damping", "gamma", "chi",
                 "joint_margin_deg", "joint_influence_deg", "period_s", "max_steps_factor",
                 "replan_threshold_px", "max_replans", "stall_window", "stall_fraction", "secant_rate",
                 "secant_window")

LAW_PARAMS: dict[str, dict[str, Param]] = {
    "ibvs": _CAPS, "ibvs-desired": _CAPS, "ibvs-mean": _CAPS,
    "partitioned": {**_PARTITIONED, "potential": Param(bool)},
    "partitioned-nopotential": _PARTITIONED,
    "depth2d": _CAPS, "points3d": _CAPS, "pose": _CAPS, "pbvs": _CAPS,
    "disparity": {**_CAPS, "baseline_m": Param(float, gt=0.0, le=10.0)},  # stereo baseline (001 eq. 12)
    "planned": _CAPS,
}


def param_errors(law: str, params: Mapping[object, object]) -> list[tuple[str, str]]:
    """(parameter, what is wrong) for every wrong entry of `params` for law `law` (a registered name)."""
    declared = LAW_PARAMS[law]
    errors = []
    for name, value in params.items():
        spec = declared.get(name) if isinstance(name, str) else None
        if spec is None:
            known = ", ".join(declared)
            hint = " (the gain is law.gain)" if name == "gain" else ""
            if law == "planned" and name in _PLANNER_KEYS:
                hint = f" (a planner key: set it as planner.{name})"
            errors.append((str(name), f"unknown parameter of {law}{hint} (expected one of: {known})"))
        elif (problem := spec.check(value)) is not None:
            errors.append((name, problem))
    return errors
