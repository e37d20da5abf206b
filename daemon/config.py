"""The daemon's YAML configuration: schema, defaults and loading. Degrees and millimetres appear only
here (config units) and are converted to SI by the accessors."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal

import numpy as np

from vservo.daemon.board_config import (
    DETECTOR_FAMILIES,
    BoardConfig,
    board_errors,
    family_errors,
    with_board_file,
)
from vservo.daemon.overrides import apply_overrides
from vservo.daemon.schema import load_into, read_yaml, resolve_beside, spec
from vservo.drivers.tag_conventions import dictionary_size
from vservo.servo.errors import ConfigError, InputError
from vservo.servo.kinematics import MODEL_NAMES, get_model
from vservo.servo.laws.params import param_errors
from vservo.servo.laws.registry import LAW_NAMES, REGISTERED
from vservo.servo.planning.planner import PlannerConfig
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.se3 import pose_from_rotvec

Vec3 = tuple[float, ...]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PoseConfig:
    """A rigid transform as in the scenario files: translation (m) and θu rotation (degrees)."""

    translation_m: Vec3 = spec(length=3, default=(0.0, 0.0, 0.0))
    rotation_uthetadeg: Vec3 = spec(length=3, default=(0.0, 0.0, 0.0))

    def matrix(self) -> np.ndarray:
        return pose_from_rotvec(self.translation_m, np.deg2rad(self.rotation_uthetadeg))


@dataclass(frozen=True)
class RobotConfig:
    host: str = "127.0.0.1"
    model: str = spec(default="ur5e", help=f"the arm, checked at connect: {', '.join(MODEL_NAMES)}")
    frequency_hz: float = spec(default=-1.0, help="-1: 500 Hz e-Series, 125 Hz CB3, as the controller says")
    # a dead daemon's arm stops within 1/watchdog_hz s: at most 0.5 s
    watchdog_hz: float = spec(default=10.0, ge=2.0, le=1000.0, help="RTDE watchdog armed at connect")
    connect_timeout_s: float = spec(default=5.0, gt=0.0, le=30.0)
    accel_m_s2: float = spec(default=0.5, gt=0.0, le=5.0, help="speedL acceleration")
    stop_decel_m_s2: float = spec(default=2.0, gt=0.0, le=10.0, help="speedStop deceleration")


@dataclass(frozen=True)
class CameraConfig:
    driver: Literal["sim", "uvc", "oak"] = "sim"
    width: int = spec(default=640, ge=64, le=4096)
    height: int = spec(default=480, ge=64, le=4096)
    rate_hz: float = spec(default=30.0, gt=0.0, le=240.0)
    frame_timeout_s: float = spec(default=1.0, gt=0.0, le=10.0)
    device: str = spec(default="0", help="uvc: index or path; oak: device id or empty")
    calibration_file: str | None = None
    camera_in_flange: PoseConfig = field(default_factory=lambda: PoseConfig((0.0, 0.05, 0.02)))
    roi_tracking: bool = spec(default=False, help="search each frame only in a window around the tag's "
                              "predicted corners (drivers/tag_roi.py); the full frame when lost")
    stereo: bool = spec(default=False, help="a stereo pair: the sim renders a right view, the OAK delivers "
                        "its rectified left/right mono cameras; the tag is matched in both views")
    stereo_baseline_m: float = spec(default=0.075, gt=0.0, le=1.0, help="sim: the pair's baseline (the "
                                    "OAK's 7.5 cm); an OAK's comes from its calibration")
    stereo_noise_px: tuple[float, ...] = spec(default=(0.3, 0.3), length=2, ge=0.0, le=100.0, help="corner "
                                              "pixel noise σ (u, v) for the triangulated points' covariance")
    oak_socket: Literal["CAM_A", "CAM_B", "CAM_C"] = spec(
        default="CAM_A", help="oak: the camera servoed on: CAM_A the colour one, CAM_B/CAM_C the "
        "global-shutter mono OV9282s (1280x800 up to 129 fps, 640x400 up to 255 fps)")
    tag_detector: Literal["host", "oak-device"] = spec(
        default="host", help="host: OpenCV on this computer; oak-device: the OAK's AprilTag node finds the "
        "tags on the device, the host refines the corners (edge fit) and the pose")
    depth_source: Literal["tag-pose", "depth-map", "stereo"] = spec(
        default="depth-map", help="per-corner depth: tag pose only, depth image where valid (else tag pose), "
        "or triangulated from the stereo pair (needs camera.stereo)")


@dataclass(frozen=True)
class TargetConfig:
    family: str = spec(default="36h11", help="AprilTag family or OpenCV ArUco dictionary: "
                       f"{', '.join(DETECTOR_FAMILIES)}")
    tag_id: int = spec(default=0, ge=0, help="the one tag's id (unused with a board)")
    tag_size_m: float = spec(default=0.10, gt=0.0, le=2.0)
    board: BoardConfig | None = spec(default=None, help="several markers (daemon/board_config.py), inline "
                                     "or the path of a board file")

    @property
    def marker_family(self) -> str:
        """The markers' family: the board's own when it names one, else `family`."""
        return self.board.family if self.board is not None and self.board.family else self.family


@dataclass(frozen=True)
class GoalConfig:
    """Desired camera pose in the tag frame (OpenCV ArUco tag frame: z out of the tag)."""

    camera_in_target: PoseConfig = field(
        default_factory=lambda: PoseConfig((0.0, 0.0, 0.30), (180.0, 0.0, 0.0))
    )


@dataclass(frozen=True)
class LawConfig:
    name: str = "ibvs"
    gain: float = spec(default=1.0, gt=0.0, le=20.0)
    params: dict[str, object] = field(default_factory=dict)


_SL = SafetyLimits  # class attributes: its field defaults


def _deg(rad: float) -> float:
    return round(float(np.degrees(rad)), 9)


@dataclass(frozen=True)
class LimitsConfig:
    """The safety filter's limits (servo/safety/limits.py), in config units; the defaults are
    SafetyLimits' (one source), the joint limits the robot model's."""

    max_linear_m_s: float = spec(default=_SL.max_linear_m_s, gt=0.0, le=1.0)
    max_angular_deg_s: float = spec(default=_deg(_SL.max_angular_rad_s), gt=0.0, le=180.0)
    max_linear_accel_m_s2: float = spec(default=_SL.max_linear_accel_m_s2, gt=0.0, le=10.0)
    max_angular_accel_deg_s2: float = spec(default=_deg(_SL.max_angular_accel_rad_s2), gt=0.0, le=1000.0)
    workspace_min_m: Vec3 = spec(length=3, default=_SL.workspace_min_m)
    workspace_max_m: Vec3 = spec(length=3, default=_SL.workspace_max_m)
    joint_margin_deg: float = spec(default=_deg(_SL.joint_margin_rad), ge=0.0, le=45.0)
    horizon_s: float = spec(default=_SL.horizon_s, gt=0.0, le=5.0)
    singularity_slow: float = spec(default=_SL.singularity_slow, ge=1.0)
    singularity_stop: float = spec(default=_SL.singularity_stop, ge=1.0)
    joint_speed_fraction: float = spec(default=_SL.joint_speed_fraction, gt=0.0, le=1.0)

    @property
    def max_angular_rad_s(self) -> float:
        return float(np.deg2rad(self.max_angular_deg_s))


_PC = PlannerConfig  # class attributes: its field defaults


@dataclass(frozen=True)
class PlannerSection:
    """The planner of `law.name: planned` (002_26c9a03aa09f40ed.txt; servo/planning/planner.py), in config
    units; the defaults are PlannerConfig's (one source), which checks the values again on load."""

    waypoints: int = spec(default=_PC.waypoints, ge=10, le=100_000, help="N: step ε = ‖Υ_i‖/N")
    target: Literal["known", "unknown"] = spec(default=_PC.target, help="tag pose, or the homography (§IV)")
    d_star_m: float = spec(default=_PC.d_star_m, gt=0.0, le=100.0, help="d̂* of the unknown target")
    margin_px: float = spec(default=_PC.margin_px, ge=0.0, le=1e4, help="α (eqs. 13–14)")
    influence_px: float = spec(default=_PC.influence_px, gt=0.0, le=1e4)
    damping: float = spec(default=_PC.damping, ge=0.0, le=10.0)
    gamma: float = spec(default=_PC.gamma, ge=0.0, le=1e6, help="γ (eq. 7)")
    chi: float = spec(default=_PC.chi, ge=0.0, le=1e6, help="χ (eq. 7)")
    joint_margin_deg: float = spec(default=_deg(_PC.joint_margin_rad), ge=0.0, le=90.0)
    joint_influence_deg: float = spec(default=_deg(_PC.joint_influence_rad), gt=0.0, le=180.0)
    period_s: float = spec(default=_PC.period_s, gt=0.0, le=10.0, help="T between waypoints (eq. 32)")
    max_steps_factor: float = spec(default=_PC.max_steps_factor, ge=1.0, le=1000.0)
    replan_threshold_px: float = spec(default=_PC.replan_threshold_px, ge=0.0, le=1e4, help="0: off")
    max_replans: int = spec(default=_PC.max_replans, ge=0, le=100)
    stall_window: int = spec(default=_PC.stall_window, ge=2, le=1_000_000)
    stall_fraction: float = spec(default=_PC.stall_fraction, gt=0.0, le=1.0)
    secant_rate: float = spec(default=_PC.secant_rate, ge=0.0, le=1.0, help="β of the L̂ update (0: off)")
    secant_window: int = spec(default=_PC.secant_window, ge=1, le=10_000)

    def planner_config(self) -> PlannerConfig:
        """The section in SI units (raises InputError naming a `planner.` key)."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        for key in ("joint_margin", "joint_influence"):
            kw[f"{key}_rad"] = float(np.deg2rad(kw.pop(f"{key}_deg")))
        return PlannerConfig(**kw)


@dataclass(frozen=True)
class LoopConfig:
    converge_px: float = spec(default=1.0, gt=0.0)
    converge_frames: int = spec(default=3, ge=1)
    tag_lost_timeout_s: float = spec(default=0.5, gt=0.0, le=10.0)
    max_duration_s: float = spec(default=60.0, gt=0.0)
    command_timeout_s: float = spec(default=0.1, gt=0.0, le=1.0, help="speedStop when no fresh command")


@dataclass(frozen=True)
class EmulatorConfig:
    start: bool = True
    profile: Literal["e-series", "cb3"] | None = spec(default=None, help="default: the model's generation")
    model: str | None = spec(default=None, help="the emulated arm; default robot.model")
    tcp_offset: PoseConfig = field(default_factory=PoseConfig)  # the emulated controller's TCP offset


@dataclass(frozen=True)
class SimConfig:
    """Simulated cell: the emulator, the rendered camera and where the target and the arm start."""

    emulator: EmulatorConfig = field(default_factory=EmulatorConfig)
    fovy_deg: float = spec(default=60.0, gt=5.0, le=150.0)
    noise_std: float = spec(default=0.0, ge=0.0, le=50.0)
    camera_timing: Literal["on-demand", "free-running"] = spec(
        default="on-demand", help="on-demand: a frame rendered when the loop asks (never dropped, a slow "
        "loop slows the camera); free-running: frames on the camera's own clock at camera.rate_hz like a "
        "real camera, the loop takes the newest, missed frames are dropped and counted")
    render_process: bool = spec(
        default=True, help="free-running frames rendered in a process of their own (a camera does not share "
        "the loop's CPU time and interpreter lock); false: in a thread of the daemon's process")
    target_in_base: PoseConfig = field(default_factory=lambda: PoseConfig((-0.45, -0.15, 0.10)))
    start_offset: PoseConfig = field(
        default_factory=lambda: PoseConfig((0.04, -0.03, 0.05), (8.0, -6.0, 20.0)),
    )
    home_q_deg: Vec3 = spec(length=6, default=(0.0, -90.0, 90.0, -90.0, -90.0, 0.0))


@dataclass(frozen=True)
class RecordConfig:
    folder: str | None = None
    image_encoding: Literal["jpeg", "raw"] = "jpeg"
    live_view_port: int = spec(default=8765, ge=0, le=65535, help="--live-view's Foxglove websocket port "
                               "(0: any free port); printed at start")


@dataclass(frozen=True)
class Config:
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    goal: GoalConfig = field(default_factory=GoalConfig)
    law: LawConfig = field(default_factory=LawConfig)
    planner: PlannerSection = field(default_factory=PlannerSection)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    sim: SimConfig | None = None
    record: RecordConfig = field(default_factory=RecordConfig)
    source: str = "(defaults)"


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    """Reads and validates a config file; ConfigError names the file and the key.

    A `camera.calibration_file` (written by `vservo calib`) is resolved relative to the config file; its
    hand-eye pose `camera_in_flange` is used unless the config sets `camera.camera_in_flange` itself."""
    data = apply_overrides(read_yaml(path), overrides or [], str(path))
    if "source" in data:
        data = {k: v for k, v in data.items() if k != "source"}
    data = _with_calibration_file(data, Path(path))
    data = with_board_file(data, Path(path))
    return config_from_dict(data, str(path))


def _check_models(config: Config, source: str) -> None:
    """robot.model and sim.emulator.model name an arm vservo has figures for (one line otherwise)."""
    keys = [("robot.model", config.robot.model)]
    if config.sim is not None and config.sim.emulator.model is not None:
        keys.append(("sim.emulator.model", config.sim.emulator.model))
    for key, name in keys:
        try:
            get_model(name)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {key}: {exc.message}") from None


def emulated_model(config: Config) -> str:
    """The arm the simulated cell's emulator impersonates: sim.emulator.model, else robot.model."""
    sim = config.sim
    return sim.emulator.model if sim is not None and sim.emulator.model else config.robot.model


def _with_calibration_file(data: dict, config_path: Path) -> dict:
    camera = data.get("camera")
    if not isinstance(camera, dict) or not isinstance(camera.get("calibration_file"), str):
        return data
    calib_path = resolve_beside(camera["calibration_file"], config_path)
    if not calib_path.is_file():
        raise ConfigError(f"{config_path}: camera.calibration_file: {calib_path} not found")
    from vservo.calib.calibration_file import load as load_calibration

    try:
        calib = load_calibration(calib_path)
    except InputError as exc:
        raise ConfigError(f"{config_path}: camera.calibration_file: {exc.message}") from None
    camera = {**camera, "calibration_file": str(calib_path)}
    if "camera_in_flange" not in camera:
        if calib.X_EC is not None:
            camera["camera_in_flange"] = calib.to_dict()["camera_in_flange"]
        else:
            log.warning("%s", no_hand_eye_warning(calib_path, calib.kind))
    return {**data, "camera": camera}


def no_hand_eye_warning(calib_path: Path | str, kind: str) -> str:
    """The warning for a calibration file without a hand-eye transform and a config without
    camera.camera_in_flange: X_EC is then the default."""
    from vservo.calib.calibration_formats import FORMAT_NAMES

    t = CameraConfig().camera_in_flange
    mm = ", ".join(f"{1000 * v:g}" for v in t.translation_m)
    return (f"{calib_path} ({FORMAT_NAMES[kind]}) has no hand-eye transform and the config sets no "
            f"camera.camera_in_flange: X_EC is the default ({mm}) mm, rotation "
            f"{list(t.rotation_uthetadeg)}°; run `vservo calib handeye` or set camera.camera_in_flange")


def config_from_dict(data: dict, source: str = "(dict)") -> Config:
    """Validates `data` (schema, law and its parameters); every error of it in one ConfigError, one line
    each."""
    errors = _law_errors(data.get("law"), source)
    try:
        config = load_into(Config, data, source)
    except ConfigError as exc:
        raise ConfigError("\n".join([*exc.message.splitlines(), *errors])) from None
    if errors:
        raise ConfigError("\n".join(errors))
    _check_models(config, source)
    try:
        config.planner.planner_config()  # its own cross-checks, at load, not at the first tick
    except InputError as exc:
        raise ConfigError(f"{source}: {exc.message}") from None
    _check_target(config, source)
    _check_stereo(config, source)
    _check_oak(config, source)
    return _replace_source(config, source)


def _check_target(config: Config, source: str) -> None:
    """target.family is one the detector knows, tag_id is in it, the board is sound (board_config.py)."""
    t = config.target
    errors = family_errors(t.family, "target.family", source)
    if not errors and t.board is not None:
        errors = board_errors(t.board, t.family, source, "target.board")
        if not errors and config.camera.roi_tracking:
            errors = [f"{source}: camera.roi_tracking: follows one tag, not a target.board; set it false"]
        if not errors and config.law.name == "planned":  # its plan is of a fixed set of points
            errors = [f"{source}: law.name: planned plans the corners of one tag; with a target.board the "
                      "markers seen change from tick to tick: choose another law"]
    elif not errors and t.tag_id >= dictionary_size(t.family):
        errors = [f"{source}: target.tag_id: {t.tag_id} is not in {t.family} "
                  f"(ids 0..{dictionary_size(t.family) - 1})"]
    if errors:
        raise ConfigError("\n".join(errors))


def _check_stereo(config: Config, source: str) -> None:
    cc = config.camera
    if cc.depth_source == "stereo" and not cc.stereo:
        raise ConfigError(f"{source}: camera.depth_source: 'stereo' needs camera.stereo: true")
    if cc.stereo and cc.driver == "uvc":
        raise ConfigError(f"{source}: camera.stereo: the uvc driver has one view (use oak or sim)")
    if cc.stereo and cc.roi_tracking:  # the tracker follows one view; the right one is a band search
        raise ConfigError(f"{source}: camera.roi_tracking: not with camera.stereo (the right view is "
                          "searched in the left corners' epipolar band)")
    if cc.stereo and config.target.board is not None:  # the right view is matched to one tag's corners
        raise ConfigError(f"{source}: camera.stereo: servoes on one tag; not with a target.board")


def _check_oak(config: Config, source: str) -> None:
    """The OAK-only keys with an OAK; a mono camera at one of its modes and within its rate; the device's
    AprilTag node for a family it knows, on one view."""
    from vservo.drivers.oak import FAMILIES as OAK_FAMILIES
    from vservo.drivers.oak import MONO_MAX_FPS, MONO_SOCKETS

    cc, errors = config.camera, []
    for key in ("oak_socket", "tag_detector"):  # set away from their defaults only for an OAK
        value = getattr(cc, key)
        if value != getattr(CameraConfig, key) and cc.driver != "oak":
            errors.append(f"{source}: camera.{key}: {value!r} needs camera.driver: oak")
    if cc.oak_socket in MONO_SOCKETS and cc.driver == "oak":
        top = MONO_MAX_FPS.get((cc.width, cc.height))
        modes = ", ".join(f"{w}x{h} (≤ {f:g} fps)" for (w, h), f in MONO_MAX_FPS.items())
        if cc.stereo:
            errors.append(f"{source}: camera.oak_socket: camera.stereo uses CAM_B and CAM_C as a pair; "
                          "leave oak_socket at CAM_A")
        elif top is None:
            errors.append(f"{source}: camera.width/height: {cc.width}x{cc.height} is not a mode of the "
                          f"{cc.oak_socket} mono camera: {modes}")
        elif cc.rate_hz > top:
            errors.append(f"{source}: camera.rate_hz: {cc.rate_hz:g} fps is over the {cc.oak_socket} mono "
                          f"camera's {top:g} fps at {cc.width}x{cc.height}")
    if cc.tag_detector == "oak-device" and cc.driver == "oak":
        if config.target.marker_family not in OAK_FAMILIES:
            errors.append(f"{source}: camera.tag_detector: the OAK's AprilTag node knows "
                          f"{', '.join(OAK_FAMILIES)}, not {config.target.marker_family!r}")
        if cc.stereo or cc.roi_tracking:
            which = "camera.stereo" if cc.stereo else "camera.roi_tracking"
            errors.append(f"{source}: camera.tag_detector: oak-device searches the one view on the device; "
                          f"not with {which}")
    if errors:
        raise ConfigError("\n".join(errors))


def _law_errors(law: object, source: str) -> list[str]:
    """law.name must be a registered law and law.params its declared parameters (servo/laws/params.py)."""
    if not isinstance(law, dict):
        return []  # the schema reports a wrong type
    name, params = law.get("name", LawConfig.name), law.get("params")
    if not isinstance(name, str):
        return []
    if name not in REGISTERED:
        return [f"{source}: law.name: unknown control law {name!r} (known: {', '.join(LAW_NAMES)})"]
    if not isinstance(params, dict):
        return []
    return [f"{source}: law.params.{key}: {what}" for key, what in param_errors(name, params)]


def _replace_source(config: Config, source: str) -> Config:
    from dataclasses import replace

    return replace(config, source=source)
