"""Control laws by name, for the daemon config and `vservo bench scenarios`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from vservo.servo.errors import ConfigError
from vservo.servo.laws.base import ControlLaw
from vservo.servo.laws.cervera import Depth2D, Disparity, Points3D, PoseFp
from vservo.servo.laws.ibvs import ClassicIBVS
from vservo.servo.laws.params import LAW_PARAMS, param_errors
from vservo.servo.laws.partitioned import PartitionedIBVS
from vservo.servo.laws.pbvs import PBVS
from vservo.servo.laws.planned import PlannedIBVS

_FACTORIES: dict[str, Callable[..., ControlLaw]] = {
    "ibvs": lambda **p: ClassicIBVS(interaction="current", **p),
    "ibvs-desired": lambda **p: ClassicIBVS(interaction="desired", **p),
    "ibvs-mean": lambda **p: ClassicIBVS(interaction="mean", **p),
    "partitioned": PartitionedIBVS,
    "depth2d": Depth2D,
    "disparity": Disparity,
    "points3d": Points3D,
    "pose": PoseFp,
    "pbvs": PBVS,
    "planned": PlannedIBVS,  # 002: potential-field plan + tracking of its C² image trajectories
    # not a law of its own: the partitioned scheme without the image-boundary potential, for comparison
    "partitioned-nopotential": lambda **p: PartitionedIBVS(potential=False, **p),
}

# the laws, in the order `vservo bench scenarios` runs them
LAW_NAMES: tuple[str, ...] = (
    "ibvs", "ibvs-desired", "ibvs-mean", "partitioned", "depth2d", "disparity", "points3d", "pose", "pbvs",
    "planned",
)

# every name make_law accepts; each declares its parameters in servo/laws/params.py
REGISTERED: tuple[str, ...] = tuple(_FACTORIES)
assert set(LAW_PARAMS) == set(REGISTERED), "a registered law without declared parameters"


def make_law(name: str, wiring: dict[str, Any] | None = None, **params: Any) -> ControlLaw:
    """A fresh law by name with keyword parameters (gain, max_linear, max_angular, law-specific ones), checked
    against servo/laws/params.py, and `wiring`: objects the caller builds (the planner's robot kinematics,
    limits and PlannerConfig), passed unchecked. Raises ConfigError naming the law or the parameter."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise ConfigError(f"unknown control law {name!r} (known: {', '.join(LAW_NAMES)})") from None
    errors = param_errors(name, {k: v for k, v in params.items() if k != "gain"})
    if errors:
        raise ConfigError(f"control law {name!r}: {errors[0][0]}: {errors[0][1]}")
    try:
        return factory(**params, **(wiring or {}))
    except TypeError as exc:
        raise ConfigError(f"control law {name!r}: bad parameter ({exc})") from None
    except ValueError as exc:
        raise ConfigError(f"control law {name!r}: {exc}") from None
