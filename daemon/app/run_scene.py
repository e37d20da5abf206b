"""What a recorded run's plots say about it, taken from the recording (drivers/recording/reader.py):
the law and how the run ended (the summary, else the last /vservo/stop), and the 3-D scene in the robot
base frame B: the camera's path, the target's pose and the goal camera pose.

Frames (docs/architecture.md): the robot state's `X_BE` is the pose the controller reports, its TCP P
(getActualTCPPose); the camera is C = P · X_EP⁻¹ · X_EC with X_EP the controller's TCP offset and X_EC
the hand-eye (both in /vservo/calibration). The target T is placed by the tick's estimate X_CT
(/vservo/target_pose): X_BT = X_BC · X_CT, at the last tick that has one (the closest view); recordings
without it use the simulated cell's `sim.target_in_base`. The goal camera pose is D = T · X_TD with
X_TD = X_DT⁻¹ of the recorded goal (else the config's goal.camera_in_target)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.reader import Recording
from vservo.servo.errors import VservoError
from vservo.servo.se3 import inv
from vservo.servo.target import tag_corners_T

Array = NDArray[np.float64]
MAX_TITLE = 96  # characters: one line over a 7-inch figure


def config_value(recording: Recording, *keys: str):
    node = recording.first(ch.CONFIG)
    for k in keys:
        if not isinstance(node, dict) or k not in node:
            return None
        node = node[k]
    return node


def _pose(value: object) -> Array | None:
    """A config pose {translation_m, rotation_uthetadeg} as a 4x4 matrix."""
    if not isinstance(value, dict):
        return None
    from vservo.servo.pose_setting import Pose

    return Pose(tuple(value["translation_m"]), tuple(value["rotation_uthetadeg"])).matrix()


def run_title(recording: Recording) -> str:
    """`LAW: converged (MESSAGE)` or `LAW: did not converge (REASON: MESSAGE)`, from the run's summary,
    else its last recorded stop; one line of at most MAX_TITLE characters."""
    law = config_value(recording, "law", "name")
    summary = recording.first(ch.SUMMARY)
    if isinstance(summary, dict) and summary.get("stop_reason"):
        law = law or summary.get("law")
        label, message = str(summary["stop_reason"]), summary.get("stop_message")
    else:
        stops = [s for s in recording.values(ch.STOP) if isinstance(s, dict) and s.get("reason")]
        label, message = (str(stops[-1]["reason"]), stops[-1].get("message")) if stops else (None, None)
    law = law or "unknown law"
    if label is None:
        title = f"{law}: no stop recorded (the recording ends mid-run)"
    elif label == "converged":
        title = f"{law}: converged" + (f" ({message})" if message else "")
    else:
        title = f"{law}: did not converge ({label}" + (f": {message})" if message else ")")
    return title if len(title) <= MAX_TITLE else title[:MAX_TITLE - 1] + "…"


@dataclass
class Scene:
    """The run in the base frame B (m): camera origins (N, 3); the target's marker outlines (K, 4, 3) and
    pose X_BT (None: unknown) and where it came from; the goal camera pose X_BD (None: unknown)."""

    camera_path: Array
    X_BT: Array | None
    target_source: str
    outlines: Array
    X_BD: Array | None
    # a fixed camera: its pose (camera_path is then the tool marker's path, X_BT the marker's last pose
    # and X_BD the goal marker pose)
    X_BC: Array | None = None


def _X_PC(recording: Recording) -> Array:
    """The camera in the frame the robot state reports (its TCP): X_EP⁻¹ · X_EC."""
    from vservo.daemon.app.recording import recorded_tcp_offset

    calibrations = recording.values(ch.CALIBRATION)
    found = [c["X_EC"] for c in calibrations if isinstance(c, dict) and c.get("X_EC") is not None]
    X_EC = np.asarray(found[-1], dtype=float) if found else np.eye(4)
    X_EP = recorded_tcp_offset(calibrations)
    return X_EC if X_EP is None else inv(X_EP) @ X_EC


def _outlines_T(recording: Recording) -> Array:
    """(K, 4, 3) the servoed markers' corners in T: a board's every marker, else the one tag."""
    if isinstance(config_value(recording, "target", "board"), dict):
        from vservo.daemon.app.cell import target_board
        from vservo.daemon.app.replay import recorded_config

        try:
            board = target_board(recorded_config(recording))
        except VservoError:
            board = None
        if board is not None:
            return board.corners_T().reshape(-1, 4, 3)
    size = config_value(recording, "target", "tag_size_m")
    return tag_corners_T(float(size))[None] if isinstance(size, (int, float)) else np.zeros((0, 4, 3))


def _fixed_scene(recording: Recording, calibration: dict) -> Scene:
    """A fixed camera's run: the camera at X_BC, the tool's marker along X_BP · X_EP⁻¹ · X_EM, its last
    estimate X_BC · X_CM, and the goal marker pose X_BC · X_CM* (the recorded goal's X_DT)."""
    from vservo.daemon.app.recording import recorded_tcp_offset

    X_BC, X_EM = (np.asarray(calibration[k], dtype=float) for k in ("X_BC", "X_EM"))
    X_EP = recorded_tcp_offset(recording.values(ch.CALIBRATION))
    X_PM = X_EM if X_EP is None else inv(X_EP) @ X_EM
    path = np.array([(s.X_BE @ X_PM)[:3, 3] for s in recording.values(ch.ROBOT_STATE)]).reshape(-1, 3)
    X_BM, source = None, "not recorded"
    for target in reversed(recording.values(ch.TARGET_POSE)):
        if isinstance(target, dict) and target.get("X_CT") is not None:
            X_BM, source = X_BC @ np.asarray(target["X_CT"], dtype=float), "estimated"
            break
    goal = recording.first(ch.GOAL)
    X_BD = X_BC @ np.asarray(goal.X_DT, dtype=float) if getattr(goal, "X_DT", None) is not None else None
    outlines = _outlines_T(recording)
    outlines = outlines @ X_BM[:3, :3].T + X_BM[:3, 3] if X_BM is not None else np.zeros((0, 4, 3))
    return Scene(path, X_BM, source, outlines, X_BD, X_BC)


def run_scene(recording: Recording) -> Scene:
    fixed = [c for c in recording.values(ch.CALIBRATION) if isinstance(c, dict) and c.get("X_BC") is not None]
    if fixed:
        return _fixed_scene(recording, fixed[-1])
    X_PC = _X_PC(recording)
    states = recording.values(ch.ROBOT_STATE)
    path = np.array([(s.X_BE @ X_PC)[:3, 3] for s in states]).reshape(-1, 3)
    X_BT, source = None, "not recorded"
    for tick in reversed(recording.ticks()):
        state, target = tick.get(ch.ROBOT_STATE), tick.get(ch.TARGET_POSE)
        if state is not None and isinstance(target, dict) and target.get("X_CT") is not None:
            X_BT, source = state.X_BE @ X_PC @ np.asarray(target["X_CT"], dtype=float), "estimated"
            break
    if X_BT is None and (truth := _pose(config_value(recording, "sim", "target_in_base"))) is not None:
        X_BT, source = truth, "sim.target_in_base"
    goal = recording.first(ch.GOAL)
    X_TD = inv(np.asarray(goal.X_DT, dtype=float)) if getattr(goal, "X_DT", None) is not None else \
        _pose(config_value(recording, "goal", "camera_in_target"))
    outlines = _outlines_T(recording)
    if X_BT is not None:
        outlines = outlines @ X_BT[:3, :3].T + X_BT[:3, 3]
    X_BD = X_BT @ X_TD if X_BT is not None and X_TD is not None else None
    return Scene(path, X_BT, source, outlines if X_BT is not None else np.zeros((0, 4, 3)), X_BD)
