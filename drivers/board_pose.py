"""The pose of a rigid board of markers (servo/target.py `Board`) from the markers a detector saw: one
PnP over the corners of every marker that agrees with the board, the others rejected as outliers.

Each seen marker's IPPE solutions X_CM (drivers/apriltag_cv.py) propose a board pose X_CT = X_CM · X_TM⁻¹;
the proposal that the most markers agree with (each marker's corners reprojected within
`max_reprojection_px` RMS; ties: the least summed error) wins, and Levenberg–Marquardt
(`cv2.solvePnPRefineLM`) refines it over the corners of those markers. A marker that still misses after
the refinement is dropped and the fit redone. A marker that disagrees with the board (a wrong decode, a
corner that jumped, a marker lying on top of another) is thus never trusted, whichever marker it is, as
long as more markers agree than disagree.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vservo.drivers.interfaces import Detection, Detections
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import inv, make_pose, transform_points
from vservo.servo.target import Board

Array = NDArray[np.float64]


@dataclass
class BoardFit:
    """The board pose X_CT and the markers it rests on. `used` and `rejected` are board positions;
    `points_px` (4k, 2) the used markers' corners, `points_T` (4k, 3) the same corners in T, `rows` their
    row indices in the board's full list of corners (4 per marker, in board order)."""

    X_CT: Array
    used: list[int]
    rejected: list[int]
    points_px: Array
    points_T: Array
    rows: Array
    error_px: float  # RMS reprojection error over the used corners


def _marker_errors(X_CT: Array, board: Board, seen: list[tuple[int, Detection]],
                   camera: PinholeCamera) -> Array:
    """RMS corner reprojection error (px) of each seen marker under the board pose X_CT."""
    errors = np.empty(len(seen))
    for i, (k, tag) in enumerate(seen):
        p_C = transform_points(X_CT, board.marker_corners_T(k))
        if np.any(p_C[:, 2] <= 0):
            errors[i] = np.inf
            continue
        d = camera.project(p_C) - np.asarray(tag.corners, dtype=float)
        errors[i] = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    return errors


def _refine(X_CT: Array, points_T: Array, points_px: Array, camera: PinholeCamera) -> Array:
    """Levenberg–Marquardt refinement of X_CT on all given corners (the one PnP)."""
    rvec = cv2.Rodrigues(X_CT[:3, :3])[0]
    tvec = X_CT[:3, 3].reshape(3, 1).copy()
    rvec, tvec = cv2.solvePnPRefineLM(points_T.reshape(-1, 1, 3), points_px.reshape(-1, 1, 2), camera.K,
                                      np.asarray(camera.dist, float), rvec, tvec)
    X = make_pose(cv2.Rodrigues(rvec)[0], np.asarray(tvec, float).ravel())
    return X if np.all(np.isfinite(X)) else X_CT


def fit_board(detections: Detections, board: Board, camera: PinholeCamera,
              max_reprojection_px: float) -> BoardFit | None:
    """The board pose from the seen markers that agree with it, or None when no marker of the board
    was seen with a pose."""
    seen = [(k, tag) for tag in detections.tags
            if (k := board.index(tag.tag_id)) is not None and tag.poses_CT]
    if not seen:
        return None
    best: tuple[tuple[int, float], Array] | None = None
    for k, tag in seen:
        for X_CM in tag.poses_CT:
            X_CT = X_CM @ inv(board.X_TM[k])
            errors = _marker_errors(X_CT, board, seen, camera)
            good = errors <= max_reprojection_px
            score = (int(np.count_nonzero(good)), -float(np.sum(errors[good])))
            if best is None or score > best[0]:
                best = (score, X_CT)
    assert best is not None
    X_CT = best[1]
    inliers = _marker_errors(X_CT, board, seen, camera) <= max_reprojection_px
    for _ in range(3):  # refine on the agreeing markers; drop any that misses the refined pose
        if not np.any(inliers):
            break
        used = [seen[i] for i in np.flatnonzero(inliers)]
        X_CT = _refine(X_CT, board.corners_T([k for k, _ in used]),
                       np.concatenate([np.asarray(t.corners, float) for _, t in used]), camera)
        again = inliers & (_marker_errors(X_CT, board, seen, camera) <= max_reprojection_px)
        if np.array_equal(again, inliers):
            break
        inliers = again
    used = sorted((seen[i] for i in np.flatnonzero(inliers)), key=lambda item: item[0])  # board order
    rejected = sorted(k for i, (k, _) in enumerate(seen) if not inliers[i])
    ks = [k for k, _ in used]
    points_px = np.concatenate([np.asarray(t.corners, float) for _, t in used]) if used else np.zeros((0, 2))
    points_T = board.corners_T(ks)
    rows = np.array([4 * k + c for k in ks for c in range(4)], dtype=int)
    if len(ks):
        d = camera.project(transform_points(X_CT, points_T)) - points_px
        error = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    else:
        error = float("nan")
    return BoardFit(X_CT, ks, rejected, points_px, points_T, rows, error)
