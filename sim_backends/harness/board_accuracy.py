"""Pose accuracy of a board against one tag on rendered frames: the same random views, the
same sensor noise, the real detector; one tag's pose from its best IPPE solution, the board's from one
PnP over all its markers (drivers/board_pose.py). Errors against the renderer's ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.drivers.board_pose import fit_board
from vservo.servo.se3 import exp_so3, make_pose, pose_distance
from vservo.servo.target import Board
from vservo.sim_backends import ur5e_mjcf
from vservo.sim_backends.sim_camera import SettableJoints, SimCamera


@dataclass
class AccuracyRow:
    target: str
    frames: int  # views where the target was found
    median_translation_mm: float
    median_rotation_deg: float


def random_views(n: int, distance_m: float, rng: np.random.Generator) -> list[np.ndarray]:
    """Target poses X_CT at `distance_m` along the optical axis (± 2 cm across it), tilted up to 30°,
    any in-plane angle."""
    views = []
    for _ in range(n):
        tilt = np.deg2rad(rng.uniform(-30, 30, 2))
        spin = exp_so3([0, 0, rng.uniform(-np.pi, np.pi)])
        R = np.diag([1.0, -1.0, -1.0]) @ exp_so3([tilt[0], tilt[1], 0]) @ spin
        views.append(make_pose(R, [*rng.uniform(-0.02, 0.02, 2), distance_m]))
    return views


def _errors(camera: SimCamera, joints: SettableJoints, views: list[np.ndarray], estimate) -> np.ndarray:
    errors = []
    for X_CT in views:
        camera.set_tag_pose_from_camera(X_CT, joints.q)
        frame = camera.read(1.0)
        X_hat = estimate(frame)
        if X_hat is not None:
            dp, dtheta = pose_distance(camera.true_X_CT(joints.q), X_hat)
            errors.append((dp * 1e3, np.rad2deg(dtheta)))
    return np.array(errors).reshape(-1, 2)


def compare(frames: int = 40, distance_m: float = 0.5, marker_size_m: float = 0.045, gap_m: float = 0.01,
            noise_std: float = 3.0, seed: int = 0) -> list[AccuracyRow]:
    """Median pose errors of one tag (of the board's marker size) and of a 2x2 board of such markers,
    over the same `frames` random views at `distance_m`, with Gaussian noise of `noise_std` grey levels."""
    joints = SettableJoints(ur5e_mjcf.Q_VIEW)
    views = random_views(frames, distance_m, np.random.default_rng(seed))
    board = Board.grid(2, 2, marker_size_m, gap_m)
    rows = []
    tag_detector = ArucoTagDetector("36h11", tag_size_m=marker_size_m)

    def one_tag(frame):
        tag = tag_detector.detect(frame).find(0)
        return tag.poses_CT[0] if tag is not None and tag.poses_CT else None

    def whole_board(frame):
        fit = fit_board(tag_detector.detect(frame), board, frame.camera, max_reprojection_px=4.0)
        return fit.X_CT if fit is not None and len(fit.used) == len(board) else None

    for name, kw, estimate in (("one tag", {"tag_size_m": marker_size_m}, one_tag),
                               ("2x2 board", {"board": board}, whole_board)):
        camera = SimCamera(joints, rate_hz=1000.0, noise_std=noise_std, seed=seed, **kw)
        try:
            e = _errors(camera, joints, views, estimate)
        finally:
            camera.close()
        rows.append(AccuracyRow(name, len(e), float(np.median(e[:, 0])), float(np.median(e[:, 1]))))
    return rows
