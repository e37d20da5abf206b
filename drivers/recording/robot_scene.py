"""The arm, its tool, camera and target as frames a 3-D viewer draws: ur_description's link and joint
names, REP-103's camera frames, and a simple URDF of the arm.

Frames (parent -> child):

- `base` (UR's base frame B, the root) -> `shoulder_link` -> `upper_arm_link` -> `forearm_link` ->
  `wrist_1_link` -> `wrist_2_link` -> `wrist_3_link`: moving, from the tick's joint angles. Link i's frame
  is the DH frame i−1 turned by θ_i about its z axis (the joint's axis); the fixed part of DH row i
  (Tz(d_i) Tx(a_i) Rx(α_i)) leads to the next joint.
- `wrist_3_link` -> `tool0` (the flange E: the last DH frame), `tool0` -> `tcp` (the controller's TCP
  offset X_EP), `tool0` -> `camera` (REP-103 body frame: x forward, y left, z up) -> `camera_optical_frame`
  (the camera frame C of the control laws: z forward, x right, y down; X_E,optical = X_EC): fixed.
- `camera_optical_frame` -> `tag_<id>` (or `board`): the target pose the tick servoed on, moving;
  `tag_<id>` -> `goal`: the desired camera pose X_TD, fixed.
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import numpy as np

from vservo.servo.kinematics.ur import URModel
from vservo.servo.se3 import inv, make_pose

Array = np.ndarray

BASE = "base"
LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
          "wrist_3_joint")
TOOL0, TCP, CAMERA, CAMERA_OPTICAL, GOAL = "tool0", "tcp", "camera", "camera_optical_frame", "goal"
# REP-103: the optical frame's axes in the camera body frame (x_opt = −y, y_opt = −z, z_opt = x)
R_CAMERA_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def target_frame(tag_id: int | None) -> str:
    """`tag_<id>`, or `board` for a board of markers (tag_id None)."""
    return "board" if tag_id is None else f"tag_{tag_id}"


def _rot_z(theta: float) -> Array:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def dh_fixed(arm: URModel, i: int) -> Array:
    """The fixed part of DH row i (0-based): Tz(d_i) · Tx(a_i) · Rx(α_i)."""
    ca, sa = math.cos(arm.alpha[i]), math.sin(arm.alpha[i])
    return np.array([[1.0, 0.0, 0.0, arm.a[i]], [0.0, ca, -sa, 0.0], [0.0, sa, ca, arm.d[i]],
                     [0.0, 0.0, 0.0, 1.0]])


def link_transforms(arm: URModel, q: Array) -> list[tuple[str, str, Array]]:
    """(parent, child, X_parent,child) of every moving link frame at joint angles q (rad)."""
    out, parent = [], BASE
    for i, (name, theta) in enumerate(zip(LINKS, np.asarray(q, dtype=float).tolist(), strict=True)):
        offset = np.eye(4) if i == 0 else dh_fixed(arm, i - 1)
        out.append((parent, name, offset @ _rot_z(theta)))
        parent = name
    return out


def fixed_transforms(arm: URModel, X_EP: Array, X_EC: Array, X_BC: Array | None = None
                     ) -> list[tuple[str, str, Array]]:
    """(parent, child, X) of the frames that do not move: the flange, the TCP and the camera, on the
    flange at X_EC, or fixed in the base at X_BC (eye-to-hand)."""
    R = make_pose(R_CAMERA_OPTICAL, np.zeros(3))
    camera = ((TOOL0, CAMERA, np.asarray(X_EC, dtype=float) @ inv(R)) if X_BC is None else
              (BASE, CAMERA, np.asarray(X_BC, dtype=float) @ inv(R)))
    return [(LINKS[-1], TOOL0, dh_fixed(arm, 5)), (TOOL0, TCP, np.asarray(X_EP, dtype=float)),
            camera, (CAMERA, CAMERA_OPTICAL, R)]


def _origin(X: Array) -> str:
    """A URDF <origin>: xyz and fixed-axis roll, pitch, yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    R = np.asarray(X, dtype=float)[:3, :3]
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    roll, yaw = math.atan2(R[2, 1], R[2, 2]), math.atan2(R[1, 0], R[0, 0])
    xyz = " ".join(repr(float(v)) for v in np.asarray(X, dtype=float)[:3, 3])
    return f'<origin xyz="{xyz}" rpy="{roll!r} {pitch!r} {yaw!r}"/>'


def _segment(length: float, radius: float, along: Array) -> str:
    """A cylinder visual from the link frame's origin along the vector `along` (m)."""
    if length < 1e-6:
        return ""
    z = np.asarray(along, dtype=float) / length
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    pose = make_pose(R, 0.5 * np.asarray(along, dtype=float))
    return (f'<visual>{_origin(pose)}<geometry><cylinder radius="{radius:g}" length="{length!r}"/>'
            '</geometry><material name="arm"/></visual>')


def urdf(arm: URModel) -> str:
    """A URDF of `arm` with ur_description's names: revolute joints at the DH axes within the arm's
    joint limits, each link drawn as a cylinder to the next joint, and the fixed flange `tool0`."""
    parts = [f'<robot name={quoteattr(arm.name)}>',
             '<material name="arm"><color rgba="0.6 0.65 0.7 1"/></material>', f'<link name="{BASE}"/>']
    radius = max(0.02, 0.35 * abs(arm.d[0]))
    for i, (link, joint) in enumerate(zip(LINKS, JOINTS, strict=True)):
        to_next = dh_fixed(arm, i)[:3, 3]
        visual = _segment(float(np.linalg.norm(to_next)), radius, to_next)
        parts.append(f'<link name="{link}">{visual}</link>')
        parent = BASE if i == 0 else LINKS[i - 1]
        origin = np.eye(4) if i == 0 else dh_fixed(arm, i - 1)
        lo, hi = arm.q_min[i], arm.q_max[i]
        kind = "revolute" if math.isfinite(lo) and math.isfinite(hi) else "continuous"
        limit = (f'<limit lower="{lo!r}" upper="{hi!r}" effort="0" velocity="{arm.qd_max[i]!r}"/>'
                 if kind == "revolute" else "")
        parts.append(f'<joint name="{joint}" type="{kind}"><parent link="{parent}"/><child link="{link}"/>'
                     f'{_origin(origin)}<axis xyz="0 0 1"/>{limit}</joint>')
    parts.append(f'<link name="{TOOL0}"/><joint name="flange_tool0" type="fixed"><parent link="{LINKS[-1]}"/>'
                 f'<child link="{TOOL0}"/>{_origin(dh_fixed(arm, 5))}</joint></robot>')
    return "".join(parts)
