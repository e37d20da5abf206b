"""The collision model (servo/collision/model.py) as a Foxglove SceneUpdate: what the safety filter keeps
apart, drawn in the 3-D scene beside the arm.

Entities: `obstacle/<name>` in `base` (UR's base frame B) for each of the cell's obstacles, and
`arm/<shape>` for each of the arm's shapes (link capsules, the tool, the camera's body) in its link's
scene frame (robot_scene.py), frame-locked so that it follows the arm's /tf. A shape on DH link i ≥ 1 is
rigid in DH frame i, which is the scene frame of link i (`LINKS[i − 1]`) times the fixed part of DH row
i − 1 (robot_scene.dh_fixed); the base's in `base`. Capsules are a cylinder between the segment's ends
and a sphere at each; boxes a cube; a plane a thin square slab (PLANE_SIDE_M a side) on its obstacle
side, centred under B's origin. Metres; each entity's metadata gives the shape's kind and distances.
"""

from __future__ import annotations

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    KeyValuePair,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Vector3,
)
from scipy.spatial.transform import Rotation

from vservo.drivers.recording import robot_scene
from vservo.drivers.recording.images import timestamp
from vservo.servo.collision.model import CollisionModel, Shape
from vservo.servo.se3 import make_pose

Array = np.ndarray
PLANE_SIDE_M = 2.0  # side of the square drawn for an (infinite) plane
PLANE_THICKNESS_M = 0.002
_OBSTACLE = Color(r=0.85, g=0.35, b=0.2, a=0.5)
_ARM = Color(r=0.2, g=0.55, b=0.95, a=0.35)


def frame_of(model: CollisionModel, shape: Shape) -> tuple[str, Array]:
    """(scene frame id, X_frame,DHi): the scene frame a shape is drawn in and its DH frame in it."""
    if shape.link <= 0:
        return robot_scene.BASE, np.eye(4)
    return robot_scene.LINKS[shape.link - 1], robot_scene.dh_fixed(model.arm, shape.link - 1)


def _pose(X: Array) -> Pose:
    x, y, z, w = Rotation.from_matrix(X[:3, :3]).as_quat().tolist()
    return Pose(position=Vector3(x=float(X[0, 3]), y=float(X[1, 3]), z=float(X[2, 3])),
                orientation=Quaternion(x=x, y=y, z=z, w=w))


def _vec(v: Array) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _z_to(axis: Array) -> Array:
    """A rotation taking z to the unit vector `axis`."""
    x = np.cross([0.0, 0.0, 1.0], axis) if abs(axis[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(axis, x), axis])


def primitives(shape: Shape, X: Array, color: Color) -> dict[str, list]:
    """The primitives drawing `shape` (given in its own frame) in a frame where that one is X."""
    R, t = X[:3, :3], X[:3, 3]
    if shape.kind == "capsule":
        a, b = R @ shape.a + t, R @ shape.b + t
        length = float(np.linalg.norm(b - a))
        d = 2.0 * shape.radius
        ends = [SpherePrimitive(pose=_pose(make_pose(np.eye(3), p)), size=_vec([d, d, d]), color=color)
                for p in (a, b)]
        if length < 1e-9:
            return {"spheres": ends[:1]}
        axis = (b - a) / length
        body = CylinderPrimitive(pose=_pose(make_pose(_z_to(axis), 0.5 * (a + b))), size=_vec([d, d, length]),
                                 bottom_scale=1.0, top_scale=1.0, color=color)
        return {"spheres": ends, "cylinders": [body]}
    if shape.kind == "box":
        pose = make_pose(R @ shape.R, R @ shape.a + t)
        return {"cubes": [CubePrimitive(pose=_pose(pose), size=_vec(2.0 * shape.b), color=color)]}
    n = R @ shape.b
    foot = (R @ shape.a + t) @ n * n  # the plane's point nearest the frame's origin
    pose = make_pose(_z_to(n), foot - 0.5 * PLANE_THICKNESS_M * n)
    return {"cubes": [CubePrimitive(pose=_pose(pose), size=_vec([PLANE_SIDE_M, PLANE_SIDE_M,
                                                                 PLANE_THICKNESS_M]), color=color)]}


def _metadata(shape: Shape) -> list[KeyValuePair]:
    values = {"kind": shape.kind, "name": shape.name, "shape": shape.describe()}
    return [KeyValuePair(key=k, value=v) for k, v in values.items()]


def scene_update(model: CollisionModel, t: float) -> SceneUpdate:
    """Every obstacle (in `base`) and every arm shape (frame-locked to its link) of `model`."""
    ts = timestamp(t)
    entities = []
    for shape in model.obstacles:
        entities.append(SceneEntity(timestamp=ts, frame_id=robot_scene.BASE, id=f"obstacle/{shape.name}",
                                    frame_locked=True, metadata=_metadata(shape),
                                    **primitives(shape, np.eye(4), _OBSTACLE)))
    for shape in model.moving:
        frame, X = frame_of(model, shape)
        entities.append(SceneEntity(timestamp=ts, frame_id=frame, id=f"arm/{shape.id}", frame_locked=True,
                                    metadata=_metadata(shape), **primitives(shape, X, _ARM)))
    return SceneUpdate(entities=entities)
