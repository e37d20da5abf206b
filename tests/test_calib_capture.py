"""Capture: grid planning and the pre-motion safety checks (pure), the dataset's resume rules, and end
to end on the simulated cell (emulator + rendered camera + real detector): capture, then calibrate,
recovers the simulated camera's intrinsics and the configured hand-eye transform."""

import gc
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from vservo.calib import capture as capture_module
from vservo.calib import dataset as ds
from vservo.calib.capture import GridSpec, approach_twist, check_plan, plan_poses
from vservo.daemon.app.gc_policy import RARE_FULL
from vservo.daemon.cli import main
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.se3 import inv, make_pose, pose_distance, pose_from_rotvec, transform_points
from vservo.servo.target import tag_corners_T

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.51"  # this module's emulator address (tests/conftest.py lists the others)
X_BT = pose_from_rotvec([-0.45, -0.15, 0.10], [0.0, 0.0, 0.0])
X_EC = pose_from_rotvec([0.0, 0.05, 0.02], [0.0, 0.0, 0.0])
CAM = PinholeCamera.from_fovy(640, 480, np.deg2rad(60.0))
Q_HOME = np.deg2rad([0, -90, 90, -90, -90, 0])


def test_plan_poses_look_at_the_tag_from_the_grid():
    spec = GridSpec((3, 2, 2), (0.1, 0.08, 0.06), 0.3, np.deg2rad(15.0))
    poses = plan_poses(spec, X_BT, X_EC)
    assert len(poses) == 12
    heights = []
    for X_BE in poses:
        X_TC = inv(X_BT) @ X_BE @ X_EC
        heights.append(X_TC[2, 3])
        centre = CAM.project(transform_points(inv(X_TC), np.zeros((1, 3))))[0]
        assert np.allclose(centre, [CAM.cx, CAM.cy], atol=1e-6)  # the optical axis through the tag centre
    assert np.allclose(sorted(set(np.round(heights, 9))), [0.27, 0.33])
    eyes = [(X_BE @ X_EC)[:3, 3] for X_BE in poses]
    steps = [np.linalg.norm(a - b) for a, b in itertools.pairwise(eyes)]
    assert max(steps) < 0.08 + 1e-9  # snake order: the camera moves one grid step at a time


def test_check_plan_accepts_the_default_grid_and_names_a_bad_pose():
    poses = plan_poses(GridSpec(), X_BT, X_EC)
    qs = check_plan(poses, Q_HOME, SafetyLimits(), CAM, X_EC, X_BT, 0.1)
    assert len(qs) == len(poses)
    with pytest.raises(InputError, match=r"pose \d+ of 18: TCP .* outside the workspace box"):
        check_plan(poses, Q_HOME, SafetyLimits(workspace_max_m=(0.85, 0.85, 0.3)), CAM, X_EC, X_BT, 0.1)
    far = plan_poses(GridSpec(standoff_m=0.3), pose_from_rotvec([-1.4, 0, 0.1], [0, 0, 0]), X_EC)
    with pytest.raises(InputError, match=r"out of the arm's reach"):
        check_plan(far, Q_HOME, SafetyLimits(workspace_min_m=(-2, -2, -1), workspace_max_m=(2, 2, 2)),
                   CAM, X_EC, pose_from_rotvec([-1.4, 0, 0.1], [0, 0, 0]), 0.1)
    close = plan_poses(GridSpec(standoff_m=0.08), X_BT, X_EC)
    with pytest.raises(InputError, match="leave the image"):
        check_plan(close, Q_HOME, SafetyLimits(), CAM, X_EC, X_BT, 0.1)


def test_approach_twist_respects_the_caps_and_points_at_the_goal():
    lim = SafetyLimits(max_linear_m_s=0.1, max_angular_rad_s=0.2)
    V = approach_twist(np.array([0.3, 0.0, 0.0]), np.array([0.0, 0.0, 0.5]), lim)
    assert np.linalg.norm(V[:3]) <= 0.1 + 1e-12 and np.linalg.norm(V[3:]) <= 0.2 + 1e-12
    assert V[0] > 0 and V[5] > 0 and abs(V[0] / V[5] - 0.3 / 0.5) < 1e-12  # one scale: straight line


def _fake_view(i: int, X_BE) -> ds.View:
    uv = CAM.project(transform_points(inv(X_BE @ X_EC) @ X_BT, tag_corners_T(0.1)))
    return ds.View(i, X_BE, np.zeros(6), {0: uv})


def test_dataset_resumes_the_same_plan_and_refuses_another(tmp_path):
    poses = plan_poses(GridSpec((2, 2, 2)), X_BT, X_EC)
    d = ds.create(tmp_path / "d", CAM, 0.1, poses, X_BT)
    for i in (0, 1, 2):
        d.append(_fake_view(i, poses[i]))
    with (tmp_path / "d" / "views.jsonl").open("a") as f:
        f.write('{"index": 3, "X_BE": [0.1, 0.2')  # cut by an interruption
    again = ds.create(tmp_path / "d", CAM, 0.1, poses, X_BT)
    assert again.done == {0, 1, 2}
    lat = again.to_lattice()
    # the lattice lives in the flange frame: the camera sees it from X_CE = inv(X_EC)
    uv = CAM.project(transform_points(inv(X_EC), lat.X_W))
    assert np.abs(uv - lat.uv).max() < 1e-9
    other = plan_poses(GridSpec((3, 2, 2)), X_BT, X_EC)
    with pytest.raises(InputError, match="another pose grid"):
        ds.create(tmp_path / "d", CAM, 0.1, other, X_BT)
    no_target = ds.create(tmp_path / "e", CAM, 0.1, poses, None)
    no_target.append(_fake_view(0, poses[0]))
    with pytest.raises(InputError, match="target-in-base"):
        no_target.to_lattice()


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.numerics
def test_capture_then_calibrate_on_the_simulated_cell(tmp_path, capsys, gate_margin, monkeypatch):
    out = tmp_path / "session"
    args = ["calib", "capture", "--config", str(REPO / "config" / "sim.yaml"), "--set", f"robot.host={HOST}",
            "--out", str(out), "--grid", "2x2x2", "--frames", "2", "--settle-s", "0.05", "--json"]
    # the arm moves under the servo loop's garbage-collector policy: a full collection (tens of ms here,
    # more on a loaded host) holds the GIL between two twists and the command timeout brakes the arm
    full_thresholds = []
    move_to = capture_module.move_to

    def moving(*a, **kw):
        full_thresholds.append(gc.get_threshold()[2])
        return move_to(*a, **kw)

    monkeypatch.setattr(capture_module, "move_to", moving)
    assert main([*args, "--save-images"]) == 0
    assert len(full_thresholds) == 8 and set(full_thresholds) == {RARE_FULL}, full_thresholds
    assert len(list((out / "images").glob("pose_*_frame_*.png"))) == 8 * 2
    first = json.loads(capsys.readouterr().out)
    assert first["captured"] == 8 and first["this_run"] == 8
    assert main(args) == 0  # resume: nothing left to do, no motion
    assert json.loads(capsys.readouterr().out)["this_run"] == 0

    cal = tmp_path / "cal.yaml"
    margins = []  # (gate, margin): checked at the end, after the output is read
    for method in ("linear", "nonlinear"):
        assert main(["calib", "intrinsics", "--dataset", str(out), "--method", method, "--json",
                     "--sigma-px", "0.05", "--out", str(tmp_path / f"{method}.yaml")]) == 0
        s = json.loads(capsys.readouterr().out)
        chi2 = s["quality"]["chi2"]
        margins.append((f"chi2 pass, simulated cell, {method}", chi2["interval_px"][1] / chi2["rms_px"]))
        for k, truth in (("fx", CAM.fx), ("fy", CAM.fy), ("cx", CAM.cx), ("cy", CAM.cy)):
            assert abs(s[k] - truth) < max(5 * s["std"][k], 1e-3 * CAM.fx), (method, k, s[k], truth)
        assert abs(s["fx"] - CAM.fx) < 2e-3 * CAM.fx
        X_EC_lat = make_pose()
        X_EC_lat[:] = pose_from_rotvec(s["X_EC_from_lattice"][:3], s["X_EC_from_lattice"][3:])
        dt, dr = pose_distance(X_EC_lat, X_EC)
        assert dt < 2e-3 and dr < np.deg2rad(0.3)
    (tmp_path / "linear.yaml").rename(cal)
    assert main(["calib", "handeye", "--dataset", str(out), "--calibration", str(cal), "--json",
                 "--sigma-px", "0.05"]) == 0
    h = json.loads(capsys.readouterr().out)
    X = pose_from_rotvec(np.array(h["translation_mm"]) / 1000, np.deg2rad(h["rotation_uthetadeg"]))
    dt, dr = pose_distance(X, X_EC)
    assert dt < 2e-3 and dr < np.deg2rad(0.3)
    chi2 = h["quality"]["chi2"]
    margins.append(("chi2 pass, hand-eye, simulated cell", chi2["interval_px"][1] / chi2["rms_px"]))
    for name, margin in margins:
        gate_margin(name, margin, 1.02)


class _TeleRobot:
    """A kinematic arm: each twist is applied for 1/gain s, so an uncapped approach step lands on
    the goal; the camera and detector below see the tag from wherever it is."""

    def __init__(self, X_BE):
        self.X_BE = X_BE.copy()
        self.stops = []

    def state(self):
        from vservo.drivers.interfaces import RobotState

        return RobotState(np.zeros(6), np.zeros(6), self.X_BE.copy(), np.zeros(6), 0.0, 0.0)

    def send(self, V):
        from vservo.servo.se3 import exp_so3

        dt = 1 / 2.5
        self.X_BE[:3, 3] += dt * V[:3]
        self.X_BE[:3, :3] = exp_so3(dt * V[3:]) @ self.X_BE[:3, :3]

    def stop(self, reason):
        self.stops.append(reason)


class _Camera:
    camera = CAM

    def read(self, timeout):
        from vservo.drivers.interfaces import Frame

        return Frame(np.zeros((480, 640), np.uint8), 0.0, 0, CAM)


class _Detector:
    def __init__(self, robot, interrupt_at=None):
        self.robot, self.calls, self.interrupt_at = robot, 0, interrupt_at

    def detect(self, frame):
        from vservo.drivers.interfaces import Detection, Detections

        self.calls += 1
        if self.calls == self.interrupt_at:
            raise KeyboardInterrupt
        uv = CAM.project(transform_points(inv(self.robot.X_BE @ X_EC) @ X_BT, tag_corners_T(0.1)))
        return Detections(0, 0.0, [Detection(0, uv)])


def test_capture_loop_stops_the_arm_on_interruption_and_resumes(tmp_path):
    from vservo.calib.capture import capture

    spec = GridSpec((2, 2, 1), (0.06, 0.06, 0.0), 0.3, np.deg2rad(10.0), frames=2, settle_s=0.0)
    poses = plan_poses(spec, X_BT, X_EC)
    robot = _TeleRobot(poses[0] @ make_pose(p=[0.02, 0.0, 0.0]))
    d = ds.create(tmp_path / "d", CAM, 0.1, poses, X_BT)
    with pytest.raises(KeyboardInterrupt):
        capture(robot, _Camera(), _Detector(robot, interrupt_at=5), robot, d, [], spec, SafetyLimits(),
                progress=False)
    assert robot.stops[-1] == "calibration capture interrupted"
    assert ds.load(tmp_path / "d").done == {0, 1}  # two poses × two frames, then the fifth frame
    d = ds.create(tmp_path / "d", CAM, 0.1, poses, X_BT)
    result = capture(robot, _Camera(), _Detector(robot), robot, d, [], spec, SafetyLimits(), progress=False)
    assert result == {"poses": 4, "captured": 4, "this_run": 2, "missed": 0}
    views = ds.load(tmp_path / "d").views
    assert [v.index for v in views] == [0, 1, 2, 3]
    for v in views:  # the recorded pose is where the arm is, within the approach tolerance of the plan
        dt, dr = pose_distance(v.X_BE, poses[v.index])
        assert dt < 1e-3 and dr < np.deg2rad(0.2)
