"""One control tick, pure given its inputs and explicit state: frame + robot state -> twist for the arm.

frame -> detector -> observation (corners, depths from the tag pose) -> control law (V_C)
      -> camera twist to the speedL twist (V_B) -> safety filter -> command or stop reason.

The live loop (daemon/loop.py) and replay (vservo replay) both call `Pipeline.tick`, which is what makes a
replayed run reproduce the recorded commands bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from vservo.daemon.board_target import goal_from_board
from vservo.daemon.plan_worker import PlanRequest, PlanResult, PlanWorker, ProcessPlanWorker
from vservo.daemon.target_views import BoardView, Seen, StereoTagView, TagView, TargetView, Unusable
from vservo.drivers.interfaces import Detection, Detections, Detector, Frame, RobotState
from vservo.servo.camera import PinholeCamera
from vservo.servo.estimation import PoseSelector
from vservo.servo.laws.base import ControlLaw, Goal, LawOutput, Observation, goal_from_points
from vservo.servo.laws.planned import PlannedIBVS
from vservo.servo.linalg import all_finite
from vservo.servo.mount import fixed_camera_twist_to_speedl, speedl_to_fixed_camera_twist
from vservo.servo.planning.planner import PlanningError
from vservo.servo.safety.blockage import Blockage, BlockageMonitor
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.safety.status import SafetyStatus
from vservo.servo.safety.watchdogs import FrameAge, FrameInterval, TargetLoss
from vservo.servo.se3 import adjoint, inv, rotate_twist
from vservo.servo.stop_reason import StopCode, StopReason
from vservo.servo.target import Board, tag_corners_T

Array = np.ndarray
ZERO_TWIST = np.zeros(6)


class SafetyResultLike(Protocol):
    V_B: Array
    stop: bool
    status: SafetyStatus
    message: str
    reasons: tuple[SafetyStatus, ...]
    condition: float
    collision: str  # the pair the collision stage slowed or stopped for
    pair: tuple[str, str] | None  # its two shapes


class SafetyFilterLike(Protocol):
    limits: SafetyLimits

    def apply(self, V_B: Array, robot_state: RobotState, now: float) -> SafetyResultLike: ...

    def reset(self) -> None: ...


def camera_twist_to_speedl(V_C: Array, X_BE: Array, X_EC: Array, Ad_EC: Array | None = None) -> Array:
    """Camera twist (v, ω) in C at C's origin -> speedL twist: velocity of the TCP point and angular
    velocity, both in base-frame components. V_E = Ad(X_EC) V_C, then rotate into B. (`Ad_EC`:
    adjoint(X_EC) when the caller has it already.)"""
    V_E = (adjoint(X_EC) if Ad_EC is None else Ad_EC) @ np.asarray(V_C, dtype=float)
    return rotate_twist(X_BE[:3, :3], V_E)


def speedl_to_camera_twist(V_B: Array, X_BE: Array, X_EC: Array, Ad_CE: Array | None = None) -> Array:
    """The inverse of camera_twist_to_speedl: the camera twist in C that a speedL twist V_B makes.
    (`Ad_CE`: adjoint(inv(X_EC)) when the caller has it already.)"""
    V_E = rotate_twist(np.asarray(X_BE, dtype=float)[:3, :3].T, np.asarray(V_B, dtype=float))
    return (adjoint(inv(X_EC)) if Ad_CE is None else Ad_CE) @ V_E


class _HandEye:
    """What the pipeline derives from the settings' X_EC (X_BC for a fixed camera) and tag size every
    tick, recomputed only when their numbers change: Ad(X_EC), Ad(X_EC⁻¹) (Ad(X_BC), Ad(X_BC⁻¹)) and the
    tag's corners in T."""

    def __init__(self) -> None:
        self._key: tuple[bytes, float] | None = None

    def get(self, settings: PipelineSettings) -> _HandEye:
        X = np.asarray(settings.X_EC if settings.X_BC is None else settings.X_BC, dtype=float)
        key = (X.tobytes(), float(settings.tag_size_m))
        if key != self._key:
            self.Ad_EC, self.Ad_CE = adjoint(X), adjoint(inv(X))
            self.corners_T = tag_corners_T(settings.tag_size_m)
            self._key = key
        return self

    def to_speedl(self, settings: PipelineSettings, V_C: Array, X_BE: Array) -> Array:
        """The law's camera twist as the speedL twist of the TCP at X_BE, for the camera's mount
        (servo/mount.py)."""
        me = self.get(settings)
        if settings.X_BC is None:
            return camera_twist_to_speedl(V_C, X_BE, settings.X_EC, me.Ad_EC)
        return fixed_camera_twist_to_speedl(V_C, X_BE, settings.X_BC, me.Ad_EC)

    def to_camera(self, settings: PipelineSettings, V_B: Array, X_BE: Array) -> Array:
        """The camera twist a speedL twist amounts to (the inverse of to_speedl)."""
        me = self.get(settings)
        if settings.X_BC is None:
            return speedl_to_camera_twist(V_B, X_BE, settings.X_EC, me.Ad_CE)
        return speedl_to_fixed_camera_twist(V_B, X_BE, settings.X_BC, me.Ad_CE)


def goal_from_pose(camera: PinholeCamera, X_DT: Array, tag_size_m: float) -> Goal:
    """Desired corners, depths and target pose as seen from the desired camera pose D."""
    return goal_from_points(camera, X_DT, tag_corners_T(tag_size_m))


def depth_all_nan(depth_m: Array, points_px: Array, window: int = 2) -> bool:
    """True when every pixel of the (2w+1)² window around every point is NaN."""
    D = np.asarray(depth_m, dtype=float)
    h, w = D.shape
    for u, v in np.rint(np.asarray(points_px, dtype=float)).astype(int):
        patch = D[max(v - window, 0):min(v + window + 1, h), max(u - window, 0):min(u + window + 1, w)]
        if patch.size and not np.all(np.isnan(patch)):
            return False
    return True


def observation_finite(obs: Observation) -> bool:
    """Every number the law would read is finite (NaN depths reached pinv)."""
    parts = [obs.points_px] + [a for a in (obs.depths_m, obs.X_CT) if a is not None]
    parts += [obs.stereo.points_px] if obs.stereo is not None else []
    return all(all_finite(np.asarray(a, dtype=float)) for a in parts)


@dataclass
class TickResult:
    detections: Detections
    tag: Detection | None
    observation: Observation | None
    law_output: LawOutput | None
    V_B_raw: Array  # twist asked by the control law, in speedL form
    V_B_cmd: Array  # twist after the safety filter (what is sent)
    error_px: float  # RMS corner error, NaN when the tag is not seen
    converged: bool = False
    stop_reason: StopReason | None = None  # set when the arm must stop now
    hold: StopReason | None = None  # why the twist is zero while the run goes on (a lost tag, a late frame)
    safety_status: SafetyStatus | None = None  # the safety filter's, on the ticks it filtered
    diagnostics: dict[str, float] = field(default_factory=dict)
    # a board target (PipelineSettings.board): the ids of the markers servoed on, and of those seen but
    # rejected as outliers of the board pose (both empty for a single tag)
    markers_used: tuple[int, ...] = ()
    markers_rejected: tuple[int, ...] = ()
    # the safety filter has held the twist down for a while (servo/safety/blockage.py), None otherwise
    blockage: Blockage | None = None
    # a law that plans: "requested" (this tick's view went to the planner), "switched" (the plan arrived
    # and is tracked from this tick on) or "refused" (it could not be made); recorded for replay
    plan_event: str | None = None
    plan: PlanResult | None = None  # on the "switched" tick: the plan and its recording, from the worker

    @property
    def frame_late(self) -> bool:
        """The frame came too late to be looked at (the arm holds; FrameAge, FrameInterval)."""
        return self.hold is not None and self.hold.code in (StopCode.FRAME_STALE, StopCode.FRAME_INTERVAL)


@dataclass
class PipelineSettings:
    tag_id: int
    tag_size_m: float
    X_EC: Array
    X_TD: Array  # desired camera pose in the target frame
    converge_px: float
    converge_frames: int
    tag_lost_timeout_s: float
    # a tag whose best IPPE fit misses its corners by more than this (RMS px) is an outlier (a corner that
    # jumped, a wrong decode) and is not servoed on; a clean detection fits within ~0.3 px
    max_reprojection_px: float = 4.0
    # a frame older than max_frame_age_s when ticked, or arriving more than max_frame_interval_s after the
    # previous one, is late: the arm holds (zero twist) and late_ticks_to_stop late ticks in a row end the
    # run. Decided from the frame's capture time and the tick time only, so replay decides the same.
    max_frame_age_s: float = float("inf")
    max_frame_interval_s: float = float("inf")
    late_ticks_to_stop: int = 3
    # a rigid board of markers instead of the one tag (tag_id is then unused): servo on the corners of the
    # markers that agree with the board's pose while at least min_markers of them are seen
    board: Board | None = None
    min_markers: int = 1
    # per-corner depth (config camera.depth_source): "tag-pose", "depth-map" (the depth image where valid,
    # else the tag pose) or "stereo" (triangulated from Frame.right, the pose fitted to those points)
    depth_source: str = "depth-map"
    stereo_noise_px: tuple[float, float] = (0.3, 0.3)  # corner noise σ (u, v) for the covariance
    # a fixed camera (servo/mount.py): its pose X_BC in the base; the target (tag_id, board) is then the
    # tool's marker and X_TD the camera's pose in the desired marker frame; None: the camera on the flange
    X_BC: Array | None = None
    # the relative task: the part's marker and the desired tool-marker pose in its frame, X_PM*; the goal
    # of each tick is then the tool's marker at X_CP · X_PM*, X_CP the part's pose in that frame
    part_tag_id: int | None = None
    X_PM: Array | None = None


class Pipeline:
    """Detector + target view (one tag, a stereo pair, a board: daemon/target_views.py) + control law +
    frame change + safety filter."""

    def __init__(self, detector: Detector, law: ControlLaw, safety: SafetyFilterLike,
                 settings: PipelineSettings, right_detector: Detector | None = None,
                 on_command: Callable[[Array], object] | None = None,
                 plan_worker: PlanWorker | None = None) -> None:
        self.detector = detector
        # told the camera twist each tick commands (zero on a hold): the ROI tracker predicts the next
        # window from it (drivers/tag_roi.py RoiTagDetector.note_twist)
        self.on_command = on_command
        self.law = law
        self.safety = safety
        self.settings = settings
        self._frame_age = FrameAge(settings.max_frame_age_s)
        self._frame_interval = FrameInterval(settings.max_frame_interval_s)
        self._target_loss = TargetLoss(settings.tag_lost_timeout_s)
        self._hand_eye = _HandEye()
        self._blockage = BlockageMonitor(safety.limits)
        corners_T = lambda s: self._hand_eye.get(s).corners_T  # noqa: E731
        selector = PoseSelector()
        self._tag = TagView(corners_T, selector)
        # detects the tag in a stereo frame's right view (default: the same, stateless, detector)
        self._stereo = StereoTagView(corners_T, selector, right_detector or detector)
        self._board = BoardView()
        self._part_pose = PoseSelector()  # the relative task's part marker
        # where a law that plans has its plans made: given (the cell's, replay's), or a process of its own
        self._own_worker = plan_worker is None and self.plans_ahead
        self.plan_worker: PlanWorker | None = ProcessPlanWorker() if self._own_worker else plan_worker
        self.reset()

    def close(self) -> None:
        """Stops the plan worker the pipeline started itself (never one it was given)."""
        if self._own_worker and self.plan_worker is not None:
            self.plan_worker.close()

    def reset(self) -> None:
        self._plan_pending_since: float | None = None  # the capture time of the view being planned from
        if self.plan_worker is not None:
            self.plan_worker.cancel()
        self.law.reset()
        self.safety.reset()
        self._goal: Goal | None = None
        self._goal_camera: PinholeCamera | None = None
        for view in (self._tag, self._stereo, self._board):
            view.reset()
        self._part_pose.reset()
        self._part_goal: tuple[tuple, Goal] | None = None  # the relative task's (camera, X_CP) and goal
        self._target_loss.reset()
        self._frame_interval.reset()
        self._below_threshold = 0
        self._late_ticks = 0
        self._blockage.reset()

    def target_view(self, frame: Frame) -> TargetView:
        """The view of this frame's target: the board, the tag in a stereo pair, or the tag."""
        if self.settings.board is not None:
            return self._board
        return self._stereo if frame.right is not None else self._tag

    def _lateness(self, frame: Frame, now: float, detections: Detections) -> TickResult | None:
        """A hold (or, after late_ticks_to_stop in a row, a stop) when the frame is late."""
        gap = self._frame_interval.check(frame.t_capture)  # every frame moves the interval rule on
        why = self._frame_age.check(frame.t_capture, now) or gap
        if why is None:
            self._late_ticks = 0
            return None
        self._late_ticks += 1
        self._below_threshold = 0
        self.safety.reset()
        return TickResult(detections, None, None, None, ZERO_TWIST.copy(), ZERO_TWIST.copy(), float("nan"),
                          stop_reason=why if self._late_ticks >= self.settings.late_ticks_to_stop else None,
                          hold=why)

    def goal(self, camera: PinholeCamera) -> Goal:
        if self._goal is None or camera != self._goal_camera:
            board = self.settings.board
            self._goal = (goal_from_pose(camera, inv(self.settings.X_TD), self.settings.tag_size_m)
                          if board is None else goal_from_board(camera, inv(self.settings.X_TD), board))
            self._goal_camera = camera
        return self._goal

    def tick_goal(self, camera: PinholeCamera, detections: Detections) -> Goal | Unusable:
        """This tick's goal: the configured one, or in the relative task the tool's marker at X_CP · X_PM*
        from this frame's view of the part (Unusable when the part's marker is not seen or is an outlier)."""
        s = self.settings
        if s.part_tag_id is None or s.X_PM is None:
            return self.goal(camera)
        part = detections.find(s.part_tag_id)
        if part is None or not part.poses_CT:
            return Unusable(StopCode.TAG_LOST, "the part's marker not seen")
        errors = part.reprojection_errors_px
        if errors and not (all_finite(np.asarray(errors, dtype=float))
                           and min(errors) <= s.max_reprojection_px):
            return Unusable(StopCode.DETECTION_OUTLIER, "the part's marker rejected as an outlier")
        X_CP = self._part_pose.choose(part.poses_CT, errors)
        key = (camera, X_CP.tobytes())
        if self._part_goal is None or key != self._part_goal[0]:  # the same Goal while the view holds still
            self._part_goal = (key, goal_from_pose(camera, X_CP @ s.X_PM, s.tag_size_m))
        return self._part_goal[1]

    def recorded_goal(self, camera: PinholeCamera) -> Goal | None:
        """The goal the recorder writes: the configured one, or the relative task's latest (None before
        the part was first seen)."""
        if self.settings.part_tag_id is None or self.settings.X_PM is None:
            return self.goal(camera)
        return None if self._part_goal is None else self._part_goal[1]

    @property
    def plans_ahead(self) -> bool:
        """The law plans its path before it moves (the planner of 002, servo/laws/planned.py)."""
        return isinstance(self.law, PlannedIBVS)

    def _plan(self, frame: Frame, detections: Detections, seen: Seen) -> TickResult | None:
        """For a law that plans: the hold while its plan is being made (in the worker, from the view of
        the tick that asked), and on the tick it arrives (switched in there, its clock starting at this
        frame: the loop records the plan while the arm is at rest, and the law tracks it from the next
        tick); the stop when it is refused; None when the law steps on this tick. Nothing moves without a
        plan."""
        law, worker = self.law, self.plan_worker
        assert isinstance(law, PlannedIBVS) and worker is not None
        event = None
        if self._plan_pending_since is None:
            try:
                due = law.plan_due(seen.observation, seen.goal)
            except PlanningError as exc:  # re-planned max_replans times: the run ends here
                return self._plan_stop(detections, seen, exc, None)
            if not due:
                return None
            worker.submit(PlanRequest(law, replace(seen.observation), seen.goal))
            self._plan_pending_since, event = frame.t_capture, "requested"
        else:
            result = worker.poll(frame.seq)
            if result is not None:
                self._plan_pending_since = None
                if result.refusal is not None:
                    return self._plan_stop(detections, seen, result.refusal, "refused")
                law.install(result.plan, seen.observation.t)
                return replace(self._hold_for_plan(detections, seen, "switched", 0.0), plan=result)
        waited = frame.t_capture - self._plan_pending_since
        return self._hold_for_plan(detections, seen, event, waited)

    def _hold_for_plan(self, detections: Detections, seen: Seen, event: str | None, waited: float
                       ) -> TickResult:
        self._below_threshold = 0
        self.safety.reset()  # the zero twist bypasses the filter: its memory restarts at rest
        what = "the plan arrived: tracking it from the next tick" if event == "switched" else (
            f"holding for the plan (asked {waited:.2f} s ago)")
        return TickResult(detections, seen.tag, seen.observation, None, ZERO_TWIST.copy(), ZERO_TWIST.copy(),
                          self.law.pixel_error(seen.observation, seen.goal),
                          hold=StopReason(StopCode.PLAN_PENDING, what), plan_event=event)

    def _plan_stop(self, detections: Detections, seen: Seen, exc: PlanningError, event: str | None
                   ) -> TickResult:
        self.safety.reset()
        return TickResult(detections, seen.tag, seen.observation, None, ZERO_TWIST.copy(), ZERO_TWIST.copy(),
                          float("nan"), stop_reason=exc.stop_reason, plan_event=event)

    def tick(self, frame: Frame, robot_state: RobotState, now: float) -> TickResult:
        result = self._tick(frame, robot_state, now)
        if self.on_command is not None:
            self.on_command(self._hand_eye.to_camera(self.settings, result.V_B_cmd, robot_state.X_BE))
        return result

    def _tick(self, frame: Frame, robot_state: RobotState, now: float) -> TickResult:
        detections = self.detector.detect(frame)
        late = self._lateness(frame, now, detections)
        if late is not None:
            return late
        goal = self.tick_goal(frame.camera, detections)
        if isinstance(goal, Unusable):
            return self._held(detections, goal.code, goal.what)
        seen = self.target_view(frame).view(frame, detections, goal, self.settings)
        if isinstance(seen, Unusable):
            return self._held(detections, seen.code, seen.what, seen.markers_rejected)
        observation = seen.observation
        if not observation_finite(observation):  # NaN/inf corners, depths or pose never reach the law
            return self._held(detections, StopCode.DETECTION_OUTLIER, "non-finite corners, depths or pose")
        observation.q = robot_state.q  # for laws that plan in joint space (`planned`)
        if frame.depth_m is not None and depth_all_nan(frame.depth_m, observation.points_px):
            # 0 means "no stereo match" (fall back to the tag pose); NaN at every corner means the depth
            # stream itself broke (drivers deliver uint16 mm): hold instead of servoing on a guess
            return self._held(detections, StopCode.DEPTH_INVALID, "no valid depth")
        self._target_loss.seen(frame.t_capture)
        planning = self._plan(frame, detections, seen) if self.plans_ahead else None
        if planning is not None:
            return planning
        out = self.law.step(observation, seen.goal)
        V_B_raw = self._hand_eye.to_speedl(self.settings, out.V_C, robot_state.X_BE)
        result = TickResult(detections, seen.tag, observation, out, V_B_raw, ZERO_TWIST.copy(), out.error_px,
                            diagnostics=out.diagnostics, markers_used=seen.markers_used,
                            markers_rejected=seen.markers_rejected)
        if not all_finite(V_B_raw):
            result.stop_reason = StopReason(StopCode.NAN_COMMAND, "non-finite twist from the law")
            return result
        self._below_threshold = self._below_threshold + 1 if out.error_px < self.settings.converge_px else 0
        if self._below_threshold >= self.settings.converge_frames:
            result.converged = True
            return result
        safe = self.safety.apply(V_B_raw, robot_state, now)
        result.V_B_cmd = np.asarray(safe.V_B, dtype=float)
        result.safety_status = safe.status
        if safe.stop:
            result.stop_reason = StopReason.from_safety(safe.status, safe.message, safe.pair)
        else:
            self._blockage.update(now, V_B_raw, result.V_B_cmd, safe.reasons, robot_state.q,
                                  robot_state.X_BE[:3, 3], safe.condition, safe.collision)
        result.blockage = self._blockage.current
        return result

    def _held(self, detections: Detections, code: StopCode, what: str,
              markers_rejected: tuple[int, ...] = ()) -> TickResult:
        """Hold still (a zero twist: speedStop) while the target is briefly unusable; stop for good with
        `code` after the timeout (TargetLoss). The zero twist bypasses the filter, so its memory restarts
        at rest."""
        self._below_threshold = 0
        self.safety.reset()
        stop = self._target_loss.check(detections.t_capture, code, what)
        return TickResult(detections, None, None, None, ZERO_TWIST.copy(), ZERO_TWIST.copy(), float("nan"),
                          stop_reason=stop, hold=StopReason(code, what), markers_rejected=markers_rejected)
