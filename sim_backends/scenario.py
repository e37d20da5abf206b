"""The papers' benchmark scenarios: YAML loader (docs/facts/papers.md format), a kinematic closed loop that
integrates the camera twist exactly on SE(3), runaway detection and the metrics `vservo bench scenarios`
reports."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vservo.drivers import yaml_file
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError, VservoError
from vservo.servo.estimation import depths_from_model, refine_pose
from vservo.servo.kinematics import MODELS, get_model
from vservo.servo.laws.base import ControlLaw, Goal, Observation, rms_error_px
from vservo.servo.planning.planner import PlannerConfig, RobotKinematics
from vservo.servo.pose_setting import Pose
from vservo.servo.schema import file_fields, load, setting
from vservo.servo.se3 import exp_se3, inv, make_pose, transform_points
from vservo.servo.stereo import StereoView, fit_pose, triangulate

Array = NDArray[np.float64]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
MAX_POINTS = 1000  # target points of a scenario (the papers use 4 to 8)
MAX_IMAGE_PX = 100_000
MAX_FOCAL_PX = 1e6  # focal lengths 1..1e6 px, principal point within ±1e6 px
MAX_DISTANCE_M = 1000.0  # target points and camera positions


@dataclass(frozen=True)
class CalibrationCase:
    """One calibration of the planned scheme (002 §VII-C): relative intrinsics error and the d̂* used, and
    the largest tracking error the paper reports for it (px), when it does."""

    name: str = setting(help="the case's name (correct, coarse, bad)")
    intrinsics_error: float = setting(ge=0.0, le=0.99, help="relative error of fx, fy, cx, cy")
    d_star_m: float = setting(ge=1e-3, le=MAX_DISTANCE_M, help="the d̂* the planner is given")
    paper_tracking_px: float | None = setting(default=None, ge=0.0, le=1e4,
                                              help="the largest tracking error the paper reports")


@dataclass(frozen=True)
class ScenarioRobot:
    """The arm carrying the camera: base pose in the target frame X_TB, initial joints, joint limits
    (the model's, or tighter software limits of the cell) and the camera on the flange X_EC (derived
    from the initial camera pose)."""

    model: str
    X_TB: Array
    q0: Array
    q_min: Array
    q_max: Array
    X_EC: Array

    def kinematics(self) -> RobotKinematics:
        arm = get_model(self.model)
        return RobotKinematics(arm.fk, arm.jacobian, self.q_min, self.q_max, self.X_EC)

    def camera_in_target(self, q: Array) -> Array:
        return self.X_TB @ get_model(self.model).fk(q) @ self.X_EC


@dataclass(frozen=True)
class ScenarioStereo:
    """A rectified stereo rig (001 Sec. 4.2): the scenario's camera is the left one, the right one sits
    `baseline_m` along its x axis with the same intrinsics. Each pixel coordinate of both views gets
    independent uniform noise of ±noise_px (u, v), then is rounded to the `quantisation_px` grid."""

    baseline_m: float = setting(default=0.075, ge=1e-3, le=10.0, help="the OAK's 7.5 cm by default")
    noise_px: tuple[float, ...] = setting(default=(0.0, 0.0), length=2, ge=0.0, le=100.0,
                                          help="uniform corner noise half-width (u, v)")
    quantisation_px: float = setting(default=0.0, ge=0.0, le=100.0)

    @property
    def X_RL(self) -> Array:
        return make_pose(None, [-self.baseline_m, 0.0, 0.0])

    @property
    def sigma_px(self) -> Array:
        """Standard deviation (u, v) of the uniform noise: half-width / √3."""
        return np.asarray(self.noise_px) / np.sqrt(3.0)


@dataclass(frozen=True)
class Scenario:
    """One benchmark case: camera, target model points in T, initial and desired camera poses X_TC."""

    name: str
    camera: PinholeCamera
    points_T: Array
    X_TC_initial: Array
    X_TC_desired: Array
    source: str = ""
    notes: str = ""
    path: str = ""
    planner: dict[str, Any] = field(default_factory=dict)  # PlannerConfig keys for the `planned` law
    calibration_cases: tuple[CalibrationCase, ...] = ()
    robot: ScenarioRobot | None = None
    stereo: ScenarioStereo | None = None
    noise_px: float = 0.0  # `planned` is also run with this uniform ± corner noise (planner.noise_px)


# --- loading: the scenario file's settings (servo/schema.py) -----------------------------------------------


@dataclass(frozen=True)
class ScenarioCamera:
    """The pinhole camera of a scenario (pixels); `stereo`: a rectified pair with this as its left view."""

    fx: float = setting(ge=1.0, le=MAX_FOCAL_PX)
    fy: float = setting(ge=1.0, le=MAX_FOCAL_PX)
    cx: float = setting(ge=-MAX_FOCAL_PX, le=MAX_FOCAL_PX)
    cy: float = setting(ge=-MAX_FOCAL_PX, le=MAX_FOCAL_PX)
    width: int = setting(ge=1, le=MAX_IMAGE_PX)
    height: int = setting(ge=1, le=MAX_IMAGE_PX)
    stereo: ScenarioStereo | None = setting(default=None, help="a rectified stereo pair (001 Sec. 4.2)")

    def pinhole(self) -> PinholeCamera:
        return PinholeCamera(self.fx, self.fy, self.cx, self.cy, self.width, self.height)


@dataclass(frozen=True)
class ScenarioTarget:
    points_m: tuple[tuple[float, ...], ...] = setting(length=(3, MAX_POINTS), ge=-MAX_DISTANCE_M,
                                                      le=MAX_DISTANCE_M, help="the target's points in T")

    def problems(self) -> Iterator[tuple[str, str]]:
        """The target must be a target: each point [x, y, z], no point given twice, not all on one line
        (the image of a line does not determine the camera's rotation about it, and the interaction
        matrix of coincident points is singular)."""
        bad = next((k for k, p in enumerate(self.points_m) if len(p) != 3), None)
        if bad is not None:
            yield f"points_m[{bad}]", f"expected 3 values [x, y, z], got {len(self.points_m[bad])}"
            return
        P = np.asarray(self.points_m, dtype=float)
        d = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2)
        same = np.argwhere(np.triu(d <= 1e-9 * max(float(d.max()), 1.0), k=1))
        if len(same):
            i, j = same[0]
            yield f"points_m[{j}]", f"is the same point as target.points_m[{i}]"
        elif np.linalg.svd(P - P.mean(axis=0), compute_uv=False)[1] <= 1e-9 * np.linalg.norm(P - P.mean(0)):
            yield "points_m", "the points are on one line; a target needs points in a plane or 3-D"


@dataclass(frozen=True)
class ScenarioView:
    camera_in_target: Pose = setting(help="X_TC: the camera's pose in the target frame")


@dataclass(frozen=True)
class ScenarioPlanner(PlannerConfig):
    """A scenario's `planner:` section: PlannerConfig's keys, and the calibration cases of §VII-C with the
    corner noise the cases are also run with."""

    calibration_cases: tuple[CalibrationCase, ...] = setting(default=(), help="the cases of §VII-C")
    noise_px: float = setting(default=0.0, ge=0.0, le=100.0, help="the planned cases are also run with "
                              "this uniform ± corner noise")


@dataclass(frozen=True)
class ScenarioRobotFile:
    """The arm carrying the camera: its model, the base in the target frame, the initial joints and,
    optionally, tighter software joint limits (degrees)."""

    model: str = setting(choices=tuple(MODELS), refuse=lambda v: _model_refusal(v))
    base_in_target: Pose = setting(help="X_TB")
    q0_deg: tuple[float, ...] = setting(length=6, ge=-720.0, le=720.0)
    q_min_deg: tuple[float, ...] | None = setting(default=None, length=6, ge=-720.0, le=720.0)
    q_max_deg: tuple[float, ...] | None = setting(default=None, length=6, ge=-720.0, le=720.0)

    def limits_rad(self) -> tuple[Array, Array]:
        arm = get_model(self.model)
        lo = np.deg2rad(self.q_min_deg) if self.q_min_deg is not None else arm.q_lo
        hi = np.deg2rad(self.q_max_deg) if self.q_max_deg is not None else arm.q_hi
        return lo, hi

    def problems(self) -> Iterator[tuple[str, str]]:
        lo, hi = self.limits_rad()
        q0 = np.deg2rad(self.q0_deg)
        if np.any(lo >= hi) or np.any(q0 <= lo) or np.any(q0 >= hi):
            yield "q0_deg", "must lie strictly inside [q_min_deg, q_max_deg]"


@dataclass(frozen=True)
class ScenarioFile:
    """A scenario file (docs/facts/papers.md): the camera, the target, the initial and desired camera
    poses, and for the planner and the arm their sections."""

    camera: ScenarioCamera = setting()
    target: ScenarioTarget = setting()
    initial: ScenarioView = setting()
    desired: ScenarioView = setting()
    name: str | None = setting(default=None, help="default: the file's name")
    source: str = setting(default="", help="the paper, section and figure")
    notes: str = setting(default="")
    planner: ScenarioPlanner | None = setting(default=None, help="the planner of 002 (law planned)")
    robot: ScenarioRobotFile | None = setting(default=None, help="an arm carrying the camera")

    def problems(self) -> Iterator[tuple[str, str]]:
        """The target in front of the camera at both poses; a planned goal inside the planner's margin."""
        P = np.asarray(self.target.points_m, dtype=float)
        for name, view in (("initial", self.initial), ("desired", self.desired)):
            if np.any(transform_points(inv(view.camera_in_target.matrix()), P)[:, 2] <= 0):
                yield f"{name}.camera_in_target", "puts target points behind the camera"
                return
        if self.planner is not None:
            yield from _goal_margin_problems(self.camera.pinhole(), P, self.desired.camera_in_target.matrix(),
                                             self.planner.margin_px)


def _model_refusal(name: object) -> str:
    try:
        get_model(str(name))
    except InputError as exc:
        return exc.message
    return f"unknown robot model {name!r}"


def _robot_of(spec: ScenarioRobotFile, X_TC0: Array) -> ScenarioRobot:
    arm = get_model(spec.model)
    X_TB = spec.base_in_target.matrix()
    q0 = np.deg2rad(spec.q0_deg)
    q_min, q_max = spec.limits_rad()
    X_EC = inv(X_TB @ arm.fk(q0)) @ X_TC0  # the camera on the flange, from the initial camera pose
    return ScenarioRobot(spec.model, X_TB, q0, q_min, q_max, X_EC)


def _given_planner_keys(spec: ScenarioPlanner, raw: object) -> dict[str, Any]:
    """The PlannerConfig settings the file gives (SI, by field name): the run's own defaults stay for
    the others (the law's period is the run's dt, say)."""
    given = raw if isinstance(raw, dict) else {}
    planner_keys = file_fields(PlannerConfig)
    return {planner_keys[k].name: getattr(spec, planner_keys[k].name) for k in given if k in planner_keys}


def parse_scenario(data: Any, origin: str = "<scenario>") -> Scenario:
    """A Scenario from the parsed YAML mapping; InputError names `origin` and every offending key."""
    if not isinstance(data, dict):
        raise InputError(f"{origin}: not a scenario (expected a mapping at the top level)")
    spec = load(ScenarioFile, data, origin)
    X0, Xd = spec.initial.camera_in_target.matrix(), spec.desired.camera_in_target.matrix()
    planner = spec.planner
    return Scenario(
        spec.name if spec.name is not None else Path(origin).stem, spec.camera.pinhole(),
        np.asarray(spec.target.points_m, dtype=float), X0, Xd, spec.source, spec.notes, origin,
        {} if planner is None else _given_planner_keys(planner, data.get("planner")),
        () if planner is None else planner.calibration_cases,
        None if spec.robot is None else _robot_of(spec.robot, X0), spec.camera.stereo,
        noise_px=0.0 if planner is None else planner.noise_px)


def _goal_margin_problems(camera: PinholeCamera, points_T: Array, X_TD: Array, margin: float
                          ) -> Iterator[tuple[str, str]]:
    """A planned scenario's goal view must keep every point the planner's margin inside the image: the plan
    ends there (servo/planning/planner.py). Refused at load, naming the point and by how much."""
    m = camera.border_margin(camera.project(transform_points(inv(X_TD), points_T)))
    j = int(np.argmin(m))
    if m[j] < margin:
        yield "desired.camera_in_target", (f"the goal view puts target point {j} {m[j]:.1f} px from the "
                                           f"image edge, {margin - m[j]:.1f} px inside planner.margin_px "
                                           f"({margin:g} px)")


def load_scenario(path: str | Path) -> Scenario:
    """Reads one scenario file; a missing, unreadable or malformed file raises a one-line InputError."""
    path = Path(path)
    data = yaml_file.read_yaml(path, "scenario")  # bounded, UTF-8, no duplicate keys or alias bombs
    return parse_scenario(data, str(path))


def builtin_scenarios() -> list[Path]:
    """The project's copies of the papers' scenarios."""
    return sorted(SCENARIO_DIR.glob("*.yaml"))


# --- running ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunConfig:
    dt: float = 0.05  # s per control tick
    max_iterations: int = 3000
    tolerance_px: float = 0.5  # converged when the true RMS error stays below this ...
    settle_iterations: int = 10  # ... for this many consecutive ticks
    noise_px: float = 0.0  # uniform ±noise on u (and v unless noise_v_px is given)
    noise_v_px: float | None = None
    quantisation_px: float = 0.0  # pixel grid step (0: none)
    intrinsics_error: float = 0.0  # relative error of the law's camera (PinholeCamera.with_intrinsics_error)
    seed: int = 0
    retreat_bound: float = 5.0  # runaway: distance along the optical axis over the desired one
    stall_iterations: int = 400  # runaway: no new 1 % error minimum for this many ticks
    depth_source: str = "pose"  # "pose": depths of the model at the (estimated) pose; "image": per corner
    depth_noise_m: float = 0.0  # with depth_source "image": uniform ± noise of the depth camera


@dataclass
class RunResult:
    scenario: str
    law: str
    converged: bool
    failure: str | None
    iterations: int
    final_error_px: float
    max_retreat_ratio: float
    min_border_margin_px: float
    path_length_ratio: float | None
    centroid_line_deviation: float | None
    t: Array = field(repr=False)
    X_TC: Array = field(repr=False)  # (K, 4, 4) true camera poses
    points_px: Array = field(repr=False)  # (K, N, 2) true (noise-free) pixels
    error_px: Array = field(repr=False)  # (K,) true RMS error
    V_C: Array = field(repr=False)  # (K, 6) commanded twists (K−1 applied)
    desired_px: Array = field(repr=False)
    q: Array | None = field(default=None, repr=False)  # (K, 6) joint path, when the scenario has a robot
    max_tracking_error_px: float | None = None  # `planned`: largest measured-to-planned point distance
    planned_margin_px: float | None = None  # `planned`: the plan's smallest distance of a point to the edge
    calibration_case: str | None = None
    paper_tracking_px: float | None = None  # the paper's largest tracking error for the case
    noise_px: float = 0.0  # the run's uniform ± corner noise

    def summary(self) -> dict[str, Any]:
        keys = ("scenario", "law", "converged", "failure", "iterations", "final_error_px",
                "max_retreat_ratio", "min_border_margin_px", "path_length_ratio", "centroid_line_deviation")
        extra = ("calibration_case", "max_tracking_error_px", "planned_margin_px", "paper_tracking_px")
        out = {k: _plain(getattr(self, k)) for k in keys}
        out.update({k: _plain(getattr(self, k)) for k in extra if getattr(self, k) is not None})
        if self.noise_px:
            out["noise_px"] = self.noise_px
        return out


def _plain(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return round(float(v), 6) if np.isfinite(v) else None
    return v


class _Sensor:
    """What the law sees: perturbed pixels, the (possibly wrong) camera, depths and a pose estimate."""

    def __init__(self, sc: Scenario, cfg: RunConfig) -> None:
        self.sc, self.cfg = sc, cfg
        self.camera = sc.camera.with_intrinsics_error(cfg.intrinsics_error)
        self.rng = np.random.default_rng(cfg.seed)
        self.estimate = bool(cfg.noise_px or cfg.noise_v_px or cfg.quantisation_px or cfg.intrinsics_error)
        self.estimate = self.estimate or sc.stereo is not None
        self.X_CT_est: Array | None = None

    def pixels(self, uv: Array) -> Array:
        cfg = self.cfg
        if cfg.noise_px or cfg.noise_v_px:
            nv = cfg.noise_px if cfg.noise_v_px is None else cfg.noise_v_px
            uv = uv + self.rng.uniform(-1, 1, uv.shape) * np.array([cfg.noise_px, nv])
        if cfg.quantisation_px:
            uv = np.round(uv / cfg.quantisation_px) * cfg.quantisation_px
        return uv

    def pose(self, X_CT_true: Array, uv: Array, start: Array | None) -> Array:
        """The true pose, or, with perturbations, a refinement on the seen pixels from `start`."""
        if not self.estimate:
            return X_CT_true
        xy = self.camera.pixels_to_normalized(uv)
        return refine_pose(X_CT_true if start is None else start, self.sc.points_T, xy)

    def rig_pixels(self, uv: Array) -> Array:
        """One view of the stereo rig as measured: uniform ±noise_px (u, v), then the pixel grid."""
        rig = self.sc.stereo
        uv = uv + self.rng.uniform(-1, 1, uv.shape) * np.asarray(rig.noise_px)
        if rig.quantisation_px:
            uv = np.round(uv / rig.quantisation_px) * rig.quantisation_px
        return uv

    def observe_stereo(self, X_CT: Array, t: float, q: Array | None) -> Observation:
        """Both views measured, the points triangulated (servo/stereo.py): depths from them, the pose
        fitted to them; the right view goes to the law (disparity)."""
        rig = self.sc.stereo
        p_L = transform_points(X_CT, self.sc.points_T)
        uv_l = self.rig_pixels(self.sc.camera.project(p_L))
        uv_r = self.rig_pixels(self.sc.camera.project(transform_points(rig.X_RL, p_L)))
        P, _ = triangulate(uv_l, self.camera, uv_r, self.camera, rig.X_RL, rig.sigma_px)
        self.X_CT_est = fit_pose(self.sc.points_T, P)
        return Observation(uv_l, self.camera, P[:, 2], self.X_CT_est, t, q=q,
                           stereo=StereoView(uv_r, self.camera, rig.X_RL))

    def observe(self, X_CT: Array, uv_true: Array, t: float, q: Array | None = None) -> Observation:
        if self.sc.stereo is not None:
            return self.observe_stereo(X_CT, t, q)
        uv = self.pixels(uv_true)
        self.X_CT_est = self.pose(X_CT, uv, self.X_CT_est)
        if self.cfg.depth_source == "image":  # a depth camera read at each corner
            Z = depths_from_model(X_CT, self.sc.points_T)
            Z = Z + self.rng.uniform(-1, 1, Z.shape) * self.cfg.depth_noise_m
        else:
            Z = depths_from_model(self.X_CT_est, self.sc.points_T)
        return Observation(uv, self.camera, Z, self.X_CT_est, t, q=q)


def goal_of(sc: Scenario, sensor: _Sensor | None = None) -> Goal:
    """The desired view (taught image, noise-free) with its depths and target pose X_DT."""
    X_DT = inv(sc.X_TC_desired)
    uv = sc.camera.project(transform_points(X_DT, sc.points_T))
    if sensor is not None and sensor.estimate:
        X_DT = sensor.pose(X_DT, uv, X_DT)
    return Goal(uv, depths_from_model(X_DT, sc.points_T), X_DT)


def run_scenario(sc: Scenario, law: ControlLaw, cfg: RunConfig | None = None,
                 calibration_case: str | None = None) -> RunResult:
    """Closed loop: observe, step the law, move the camera by exp(V_C dt) (exact on SE(3)), or, when the
    scenario has a robot, the joints by J_C⁺ V_C dt, until converged or a failure: a point leaves the
    image (`visibility-lost`: it could not be measured), a joint leaves its range, a runaway (retreat
    beyond the bound, a point behind the camera, no progress)."""
    cfg = cfg or RunConfig()
    if cfg.depth_source not in ("pose", "image"):
        raise InputError(f"depth_source must be 'pose' or 'image', got {cfg.depth_source!r}")
    law.reset()
    sensor = _Sensor(sc, cfg)
    goal = goal_of(sc, sensor)
    true_goal_px = sc.camera.project(transform_points(inv(sc.X_TC_desired), sc.points_T))
    c_T = sc.points_T.mean(axis=0)
    z_desired = float(transform_points(inv(sc.X_TC_desired), c_T)[0, 2])
    robot = sc.robot.kinematics() if sc.robot is not None else None
    q = None if sc.robot is None else sc.robot.q0.copy()
    X_TC = sc.X_TC_initial.copy()
    poses, pixels, errors, twists, joints = [], [], [], [], []
    failure: str | None = None
    best, best_k, settled = np.inf, 0, 0
    tracking_max: float | None = None
    planned_margin = np.inf
    following = False  # the law follows a plan: its retreat and detours are planned, not a runaway
    for k in range(cfg.max_iterations + 1):
        X_CT = inv(X_TC)
        p_C = transform_points(X_CT, sc.points_T)
        poses.append(X_TC)
        joints.append(q)
        if np.any(p_C[:, 2] <= 1e-3 * z_desired):
            failure = "a feature point went behind the camera"
            pixels.append(np.full_like(true_goal_px, np.nan))
            errors.append(np.nan)
            break
        uv = sc.camera.project(p_C)
        err = rms_error_px(uv, true_goal_px)
        pixels.append(uv)
        errors.append(err)
        if np.any(sc.camera.border_margin(uv) < 0):  # a point outside the image cannot be measured
            failure = "visibility-lost"
            break
        if sc.stereo is not None and np.any(
                sc.camera.border_margin(sc.camera.project(transform_points(sc.stereo.X_RL, p_C))) < 0):
            failure = "visibility-lost: right view"
            break
        if sc.robot is not None and (np.any(q < sc.robot.q_min) or np.any(q > sc.robot.q_max)):
            j = int(np.argmax((q < sc.robot.q_min) | (q > sc.robot.q_max)))
            failure = f"joint-limit: q{j + 1} left its range"
            break
        settled = settled + 1 if err < cfg.tolerance_px else 0
        if settled >= cfg.settle_iterations:
            break
        if not following and transform_points(X_CT, c_T)[0, 2] > cfg.retreat_bound * z_desired:
            failure = f"runaway: camera retreated beyond {cfg.retreat_bound:g}x the desired distance"
            break
        if err < 0.99 * best:
            best, best_k = err, k
        elif k - best_k > cfg.stall_iterations:
            failure = f"no progress for {cfg.stall_iterations} iterations"
            break
        if k == cfg.max_iterations:
            failure = f"not converged after {cfg.max_iterations} iterations"
            break
        try:
            out = law.step(sensor.observe(X_CT, uv, k * cfg.dt, q), goal)
        except VservoError as exc:
            failure = f"law failed: {exc.message}"
            break
        V = out.V_C
        if "tracking_error_px" in out.diagnostics:
            tracking_max = max(tracking_max or 0.0, out.diagnostics["tracking_error_px"])
        if "plan_margin_px" in out.diagnostics:
            planned_margin = min(planned_margin, out.diagnostics["plan_margin_px"])
        following = bool(out.diagnostics.get("tracking"))
        if following:  # progress is along the plan
            best_k = k
        if not np.all(np.isfinite(V)):
            failure = "law returned a non-finite twist"
            break
        twists.append(V)
        if robot is None:
            X_TC = X_TC @ exp_se3(V, cfg.dt)
        else:
            q = q + np.linalg.pinv(robot.camera_jacobian(q)) @ V * cfg.dt
            X_TC = sc.robot.camera_in_target(q)
    res = _result(sc, law, cfg, failure, np.array(poses), np.array(pixels), np.array(errors),
                  np.array(twists).reshape(-1, 6), true_goal_px, z_desired)
    res.q = None if sc.robot is None else np.array(joints)
    res.max_tracking_error_px = tracking_max
    res.planned_margin_px = float(planned_margin) if np.isfinite(planned_margin) else None
    res.calibration_case = calibration_case
    res.noise_px = cfg.noise_px
    return res


def _result(sc: Scenario, law: ControlLaw, cfg: RunConfig, failure: str | None, X: Array, uv: Array,
            err: Array, V: Array, goal_px: Array, z_desired: float) -> RunResult:
    c_T = sc.points_T.mean(axis=0)
    c_C = np.einsum("kij,j->ki", np.linalg.inv(X)[:, :3, :3], c_T) + np.linalg.inv(X)[:, :3, 3]
    p = X[:, :3, 3]
    straight = float(np.linalg.norm(sc.X_TC_desired[:3, 3] - sc.X_TC_initial[:3, 3]))
    length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    seen = uv[np.isfinite(uv[:, 0, 0])]
    return RunResult(
        scenario=sc.name, law=getattr(law, "name", type(law).__name__), converged=failure is None,
        failure=failure, iterations=len(V), final_error_px=float(err[-1]),
        max_retreat_ratio=float(np.max(c_C[:, 2]) / z_desired),
        min_border_margin_px=float(np.min(sc.camera.border_margin(seen.reshape(-1, 2)))),
        path_length_ratio=length / straight if straight > 1e-6 else None,
        centroid_line_deviation=line_deviation(c_C, transform_points(inv(sc.X_TC_desired), c_T)[0]),
        t=np.arange(len(X)) * cfg.dt, X_TC=X, points_px=uv, error_px=err, V_C=V, desired_px=goal_px,
    )


def line_deviation(path: Array, end: Array) -> float | None:
    """Largest distance of a path (K, 3) from the straight segment path[0] → end, over its length."""
    a = path[0]
    d = end - a
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        return None
    s = np.clip((path - a) @ d / n**2, 0.0, 1.0)
    return float(np.max(np.linalg.norm(path - a - s[:, None] * d, axis=1)) / n)


def planned_runs(sc: Scenario, cfg: RunConfig, gain: float = 0.5, **planner: Any) -> list[RunResult]:
    """The `planned` law on a scenario: one run per `planner.calibration_cases` entry (its intrinsics
    error for the law's camera, its d̂*), else one run with the known target. `planner` overrides the
    scenario's planner keys; the waypoint period defaults to the control period."""
    from dataclasses import replace

    from vservo.servo.laws.planned import PlannedIBVS

    keys = {"period_s": cfg.dt, **sc.planner, **planner}
    robot = sc.robot.kinematics() if sc.robot is not None else None
    if not sc.calibration_cases:
        keys.setdefault("target", "known")
        return [run_scenario(sc, PlannedIBVS(gain, robot=robot, **keys), cfg)]
    runs = []
    for case in sc.calibration_cases:
        law = PlannedIBVS(gain, robot=robot, **{**keys, "d_star_m": case.d_star_m})
        run = run_scenario(sc, law, replace(cfg, intrinsics_error=case.intrinsics_error), case.name)
        run.paper_tracking_px = case.paper_tracking_px
        runs.append(run)
    return runs


def planned_benchmark(sc: Scenario, cfg: RunConfig, gain: float = 0.5, **planner: Any) -> list[RunResult]:
    """planned_runs, and again with the scenario's `planner.noise_px` when it has one and `cfg` is
    noise-free (`vservo bench scenarios` reports both)."""
    from dataclasses import replace

    runs = planned_runs(sc, cfg, gain, **planner)
    if sc.noise_px and not (cfg.noise_px or cfg.noise_v_px):
        runs += planned_runs(sc, replace(cfg, noise_px=sc.noise_px), gain, **planner)
    return runs
