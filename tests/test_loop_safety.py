"""The loop's safety semantics without hardware (issue 4, items 1 and 3): the real Pipeline (real IBVS
law, real safety filter, real IPPE pose fit) and ServoLoop between a scripted detector, a clock-stamped
camera and a robot at the hardware boundary that records what it was told.

Checked: every way a run ends goes through the state machine with its reason and is recorded on the
STATE channel; holds send a zero twist (no blocking speedStop) and resume; the watchdogs (controller
timestamp frozen, loop overrun, late frames) and the pipeline's guards (corner outlier, NaN depth) stop
the arm for the right reason; the pipeline's decisions are a pure function of its inputs (replay)."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from vservo.daemon.command_channel import CommandChannel
from vservo.daemon.loop import LoopGuards, ServoLoop, end_state
from vservo.daemon.pipeline import Pipeline, PipelineSettings
from vservo.daemon.state_machine import State, StateMachine
from vservo.drivers.apriltag_cv import tag_poses_CT
from vservo.drivers.interfaces import Detection, Detections, Frame, RobotState
from vservo.drivers.recording import channels as ch
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import HardwareError
from vservo.servo.laws.registry import make_law
from vservo.servo.safety import SafetyFilter, SafetyLimits
from vservo.servo.se3 import inv, pose_from_rotvec, transform_points
from vservo.servo.stop_reason import StopCode, StopReason
from vservo.servo.target import tag_corners_T
from vservo.servo.ur5e import fk

CAM = PinholeCamera.from_fovy(320, 240, np.deg2rad(60.0))
TAG = 0.1
X_TD = pose_from_rotvec([0.0, 0.0, 0.3], np.deg2rad([180.0, 0.0, 0.0]))
X_EC = pose_from_rotvec([0.0, 0.05, 0.02], [0.0, 0.0, 0.0])
Q = np.array([0.0, -1.7, 1.9, -1.8, -1.57, 0.3])
RATE = 30.0


def corners_at(X_CT: np.ndarray) -> np.ndarray:
    return CAM.project(transform_points(X_CT, tag_corners_T(TAG)))


def detection(corners: np.ndarray) -> Detection:
    poses, errors = tag_poses_CT(corners, TAG, CAM)
    return Detection(0, corners, poses, errors)


OFFSET_X_CT = inv(X_TD) @ pose_from_rotvec([0.02, -0.01, 0.0], np.deg2rad([0.0, 0.0, 10.0]))


class ScriptedDetector:
    """Returns, frame after frame, the tag seen from an offset camera pose, or what `script(seq)` says:
    "missing", "outlier" (one corner 50 px off) or "slow" (detection takes `slow_s`)."""

    def __init__(self, script=lambda seq: "ok", slow_s: float = 0.0) -> None:
        self.script, self.slow_s = script, slow_s

    def detect(self, frame: Frame) -> Detections:
        what = self.script(frame.seq)
        if what == "slow":
            time.sleep(self.slow_s)
        corners = corners_at(OFFSET_X_CT)
        if what == "missing":
            return Detections(frame.seq, frame.t_capture, [])
        if what == "outlier":
            corners = corners.copy()
            corners[0, 0] += 50.0
        return Detections(frame.seq, frame.t_capture, [detection(corners)])


class ClockCamera:
    """Frames one period after the previous one was handed out (no catching up, as SimCamera's pacer),
    stamped with the host clock; `depth(seq)` may attach a depth image."""

    camera = CAM

    def __init__(self, depth=lambda seq: None) -> None:
        self.seq, self.depth, self._t_last = 0, depth, None

    def read(self, timeout: float) -> Frame:
        if self._t_last is not None:
            time.sleep(max(0.0, self._t_last + 1.0 / RATE - time.monotonic()))
        self._t_last = time.monotonic()
        seq, self.seq = self.seq, self.seq + 1
        return Frame(np.zeros((240, 320), np.uint8), time.monotonic(), seq, CAM, depth_m=self.depth(seq))

    def close(self) -> None:
        pass


class BoundaryRobot:
    """Reports a live controller (its timestamp advances unless frozen) and records every command."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, np.ndarray | None]] = []
        self.frozen_at: float | None = None
        self.protective = False
        self.program_running = True
        self._t0 = time.monotonic()
        self.lock = threading.Lock()

    def state(self) -> RobotState:
        now = time.monotonic()
        stamp = (self.frozen_at if self.frozen_at is not None else now) - self._t0
        return RobotState(q=Q.copy(), qd=np.zeros(6), X_BE=fk(Q), V_B=np.zeros(6), timestamp=stamp,
                          t_received=now, protective_stopped=self.protective,
                          program_running=self.program_running,
                          runtime_state=2 if self.program_running else 1)

    def command_twist(self, V_B, accel) -> bool:
        with self.lock:
            self.calls.append(("speedL", np.asarray(V_B, dtype=float).copy()))
        return True

    def stop(self, decel) -> bool:
        with self.lock:
            self.calls.append(("speedStop", None))
        return True

    def kick_watchdog(self) -> bool:
        return True

    def restart_control_script(self) -> None:
        self.calls.append(("restart", None))

    def independent_stop(self) -> str:
        self.calls.append(("dashboard-stop", None))
        return "Stopped"

    def moving_twists(self) -> int:
        return sum(1 for name, V in self.calls if name == "speedL" and np.any(V))


def make_pipeline(detector, **settings) -> Pipeline:
    base = dict(tag_id=0, tag_size_m=TAG, X_EC=X_EC, X_TD=X_TD, converge_px=0.01, converge_frames=3,
                tag_lost_timeout_s=0.3, max_frame_age_s=3.0 / RATE, max_frame_interval_s=4.0 / RATE)
    base.update(settings)
    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1)
    return Pipeline(detector, make_law("ibvs", gain=1.0), SafetyFilter(limits), PipelineSettings(**base))


def run_loop(detector, robot=None, camera=None, max_duration_s=3.0, **settings):
    robot = robot or BoundaryRobot()
    channel = CommandChannel(robot, command_timeout_s=0.1, stop_decel=2.0, brake_s=0.05)
    channel.start()
    recorded: list[tuple[str, object]] = []
    sm = StateMachine()
    sm.transition(State.CONNECTING, "test")
    sm.transition(State.READY, "test")
    loop = ServoLoop(camera or ClockCamera(), robot, make_pipeline(detector, **settings), channel, accel=0.5,
                     max_duration_s=max_duration_s, frame_timeout_s=1.0, sm=sm,
                     tap=lambda c, t, m: recorded.append((c, m)), guards=LoopGuards.for_rate(RATE))
    try:
        summary = loop.run()
    finally:
        channel.close()
    return summary, sm, robot, recorded


def states_recorded(recorded) -> list[str]:
    return [m["to"] for c, m in recorded if c == ch.STATE]


def test_end_states():
    def end(code: StopCode, detail: str | None = None) -> State:
        return end_state(StopReason(code, "why", detail))

    assert end(StopCode.CONVERGED) is State.CONVERGED
    assert end(StopCode.STOP_REQUESTED) is State.READY and end(StopCode.API_STOP) is State.READY
    for code in (StopCode.PROTECTIVE_STOP, StopCode.EMERGENCY_STOP, StopCode.ROBOT_STATE_STALE,
                 StopCode.ROBOT_LINK_STUCK, StopCode.SAFETY_ROBOT_NOT_READY, StopCode.HARDWARE,
                 StopCode.EXCEPTION):
        assert end(code) is State.FAULT, code
    for code in (StopCode.TAG_LOST, StopCode.DETECTION_OUTLIER, StopCode.DEPTH_INVALID, StopCode.FRAME_STALE,
                 StopCode.FRAME_INTERVAL, StopCode.LOOP_OVERRUN, StopCode.MAX_DURATION,
                 StopCode.SAFETY_SINGULARITY_HALT):
        assert end(code) is State.HOLDING, code
    # errors keep their own reason as the detail of the label; robot-link errors get their own code
    stall = HardwareError("stalled", reason="camera-stall")
    lost = HardwareError("gone", reason="robot-link-lost")
    assert StopReason.from_error(stall).label == "hardware:camera-stall"
    assert StopReason.from_error(lost).code is StopCode.ROBOT_LINK_LOST
    assert StopReason.from_error(ValueError("bug")).label == "exception:ValueError"


def test_a_lost_tag_holds_with_a_zero_twist_then_resumes_then_stops_for_good():
    # seen for 10 frames, missing for 4 (a hold), seen for 10, then missing until tag-lost
    script = lambda seq: "ok" if seq < 10 or 14 <= seq < 24 else "missing"  # noqa: E731
    summary, sm, robot, recorded = run_loop(ScriptedDetector(script))
    assert summary.stop_reason == "tag-lost"
    assert sm.state is State.HOLDING
    assert states_recorded(recorded) == ["servoing", "holding", "servoing", "holding"]
    # holds are zero twists, never the blocking speedStop; only the final stop ends in one
    zero = [i for i, (name, V) in enumerate(robot.calls) if name == "speedL" and not np.any(V)]
    assert zero and all(name != "speedStop" for name, _ in robot.calls[: zero[0] + 1])
    assert robot.calls[-1][0] == "speedStop"
    stops = [m["reason"] for c, m in recorded if c == ch.STOP]
    assert stops == ["tag-lost"]


def test_a_frozen_controller_timestamp_latches_a_fault():
    robot = BoundaryRobot()
    detector = ScriptedDetector()
    threading.Timer(0.4, lambda: setattr(robot, "frozen_at", time.monotonic())).start()  # 100 ms later: stop
    summary, sm, robot, _ = run_loop(detector, robot)
    assert summary.stop_reason == "robot-state-stale"
    assert sm.state is State.FAULT and sm.fault_reason.startswith("robot-state-stale")
    assert robot.frozen_at is not None


def test_a_protective_stop_reported_by_the_controller_latches_a_fault():
    robot = BoundaryRobot()
    threading.Timer(0.3, lambda: setattr(robot, "protective", True)).start()
    summary, sm, _, _ = run_loop(ScriptedDetector(), robot)
    assert summary.stop_reason == "protective-stop" and sm.state is State.FAULT
    assert "protective stop" in summary.stop_message and "reset" in summary.stop_message


def test_a_program_the_controller_stopped_latches_a_fault_that_says_so():
    """The controller ended its program (its RTDE watchdog, a dashboard or pendant stop): the one line for
    the operator says what happened and what brings it back, in the summary and the latched fault."""
    robot = BoundaryRobot()
    threading.Timer(0.3, lambda: setattr(robot, "program_running", False)).start()
    summary, sm, _, _ = run_loop(ScriptedDetector(), robot)
    assert summary.stop_reason == "control-script-not-running" and sm.state is State.FAULT
    assert "program is not running" in summary.stop_message and "reset" in summary.stop_message
    assert sm.fault_reason == f"control-script-not-running: {summary.stop_message}"


def test_overrunning_ticks_send_no_twist_and_five_in_a_row_end_the_run():
    slow_from = 8
    # the frame-interval guard is widened so that only the overrun watchdog can end this run
    summary, sm, robot, recorded = run_loop(
        ScriptedDetector(lambda seq: "slow" if seq >= slow_from else "ok", slow_s=0.105),
        max_frame_interval_s=1.0)
    assert summary.stop_reason == "loop-overrun"
    assert sm.state is State.HOLDING
    twists = [m for c, m in recorded if c == ch.TWIST_CMD]
    # the commands built on the late ticks were computed (recorded for replay) but held instead
    sent_moving = robot.moving_twists()
    assert sent_moving <= slow_from and len(twists) >= slow_from + 5


def test_corner_outlier_is_rejected_and_a_clean_detection_servos():
    summary, sm, _, _ = run_loop(ScriptedDetector(lambda seq: "ok" if seq < 5 else "outlier"))
    assert summary.stop_reason == "detection-outlier"
    assert sm.state is State.HOLDING
    pipeline = make_pipeline(ScriptedDetector())
    clean = detection(corners_at(OFFSET_X_CT))
    assert min(clean.reprojection_errors_px) < 0.01  # exact projections fit exactly
    jumped = corners_at(OFFSET_X_CT)
    jumped[0, 0] += 50.0
    assert min(detection(jumped).reprojection_errors_px) > pipeline.settings.max_reprojection_px


def test_nan_depth_holds_but_zero_depth_falls_back_to_the_tag_pose():
    nan = np.full((240, 320), np.nan, np.float32)
    late_nan = ClockCamera(lambda seq: nan if seq >= 5 else None)
    summary, sm, _, _ = run_loop(ScriptedDetector(), camera=late_nan)
    assert summary.stop_reason == "depth-invalid" and sm.state is State.HOLDING
    zeros = np.zeros((240, 320), np.float32)
    summary, _, robot, _ = run_loop(ScriptedDetector(), camera=ClockCamera(lambda seq: zeros),
                                    max_duration_s=0.8)
    assert summary.stop_reason == "max-duration" and robot.moving_twists() > 10


def frame(seq: int, t: float) -> Frame:
    return Frame(np.zeros((240, 320), np.uint8), t, seq, CAM)


def test_late_frames_hold_then_stop_and_the_decision_replays_identically():
    def feed(pipeline):
        out = []
        t = 100.0
        for seq in range(12):
            t += 1.0 / RATE if seq != 6 else 0.2  # frame 6 arrives 200 ms after frame 5
            now = t + (0.2 if seq >= 9 else 0.005)  # from frame 9 on, frames are 200 ms old when ticked
            r = pipeline.tick(frame(seq, t), BoundaryRobot().state(), now)
            out.append((r.frame_late, r.stop_reason, r.V_B_cmd.tobytes()))
        return out

    first = feed(make_pipeline(ScriptedDetector()))
    assert [late for late, _, _ in first][6]  # one long interval: hold, no stop
    assert first[6][1] is None and not first[7][0]
    assert first[9][0] and first[10][0] and first[10][1] is None
    assert first[11][1].code is StopCode.FRAME_STALE  # the third late tick in a row ends the run
    assert feed(make_pipeline(ScriptedDetector())) == first  # pure: replay decides the same, bit for bit


def test_a_stop_requested_mid_run_ends_it_before_the_next_command():
    robot = BoundaryRobot()
    holder: list[ServoLoop] = []
    channel = CommandChannel(robot, command_timeout_s=0.1, stop_decel=2.0, brake_s=0.05)
    channel.start()
    sm = StateMachine()
    sm.transition(State.CONNECTING, "test")
    sm.transition(State.READY, "test")
    loop = ServoLoop(ClockCamera(), robot, make_pipeline(ScriptedDetector()), channel, accel=0.5,
                     max_duration_s=5.0, frame_timeout_s=1.0, sm=sm, guards=LoopGuards.for_rate(RATE))
    holder.append(loop)

    def stop_soon():
        time.sleep(0.3)
        loop.request_stop(StopReason(StopCode.API_STOP, "operator stop"))
        with robot.lock:
            holder.append(len(robot.calls))

    threading.Thread(target=stop_soon).start()
    try:
        summary = loop.run()
    finally:
        channel.close()
    assert summary.stop_reason == "api-stop" and summary.stop_message == "operator stop"
    assert sm.state is State.READY
    n_at_request = holder[1]
    later = [name for name, V in robot.calls[n_at_request:] if name == "speedL" and np.any(V)]
    assert len(later) <= 1  # at most the one command already on its way


class BlockingRobot(BoundaryRobot):
    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()

    def command_twist(self, V_B, accel) -> bool:
        if np.any(V_B):
            self.release.wait(5.0)  # a client blocked on a frozen stream
        return super().command_twist(V_B, accel)


def test_a_blocked_robot_call_takes_the_independent_stop_path():
    robot = BlockingRobot()
    independent, reasons = [], []
    channel = CommandChannel(robot, command_timeout_s=0.1, stop_decel=2.0, on_timeout=reasons.append,
                             independent_stop=lambda: independent.append(time.monotonic()),
                             stuck_after_s=0.3)
    channel.start()
    try:
        t0 = time.monotonic()
        worker = threading.Thread(target=channel.send, args=(np.array([0.05, 0, 0, 0, 0, 0]), 0.5))
        worker.start()
        deadline = time.monotonic() + 2.0
        while not independent and time.monotonic() < deadline:
            time.sleep(0.01)
        assert independent and independent[0] - t0 >= 0.3  # not before stuck_after_s
        assert reasons and reasons[0].code is StopCode.ROBOT_LINK_STUCK
    finally:
        robot.release.set()
        channel.close()


def test_the_soak_audit_flags_what_breaks_a_limit_and_passes_what_does_not():
    from vservo.sim_backends.harness.soak import LimitAudit

    limits = SafetyLimits(period_s=1.0 / RATE, max_dt_s=0.1)
    audit = LimitAudit(limits)
    state = BoundaryRobot().state()
    dt = 1.0 / RATE
    ok = np.array([limits.max_linear_accel_m_s2 * dt, 0, 0, 0, 0, 0])  # exactly the accel limit
    for channel, msg in [(ch.TICK, {"now": 1.0}), (ch.ROBOT_STATE, state), (ch.TWIST_CMD, ok)]:
        audit.tap(channel, 0.0, msg)
    assert audit.violations == {}
    too_fast = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2 * limits.max_angular_rad_s])
    audit.tap(ch.TICK, 2.0, {"now": 1.0 + dt})
    audit.tap(ch.TWIST_CMD, 2.0, too_fast)
    assert audit.violations["angular-speed"] == 1 and audit.violations["angular-accel"] == 1
    X_far = state.X_BE.copy()
    X_far[:3, 3] = [0.0, 0.0, 5.0]  # 4 m above the workspace box
    audit.tap(ch.ROBOT_STATE, 3.0, replace(state, X_BE=X_far))
    assert audit.violations["workspace"] == 1


def test_runs_on_one_state_machine_do_not_keep_their_loops_alive():
    """A service runs loop after loop on one state machine: each run's loop must be freed afterwards."""
    import gc
    import weakref

    sm = StateMachine()
    sm.transition(State.CONNECTING, "test")
    sm.transition(State.READY, "test")
    robot = BoundaryRobot()
    channel = CommandChannel(robot, command_timeout_s=0.1, stop_decel=2.0, brake_s=0.05)
    refs = []
    for _ in range(3):
        loop = ServoLoop(ClockCamera(), robot, make_pipeline(ScriptedDetector()), channel, accel=0.5,
                         max_duration_s=0.1, frame_timeout_s=1.0, sm=sm, guards=LoopGuards.for_rate(RATE))
        assert loop.run().stop_reason == "max-duration"
        refs.append(weakref.ref(loop))
        del loop
    gc.collect()
    assert all(r() is None for r in refs)
    assert sm.state is State.HOLDING


def _nan_pose() -> np.ndarray:
    X = np.eye(4)
    X[:3, :] = np.nan
    return X


NON_FINITE = {  # what a detector (or a replayed file) may hand the pipeline
    "ippe-nan-pose-and-error": lambda c: Detection(0, c, [_nan_pose(), _nan_pose()], [np.nan, np.nan]),
    "finite-error-nan-pose": lambda c: Detection(0, c, [_nan_pose()], [0.0]),
    "nan-error-after-a-good-one": lambda c: Detection(0, c, [OFFSET_X_CT, OFFSET_X_CT], [0.0, np.nan]),
    "infinite-corner": lambda c: Detection(0, np.vstack([c[:3], [np.inf, 1.0]]), [], []),
}


@pytest.mark.parametrize("case", list(NON_FINITE))
def test_non_finite_detections_are_rejected_before_the_law_runs(case):
    """Issue 9 item 2: NaN passed `min(errors) > 4` and NaN depths reached the IBVS pinv (LinAlgError)."""
    tag = NON_FINITE[case](corners_at(OFFSET_X_CT))

    class Fixed:
        def detect(self, frame: Frame) -> Detections:
            return Detections(frame.seq, frame.t_capture, [tag])

    pipeline = make_pipeline(Fixed())
    steps = []
    law_step = pipeline.law.step
    pipeline.law.step = lambda obs, goal: steps.append(obs) or law_step(obs, goal)
    robot = BoundaryRobot()
    result = pipeline.tick(frame(0, 10.0), robot.state(), 10.0)
    assert steps == []
    assert result.hold.code is StopCode.DETECTION_OUTLIER and result.safety_status is None
    assert not np.any(result.V_B_cmd)


def test_the_pipeline_tells_the_tracker_the_camera_twist_it_commanded():
    """on_command (the ROI tracker's note_twist) gets, each tick, the camera twist in C of what was sent:
    mapped back to speedL form it is the sent V_B_cmd; zero on a hold (the tag missing)."""
    from vservo.daemon.pipeline import camera_twist_to_speedl
    from vservo.servo import ur5e

    noted: list[np.ndarray] = []
    pipeline = make_pipeline(ScriptedDetector(lambda seq: "missing" if seq == 3 else "ok"))
    pipeline.on_command = noted.append
    q = np.array([0.3, -1.4, 1.5, -1.7, -1.5, 0.4])
    rs = RobotState(q=q, qd=np.zeros(6), X_BE=ur5e.fk(q), V_B=np.zeros(6), timestamp=0.0, t_received=0.0)
    image = np.zeros((CAM.height, CAM.width), np.uint8)
    for seq in range(6):
        t = seq / RATE
        result = pipeline.tick(Frame(image=image, t_capture=t, seq=seq, camera=CAM), rs, t + 1e-3)
        assert len(noted) == seq + 1
        np.testing.assert_allclose(camera_twist_to_speedl(noted[-1], rs.X_BE, X_EC), result.V_B_cmd,
                                   atol=1e-12)
        assert (result.hold is not None) == (seq == 3)
        assert np.any(noted[-1]) == (seq != 3 and np.any(result.V_B_cmd))
    assert np.linalg.norm(noted[2]) > 1e-3  # the twists were not all zero


def test_frame_age_limit_is_three_periods_but_never_below_the_command_timeout() -> None:
    """At 30 Hz three periods (100 ms) as before; at 120 Hz the command timeout (100 ms), not 25 ms, so a
    fast camera does not make the loop stop on frame ages a 30 Hz loop accepts."""
    from vservo.config import shipped
    from vservo.daemon.app.cell import pipeline_settings
    from vservo.daemon.config import load_config

    for rate_hz, timeout_s, expected_s in [(30.0, 0.1, 0.1), (120.0, 0.1, 0.1), (120.0, 0.05, 0.05),
                                           (10.0, 0.1, 0.3)]:
        config = load_config(str(shipped("sim.yaml")), [f"camera.rate_hz={rate_hz}",
                                                        f"loop.command_timeout_s={timeout_s}"])
        assert pipeline_settings(config).max_frame_age_s == pytest.approx(expected_s)


def test_the_loop_counts_frames_the_camera_numbered_but_it_never_got() -> None:
    from vservo.daemon.loop import FrameGaps

    gaps = FrameGaps()
    for seq in [7, 8, 11, 12, 20]:
        gaps.note(seq)
    assert (gaps.read, gaps.dropped, gaps.last_gap) == (5, 2 + 7, 7)


def test_overrun_budget_is_three_periods_but_never_below_the_command_timeout() -> None:
    """Unchanged at 30 Hz (100 ms); a 120 Hz loop is held for ticks over 100 ms, not 25 ms, so on a busy
    machine it drops frames where a 30 Hz loop would go on, instead of ending the run."""
    from vservo.daemon.loop import LoopGuards

    for rate_hz, timeout_s, expected_s in [(30.0, 0.1, 0.1), (120.0, 0.1, 0.1), (10.0, 0.1, 0.3),
                                           (120.0, 0.0, 0.025)]:
        assert LoopGuards.for_rate(rate_hz, timeout_s).overrun.budget_s == pytest.approx(expected_s)
