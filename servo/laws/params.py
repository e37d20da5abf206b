"""The keyword parameters each control law takes (`law.params` in a config), with types and bounds, so that
a wrong one is refused when the config is loaded, not on the first tick: `{max_linear: abc}` would raise in
the law, `.nan` would switch the speed cap off, `gain_tz: -5` would drive the camera away. One settings
class per law (servo/schema.py); a parameter left out (or null) keeps the law constructor's default."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

from vservo.servo.errors import ConfigError, shown
from vservo.servo.schema import file_fields, load, setting

if TYPE_CHECKING:
    from _typeshed import DataclassInstance


@dataclass(frozen=True)
class GainParams:
    """Every law's output caps (servo/laws/common.py GainLaw); null: none."""

    max_linear: float | None = setting(default=None, gt=0.0, le=10.0, help="camera twist speed cap, m/s")
    max_angular: float | None = setting(default=None, gt=0.0, le=10.0, help="angular cap, rad/s")


def _choice(*names: str) -> dict:
    return {"choices": names, "refuse": lambda v: f"expected one of {', '.join(names)}, got {shown(v)}"}


@dataclass(frozen=True)
class PartitionedParams(GainParams):
    """Corke & Hutchinson's partitioned scheme (000_95bdf1f8cc59db75.txt eqs. 9–16;
    servo/laws/partitioned.py); null: the law's default."""

    gain_wz: float | None = setting(default=None, gt=0.0, le=20.0, help="γ of ω_z, 1/s (default law.gain)")
    gain_tz: float | None = setting(default=None, gt=0.0, le=20.0, help="γ of T_z, 1/s (default law.gain)")
    rotation_direction: str | None = setting(default=None, **_choice("shortest", "positive", "negative"))
    eta: float | None = setting(default=None, ge=0.0, le=1e12, help="boundary potential gain, eq. (13)")
    rho0: float | None = setting(default=None, gt=0.0, le=1e4, help="the potential's range, px")
    mu: float | None = setting(default=None, ge=0.0, lt=1.0, help="T_z smoothing, eq. (15)")
    approach_rate: float | None = setting(default=None, gt=0.0, le=10.0, help="|T_z| bound, Z̄ per second")
    retreat_rate: float | None = setting(default=None, gt=0.0, le=10.0)
    pair_hysteresis: float | None = setting(default=None, ge=1.0, le=10.0)
    rcond: float | None = setting(default=None, gt=0.0, lt=1.0, help="J_xy directions below rcond·σ_max "
                                  "are dropped")


@dataclass(frozen=True)
class PartitionedPotentialParams(PartitionedParams):
    potential: bool | None = setting(default=None, help="the image-boundary potential (false: off)")


@dataclass(frozen=True)
class DisparityParams(GainParams):
    baseline_m: float | None = setting(default=None, gt=0.0, le=10.0, help="stereo baseline (001 eq. 12)")


# the planner of Mezouar & Chaumette (002_26c9a03aa09f40ed.txt) takes its keys from the config's `planner:`
# section (servo/planning/planner.py PlannerConfig)
_PLANNER_HINT = " (a planner key: set it as planner.{name})"

LAW_PARAMS: dict[str, type] = {
    "ibvs": GainParams, "ibvs-desired": GainParams, "ibvs-mean": GainParams,
    "partitioned": PartitionedPotentialParams, "partitioned-nopotential": PartitionedParams,
    "depth2d": GainParams, "points3d": GainParams, "pose": GainParams, "pbvs": GainParams,
    "disparity": DisparityParams, "planned": GainParams,
}


def given(params: DataclassInstance) -> dict[str, object]:
    """The parameters a params object sets (null ones leave the law's default)."""
    return {f.name: getattr(params, f.name) for f in fields(params) if getattr(params, f.name) is not None}


def param_errors(law: str, params: Mapping[object, object]) -> list[tuple[str, str]]:
    """(parameter, what is wrong) for every wrong entry of `params` for law `law` (a registered name)."""
    from vservo.servo.planning.planner import PlannerConfig

    cls = LAW_PARAMS[law]
    declared = file_fields(cls)
    errors = []
    for name in params:
        if not isinstance(name, str) or name not in declared:
            hint = " (the gain is law.gain)" if name == "gain" else ""
            if law == "planned" and name in file_fields(PlannerConfig):
                hint = _PLANNER_HINT.format(name=name)
            errors.append((str(name), f"unknown parameter of {law}{hint} (expected one of: "
                                      f"{', '.join(declared)})"))
    known = {k: v for k, v in params.items() if isinstance(k, str) and k in declared}
    try:
        load(cls, known, "", "")
    except ConfigError as exc:
        for line in exc.message.splitlines():
            key, _, what = line.removeprefix(": ").partition(": ")
            errors.append((key, what))
    return errors
