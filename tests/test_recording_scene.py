"""The recording's 3-D scene is where the arm really is: every frame in /tf and /tf_static, composed, is
the forward kinematics of the joint angles recorded with it (to 1e-9 m), also with a controller TCP
offset; the URDF's joints give the same forward kinematics; the names are ur_description's and
REP-103's."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from vservo.drivers.recording import robot_scene
from vservo.servo.kinematics import MODELS, get_model
from vservo.servo.se3 import make_pose

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.104"
X_EP = make_pose(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [0.01, -0.02, 0.15])


def _rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()  # fixed axes: Rz Ry Rx


def _urdf_fk(text: str, q: np.ndarray) -> dict[str, np.ndarray]:
    """Every link's pose in the root from the URDF alone: origin, then the joint's rotation about z."""
    root = ET.fromstring(text)
    poses = {"base": np.eye(4)}
    joints = root.findall("joint")
    moving = [j for j in joints if j.get("type") != "fixed"]
    angle = {j.get("name"): float(v) for j, v in zip(moving, q, strict=True)}
    for j in joints:  # written parent first
        o = j.find("origin")
        X = make_pose(_rpy(*map(float, o.get("rpy").split())), [float(v) for v in o.get("xyz").split()])
        if j.get("type") != "fixed":
            assert j.find("axis").get("xyz") == "0 0 1"
            X = X @ make_pose(Rotation.from_rotvec([0, 0, angle[j.get("name")]]).as_matrix(), np.zeros(3))
        poses[j.find("child").get("link")] = poses[j.find("parent").get("link")] @ X
    return poses


@pytest.mark.parametrize("model", sorted(MODELS))
def test_the_urdf_moves_like_the_arm_model(model):
    arm = get_model(model)
    text = robot_scene.urdf(arm)
    root = ET.fromstring(text)
    assert [j.get("name") for j in root.findall("joint")][:6] == list(robot_scene.JOINTS)
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 6)
        poses = _urdf_fk(text, q)
        np.testing.assert_allclose(poses["tool0"], arm.flange(q), atol=1e-12)
        frames = arm.joint_frames(q)
        for i, link in enumerate(robot_scene.LINKS):  # each link frame sits on its joint's axis
            np.testing.assert_allclose(poses[link][:3, 3], frames[i][:3, 3], atol=1e-12)
            np.testing.assert_allclose(poses[link][:3, 2], frames[i][:3, 2], atol=1e-12)


def test_the_camera_frames_follow_rep_103():
    """camera: x forward (the optical z), y left (−optical x), z up (−optical y)."""
    R = robot_scene.R_CAMERA_OPTICAL
    np.testing.assert_array_equal(R @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_array_equal(R @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_array_equal(R @ [0, 1, 0], [0, 0, -1])


def _messages(path: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    factory = DecoderFactory()
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                value = json.loads(message.data)
            elif channel.message_encoding == "protobuf":
                value = factory.decoder_for("protobuf", schema)(message.data)
            else:
                continue
            out.setdefault(channel.topic, []).append((message.log_time, value))
    return out


def _matrix(tf) -> np.ndarray:
    r, p = tf.rotation, tf.translation
    return make_pose(Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix(), [p.x, p.y, p.z])


def record_with_tcp_offset(path, seconds: float):
    """A simulated run recorded to `path` (JPEG frames) for `seconds`, the emulator's TCP offset X_EP;
    its summary."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_fixtures", REPO / "tests" / "fixtures" /
                                                  "make_fixtures.py")
    fixtures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fixtures)
    rv = Rotation.from_matrix(X_EP[:3, :3]).as_rotvec(degrees=True).tolist()
    offset = f"sim.emulator.tcp_offset={{translation_m: {X_EP[:3, 3].tolist()}, rotation_uthetadeg: {rv}}}"
    return fixtures.record_sim_run(path, HOST, "jpeg", seconds, [offset])


@pytest.mark.sim
def test_a_recording_with_a_tcp_offset_puts_every_frame_where_the_joints_put_it(tmp_path):
    path = tmp_path / "tcp.mcap"
    summary = record_with_tcp_offset(path, 1.5)
    assert summary.iterations >= 10, summary
    msgs = _messages(path)
    static = {(t.parent_frame_id, t.child_frame_id): _matrix(t) for _, m in msgs["/tf_static"]
              for t in m.transforms}
    arm = get_model("ur5e")
    config = msgs["/vservo/config"][0][1]
    X_EC = fixtures_X_EC(config)
    assert set(static) == {("wrist_3_link", "tool0"), ("tool0", "tcp"), ("tool0", "camera"),
                           ("camera", "camera_optical_frame"), ("tag_0", "goal")}
    np.testing.assert_allclose(static[("tool0", "tcp")], X_EP, atol=1e-9)
    X_E_optical = static[("tool0", "camera")] @ static[("camera", "camera_optical_frame")]
    np.testing.assert_allclose(X_E_optical, X_EC, atol=1e-12)
    states = {t: s for t, s in msgs["/robot/state"]}
    joints = {t: j for t, j in msgs["/joint_states"]}
    checked = 0
    for t, m in msgs["/tf"]:
        frames = {(x.parent_frame_id, x.child_frame_id): _matrix(x) for x in m.transforms}
        if ("base", "shoulder_link") not in frames:
            assert set(frames) == {("camera_optical_frame", "tag_0")}
            continue
        q = np.asarray(states[t]["q"], dtype=float)
        X = np.eye(4)
        parent = "base"
        for link in robot_scene.LINKS:
            X = X @ frames[(parent, link)]
            parent = link
        X_Btool0 = X @ static[("wrist_3_link", "tool0")]
        assert np.max(np.abs(X_Btool0[:3, 3] - arm.flange(q)[:3, 3])) < 1e-9
        np.testing.assert_allclose(X_Btool0[:3, :3], arm.flange(q)[:3, :3], atol=1e-9)
        # the controller's own TCP pose (getActualTCPPose, recorded as X_BE) is the tcp frame
        X_Btcp = X_Btool0 @ static[("tool0", "tcp")]
        np.testing.assert_allclose(X_Btcp, np.asarray(states[t]["X_BE"]), atol=1e-6)
        assert joints[t]["name"] == list(robot_scene.JOINTS) and joints[t]["position"] == states[t]["q"]
        checked += 1
    assert checked >= summary.iterations
    assert ET.fromstring(msgs["/robot_description"][0][1]["data"]).get("name") == "ur5e"
    # the tag seen from the optical frame, composed with the arm, is where the simulated cell put it
    X_BT = np.asarray(config_target_in_base(config))
    seen = [(t, m.transforms[0]) for t, m in msgs["/tf"] if m.transforms[0].child_frame_id == "tag_0"]
    t_tag, tag = seen[-1]
    q = np.asarray(states[max(t for t in states if t <= t_tag)]["q"])  # the state the tick was given
    X_BT_seen = arm.flange(q) @ X_EC @ _matrix(tag)
    assert np.linalg.norm(X_BT_seen[:3, 3] - X_BT[:3, 3]) < 0.01  # the detector's pose, to a few mm
    frame_ids = {m.frame_id for _, m in msgs["/camera/image"]}
    assert frame_ids == {"camera_optical_frame"}


def _config_pose(c: dict) -> np.ndarray:
    """A recorded config's pose (translation m, θu in degrees)."""
    R = Rotation.from_rotvec(np.deg2rad(c["rotation_uthetadeg"])).as_matrix()
    return make_pose(R, c["translation_m"])


def fixtures_X_EC(config: dict) -> np.ndarray:
    return _config_pose(config["camera"]["camera_in_flange"])


def config_target_in_base(config: dict) -> np.ndarray:
    return _config_pose(config["sim"]["target_in_base"])



def _layout_topics(node: object) -> set[str]:
    """Every topic a Foxglove layout names: topic keys, topic values and message paths' topics."""
    found: set[str] = set()
    if isinstance(node, dict):
        for key, value in node.items():
            if isinstance(key, str) and key.startswith("/"):
                found.add(key)
            if key in ("imageTopic", "calibrationTopic", "topic", "topicPath") and isinstance(value, str):
                found.add(value)
            elif key == "value" and isinstance(value, str) and value.startswith("/"):
                found.add(value.split(".", 1)[0])
            else:
                found |= _layout_topics(value)
    elif isinstance(node, list):
        for item in node:
            found |= _layout_topics(item)
    return found


@pytest.mark.sim
def test_every_topic_the_shipped_foxglove_layout_shows_is_in_a_real_recording(tmp_path):
    """The layout: the image with the detected and goal corners, the 3-D scene (arm, camera, tag, goal),
    the feature error and the twist, the state and the stop reason; every one of its topics is recorded
    (the plan's only with law planned)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_fixtures", REPO / "tests" / "fixtures" /
                                                  "make_fixtures.py")
    fixtures = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fixtures)
    path = tmp_path / "run.mcap"
    fixtures.record_sim_run(path, HOST, "jpeg", 1.0)
    layout = json.loads((REPO / "config" / "foxglove-layout.json").read_text())
    named = _layout_topics(layout["configById"])
    assert {"/camera/image", "/vservo/detections/annotations", "/vservo/goal/annotations", "/tf",
            "/tf_static", "/robot_description", "/vservo/collision", "/vservo/law", "/vservo/twist_cmd",
            "/vservo/state", "/vservo/stop"} <= named
    with path.open("rb") as f:
        recorded = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert named - recorded <= {"/vservo/plan/annotations"}, named - recorded


def _pose_matrix(pose) -> np.ndarray:
    r, p = pose.orientation, pose.position
    return make_pose(Rotation.from_quat([r.x, r.y, r.z, r.w]).as_matrix(), [p.x, p.y, p.z])


@pytest.mark.sim
def test_the_recorded_collision_scene_is_the_configs_obstacles_and_the_arms_shapes(tmp_path):
    """/vservo/collision, written once: each of config/sim.yaml's obstacles in `base` where the config
    puts it (the table's slab under its plane, the stand's cube), and each arm shape in its link's frame:
    composed with the recorded /tf, every capsule's ends are where the collision model's own forward
    kinematics puts them at the recorded joint angles (to 1e-9 m), also with a TCP offset (the shapes
    are on the links, not on the TCP)."""
    from vservo.daemon.config import load_config
    from vservo.servo.collision.model import collision_model

    path = tmp_path / "collision.mcap"
    summary = record_with_tcp_offset(path, 1.0)
    assert summary.iterations >= 5, summary
    msgs = _messages(path)
    assert len(msgs["/vservo/collision"]) == 1
    entities = {e.id: e for e in msgs["/vservo/collision"][0][1].entities}
    config = load_config(REPO / "config" / "sim.yaml")
    model = collision_model("ur5e", config.cell, config.limits.clearance_m)
    assert {k for k in entities if k.startswith("obstacle/")} == {f"obstacle/{o.name}"
                                                                  for o in config.cell.obstacles}
    assert {k for k in entities if k.startswith("arm/")} == {f"arm/{s.id}" for s in model.moving}
    table = config.cell.obstacles[0]
    assert table.name == "table" and table.plane is not None
    slab = entities["obstacle/table"]
    assert slab.frame_id == "base" and len(slab.cubes) == 1
    X = _pose_matrix(slab.cubes[0].pose)
    n = np.asarray(table.plane.normal) / np.linalg.norm(table.plane.normal)
    np.testing.assert_allclose(X[:3, 2], n, atol=1e-12)  # the slab's face is the plane
    top = X[:3, 3] + 0.5 * slab.cubes[0].size.z * X[:3, 2]
    assert abs((top - np.asarray(table.plane.point_m)) @ n) < 1e-12
    stand = next(o for o in config.cell.obstacles if o.box is not None)
    cube = entities[f"obstacle/{stand.name}"].cubes[0]
    np.testing.assert_allclose(_pose_matrix(cube.pose)[:3, 3], stand.box.center_m, atol=1e-12)
    np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], stand.box.size_m, atol=1e-12)
    # the arm's capsules follow the recorded /tf: compose and compare with the model's geometry at q
    states = {t: s for t, s in msgs["/robot/state"]}
    t, tf = next((t, m) for t, m in msgs["/tf"] if m.transforms[0].child_frame_id == "shoulder_link")
    frames = {x.child_frame_id: _matrix(x) for x in tf.transforms}
    X_B = {"base": np.eye(4)}
    parent = "base"
    for link in robot_scene.LINKS:
        X_B[link] = X_B[parent] @ frames[link]
        parent = link
    q = np.asarray(states[t]["q"], dtype=float)
    g = model.geometry(model.frames(q))
    capsules = [s for s in model.shapes if s.kind == "capsule"]
    checked = 0
    for row, shape in enumerate(capsules):
        if shape.link < 0:
            continue
        entity = entities[f"arm/{shape.id}"]
        assert entity.frame_locked
        cyl = entity.cylinders[0]
        X_cyl = X_B[entity.frame_id] @ _pose_matrix(cyl.pose)
        ends = [X_cyl[:3, 3] + s * 0.5 * cyl.size.z * X_cyl[:3, 2] for s in (-1.0, 1.0)]
        ours = g.ends[row]
        if np.linalg.norm(ends[0] - ours[0]) > np.linalg.norm(ends[0] - ours[1]):
            ends = ends[::-1]
        np.testing.assert_allclose(ends, ours, atol=1e-9)
        assert cyl.size.x == pytest.approx(2 * shape.radius)
        checked += 1
    assert checked == len([s for s in model.moving if s.kind == "capsule"])
