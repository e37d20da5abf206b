"""The cell's collision shapes as a config gives them (the `cell:` section): obstacles in the base frame B
(planes, boxes, capsules, each with a name) and the tool and the camera's body on the flange E. Metres,
rotations as θu in degrees (servo/pose_setting.py), converted by `matrix()` / `rotation()`."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from vservo.servo.collision.arm import LINK_NAMES
from vservo.servo.schema import setting
from vservo.servo.se3 import exp_so3

Vec3 = tuple[float, ...]
RESERVED = (*LINK_NAMES, "tool", "camera")  # the arm's own shapes
MAX_OBSTACLES = 64


def _norm(v: Vec3) -> float:
    return math.sqrt(sum(x * x for x in v))


@dataclass(frozen=True)
class PlaneShape:
    """An infinite plane through `point_m`; the free side (where the arm is) along `normal`."""

    point_m: Vec3 = setting(length=3, ge=-100.0, le=100.0, help="a point of the plane")
    normal: Vec3 = setting(length=3, ge=-1e6, le=1e6, help="towards the free side (need not be unit)")

    def problems(self) -> Iterator[tuple[str, str]]:
        if not _norm(self.normal) > 1e-9:
            yield "normal", "must not be zero"

    @property
    def unit_normal(self) -> np.ndarray:
        n = np.asarray(self.normal, dtype=float)
        return n / np.linalg.norm(n)


@dataclass(frozen=True)
class BoxShape:
    """A box: its centre, full side lengths along its own axes and their rotation."""

    center_m: Vec3 = setting(length=3, ge=-100.0, le=100.0)
    size_m: Vec3 = setting(length=3, gt=0.0, le=100.0, help="full side lengths")
    rotation_uthetadeg: Vec3 = setting(length=3, default=(0.0, 0.0, 0.0), ge=-360.0, le=360.0,
                                       help="θu of the box's axes")

    def rotation(self) -> np.ndarray:
        return exp_so3(np.deg2rad(self.rotation_uthetadeg))


@dataclass(frozen=True)
class CapsuleShape:
    """The points within `radius_m` of the segment a–b."""

    a_m: Vec3 = setting(length=3, ge=-100.0, le=100.0)
    b_m: Vec3 = setting(length=3, ge=-100.0, le=100.0)
    radius_m: float = setting(gt=0.0, le=10.0)


@dataclass(frozen=True)
class Obstacle:
    """One fixed obstacle of the cell in B: exactly one of plane, box or capsule."""

    name: str = setting(help="named in stop reasons (`camera vs table`)")
    plane: PlaneShape | None = None
    box: BoxShape | None = None
    capsule: CapsuleShape | None = None

    @property
    def shape(self) -> PlaneShape | BoxShape | CapsuleShape:
        return next(s for s in (self.plane, self.box, self.capsule) if s is not None)

    def problems(self) -> Iterator[tuple[str, str]]:
        given = [k for k in ("plane", "box", "capsule") if getattr(self, k) is not None]
        if len(given) != 1:
            yield "", f"obstacle {self.name!r} needs exactly one of plane, box or capsule (got {len(given)})"
        if not self.name.strip():
            yield "name", "must not be empty"
        elif self.name in RESERVED:
            yield "name", f"{self.name!r} names a part of the arm ({', '.join(RESERVED)})"


@dataclass(frozen=True)
class Body:
    """A shape fixed on the flange, in the flange frame E: a box or a capsule."""

    box: BoxShape | None = None
    capsule: CapsuleShape | None = None

    @property
    def shape(self) -> BoxShape | CapsuleShape:
        return self.box if self.box is not None else self.capsule  # type: ignore[return-value]

    def problems(self) -> Iterator[tuple[str, str]]:
        if (self.box is None) == (self.capsule is None):
            yield "", "needs exactly one of box or capsule"


@dataclass(frozen=True)
class CellShapes:
    """The cell's obstacles (B) and the shapes on the flange (E) the safety filter keeps apart."""

    obstacles: tuple[Obstacle, ...] = setting(default=(), length=(0, MAX_OBSTACLES),
                                              help="planes, boxes and capsules in the base frame")
    tool: Body | None = setting(default=None, help="the tool on the flange (frame E)")
    camera_body: Body | None = setting(default=None, help="the camera's housing on the flange (frame E)")

    def problems(self) -> Iterator[tuple[str, str]]:
        seen: set[str] = set()
        for i, o in enumerate(self.obstacles):
            if o.name in seen:
                yield f"obstacles[{i}].name", f"{o.name!r} is used twice"
            seen.add(o.name)
