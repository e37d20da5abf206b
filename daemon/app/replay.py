"""Rerun the servo pipeline on a recording and compare its commands with the recorded ones.

Each recorded tick gives `Pipeline.tick(frame, robot_state, now)` the recorded frame, robot state and
tick time (`/vservo/tick` {"now", "frame_seq"}, written by daemon/loop.py), as the live loop did; the
replayed twists before (V_B_raw) and after (V_B_cmd) the safety filter are compared with the recorded
ones: bit for bit when the recording was made in this numeric environment
(drivers/recording/environment.py), else to TOLERANCE on every component, since another CPU's SIMD and
BLAS paths round differently (docs/recording.md). With `detections="recorded"` the detector is replaced
by the recorded detections (needed for JPEG recordings, whose decoded pixels are not what the live
detector saw).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from vservo.daemon.app.recording import recorded_tcp_offset
from vservo.daemon.config import Config, config_from_dict
from vservo.daemon.pipeline import Pipeline
from vservo.daemon.plan_worker import ReplayPlanWorker
from vservo.drivers.interfaces import Detector, RobotState
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.checks import MessageError, check_replayable_state
from vservo.drivers.recording.environment import differences, numeric_environment
from vservo.drivers.recording.reader import Recording, Tick
from vservo.drivers.recording.replay import END_OF_RECORDING, RecordedDetector, ReplayCamera, ReplayRobot
from vservo.servo.errors import HardwareError, InputError
from vservo.servo.stop_reason import StopCode

# m/s and rad/s, per twist component: far above what another CPU's rounding moves a tick's twist, far
# below what any change of the code or the config does (docs/recording.md gives the figures)
TOLERANCE = 1e-9
COMPARISONS = ("auto", "bitwise", "tolerance")


@dataclass
class ReplayReport:
    recording: str
    frames: int  # frames in the recording
    commands: int  # recorded commands compared
    commands_match: bool  # every V_B_cmd the same (as `comparison` says), and the replay stopped where the
    # run did
    raw_match: bool  # every V_B_raw (before the safety filter) the same
    mismatches: int
    first_mismatch_tick: int | None
    max_abs_diff: float
    replay_stop: str | None  # why the replayed pipeline stopped, if it did
    recorded_stop: str | None
    complete: bool  # the recording had its footer
    image_encoding: str
    detections: str  # "rerun" or "recorded"
    tick_times: str  # "recorded" (/vservo/tick) or "frame-capture" (older recordings: safety dt differs)
    comparison: str  # "bitwise" (recorded in this numeric environment) or "tolerance"
    tolerance: float | None  # the largest difference allowed per twist component, for "tolerance"
    environment_differences: list[str]  # what differs from the recording's numeric environment

    def to_json(self) -> dict:
        return asdict(self)


def recorded_config(recording: Recording) -> Config:
    data = recording.first(ch.CONFIG)
    if not isinstance(data, dict):
        raise InputError(f"{recording.path}: the recording holds no config ({ch.CONFIG}); pass --config")
    si = data.get("units") == "si"  # else a file's keys and units (recordings made before)
    data = {k: v for k, v in data.items() if k not in ("source", "units")}
    return config_from_dict(data, f"{recording.path}:{ch.CONFIG}", si=si)


def make_pipeline(config: Config, detector: Detector, X_EP: np.ndarray | None = None,
                  plan_switches: list[int] | None = None) -> Pipeline:
    # the same wiring as daemon/app/cell.py Cell._open, without devices; X_EP: the recorded TCP offset;
    # a law that plans gets its plans at the ticks (frame seqs) the run switched them in
    from vservo.daemon.app.cell import law_from_config, make_safety, pipeline_settings
    from vservo.servo.kinematics import get_model

    arm = get_model(config.robot.model)
    arm = arm if X_EP is None else arm.with_tcp(X_EP)
    right = None  # a stereo run's right views were not recorded as detections: they are detected again
    if isinstance(detector, RecordedDetector) and config.camera.stereo:
        from vservo.drivers.apriltag_cv import ArucoTagDetector

        right = ArucoTagDetector(tag_size_m=config.target.tag_size_m)
    return Pipeline(detector, law_from_config(config), make_safety(config, arm),
                    pipeline_settings(config, X_EP), right_detector=right,
                    plan_worker=ReplayPlanWorker(plan_switches or []))


def _detector(config: Config, recording: Recording, mode: str) -> tuple[Detector, str]:
    if mode == "auto":
        mode = "recorded" if recording.image_encoding == "jpeg" else "rerun"
    if mode == "recorded":
        return RecordedDetector(recording), mode
    from vservo.daemon.app.cell import make_tag_detector

    return make_tag_detector(config), mode


PLAN_EVENTS = ("requested", "switched", "refused")  # daemon/pipeline.py TickResult.plan_event


def _tick_times(recording: Recording) -> tuple[dict[int, float], list[int]]:
    """The time each frame was ticked with, by frame seq (`/vservo/tick`; absent in older recordings),
    and the frame seqs of the ticks at which a plan arrived (switched in or refused)."""
    times, switches = {}, []
    for v in recording.values(ch.TICK):
        if not isinstance(v, dict) or "frame_seq" not in v or "now" not in v:
            continue
        seq, now = v["frame_seq"], v["now"]
        if (isinstance(seq, bool) or not isinstance(seq, int) or isinstance(now, bool)
                or not isinstance(now, int | float) or not math.isfinite(now)):
            raise InputError(f"{recording.path}: {ch.TICK}: frame_seq must be an integer and now a finite "
                             f"number, got {str(v)[:80]}")
        event = v.get("plan")
        if event is not None and event not in PLAN_EVENTS:
            raise InputError(f"{recording.path}: {ch.TICK}: plan must be one of {', '.join(PLAN_EVENTS)}, "
                             f"got {str(event)[:40]}")
        if event in ("switched", "refused"):
            switches.append(seq)
        times[seq] = float(now)
    return times, switches


def _replayable_state(recording: Recording, index: int, tick: Tick) -> RobotState:
    """The tick's recorded robot state, if the pipeline can be ticked with it (InputError otherwise)."""
    state = tick.get(ch.ROBOT_STATE)
    where = f"{recording.path}: tick {index} (frame {tick.frame.seq})"
    if state is None:
        raise InputError(f"{where}: no robot state recorded")
    try:
        check_replayable_state(state)
    except MessageError as exc:
        raise InputError(f"{where}: robot state {exc}") from None
    return state


def _same(a: np.ndarray | None, b: np.ndarray | None, tolerance: float | None) -> bool:
    """Bit for bit (tolerance None), or every component within the tolerance."""
    if a is None or b is None:
        return a is None and b is None
    if a.shape != b.shape:
        return False
    if tolerance is None:
        return a.tobytes() == b.tobytes()
    return bool(np.all((np.abs(a - b) <= tolerance) | (a == b)))


def choose_comparison(recording: Recording, comparison: str = "auto") -> tuple[str, list[str]]:
    """("bitwise" or "tolerance", what differs from the recording's numeric environment): auto compares
    bit for bit only when nothing differs."""
    if comparison not in COMPARISONS:
        raise InputError(f"comparison must be one of {', '.join(COMPARISONS)}, not {comparison!r}")
    diffs = differences(recording.environment, numeric_environment())
    if comparison == "auto":
        comparison = "tolerance" if diffs else "bitwise"
    return comparison, diffs


def replay(recording: Recording, config: Config | None = None, detections: str = "auto",
           comparison: str = "auto") -> ReplayReport:
    comparison, diffs = choose_comparison(recording, comparison)
    tolerance = TOLERANCE if comparison == "tolerance" else None
    config = config or recorded_config(recording)
    detector, mode = _detector(config, recording, detections)
    now_of, plan_switches = _tick_times(recording)
    pipeline = make_pipeline(config, detector, recorded_tcp_offset(recording.values(ch.CALIBRATION)),
                             plan_switches)
    camera = ReplayCamera(recording)
    robot = ReplayRobot(camera)
    robot.connect()
    compared = mismatches = 0
    raw_ok, first_bad, max_diff = True, None, 0.0
    replay_stop, have_times = None, True
    while True:
        try:
            frame = camera.read(0.0)
        except HardwareError as exc:
            if exc.reason != END_OF_RECORDING:
                raise
            break
        tick = camera.current
        if tick.get(ch.ROBOT_STATE) is None and camera.remaining == 0 and not recording.complete:
            break  # the tick the crash cut short: its frame made it to disk, the rest did not
        have_times &= frame.seq in now_of
        now = now_of.get(frame.seq, frame.t_capture)
        result = pipeline.tick(frame, _replayable_state(recording, camera.index, tick), now)
        recorded_cmd = tick.get(ch.TWIST_CMD)
        if recorded_cmd is not None or ch.TWIST_CMD in tick.values:
            compared += 1
            V_B_cmd = np.asarray(result.V_B_cmd, dtype=float)
            if not _same(V_B_cmd, recorded_cmd, tolerance):
                mismatches += 1
                first_bad = camera.index if first_bad is None else first_bad
            if recorded_cmd is not None and recorded_cmd.shape == V_B_cmd.shape:
                max_diff = max(max_diff, float(np.max(np.abs(V_B_cmd - recorded_cmd), initial=0.0)))
        raw_ok &= _same(np.asarray(result.V_B_raw, dtype=float), tick.get(ch.TWIST_RAW), tolerance)
        if result.converged or result.stop_reason:
            replay_stop = StopCode.CONVERGED.value if result.converged else result.stop_reason.label
            robot.stop(config.robot.stop_decel_m_s2)
            break
        robot.command_twist(result.V_B_cmd, config.robot.accel_m_s2)
    stopped_early = replay_stop is not None and camera.remaining > 0
    recorded_stop = recording.first(ch.STOP)
    return ReplayReport(
        recording=str(recording.path), frames=len(camera.ticks), commands=compared,
        commands_match=compared > 0 and mismatches == 0 and not stopped_early, raw_match=raw_ok,
        mismatches=mismatches, first_mismatch_tick=first_bad, max_abs_diff=max_diff, replay_stop=replay_stop,
        recorded_stop=recorded_stop.get("reason") if isinstance(recorded_stop, dict) else None,
        complete=recording.complete, image_encoding=recording.image_encoding, detections=mode,
        tick_times="recorded" if have_times else "frame-capture", comparison=comparison,
        tolerance=tolerance, environment_differences=diffs,
    )
