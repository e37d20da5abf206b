"""Our own UR arm MJCF (the UR5e unless `Scene.arm` names another servo.kinematics model), built from the
model's DH table, with an eye-in-hand camera and a tag.

Kinematics: one body per DH joint. Body `link{i}` sits at DH frame i−1 and carries the hinge about its
own z (the DH θ_i rotation); its child is placed at (a_i, 0, d_i) rotated by α_i about x, which is
exactly `Rot_z(θ) Trans_z(d) Trans_x(a) Rot_x(α)`. The body `flange` is DH frame 6, so MuJoCo's flange
pose equals the model's flange pose `arm.flange(q)` (tests/test_ur5e_kinematics.py checks it to 1e-9).
The robot base B is MuJoCo's world frame.

Camera: body `camera` on the flange at X_EC; its frame is the OpenCV camera frame C (x right, y down,
z along the optical axis). MuJoCo cameras look down their −z with +y up, so the MuJoCo camera `eye`
inside it carries the quaternion `0 1 0 0` (180° about x) and coincides with C (sim-vision-notes.md).

Tag: body `tag` at X_BT; its frame is the tag frame T of drivers/interfaces.py `Detection` (OpenCV's
ArUco convention): origin at the tag centre, x right, y up, z out of the tag towards the viewer. A plane
geom (normal +z) shows the marker drawn by `cv2.aruco.generateImageMarker` (drivers/tag_conventions.py
`marker_image`: the family's cells incl. the 1-cell black border, 64 px per cell) padded with a white
quiet zone of TAG_QUIET_CELLS cells; the black border's outer edge is `tag_size_m` wide, so the
marker's drawn top-left corner lands at T = (−s/2, s/2, 0), as `servo.target.tag_corners_T` states
(tests/test_apriltag_detector.py checks it). A board (`Scene.board`) puts one such plane per marker in
the tag body, at the marker's X_TM.

Rendering is set for CPU speed: no shadows, no MSAA (offsamples 0), offscreen buffer ≥ render size.
`MUJOCO_GL=egl` is set here (unless the user set it) because MuJoCo reads it at import.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

if not os.environ.get("MUJOCO_GL"):  # unset or empty
    os.environ["MUJOCO_GL"] = "egl"

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.drivers.tag_conventions import MARKER_DICTIONARIES, marker_cells, marker_image
from vservo.servo.collision.model import FLANGE, Shape, arm_shapes, shape_of
from vservo.servo.collision.shapes import CellShapes
from vservo.servo.errors import HardwareError, InputError, MissingExtraError, needs_extra
from vservo.servo.kinematics import MODELS, URModel
from vservo.servo.se3 import exp_so3, make_pose
from vservo.servo.target import Board
from vservo.sim_backends import EGL_FIX, SIM_CAMERA

try:
    with needs_extra(SIM_CAMERA):
        import mujoco
except MissingExtraError:
    raise
except Exception as exc:  # PyOpenGL raises AttributeError, not ImportError, for a missing GL library
    raise HardwareError(
        f"sim camera: MuJoCo cannot load its GL backend MUJOCO_GL={os.environ['MUJOCO_GL']} ({exc}); "
        f"{EGL_FIX} and use MUJOCO_GL=egl, or apt-get install libosmesa6 for MUJOCO_GL=osmesa",
        reason="render-backend",
    ) from exc

Array = NDArray[np.float64]

JOINT_NAMES = (
    "shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
    "wrist_1_joint", "wrist_2_joint", "wrist_3_joint",
)
FLANGE_BODY = "flange"
CAMERA_BODY = "camera"
CAMERA_NAME = "eye"
TAG_BODY = "tag"
PART_BODY = "part"  # the relative task's part, beside a fixed camera

TAG_CELL_PX = 64
TAG_QUIET_CELLS = 2  # white margin on each side, in cells
SHEET_BEHIND_M = 1e-4  # a board's white backing sheet, behind its markers' planes
HIDDEN_GROUP = 5  # geom group the camera does not render: covered markers (SimCamera.hide_markers)
COLLISION_PREFIX = "collision:"  # geoms of the collision shapes: collision:<name> (the arm's links too)
PLANE_HALF_M = 3.0  # how far a plane obstacle is drawn (MuJoCo's planes are infinite for distances)
_RGBA = {True: "0.6 0.62 0.65 1", False: "0.32 0.33 0.35 1"}  # the arm's shapes, the obstacles

# A viewing pose: the flange points straight down above the table (flange at z ≈ 0.49 m).
Q_VIEW = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
# Camera 3 cm ahead of the flange and 4 cm off its axis, optical axis along the flange z.
DEFAULT_X_EC = make_pose(np.eye(3), [0.0, -0.04, 0.03])
# The tag 0.35 m along the optical axis of the camera at Q_VIEW, facing it: R_CT = diag(1, −1, −1).
DEFAULT_X_CT_VIEW = make_pose(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.35])
DEFAULT_ARM = MODELS["ur5e"]
DEFAULT_X_BT = DEFAULT_ARM.flange(Q_VIEW) @ DEFAULT_X_EC @ DEFAULT_X_CT_VIEW

def _f(values: ArrayLike) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=float).ravel())


def _quat(R: ArrayLike) -> Array:
    """MuJoCo quaternion (w, x, y, z) of a rotation matrix."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(R, dtype=float).ravel())
    return quat


def _pose_attrs(X: ArrayLike) -> str:
    X = np.asarray(X, dtype=float)
    return f'pos="{_f(X[:3, 3])}" quat="{_f(_quat(X[:3, :3]))}"'


def _dh_fixed(arm: URModel, i: int) -> Array:
    """Tz(d_i) Tx(a_i) Rx(α_i) of DH row i (0-based): DH frame i in the body that turns joint i."""
    ca, sa = np.cos(arm.alpha[i]), np.sin(arm.alpha[i])
    return np.array([[1.0, 0, 0, arm.a[i]], [0, ca, -sa, 0], [0, sa, ca, arm.d[i]], [0, 0, 0, 1.0]])


def _shape_xml(shape: Shape, X: Array, group: int = 0) -> str:
    """A geom `collision:<name>` of a collision shape whose frame is X in the enclosing body."""
    R, o = X[:3, :3], X[:3, 3]
    common = f'name="{COLLISION_PREFIX}{shape.id}" group="{group}" rgba="{_RGBA[shape.link >= 0]}"'
    if shape.kind == "capsule":
        return (f'<geom type="capsule" {common} size="{shape.radius!r}" '
                f'fromto="{_f(R @ shape.a + o)} {_f(R @ shape.b + o)}"/>')
    if shape.kind == "box":
        return (f'<geom type="box" {common} size="{_f(shape.b)}" '
                f'{_pose_attrs(make_pose(R @ shape.R, R @ shape.a + o))}/>')
    n = shape.b
    axis = np.cross([0.0, 0.0, 1.0], n)
    angle = np.arctan2(np.linalg.norm(axis), n[2])
    R_plane = exp_so3(axis / np.linalg.norm(axis) * angle) if np.linalg.norm(axis) > 1e-12 else (
        np.eye(3) if n[2] > 0 else np.diag([1.0, -1.0, -1.0]))
    return (f'<geom type="plane" {common} size="{PLANE_HALF_M!r} {PLANE_HALF_M!r} 0.01" '
            f'{_pose_attrs(make_pose(R_plane, shape.a))}/>')


def _arm_xml(camera_xml: str, arm: URModel, cell: CellShapes | None) -> str:
    """Nested DH bodies with the arm's collision capsules (servo/collision/arm.py); `camera_xml` (the
    camera, or a fixed camera's tool marker), the tool and the camera's housing go inside the flange."""
    DH_D, DH_A, DH_ALPHA = arm.d, arm.a, arm.alpha
    shapes = arm_shapes(arm, cell)
    on = lambda link: [s for s in shapes if s.link == link]  # noqa: E731
    base = "".join(_shape_xml(s, np.eye(4)) for s in on(0))
    opening, closing = [], []
    for i in range(6):
        if i == 0:
            placement = 'pos="0 0 0"'
        else:  # DH frame i−1 in link i−1: Trans_z(d) Trans_x(a) Rot_x(α) of joint i−1
            half = DH_ALPHA[i - 1] / 2
            quat = _f([np.cos(half), np.sin(half), 0, 0])
            placement = f'pos="{_f([DH_A[i - 1], 0, DH_D[i - 1]])}" quat="{quat}"'
        # link i+1's shapes are rigid in DH frame i+1: the fixed part of row i in this body
        geoms = "".join(_shape_xml(s, _dh_fixed(arm, i)) for s in on(i + 1) if i + 1 < FLANGE)
        opening.append(
            f'<body name="link{i + 1}" {placement}><joint name="{JOINT_NAMES[i]}" axis="0 0 1"/>{geoms}'
        )
        closing.append("</body>")
    half = DH_ALPHA[5] / 2
    # the camera's housing holds the eye: it is not rendered (HIDDEN_GROUP), the rest of the flange is
    flange_geoms = "".join(_shape_xml(s, np.eye(4), HIDDEN_GROUP if s.name == "camera" else 0)
                           for s in on(FLANGE))
    flange = (
        f'<body name="{FLANGE_BODY}" pos="{_f([DH_A[5], 0, DH_D[5]])}" '
        f'quat="{_f([np.cos(half), np.sin(half), 0, 0])}">{flange_geoms}{camera_xml}</body>'
    )
    return base + "".join(opening) + flange + "".join(closing)


def obstacles_xml(cell: CellShapes | None) -> str:
    """The cell's obstacles as geoms of the world (the base frame B)."""
    if cell is None:
        return ""
    return "".join(_shape_xml(shape_of(o.name, -1, o.shape), np.eye(4)) for o in cell.obstacles)


@dataclass(frozen=True)
class Scene:
    """What the model holds besides the arm: camera pose X_EC and lens, tag pose X_BT, id and size."""

    X_EC: Array = field(default_factory=lambda: DEFAULT_X_EC.copy())
    X_BT: Array = field(default_factory=lambda: DEFAULT_X_BT.copy())
    tag_id: int = 0
    tag_size_m: float = 0.1
    family: str = "36h11"
    fovy_deg: float = 60.0
    width: int = 640
    height: int = 480
    arm: URModel = DEFAULT_ARM
    board: Board | None = None  # several markers at X_TM in T instead of the one tag (servo/target.py)
    # a fixed camera (eye-to-hand): the camera at X_BC in the world, the tag (or board) on the flange at
    # X_EM, and the part's tag `part_tag_id` (same family and size) at X_BT; None: the camera on the flange
    X_BC: Array | None = None
    X_EM: Array | None = None
    part_tag_id: int | None = None
    cell: CellShapes | None = None  # the obstacles, tool and camera housing (servo/collision/shapes.py)


def marker_layout(scene: Scene) -> list[tuple[int, float, Array, int]]:
    """(id, size_m, X_TM, quiet_px) of each marker of the scene: its board's, or the one tag at T. The
    white quiet zone is TAG_QUIET_CELLS cells wide, less where a coplanar neighbour is closer (at most
    half the clearance each, so margins never cover a marker), in whole half cells."""
    board = scene.board or Board([scene.tag_id], [scene.tag_size_m], [np.eye(4)])
    cells = marker_cells(scene.family)
    layout = []
    for k, (tag_id, size) in enumerate(zip(board.ids, board.sizes_m, strict=True)):
        quiet_cells = min(TAG_QUIET_CELLS, board.clearance_m(k) / 2 / (size / cells))
        # whole half cells: the texture's side stays a multiple of 64 texels, so that every mipmap level
        # down to 1 texel per cell keeps the cell edges on texel edges (a margin of 56 texels gave a
        # 0.25 px corner bias at 0.5 m, where trilinear filtering reads the misregistered levels)
        half_cells = np.floor(quiet_cells * 2 + 1e-9) / 2
        layout.append((tag_id, size, board.X_TM[k], int(half_cells * TAG_CELL_PX)))
    return layout


def tag_texture(tag_id: int, family: str = "36h11", quiet_px: int = TAG_QUIET_CELLS * TAG_CELL_PX
                ) -> NDArray[np.uint8]:
    """RGB texture (H, W, 3) of the marker as drawn by OpenCV plus the white quiet zone."""
    padded = marker_image(family, tag_id, TAG_CELL_PX, quiet_px)
    # MuJoCo maps texture row 0 (the drawn top) to the plane's +y edge and column 0 to −x: T as stated.
    return np.ascontiguousarray(np.repeat(padded[:, :, None], 3, axis=2))


def _markers_xml(scene: Scene) -> tuple[str, str]:
    """Texture/material assets and plane geoms (children of the target body, at X_TM) of the markers."""
    assets, geoms = [], []
    cells = marker_cells(scene.family)
    for k, (_, size, X_TM, quiet_px) in enumerate(marker_layout(scene)):
        half = size * (cells * TAG_CELL_PX + 2 * quiet_px) / (cells * TAG_CELL_PX) / 2
        assets.append(
            f'<texture name="tag{k}" type="2d" file="tag{k}.png"/>'
            f'<material name="tag{k}" texture="tag{k}" texrepeat="1 1" texuniform="false" emission="1" '
            'specular="0" shininess="0" reflectance="0"/>'
        )
        geoms.append(f'<geom name="tag{k}" type="plane" size="{half!r} {half!r} 0.01" material="tag{k}" '
                     f'{_pose_attrs(X_TM)}/>')
    if scene.board is not None and _in_T_plane(scene.board):
        assets.append('<material name="sheet" rgba="1 1 1 1" emission="1" specular="0" shininess="0" '
                      'reflectance="0"/>')
        geoms.append(_sheet_xml(scene.board, cells))
    return "".join(assets), "".join(geoms)


def _in_T_plane(board: Board) -> bool:
    """Every marker lies in T's z = 0 plane, facing +z (a printed board)."""
    return all(abs(X[2, 3]) < 1e-9 and X[2, 2] > 1 - 1e-9 for X in board.X_TM)


def _sheet_xml(board: Board, cells: int) -> str:
    """The white sheet a printed board's markers sit on, SHEET_BEHIND_M behind them: their quiet zones
    then join into one white surface, as on paper, instead of showing the dark background through the
    one-pixel seams between the marker planes."""
    p = board.corners_T()[:, :2]
    margin = TAG_QUIET_CELLS * min(board.sizes_m) / cells
    lo, hi = p.min(axis=0) - margin, p.max(axis=0) + margin
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    return (f'<geom name="sheet" type="plane" size="{_f(half)} 0.01" material="sheet" '
            f'pos="{_f([centre[0], centre[1], -SHEET_BEHIND_M])}"/>')


def _part_xml(scene: Scene) -> tuple[str, str]:
    """The relative task's part: its tag `part0` (texture `part0.png`) in body PART_BODY at X_BT."""
    if scene.part_tag_id is None:
        return "", ""
    cells = marker_cells(scene.family)
    quiet_px = TAG_QUIET_CELLS * TAG_CELL_PX
    half = scene.tag_size_m * (cells * TAG_CELL_PX + 2 * quiet_px) / (cells * TAG_CELL_PX) / 2
    asset = ('<texture name="part0" type="2d" file="part0.png"/><material name="part0" texture="part0" '
             'texrepeat="1 1" texuniform="false" emission="1" specular="0" shininess="0" reflectance="0"/>')
    body = (f'<body name="{PART_BODY}" {_pose_attrs(scene.X_BT)}><geom name="part0" type="plane" '
            f'size="{half!r} {half!r} 0.01" material="part0"/></body>')
    return asset, body


def build_mjcf(scene: Scene) -> str:
    """MJCF text of the arm, the camera (on the flange, or fixed in the world) and the marker planes
    (texture assets `tag{k}.png`; on the flange with a fixed camera, with the part's `part0.png`)."""
    fixed = scene.X_BC is not None
    camera_xml = (
        f'<body name="{CAMERA_BODY}" {_pose_attrs(scene.X_BC if fixed else scene.X_EC)}>'
        f'<camera name="{CAMERA_NAME}" quat="0 1 0 0" fovy="{float(scene.fovy_deg)!r}"/></body>'
    )
    assets, geoms = _markers_xml(scene)
    # a fixed camera's tag rides on the flange as a mocap body (MuJoCo allows planes only in static or
    # mocap bodies), placed at X_BE · X_EM on every render (carry_on_flange)
    mocap = ' mocap="true"' if fixed else ""
    tag_xml = f'<body name="{TAG_BODY}"{mocap} {_pose_attrs(scene.X_BT)}>{geoms}</body>'
    part_asset, part_xml = _part_xml(scene)
    on_flange, in_world = ("", camera_xml + tag_xml + part_xml) if fixed else (camera_xml, tag_xml)
    assets += part_asset
    return f"""<mujoco model="vservo_{scene.arm.name}">
  <compiler angle="radian"/>
  <visual>
    <global offwidth="{int(scene.width)}" offheight="{int(scene.height)}"/>
    <quality offsamples="0" shadowsize="0"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <default><geom contype="0" conaffinity="0" rgba="0.6 0.62 0.65 1"/></default>
  <asset>{assets}</asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 3" dir="0 0 -1" castshadow="false"/>
    {_arm_xml(on_flange, scene.arm, scene.cell)}
    {obstacles_xml(scene.cell)}
    {in_world}
  </worldbody>
</mujoco>
"""


def load_model(scene: Scene | None = None) -> mujoco.MjModel:
    """Compiled model, with shadows off on every light (sim-vision-notes.md: 5 ms instead of 150 ms)."""
    scene = scene or Scene()
    if scene.family not in MARKER_DICTIONARIES:
        known = ", ".join(MARKER_DICTIONARIES)
        raise InputError(f"sim camera: unknown tag family {scene.family!r} (known: {known})")
    files = {}
    for k, (tag_id, _, _, quiet_px) in enumerate(marker_layout(scene)):
        ok, png = cv2.imencode(".png", tag_texture(tag_id, scene.family, quiet_px))
        if not ok:
            raise InputError(f"sim camera: cannot encode the texture of tag {tag_id} ({scene.family})")
        files[f"tag{k}.png"] = png.tobytes()
    if scene.part_tag_id is not None:
        ok, png = cv2.imencode(".png", tag_texture(scene.part_tag_id, scene.family))
        if not ok:
            raise InputError(f"sim camera: cannot encode the texture of tag {scene.part_tag_id}")
        files["part0.png"] = png.tobytes()
    model = mujoco.MjModel.from_xml_string(build_mjcf(scene), files)
    model.light_castshadow[:] = 0
    model.vis.quality.offsamples = 0
    return model


def set_joints(model: mujoco.MjModel, data: mujoco.MjData, q: ArrayLike) -> None:
    """Puts the arm at q and updates body, camera and light poses (no dynamics)."""
    for name, value in zip(JOINT_NAMES, np.asarray(q, dtype=float), strict=True):
        data.qpos[model.joint(name).qposadr[0]] = value
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)


def carry_on_flange(model: mujoco.MjModel, data: mujoco.MjData, X_EM: ArrayLike) -> None:
    """After set_joints: moves the mocap tag body to X_BE · X_EM, the flange's pose times the marker's on
    it, and updates the poses again."""
    X = body_pose(data, FLANGE_BODY) @ np.asarray(X_EM, dtype=float)
    data.mocap_pos[0] = X[:3, 3]
    data.mocap_quat[0] = _quat(X[:3, :3])
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)


def set_marker_groups(model: mujoco.MjModel, groups: list[int]) -> None:
    """Geom group of each marker plane `tag{k}`, in scene order (HIDDEN_GROUP: not rendered)."""
    for k, group in enumerate(groups):
        model.geom(f"tag{k}").group = group


def place_body(model: mujoco.MjModel, name: str, X_parent_body: ArrayLike) -> None:
    """Moves a body relative to its parent in the compiled model (takes effect at the next set_joints)."""
    X = np.asarray(X_parent_body, dtype=float)
    body = model.body(name)
    body.pos[:] = X[:3, 3]
    body.quat[:] = _quat(X[:3, :3])


def body_pose(data: mujoco.MjData, name: str) -> Array:
    """World (= base B) pose of a body after set_joints."""
    body = data.body(name)
    return make_pose(np.asarray(body.xmat).reshape(3, 3), body.xpos)
