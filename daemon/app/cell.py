"""Wiring a cell from its config: emulator (sim only), camera, detector, robot, law, safety filter.

`Cell` is a context manager that owns every device and releases them in reverse order, the robot first
(stopped), whatever happened."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vservo.daemon.app.gc_policy import freeze_heap
from vservo.daemon.command_channel import CommandChannel
from vservo.daemon.config import Config, SimConfig, emulated_model
from vservo.daemon.mount_config import (
    desired_marker_in_camera,
    desired_marker_in_part,
    fixed_poses,
    sim_fixed_poses,
)
from vservo.daemon.pipeline import Pipeline, PipelineSettings
from vservo.daemon.plan_worker import ProcessPlanWorker
from vservo.drivers.interfaces import Camera, Detector, Frame, Robot, RobotState
from vservo.drivers.tag_roi import RoiTagDetector
from vservo.servo.collision.model import collision_model
from vservo.servo.errors import ConfigError, InputError
from vservo.servo.kinematics import URModel, get_model
from vservo.servo.laws.base import ControlLaw
from vservo.servo.laws.registry import make_law
from vservo.servo.safety.filter import SafetyFilter
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.safety.watchdogs import age_limit_s
from vservo.servo.schema import SettingsError
from vservo.servo.se3 import inv
from vservo.servo.target import Board

log = logging.getLogger(__name__)


def X_EC_of(config: Config) -> np.ndarray:
    return config.camera.camera_in_flange.matrix()


def sim_initial_q(config: Config, sim: SimConfig) -> np.ndarray:
    """Joint angles that put the camera at `sim.start_offset` from the desired camera pose D:
    X_BC0 = X_BT · X_TD · X_DC0, X_BE0 = X_BC0 · X_EC⁻¹. With a fixed camera, the tool's marker at
    `sim.start_offset` from its desired pose M* in the real cell: X_BM0 = X_BM* · X_M*M0,
    X_BE0 = X_BM0 · X_EM⁻¹."""
    if config.camera.mount == "fixed":
        X_BE0 = sim_desired_marker_in_base(config, sim) @ sim.start_offset.matrix() @ inv(
            sim_fixed_poses(config)[1])
    else:
        X_BT = sim.target_in_base.matrix()
        X_TD = config.goal.camera_in_target.matrix()
        X_BE0 = X_BT @ X_TD @ sim.start_offset.matrix() @ inv(X_EC_of(config))
    q0 = get_model(emulated_model(config)).ik(X_BE0, np.deg2rad(sim.home_q_deg))  # the flange: X_EP = I
    if q0 is None:
        raise ConfigError(f"{config.source}: sim.start_offset: the start pose is out of the arm's reach")
    return q0


def sim_desired_marker_in_base(config: Config, sim: SimConfig) -> np.ndarray:
    """Where the fixed camera's run would put the tool's marker in the simulated cell, X_BM*: the part's
    X_BT · X_PM* in the relative task, else the real camera's X_BC · X_CM*."""
    X_PM = desired_marker_in_part(config)
    if X_PM is not None:
        return sim.target_in_base.matrix() @ X_PM
    X_CM = desired_marker_in_camera(config)
    assert X_CM is not None, "a fixed camera's goal is one of the marker goals (mount_problems)"
    return sim_fixed_poses(config)[0] @ X_CM


def target_board(config: Config) -> Board | None:
    """The target's board of markers, None for a single tag."""
    return config.target.board.board() if config.target.board is not None else None


def _marker_sizes(config: Config) -> dict[int, float] | None:
    """Each board marker's own size (for its pose), None for one tag."""
    board = target_board(config)
    return None if board is None else dict(zip(board.ids, board.sizes_m, strict=True))


def make_tag_detector(config: Config) -> Detector:
    """The OpenCV detector for the target's family, with each board marker's own size for its pose."""
    from vservo.drivers.apriltag_cv import ArucoTagDetector

    return ArucoTagDetector(config.target.marker_family, tag_size_m=config.target.tag_size_m,
                            tag_sizes_m=_marker_sizes(config))


def device_tag_detector(config: Config, camera: Camera) -> Detector:
    """camera.tag_detector: oak-device: the tags the OAK's AprilTag node found in each frame, refined on
    the host (drivers/oak_tags.py)."""
    from vservo.drivers.oak_tags import DeviceTagDetector

    return DeviceTagDetector(lambda: getattr(camera, "detections", None), config.target.marker_family,
                             tag_size_m=config.target.tag_size_m, tag_sizes_m=_marker_sizes(config))


def law_from_config(config: Config) -> ControlLaw:
    """The configured law (servo.laws.registry.make_law builds it by name); errors name the file."""
    wiring: dict[str, object] = {}
    if config.law.name == "planned":  # plans in joint space and checks the plan against the limits
        from vservo.servo.planning.planner import RobotKinematics

        arm = get_model(config.robot.model)  # the flange (no TCP offset): X_EC is flange to camera
        limits = make_limits(config, arm)
        wiring = {"robot": RobotKinematics(arm.fk, arm.jacobian, limits.q_lo, limits.q_hi, X_EC_of(config)),
                  "limits": limits, "config": config.planner,
                  # the plan waits through a stall longer than the command timeout (servo/laws/planned.py)
                  "max_clock_step_s": config.loop.command_timeout_s}
    try:
        return make_law(config.law.name, wiring, gain=config.law.gain, **config.law.params)
    except ConfigError as exc:
        raise ConfigError(f"{config.source}: law: {exc.message}") from None
    except InputError as exc:
        raise ConfigError(f"{config.source}: law: {exc.message}") from None


def make_limits(config: Config, arm: URModel | None = None) -> SafetyLimits:
    """The safety limits of the config for `arm` (default: robot.model): its joint limits."""
    arm = arm or get_model(config.robot.model)
    try:
        return config.limits.for_arm(arm, 1.0 / config.camera.rate_hz)
    except SettingsError as exc:
        raise SettingsError([(f"limits.{k}", m) for k, m in exc.problems], config.source) from None


def make_safety(config: Config, arm: URModel | None = None) -> SafetyFilter:
    """The filter for `arm` (default: robot.model with a zero TCP offset): its joint limits, its TCP
    Jacobian and its collision model in the config's cell."""
    arm = arm or get_model(config.robot.model)
    limits = make_limits(config, arm)
    return SafetyFilter(limits, arm.jacobian, collision_model(arm.name, config.cell, limits.clearance_m))


def connected_arm(config: Config, robot: Robot) -> URModel:
    """robot.model with the TCP offset the connected controller reported."""
    arm = get_model(config.robot.model)
    X_EP = robot.tcp_offset()
    return arm if X_EP is None else arm.with_tcp(X_EP)


def pipeline_settings(config: Config, X_EP: np.ndarray | None = None) -> PipelineSettings:
    """The pipeline's settings, shared by the live cell and replay (so both decide the same). A frame is
    late when older than 3 periods or more than 4 periods after the previous one, and never before the
    command timeout (which has stopped the arm by then): at 30 Hz the periods decide, at 120 Hz the
    timeout does, so a fast loop is not held for ages a 30 Hz loop would accept. The controller reports
    and commands the TCP P, not the flange E: with a TCP offset X_EP the camera's pose in that frame is
    X_PC = X_EP⁻¹ · X_EC."""
    X_PC = X_EC_of(config) if X_EP is None else inv(X_EP) @ X_EC_of(config)
    X_TD, fixed = config.goal.camera_in_target.matrix(), {}
    if config.camera.mount == "fixed":  # the target is the tool's marker, its goal X_CM* (servo/mount.py)
        X_CM = desired_marker_in_camera(config)
        X_TD = inv(X_CM) if X_CM is not None else np.eye(4)  # the relative task's goal is made per tick
        fixed = dict(X_BC=fixed_poses(config)[0], part_tag_id=config.target.part_tag_id,
                     X_PM=desired_marker_in_part(config))
    return PipelineSettings(
        tag_id=config.target.tag_id, tag_size_m=config.target.tag_size_m, X_EC=X_PC,
        X_TD=X_TD, converge_px=config.loop.converge_px,
        converge_frames=config.loop.converge_frames, tag_lost_timeout_s=config.loop.tag_lost_timeout_s,
        max_frame_age_s=age_limit_s(3.0, config.camera.rate_hz, config.loop.command_timeout_s),
        max_frame_interval_s=age_limit_s(4.0, config.camera.rate_hz, config.loop.command_timeout_s),
        board=target_board(config),
        min_markers=config.target.board.min_markers if config.target.board is not None else 1,
        depth_source=config.camera.depth_source,
        stereo_noise_px=(config.camera.stereo_noise_px[0], config.camera.stereo_noise_px[1]),
        **fixed,
    )


def in_process_robot(config: Config) -> Robot:
    """The ur-rtde clients in this process (URRobot), for Wrappers.robot: a pause of this interpreter
    (a long GIL hold) can then starve the RTDE watchdog."""
    from vservo.drivers.ur_robot import URRobot

    rc = config.robot
    return URRobot(rc.host, frequency=rc.frequency_hz, watchdog_hz=rc.watchdog_hz,
                   connect_timeout=rc.connect_timeout_s, model=rc.model)


def warm_up(pipeline: Pipeline, frame: Frame) -> None:
    """One tick on the first frame before the robot is connected (so before the RTDE watchdog is
    armed), its result dropped: the first detection and law step pay one-time costs (lazy imports,
    OpenCV and BLAS set-up, 50–65 ms measured) that would otherwise fall on the first servo tick. The
    robot state is a neutral one (base pose, at rest); the pipeline is reset afterwards. A law that plans
    (`planned`) is warmed up as classic IBVS: a plan from that neutral state would mean nothing (its joint
    path starts at q = 0, a singularity) and would take a while."""
    if pipeline.plans_ahead:
        pipeline = Pipeline(pipeline.detector, make_law("ibvs"), pipeline.safety, pipeline.settings)
    rest = RobotState(q=np.zeros(6), qd=np.zeros(6), X_BE=np.eye(4), V_B=np.zeros(6), timestamp=0.0,
                      t_received=frame.t_capture)
    try:
        pipeline.tick(frame, rest, frame.t_capture)
    except Exception as exc:  # a bad first frame is the loop's to judge, with the arm connected
        log.warning("warm-up tick: %s: %s", type(exc).__name__, exc)
    finally:
        pipeline.reset()


@dataclass(frozen=True)
class Wrappers:
    """Hooks at the hardware boundary (fault injection, tests): each gets the real device, returns the
    one the cell uses."""

    camera: Callable[[Camera], Camera] | None = None
    detector: Callable[[Detector], Detector] | None = None
    # builds the robot (not connected); default: the supervised link (drivers/robot_link/proxy.py), whose
    # child process feeds the RTDE watchdog whatever this process does
    robot: Callable[[Config], Robot] | None = None


def tracker_hook(roi: RoiTagDetector | None) -> Callable[[np.ndarray], None] | None:
    """What the pipeline tells each commanded camera twist: the ROI tracker's prediction input."""
    return roi.note_twist if roi is not None else None


@dataclass
class CellParts:
    camera: Camera
    robot: Robot
    channel: CommandChannel  # the only path for commands; its keep-alive runs from connect on
    detector: Detector
    pipeline: Pipeline
    arm: URModel  # robot.model with the controller's TCP offset: build further pipelines for it
    # camera.roi_tracking: the tracker inside `detector`, told every commanded camera twist
    roi: RoiTagDetector | None = None
    # where a law that plans has its plans made (daemon/plan_worker.py); the cell stops it on close
    plan_worker: ProcessPlanWorker | None = None

    def pipeline_for(self, law: ControlLaw, safety: SafetyFilter, settings: PipelineSettings) -> Pipeline:
        """A pipeline on this cell's detector (another law, goal or limits for the next run)."""
        return Pipeline(self.detector, law, safety, settings, on_command=tracker_hook(self.roi),
                        plan_worker=self.plan_worker)


class Cell(contextlib.AbstractContextManager):
    def __init__(self, config: Config, wrappers: Wrappers | None = None) -> None:
        self.config = config
        self.wrappers = wrappers or Wrappers()
        self._stack = contextlib.ExitStack()
        self.emulator = None
        self.parts: CellParts | None = None

    def __enter__(self) -> Cell:
        try:
            self.parts = self._open()
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._stack.close()

    def _open(self) -> CellParts:
        config = self.config
        law = law_from_config(config)
        safety = make_safety(config)  # bad limits fail before any device is opened
        detector, roi = self._detector()
        # the planner's process, started now when the configured law plans (its imports take a second),
        # else on the first plan a run asks for (a service's run may name another law)
        plan_worker = ProcessPlanWorker()
        self._stack.callback(plan_worker.close)
        if config.law.name == "planned":
            plan_worker.start()
        if config.sim is not None and config.sim.emulator.start:
            self.start_emulator(config.sim)
        # the camera first, and one frame read: a missing camera fails before the robot is touched, and
        # its slow first frame (renderer or pipeline start) cannot starve the watchdog keep-alive
        camera = self.open_camera()
        if config.camera.tag_detector == "oak-device":
            detector = device_tag_detector(config, camera)
        if self.wrappers.detector is not None:
            detector = self.wrappers.detector(detector)
        if self.wrappers.camera is not None:
            camera = self.wrappers.camera(camera)
        frame = camera.read(config.camera.frame_timeout_s + 5.0)
        warm_up(Pipeline(detector, law, safety, pipeline_settings(config), plan_worker=plan_worker), frame)
        # the start-up heap (numpy, OpenCV, MuJoCo, ur-rtde) frozen before the watchdog is armed: the one
        # full collection that walks it runs now (240 ms measured under load), none after (gc_policy.py)
        freeze_heap()
        robot, channel = self._robot()
        # the filter and the frame change for the arm really connected (its TCP offset)
        arm = connected_arm(config, robot)
        log.info("arm %s, TCP offset %s m from the controller", arm.name,
                 np.round(arm.X_EP[:3, 3], 4).tolist())
        safety = make_safety(config, arm)
        settings = pipeline_settings(config, arm.X_EP)
        pipeline = Pipeline(detector, law, safety, settings, on_command=tracker_hook(roi),
                            plan_worker=plan_worker)
        return CellParts(camera, robot, channel, detector, pipeline, arm, roi, plan_worker)

    def _detector(self) -> tuple[Detector, RoiTagDetector | None]:
        """The configured detector, and its ROI tracker when camera.roi_tracking (the same object)."""
        detector = make_tag_detector(self.config)
        if self.config.camera.roi_tracking:
            roi = RoiTagDetector(detector, tag_id=self.config.target.tag_id)
            return roi, roi
        return detector, None

    def start_emulator(self, sim: SimConfig) -> None:
        from vservo.sim_backends.ur_emulator.link import EmulatorProcess

        q0 = sim_initial_q(self.config, sim)
        tcp = sim.emulator.tcp_offset
        self.emulator = self._stack.enter_context(
            EmulatorProcess(self.config.robot.host, profile=sim.emulator.profile, initial_q=q0,
                            model=emulated_model(self.config),
                            tcp_offset=[*tcp.translation_m, *np.deg2rad(tcp.rotation_uthetadeg)])
        )

    def _robot(self) -> tuple[Robot, CommandChannel]:
        """Connects (which arms the RTDE watchdog) and starts the keep-alive at once."""
        rc = self.config.robot
        if self.wrappers.robot is not None:
            robot = self.wrappers.robot(self.config)
        else:
            from vservo.drivers.robot_link.proxy import supervised_robot
            robot = supervised_robot(self.config)
        robot.connect()
        self._stack.callback(robot.close)
        lim = self.config.limits
        brake_s = max(lim.max_linear_m_s, lim.max_angular_rad_s) / rc.stop_decel_m_s2 + 0.1
        channel = CommandChannel(robot, self.config.loop.command_timeout_s, rc.stop_decel_m_s2,
                                 brake_s=brake_s)
        channel.start()
        self._stack.callback(channel.close)
        return robot, channel

    def open_camera(self) -> Camera:
        cc = self.config.camera
        if cc.driver == "sim":
            camera = self._sim_camera()
        elif cc.driver == "uvc":
            from vservo.calib.calibration_file import camera_of
            from vservo.drivers.uvc import open_uvc_camera

            camera = open_uvc_camera(cc, camera_of(cc.calibration_file))
        else:
            from vservo.drivers.oak import open_oak_camera

            camera = open_oak_camera(cc, self.config.target.marker_family)
        self._stack.callback(camera.close)
        return camera

    def _sim_camera(self) -> Camera:
        """The rendered camera; with sim.camera_timing free-running it renders in a process of its own
        (sim_backends/render_process.py), as a real camera exposes whatever the loop is doing."""
        from vservo.sim_backends.sim_camera import SimCamera
        from vservo.sim_backends.ur_emulator.link import EmulatorJoints

        sim = self.config.sim
        if sim is None:
            raise ConfigError(f"{self.config.source}: camera.driver: 'sim' needs a sim section")
        cc = self.config.camera
        kwargs = dict(
            width=cc.width, height=cc.height, fovy_deg=sim.fovy_deg, X_EC=X_EC_of(self.config),
            X_BT=sim.target_in_base.matrix(), tag_id=self.config.target.tag_id,
            tag_size_m=self.config.target.tag_size_m, rate_hz=cc.rate_hz, noise_std=sim.noise_std,
            arm=get_model(emulated_model(self.config)), tag_family=self.config.target.marker_family,
            board=target_board(self.config),
            stereo_baseline_m=cc.stereo_baseline_m if cc.stereo else None, timing=sim.camera_timing,
            cell=self.config.cell,
        )
        if cc.mount == "fixed":  # the camera on its stand, the marker on the tool, the part's on the table
            X_BC, X_EM = sim_fixed_poses(self.config)
            kwargs.update(X_BC=X_BC, X_EM=X_EM, part_tag_id=self.config.target.part_tag_id)
        if sim.camera_timing == "free-running" and sim.render_process:
            from vservo.sim_backends.render_process import RenderProcessCamera

            return RenderProcessCamera(self.config.robot.host, kwargs, np.deg2rad(sim.home_q_deg))
        return SimCamera(joint_state=EmulatorJoints(self.config.robot.host), **kwargs)
