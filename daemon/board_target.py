"""A board target in the control tick (daemon/pipeline.py): the goal of every board corner, and each
frame's view of the board: the corners of the markers that agree with its pose (drivers/board_pose.py),
their depths, and the goal's matching subset, so that the law compares like with like."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vservo.drivers.board_pose import fit_board
from vservo.drivers.interfaces import Detections, Frame
from vservo.servo.camera import PinholeCamera
from vservo.servo.estimation import depths_from_model, depths_measured_else_model
from vservo.servo.laws.base import Goal, Observation, goal_from_points
from vservo.servo.target import Board

Array = np.ndarray


def goal_from_board(camera: PinholeCamera, X_DT: Array, board: Board) -> Goal:
    """The desired view of every corner of the board (4 per marker, board order) from D."""
    return goal_from_points(camera, X_DT, board.corners_T())


def goal_subset(goal: Goal, rows: Array) -> Goal:
    """The goal's points (and depths) at `rows`: the desired view of the markers seen now."""
    depths = None if goal.depths_m is None else goal.depths_m[rows]
    return Goal(points_px=goal.points_px[rows], depths_m=depths, X_DT=goal.X_DT)


@dataclass
class BoardView:
    used: tuple[int, ...]  # ids of the markers servoed on
    rejected: tuple[int, ...]  # ids seen but disagreeing with the board's pose
    observation: Observation | None = None  # None when no marker of the board was usable
    goal: Goal | None = None


def view_board(frame: Frame, detections: Detections, board: Board, goal: Goal,
               max_reprojection_px: float, depth_map: bool = True) -> BoardView:
    """The used markers' corners with depths from the board pose (or, with `depth_map`, the depth image
    where it has data), and the goal's matching subset."""
    fit = fit_board(detections, board, frame.camera, max_reprojection_px)
    if fit is None:
        return BoardView((), ())
    used, rejected = tuple(board.ids[k] for k in fit.used), tuple(board.ids[k] for k in fit.rejected)
    if not fit.used:
        return BoardView(used, rejected)
    depths = depths_from_model(fit.X_CT, fit.points_T)
    if depth_map and frame.depth_m is not None:
        depths = depths_measured_else_model(frame.depth_m, fit.points_px, depths)
    observation = Observation(points_px=fit.points_px, camera=frame.camera, depths_m=depths, X_CT=fit.X_CT,
                              t=frame.t_capture)
    return BoardView(used, rejected, observation, goal_subset(goal, fit.rows))
