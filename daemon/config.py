"""The daemon's YAML configuration: its sections as settings classes (servo/schema.py), loaded with every
error reported at once; units as the file gives them (degrees) are converted to SI on load. The safety
limits and the planner are their own classes' settings (servo/safety/limits.py,
servo/planning/planner.py); the rules across sections are Config.problems()."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from vservo.daemon.board_config import DETECTOR_FAMILIES, BoardConfig, family_refusal, with_board_file
from vservo.daemon.goal_bounds import goal_problem
from vservo.daemon.mount_config import mount_problems
from vservo.daemon.overrides import apply_overrides
from vservo.drivers.tag_conventions import dictionary_size
from vservo.drivers.yaml_file import read_mapping, resolve_beside
from vservo.servo.collision.shapes import CellShapes
from vservo.servo.errors import ConfigError, InputError
from vservo.servo.kinematics import MODELS, get_model
from vservo.servo.laws.params import param_errors
from vservo.servo.laws.registry import LAW_NAMES, REGISTERED
from vservo.servo.planning.planner import PlannerConfig
from vservo.servo.pose_setting import Pose
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.safety.watchdogs import MIN_RTDE_RATE_HZ
from vservo.servo.schema import SettingsError, load, setting

if TYPE_CHECKING:
    from vservo.calib.calibration_file import CalibrationFile

Vec3 = tuple[float, ...]
log = logging.getLogger(__name__)


def _model_refusal(name: str) -> str:
    try:
        get_model(name)
    except ConfigError as exc:
        return exc.message
    return f"{name!r} is not a model vservo knows"


def _law_refusal(name: str) -> str:
    return f"unknown control law {name!r} (known: {', '.join(LAW_NAMES)})"


@dataclass(frozen=True)
class RobotConfig:
    host: str = "127.0.0.1"
    model: str = setting(default="ur5e", choices=tuple(MODELS), refuse=_model_refusal,
                         help="the arm, checked against the controller at connect")
    frequency_hz: float = setting(default=-1.0, ge=-1.0, le=500.0, help="RTDE rate: -1 the controller's own "
                               f"(500 Hz e-Series, 125 Hz CB3), else {MIN_RTDE_RATE_HZ:g} Hz up to it")
    # a dead daemon's arm stops within 1/watchdog_hz s: at most 0.5 s
    watchdog_hz: float = setting(default=10.0, ge=2.0, le=1000.0, help="RTDE watchdog armed at connect")
    connect_timeout_s: float = setting(default=5.0, gt=0.0, le=30.0)
    accel_m_s2: float = setting(default=0.5, gt=0.0, le=5.0, help="speedL acceleration")
    stop_decel_m_s2: float = setting(default=2.0, gt=0.0, le=10.0, help="speedStop deceleration")

    def problems(self) -> Iterator[tuple[str, str]]:
        """robot.frequency_hz is a rate the arm's controller streams at."""
        arm, rate = get_model(self.model), self.frequency_hz
        if rate != -1 and not MIN_RTDE_RATE_HZ <= rate <= arm.controller_rate_hz:
            top = arm.controller_rate_hz
            yield "frequency_hz", (f"{rate:g} Hz is not a rate of the {arm.name}'s {arm.generation} "
                                   f"controller: -1 (its own {top:g} Hz) or {MIN_RTDE_RATE_HZ:g}..{top:g} Hz "
                                   f"(a robot state at least every {1e3 / MIN_RTDE_RATE_HZ:g} ms)")


@dataclass(frozen=True)
class CameraConfig:
    driver: Literal["sim", "uvc", "oak"] = "sim"
    width: int = setting(default=640, ge=64, le=4096)
    height: int = setting(default=480, ge=64, le=4096)
    rate_hz: float = setting(default=30.0, gt=0.0, le=240.0)
    frame_timeout_s: float = setting(default=1.0, gt=0.0, le=10.0)
    device: str = setting(default="0", help="uvc: index or path; oak: device id or empty")
    calibration_file: str | None = None
    camera_in_flange: Pose = setting(default_factory=lambda: Pose((0.0, 0.05, 0.02)),
                                     help="the hand-eye X_EC (overrides the calibration file's)")
    roi_tracking: bool = setting(default=False, help="search each frame only in a window around the tag's "
                              "predicted corners (drivers/tag_roi.py); the full frame when lost")
    stereo: bool = setting(default=False, help="a stereo pair: the sim renders a right view, the OAK "
                           "delivers its rectified left/right mono cameras; the tag is matched in both views")
    stereo_baseline_m: float = setting(default=0.075, gt=0.0, le=1.0, help="sim: the pair's baseline (the "
                                    "OAK's 7.5 cm); an OAK's comes from its calibration")
    stereo_noise_px: tuple[float, ...] = setting(default=(0.3, 0.3), length=2, ge=0.0, le=100.0,
                                                 help="corner pixel noise σ (u, v) for the triangulated "
                                                 "points' covariance")
    oak_socket: Literal["CAM_A", "CAM_B", "CAM_C"] = setting(
        default="CAM_A", help="oak: the camera servoed on: CAM_A the colour one, CAM_B/CAM_C the "
        "global-shutter mono OV9282s (1280x800 up to 129 fps, 640x400 up to 255 fps)")
    tag_detector: Literal["host", "oak-device"] = setting(
        default="host", help="host: OpenCV on this computer; oak-device: the OAK's AprilTag node finds the "
        "tags on the device, the host refines the corners (edge fit) and the pose")
    depth_source: Literal["tag-pose", "depth-map", "stereo"] = setting(
        default="depth-map", help="per-corner depth: tag pose only, depth image where valid (else tag pose), "
        "or triangulated from the stereo pair (needs camera.stereo)")
    # where the camera is (servo/mount.py; the rules across sections in daemon/mount_config.py)
    mount: Literal["hand", "fixed"] = setting(
        default="hand", help="hand: on the flange at camera_in_flange; fixed: on a stand at camera_in_base, "
        "watching a marker on the tool (eye-to-hand)")
    camera_in_base: Pose | None = setting(default=None, help="mount fixed: the camera's pose X_BC in the "
                                          "base (overrides the calibration file's)")


@dataclass(frozen=True)
class TargetConfig:
    family: str = setting(default="36h11", choices=DETECTOR_FAMILIES, refuse=family_refusal,
                          help="AprilTag family or OpenCV ArUco dictionary")
    tag_id: int = setting(default=0, ge=0, help="the one tag's id (unused with a board)")
    tag_size_m: float = setting(default=0.10, gt=0.0, le=2.0)
    board: BoardConfig | None = setting(default=None, help="several markers (daemon/board_config.py), inline "
                                     "or the path of a board file")
    # camera.mount fixed: the target is carried by the tool
    marker_in_flange: Pose | None = setting(default=None, help="mount fixed: the tool marker's pose X_EM on "
                                            "the flange (overrides the calibration file's)")
    part_tag_id: int | None = setting(default=None, ge=0, help="mount fixed, goal.tool_in_part: the id of "
                                      "the part's marker (same family and size as the tool's)")

    @property
    def marker_family(self) -> str:
        """The markers' family: the board's own when it names one, else `family`."""
        return self.board.family if self.board is not None and self.board.family else self.family

    def problems(self) -> Iterator[tuple[str, str]]:
        """tag_id is in the family; the board's ids are in its family (board_config.py)."""
        if self.board is not None:
            yield from ((f"board.{k}" if k else "board", m) for k, m in self.board.id_problems(self.family))
        elif self.tag_id >= (n := dictionary_size(self.family)):
            yield "tag_id", f"{self.tag_id} is not in {self.family} (ids 0..{n - 1})"


@dataclass(frozen=True)
class GoalConfig:
    """Desired camera pose in the tag frame (OpenCV ArUco tag frame: z out of the tag); with a fixed
    camera, where the tool's marker should be instead (one of the three marker goals)."""

    camera_in_target: Pose = setting(default_factory=lambda: Pose((0.0, 0.0, 0.30), (180.0, 0.0, 0.0)),
                                     help="X_TD: the desired camera pose in the target frame")
    marker_in_camera: Pose | None = setting(default=None, help="mount fixed: X_CM*, the desired pose of the "
                                            "tool's marker in the camera frame")
    marker_in_base: Pose | None = setting(default=None, help="mount fixed: X_BM*, the desired pose of the "
                                          "tool's marker in the base (through camera.camera_in_base)")
    tool_in_part: Pose | None = setting(default=None, help="mount fixed, the relative task: X_PE*, the "
                                        "desired flange pose in the part marker's frame")

    def problems(self) -> Iterator[tuple[str, str]]:
        """The goal is a camera pose a run can end at: the control API's rule (daemon/goal_bounds.py)."""
        pose = self.camera_in_target
        problem = goal_problem(pose.translation_m, pose.rotation_uthetadeg)
        if problem is not None:
            key, what = problem
            yield f"camera_in_target.{key}" if key else "camera_in_target", what


@dataclass(frozen=True)
class LawConfig:
    name: str = setting(default="ibvs", choices=REGISTERED, refuse=_law_refusal, help="the control law")
    gain: float = setting(default=1.0, gt=0.0, le=20.0, help="λ, 1/s")
    params: dict[str, object] = setting(default_factory=dict, help="the law's own parameters "
                                        "(servo/laws/params.py)")

    @classmethod
    def json_schema_extra(cls) -> dict:
        """law.params by law.name: each law's own parameters (servo/laws/params.py)."""
        from vservo.servo.laws.params import LAW_PARAMS
        from vservo.servo.schema import json_schema

        rules = [{"if": {"properties": {"name": {"const": name}}, "required": ["name"]},
                  "then": {"properties": {"params": json_schema(params)}}}
                 for name, params in LAW_PARAMS.items()]
        default = {"if": {"not": {"required": ["name"]}},
                   "then": {"properties": {"params": json_schema(LAW_PARAMS[cls.name])}}}
        return {"allOf": [*rules, default]}

    def problems(self) -> Iterator[tuple[str, str]]:
        """law.params are the law's declared parameters, each within its bounds."""
        yield from ((f"params.{key}", what) for key, what in param_errors(self.name, self.params))


@dataclass(frozen=True)
class LoopConfig:
    converge_px: float = setting(default=1.0, gt=0.0)
    converge_frames: int = setting(default=3, ge=1)
    tag_lost_timeout_s: float = setting(default=0.5, gt=0.0, le=10.0)
    max_duration_s: float = setting(default=60.0, gt=0.0)
    command_timeout_s: float = setting(default=0.1, gt=0.0, le=1.0, help="speedStop when no fresh command")


@dataclass(frozen=True)
class EmulatorConfig:
    start: bool = True
    profile: Literal["e-series", "cb3"] | None = setting(default=None, help="default: the model's generation")
    model: str | None = setting(default=None, choices=tuple(MODELS), refuse=_model_refusal,
                                help="the emulated arm; default robot.model")
    tcp_offset: Pose = setting(default_factory=Pose, help="the emulated controller's TCP offset X_EP")


@dataclass(frozen=True)
class SimConfig:
    """Simulated cell: the emulator, the rendered camera and where the target and the arm start."""

    emulator: EmulatorConfig = field(default_factory=EmulatorConfig)
    fovy_deg: float = setting(default=60.0, gt=5.0, le=150.0)
    noise_std: float = setting(default=0.0, ge=0.0, le=50.0)
    camera_timing: Literal["on-demand", "free-running"] = setting(
        default="on-demand", help="on-demand: a frame rendered when the loop asks (never dropped, a slow "
        "loop slows the camera); free-running: frames on the camera's own clock at camera.rate_hz like a "
        "real camera, the loop takes the newest, missed frames are dropped and counted")
    render_process: bool = setting(
        default=True, help="free-running frames rendered in a process of their own (a camera does not share "
        "the loop's CPU time and interpreter lock); false: in a thread of the daemon's process")
    target_in_base: Pose = setting(default_factory=lambda: Pose((-0.45, -0.15, 0.10)), help="X_BT")
    start_offset: Pose = setting(default_factory=lambda: Pose((0.04, -0.03, 0.05), (8.0, -6.0, 20.0)),
                                 help="the start camera pose relative to the goal, X_DC0 (a fixed camera: "
                                 "the start tool-marker pose relative to the desired one, X_M*M0)")
    home_q_deg: Vec3 = setting(length=6, default=(0.0, -90.0, 90.0, -90.0, -90.0, 0.0))
    # camera.mount fixed: the cell as it really is (default: as the config believes it)
    camera_in_base: Pose | None = setting(default=None, help="mount fixed: the rendered camera's true X_BC "
                                          "(default camera.camera_in_base)")
    marker_in_flange: Pose | None = setting(default=None, help="mount fixed: the rendered tool marker's "
                                            "true X_EM (default target.marker_in_flange)")


@dataclass(frozen=True)
class RecordConfig:
    folder: str | None = None
    image_encoding: Literal["jpeg", "raw"] = "jpeg"
    live_view_port: int = setting(default=8765, ge=0, le=65535, help="--live-view's Foxglove websocket port "
                               "(0: any free port); printed at start")


@dataclass(frozen=True)
class Config:
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    goal: GoalConfig = field(default_factory=GoalConfig)
    law: LawConfig = field(default_factory=LawConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    cell: CellShapes = setting(default_factory=CellShapes, help="the obstacles, tool and camera body the "
                               "safety filter keeps limits.clearance_m away (servo/collision/)")
    loop: LoopConfig = field(default_factory=LoopConfig)
    sim: SimConfig | None = None
    record: RecordConfig = field(default_factory=RecordConfig)
    source: str = setting(default="(defaults)", file=False)  # the file it was loaded from

    def problems(self) -> Iterator[tuple[str, str]]:
        """The rules across sections: the limits with the arm, what a board, stereo and the OAK exclude."""
        try:  # the limits with the arm's joints and the camera's period, as the cell will use them
            self.limits.for_arm(get_model(self.robot.model), 1.0 / self.camera.rate_hz)
        except SettingsError as exc:
            yield from ((f"limits.{k}" if k else "limits", m) for k, m in exc.problems)
        yield from _target_problems(self)
        yield from _stereo_problems(self.camera, self.target)
        yield from _oak_problems(self.camera, self.target)
        yield from mount_problems(self)


def _target_problems(config: Config) -> Iterator[tuple[str, str]]:
    if config.target.board is None:
        return
    if config.camera.roi_tracking:
        yield "camera.roi_tracking", "follows one tag, not a target.board; set it false"
    if config.law.name == "planned":  # its plan is of a fixed set of points
        yield "law.name", ("planned plans the corners of one tag; with a target.board the markers seen "
                           "change from tick to tick: choose another law")


def _stereo_problems(cc: CameraConfig, target: TargetConfig) -> Iterator[tuple[str, str]]:
    if cc.depth_source == "stereo" and not cc.stereo:
        yield "camera.depth_source", "'stereo' needs camera.stereo: true"
    if cc.stereo and cc.driver == "uvc":
        yield "camera.stereo", "the uvc driver has one view (use oak or sim)"
    if cc.stereo and cc.roi_tracking:  # the tracker follows one view; the right one is a band search
        yield "camera.roi_tracking", ("not with camera.stereo (the right view is searched in the left "
                                      "corners' epipolar band)")
    if cc.stereo and target.board is not None:  # the right view is matched to one tag's corners
        yield "camera.stereo", "servoes on one tag; not with a target.board"


def _oak_problems(cc: CameraConfig, target: TargetConfig) -> Iterator[tuple[str, str]]:
    """The OAK-only keys with an OAK; a mono camera at one of its modes and within its rate; the device's
    AprilTag node for a family it knows, on one view."""
    from vservo.drivers.oak import FAMILIES as OAK_FAMILIES
    from vservo.drivers.oak import MONO_MAX_FPS, MONO_SOCKETS

    for key in ("oak_socket", "tag_detector"):  # set away from their defaults only for an OAK
        value = getattr(cc, key)
        if value != getattr(CameraConfig, key) and cc.driver != "oak":
            yield f"camera.{key}", f"{value!r} needs camera.driver: oak"
    if cc.oak_socket in MONO_SOCKETS and cc.driver == "oak":
        top = MONO_MAX_FPS.get((cc.width, cc.height))
        modes = ", ".join(f"{w}x{h} (≤ {f:g} fps)" for (w, h), f in MONO_MAX_FPS.items())
        if cc.stereo:
            yield "camera.oak_socket", ("camera.stereo uses CAM_B and CAM_C as a pair; leave oak_socket at "
                                        "CAM_A")
        elif top is None:
            yield "camera.width/height", (f"{cc.width}x{cc.height} is not a mode of the {cc.oak_socket} mono "
                                          f"camera: {modes}")
        elif cc.rate_hz > top:
            yield "camera.rate_hz", (f"{cc.rate_hz:g} fps is over the {cc.oak_socket} mono camera's {top:g} "
                                     f"fps at {cc.width}x{cc.height}")
    if cc.tag_detector == "oak-device" and cc.driver == "oak":
        if target.marker_family not in OAK_FAMILIES:
            yield "camera.tag_detector", (f"the OAK's AprilTag node knows {', '.join(OAK_FAMILIES)}, not "
                                          f"{target.marker_family!r}")
        if cc.stereo or cc.roi_tracking:
            which = "camera.stereo" if cc.stereo else "camera.roi_tracking"
            yield "camera.tag_detector", f"oak-device searches the one view on the device; not with {which}"


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Reads and validates a config file; ConfigError names the file and the key.

    A `camera.calibration_file` (written by `vservo calib`) is resolved relative to the config file; its
    hand-eye pose `camera_in_flange` is used unless the config sets `camera.camera_in_flange` itself."""
    data = apply_overrides(read_mapping(path, "config file"), overrides or [], str(path))
    data = _with_calibration_file(data, Path(path))
    data = with_board_file(data, Path(path))
    return config_from_dict(data, str(path))


def emulated_model(config: Config) -> str:
    """The arm the simulated cell's emulator impersonates: sim.emulator.model, else robot.model."""
    sim = config.sim
    return sim.emulator.model if sim is not None and sim.emulator.model else config.robot.model


def _with_calibration_file(data: dict, config_path: Path) -> dict:
    camera = data.get("camera")
    if not isinstance(camera, dict) or not isinstance(camera.get("calibration_file"), str):
        return data
    calib_path = resolve_beside(camera["calibration_file"], config_path)
    from vservo.calib.calibration_file import load as load_calibration

    try:  # vservo's, ROS camera_info or OpenCV FileStorage (calib/calibration_file.py)
        calib = load_calibration(calib_path)
    except InputError as exc:
        raise ConfigError(f"{config_path}: camera.calibration_file: {exc.message}") from None
    camera = {**camera, "calibration_file": str(calib_path)}
    if camera.get("mount") == "fixed":  # a fixed camera's X_BC and the tool marker's X_EM, unless set
        return _with_fixed_calibration(data, camera, calib)
    if "camera_in_flange" not in camera:
        if calib.X_EC is not None:
            camera["camera_in_flange"] = calib.to_dict()["camera_in_flange"]
        else:
            log.warning("%s", no_hand_eye_warning(calib_path, calib.kind))
    return {**data, "camera": camera}


def _with_fixed_calibration(data: dict, camera: dict, calib: CalibrationFile) -> dict:
    """camera.camera_in_base and target.marker_in_flange from a `calib handeye --mount fixed` result,
    where the config sets none (a missing one is then the load's error, naming the key)."""
    if calib.X_BC is None:
        return {**data, "camera": camera}
    saved = calib.to_dict()
    camera.setdefault("camera_in_base", saved["camera_in_base"])
    target = data.get("target")
    if target is None or isinstance(target, dict):
        target = {**(target or {})}
        target.setdefault("marker_in_flange", saved["marker_in_flange"])
    return {**data, "camera": camera, "target": target}


def no_hand_eye_warning(calib_path: Path | str, kind: str) -> str:
    """The warning for a calibration file without a hand-eye transform and a config without
    camera.camera_in_flange: X_EC is then the default."""
    from vservo.calib.calibration_formats import FORMAT_NAMES

    t = CameraConfig().camera_in_flange
    mm = ", ".join(f"{1000 * v:g}" for v in t.translation_m)
    return (f"{calib_path} ({FORMAT_NAMES[kind]}) has no hand-eye transform and the config sets no "
            f"camera.camera_in_flange: X_EC is the default ({mm}) mm, rotation "
            f"{list(t.rotation_uthetadeg)}°; run `vservo calib handeye` or set camera.camera_in_flange")


def config_from_dict(data: dict, source: str = "(dict)", si: bool = False) -> Config:
    """Validates `data` (every section, the law and its parameters, the rules across sections); every error
    of it in one ConfigError, one line each. `si`: a recording's copy (servo/schema.py si_values)."""
    return replace(load(Config, data, source, si=si), source=source)
