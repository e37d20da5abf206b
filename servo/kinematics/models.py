"""The UR arms and their published figures.

DH (d1, a2, a3, d4, d5, d6) and joint limits are read from Universal Robots' ur_description
(UniversalRobots/Universal_Robots_ROS2_Description at 2221ec0, config/<ur_type>/default_kinematics.yaml:
d1 = shoulder.z, a2 = forearm.x, a3 = wrist_1.x, d4 = wrist_1.z, d5 = −wrist_2.y, d6 = wrist_3.y; and
joint_limits.yaml), cross-checked against UR's article "DH parameters for calculations of kinematics and
dynamics" (UR3e, UR5e, UR10e, UR20, UR30 tables) and the CB3 manuals. Joint positions are ±360° but the
elbow, which the arm's construction limits to ±180° (ur_description joint_limits.yaml); ur3 and ur3e have
an endless wrist 3. Speeds are the datasheet maxima quoted in joint_limits.yaml.

ur_description also lists ur7e, ur12e, ur8long, ur15 and ur18, but the stored copy has no
default_kinematics.yaml for them and UR's DH article has no table for them: vservo refuses those models
instead of guessing their figures (`UNSUPPORTED`).
"""

from __future__ import annotations

import math
import re

from vservo.servo.errors import ConfigError
from vservo.servo.kinematics.ur import URModel

_SOURCE = "ur_description config/{name}/default_kinematics.yaml, joint_limits.yaml"
_INF = math.inf


def _deg(*values: float) -> tuple[float, float, float, float, float, float]:
    return tuple(math.radians(v) for v in values)  # type: ignore[return-value]


def _model(name: str, generation: str, dashboard: str, d1: float, a2: float, a3: float, d4: float,
           d5: float, d6: float, qd_deg: tuple[float, ...], endless_wrist_3: bool = False) -> URModel:
    q_max = _deg(360.0, 360.0, 180.0, 360.0, 360.0, 360.0)
    if endless_wrist_3:
        q_max = (*q_max[:5], _INF)
    return URModel(name=name, generation=generation, dashboard_name=dashboard,
                   d=(d1, 0.0, 0.0, d4, d5, d6), a=(0.0, a2, a3, 0.0, 0.0, 0.0),
                   q_min=tuple(-v for v in q_max), q_max=q_max,  # type: ignore[arg-type]
                   qd_max=_deg(*qd_deg), source=_SOURCE.format(name=name))


_SLOW_BASE = (120.0, 120.0, 180.0, 180.0, 180.0, 180.0)  # ur10, ur10e, ur16e
_HEAVY = (120.0, 120.0, 150.0, 210.0, 210.0, 210.0)  # ur20, ur30
_ALL_180 = (180.0,) * 6
_SMALL = (180.0, 180.0, 180.0, 360.0, 360.0, 360.0)  # ur3, ur3e

MODELS: dict[str, URModel] = {m.name: m for m in (
    # CB3
    _model("ur3", "cb3", "UR3", 0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819, _SMALL, True),
    _model("ur5", "cb3", "UR5", 0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823, _ALL_180),
    _model("ur10", "cb3", "UR10", 0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922, _SLOW_BASE),
    # e-Series
    _model("ur3e", "e-series", "UR3", 0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921, _SMALL, True),
    _model("ur5e", "e-series", "UR5", 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996, _ALL_180),
    _model("ur10e", "e-series", "UR10", 0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655, _SLOW_BASE),
    _model("ur16e", "e-series", "UR16", 0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655, _SLOW_BASE),
    # UR20 / UR30 (e-Series controller)
    _model("ur20", "e-series", "UR20", 0.2363, -0.862, -0.7287, 0.201, 0.1593, 0.1543, _HEAVY),
    _model("ur30", "e-series", "UR30", 0.2363, -0.637, -0.5037, 0.201, 0.1593, 0.1543, _HEAVY),
)}

UNSUPPORTED: dict[str, str] = {
    name: "no published DH table found (ur_description has no default_kinematics.yaml for it, UR's DH "
          "article no table): vservo will not guess its kinematics"
    for name in ("ur7e", "ur12e", "ur8long", "ur15", "ur18")
}

# every ur_type ur_description lists, in its order
MODEL_NAMES: tuple[str, ...] = ("ur3", "ur5", "ur10", "ur3e", "ur5e", "ur7e", "ur10e", "ur12e", "ur16e",
                                "ur8long", "ur15", "ur18", "ur20", "ur30")


def get_model(name: str) -> URModel:
    """The model called `name` (ur_description's ur_type); ConfigError with one line otherwise."""
    key = name.strip().lower()
    if key in MODELS:
        return MODELS[key]
    if key in UNSUPPORTED:
        raise ConfigError(f"robot model {key} is not supported: {UNSUPPORTED[key]}")
    raise ConfigError(f"unknown robot model {name!r} (expected one of: {', '.join(MODEL_NAMES)})")


_E_SUFFIX = frozenset({3, 5, 7, 10, 12, 16})  # on an e-Series controller these sizes are the "e" arms
_DASHBOARD_MODEL = re.compile(r"\bUR\s*(\d+)\s*(e|long)?\b", re.IGNORECASE)


def model_from_controller(dashboard_reply: str, controller_major: int) -> str | None:
    """The ur_type the controller says it is: the dashboard's `get robot model` answers the size
    ("UR5"), the RTDE controller version the generation (major 3: CB3, 5 and up: e-Series and later).
    None when the reply names no UR arm."""
    m = _DASHBOARD_MODEL.search(dashboard_reply)
    if m is None:
        return None
    size, suffix = int(m.group(1)), (m.group(2) or "").lower()
    if suffix == "long":
        return f"ur{size}long"
    if controller_major <= 3:
        return f"ur{size}"
    return f"ur{size}e" if size in _E_SUFFIX else f"ur{size}"
