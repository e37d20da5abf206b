"""What one frame shows of the target, per kind of target: one tag (`TagView`), one tag in a stereo pair
(`StereoTagView`), a board of markers (`BoardView`). Each turns a frame's detections into the
observation the law servoes on and the goal it is compared with (`Seen`), or says why the frame cannot
be used (`Unusable`: the pipeline holds the arm with that code). The seam the pipeline
(daemon/pipeline.py) ticks every kind through, as the laws share theirs."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from vservo.daemon.board_target import view_board
from vservo.drivers.interfaces import Detection, Detections, Detector, Frame
from vservo.servo.errors import InputError
from vservo.servo.estimation import PoseSelector, depths_from_model, depths_measured_else_model
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.stereo import (
    StereoView,
    check_match,
    epipolar_band,
    fit_pose,
    rectified_baseline,
    triangulate,
)
from vservo.servo.stop_reason import StopCode

if TYPE_CHECKING:
    from vservo.daemon.pipeline import PipelineSettings

Array = np.ndarray


@dataclass
class Seen:
    """The target in this frame: the observation and the goal it is compared with (for a board, the
    goal's subset of the markers used), the tag's detection (one tag), the board's markers used and
    rejected as outliers (a board)."""

    observation: Observation
    goal: Goal
    tag: Detection | None = None
    markers_used: tuple[int, ...] = ()
    markers_rejected: tuple[int, ...] = ()


@dataclass
class Unusable:
    """Why this frame's view of the target cannot be servoed on: the hold's code and its one line."""

    code: StopCode
    what: str
    markers_rejected: tuple[int, ...] = ()


class TargetView(Protocol):
    def view(self, frame: Frame, detections: Detections, goal: Goal, settings: PipelineSettings
             ) -> Seen | Unusable: ...

    def reset(self) -> None: ...


def right_search_view(frame: Frame, left: Detection | None) -> tuple[Frame, Array]:
    """Where to look for the tag in the right view, and that window's offset (u0, v0): in a rectified
    pair only the epipolar band of the left corners (servo/stereo.py), else the whole right image."""
    r = frame.right
    try:
        rectified_baseline(frame.X_RL, frame.camera, r.camera)
    except InputError:
        left = None
    if left is None:
        return r, np.zeros(2)
    u0, u1, v0, v1 = epipolar_band(left.corners, r.camera.width, r.camera.height)
    cam = replace(r.camera, cx=r.camera.cx - u0, cy=r.camera.cy - v0, width=u1 - u0, height=v1 - v0)
    window = replace(r, image=r.image[v0:v1, u0:u1], camera=cam, right=None, X_RL=None)
    return window, np.array([u0, v0], dtype=float)


class TagView:
    """One tag: its corners, its pose (one IPPE solution, chosen consistently over time) and per-corner
    depths, from the depth image where it has data, else from the tag pose."""

    def __init__(self, corners_T: CornersOf, pose_selector: PoseSelector) -> None:
        self._corners_T = corners_T
        self._pose_selector = pose_selector  # shared with the stereo view of the same tag

    def reset(self) -> None:
        self._pose_selector.reset()

    def view(self, frame: Frame, detections: Detections, goal: Goal, settings: PipelineSettings
             ) -> Seen | Unusable:
        tag = detections.find(settings.tag_id)
        if tag is None:
            return Unusable(StopCode.TAG_LOST, "tag not seen")
        errors = tag.reprojection_errors_px
        if errors and not (all(math.isfinite(e) for e in errors)
                           and min(errors) <= settings.max_reprojection_px):
            return Unusable(StopCode.DETECTION_OUTLIER, "tag corners rejected as an outlier")
        return self._seen(frame, tag, goal, settings)

    def _seen(self, frame: Frame, tag: Detection, goal: Goal, settings: PipelineSettings) -> Seen | Unusable:
        return Seen(self.observe(frame, tag, settings), goal, tag)

    def observe(self, frame: Frame, tag: Detection, settings: PipelineSettings,
                stereo: StereoView | None = None) -> Observation:
        """The tag's observation; with a stereo match and depth_source "stereo", the corners
        triangulated from the two views and the pose fitted to them (InputError: the match is
        rejected)."""
        X_CT = self._pose_selector.choose(tag.poses_CT, tag.reprojection_errors_px) if tag.poses_CT else None
        depths = None
        corners_T = self._corners_T(settings)
        if X_CT is not None:
            depths = depths_from_model(X_CT, corners_T)
        if frame.depth_m is not None and settings.depth_source == "depth-map":
            depths = depths_measured_else_model(frame.depth_m, tag.corners, depths)
        if stereo is not None:
            check_match(tag.corners, stereo, frame.camera)  # InputError: the tick rejects the match
        if stereo is not None and settings.depth_source == "stereo":
            P, _ = triangulate(tag.corners, frame.camera, stereo.points_px, stereo.camera, stereo.X_RL,
                               settings.stereo_noise_px)
            depths, X_CT = P[:, 2], fit_pose(corners_T, P)
        return Observation(points_px=np.asarray(tag.corners, dtype=float), camera=frame.camera,
                           depths_m=depths, X_CT=X_CT, t=frame.t_capture, stereo=stereo)


class StereoTagView(TagView):
    """One tag in a stereo pair (Frame.right): the left view's tag matched in the right view by id and
    corner order, searched in the left corners' epipolar band; never a mono guess when the right view
    misses it (001 Sec. 4.2)."""

    def __init__(self, corners_T: CornersOf, pose_selector: PoseSelector, right_detector: Detector) -> None:
        super().__init__(corners_T, pose_selector)
        self.right_detector = right_detector

    def right_view(self, frame: Frame, left: Detection | None, settings: PipelineSettings
                   ) -> StereoView | None:
        """The tag in the right view (both detections give OpenCV's corner order), or None when the
        frame is mono or the right view misses it."""
        if frame.right is None or frame.X_RL is None:
            return None
        window, offset = right_search_view(frame, left)
        right = self.right_detector.detect(window).find(settings.tag_id)
        if right is None:
            return None
        return StereoView(np.asarray(right.corners, dtype=float) + offset, frame.right.camera, frame.X_RL)

    def _seen(self, frame: Frame, tag: Detection, goal: Goal, settings: PipelineSettings) -> Seen | Unusable:
        stereo = self.right_view(frame, tag, settings)
        if stereo is None:
            return Unusable(StopCode.TAG_LOST, "tag not seen in the right view")
        try:
            return Seen(self.observe(frame, tag, settings, stereo), goal, tag)
        except InputError:  # a right-view match that triangulates behind the camera
            return Unusable(StopCode.DETECTION_OUTLIER, "stereo match rejected")


class BoardView:
    """A board of markers: the corners of the markers that agree with the board's pose, while at least
    `min_markers` of them are seen, and the goal's matching subset (daemon/board_target.py)."""

    def reset(self) -> None:
        pass

    def view(self, frame: Frame, detections: Detections, goal: Goal, settings: PipelineSettings
             ) -> Seen | Unusable:
        board = settings.board
        assert board is not None
        found = view_board(frame, detections, board, goal, settings.max_reprojection_px,
                           settings.depth_source == "depth-map")
        used, rejected = found.used, found.rejected
        if len(used) < settings.min_markers or found.observation is None or found.goal is None:
            code = StopCode.DETECTION_OUTLIER if len(used) + len(rejected) >= settings.min_markers \
                else StopCode.TAG_LOST
            what = (f"{len(used)} of the board's {len(board)} markers usable (rejected: {list(rejected)}), "
                    f"fewer than min_markers {settings.min_markers}")
            return Unusable(code, what, rejected)
        return Seen(found.observation, found.goal, None, used, rejected)


class CornersOf(Protocol):
    def __call__(self, settings: PipelineSettings) -> Array: ...
