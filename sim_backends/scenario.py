"""The papers' benchmark scenarios: YAML loader (docs/facts/papers.md format), a kinematic closed loop that
integrates the camera twist exactly on SE(3), runaway detection and the metrics `vservo bench scenarios`
reports."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vservo.drivers import yaml_file
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError, VservoError, shown, shown_key
from vservo.servo.estimation import depths_from_model, refine_pose
from vservo.servo.kinematics import get_model
from vservo.servo.laws.base import ControlLaw, Goal, Observation, rms_error_px
from vservo.servo.planning.planner import PlannerConfig, RobotKinematics
from vservo.servo.se3 import exp_se3, exp_so3, inv, make_pose, transform_points
from vservo.servo.stereo import StereoView, fit_pose, triangulate

Array = NDArray[np.float64]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


@dataclass(frozen=True)
class CalibrationCase:
    """One calibration of the planned scheme (002 §VII-C): relative intrinsics error and the d̂* used, and
    the largest tracking error the paper reports for it (px), when it does."""

    name: str
    intrinsics_error: float
    d_star_m: float
    paper_tracking_px: float | None = None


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

    baseline_m: float = 0.075  # the OAK's
    noise_px: tuple[float, float] = (0.0, 0.0)
    quantisation_px: float = 0.0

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


# robot models a scenario may name: module with fk, jacobian, Q_MIN, Q_MAX (servo/ur5e.py's interface)
# --- loading ------------------------------------------------------------------------------------------


MAX_POINTS = 1000  # target points of a scenario (the papers use 4 to 8)
MAX_IMAGE_PX = 100_000
MAX_FOCAL_PX = 1e6  # focal lengths 1..1e6 px, principal point within ±1e6 px
MAX_DISTANCE_M = 1000.0  # target points and camera positions


class _Fields:
    """Reads nested fields and raises InputError naming the file and the dotted field."""

    def __init__(self, origin: str) -> None:
        self.origin = origin

    def fail(self, name: str, what: str) -> InputError:
        return InputError(f"{self.origin}: field '{name}': {what}")

    def get(self, d: Any, name: str) -> Any:
        node = d
        for part in name.split("."):
            if not isinstance(node, dict) or part not in node:
                raise self.fail(name, "missing")
            node = node[part]
        return node

    def number(self, d: Any, name: str, low: float, high: float) -> float:
        v = self.get(d, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            raise self.fail(name, f"must be a number, got {shown(v)}")
        if not low <= v <= high:
            raise self.fail(name, f"must be in {low:g}..{high:g}, got {v:g}")
        return float(v)

    def integer(self, d: Any, name: str, low: int, high: int) -> int:
        v = self.get(d, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not low <= v <= high or v != int(v):
            raise self.fail(name, f"must be an integer in {low}..{high}, got {shown(v)}")
        return int(v)

    def vector(self, d: Any, name: str, n: int, limit: float) -> Array:
        return self.as_vector(self.get(d, name), name, n, limit)

    def as_vector(self, v: Any, name: str, n: int, limit: float) -> Array:
        """n finite numbers, each at most `limit` in magnitude."""
        ok = isinstance(v, list) and len(v) == n
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        if not ok or not np.all(np.isfinite(v)):
            raise self.fail(name, f"must be a list of {n} numbers, got {shown(v)}")
        if np.max(np.abs(v)) > limit:
            raise self.fail(name, f"values must be within ±{limit:g}, got {shown(v)}")
        return np.asarray(v, dtype=float)

    def pose(self, d: Any, name: str) -> Array:
        p = self.vector(d, f"{name}.translation_m", 3, MAX_DISTANCE_M)
        r = np.deg2rad(self.vector(d, f"{name}.rotation_uthetadeg", 3, 360.0))
        return make_pose(exp_so3(r), p)


# the keys a scenario file may hold (docs/facts/papers.md); anything else is refused, as in the config
_KEYS: dict[str, tuple[str, ...]] = {
    "": ("name", "source", "notes", "camera", "target", "initial", "desired", "planner", "robot"),
    "camera": ("fx", "fy", "cx", "cy", "width", "height", "stereo"),
    "camera.stereo": ("baseline_m", "noise_px", "quantisation_px"),
    "target": ("points_m",),
    "initial": ("camera_in_target",),
    "desired": ("camera_in_target",),
    "initial.camera_in_target": ("translation_m", "rotation_uthetadeg"),
    "desired.camera_in_target": ("translation_m", "rotation_uthetadeg"),
    "planner": ("waypoints", "calibration_cases", "noise_px", "target", "margin_px", "influence_px", "gamma",
                "chi", "damping", "period_s", "joint_margin_deg", "joint_influence_deg",
                "replan_threshold_px", "max_replans", "secant_rate", "secant_window"),
    "robot": ("model", "base_in_target", "q0_deg", "q_min_deg", "q_max_deg"),
    "robot.base_in_target": ("translation_m", "rotation_uthetadeg"),
}
_CASE_KEYS = ("name", "intrinsics_error", "d_star_m", "paper_tracking_px")


def _refuse_unknown_keys(f: _Fields, data: dict) -> None:
    for where, allowed in _KEYS.items():
        node = data if not where else None
        if where:
            try:
                node = f.get(data, where)
            except InputError:
                continue  # missing sections are reported where they are read
        if not isinstance(node, dict):
            continue
        for key in node:
            if key not in allowed:
                known = f"known here: {', '.join(allowed)}"
                if shown_key(key) != key:  # not a key at all (a line of another kind of file): an excerpt
                    raise f.fail(where or "(top level)", f"unknown key {shown_key(key)} ({known})")
                raise f.fail(f"{where}.{key}" if where else str(key), f"unknown key ({known})")


def _planner_section(f: _Fields, data: dict) -> tuple[dict[str, Any], tuple[CalibrationCase, ...], float]:
    """The PlannerConfig keys (SI), the calibration cases and the noise the cases are also run with."""
    sec = data.get("planner")
    if sec is None:
        return {}, (), 0.0
    if not isinstance(sec, dict):
        raise f.fail("planner", "must be a mapping")
    kw: dict[str, Any] = {}
    for key in ("margin_px", "influence_px", "gamma", "chi", "damping", "period_s", "replan_threshold_px",
                "secant_rate"):
        if key in sec:
            kw[key] = f.number(sec, key, 0.0, 1e6)  # PlannerConfig checks each one's own range below
    for key in ("joint_margin_deg", "joint_influence_deg"):
        if key in sec:
            kw[key.replace("_deg", "_rad")] = float(np.deg2rad(f.number(sec, key, 0.0, 180.0)))
    for key, high in (("waypoints", 100_000), ("max_replans", 100), ("secant_window", 10_000)):
        if key in sec:
            kw[key] = f.integer(sec, key, 0, high)
    if "target" in sec:
        kw["target"] = sec["target"]
    try:
        PlannerConfig(**kw)
    except InputError as exc:
        raise InputError(f"{f.origin}: {exc.message}") from None
    cases = []
    raw = sec.get("calibration_cases", [])
    if not isinstance(raw, list):
        raise f.fail("planner.calibration_cases", "must be a list")
    for k, c in enumerate(raw):
        where = f"planner.calibration_cases[{k}]"
        if not isinstance(c, dict):
            raise f.fail(where, "must be a mapping {name, intrinsics_error, d_star_m}")
        for key in c:
            if key not in _CASE_KEYS:
                raise f.fail(f"{where}.{key}", f"unknown key (known here: {', '.join(_CASE_KEYS)})")
        name = f.get(c, "name")
        if not isinstance(name, str):
            raise f.fail(f"{where}.name", f"must be a string, got {name!r}")
        err = f.number(c, "intrinsics_error", 0.0, 0.99)
        paper = f.number(c, "paper_tracking_px", 0.0, 1e4) if "paper_tracking_px" in c else None
        cases.append(CalibrationCase(name, err, f.number(c, "d_star_m", 1e-3, MAX_DISTANCE_M), paper))
    noise = f.number(sec, "noise_px", 0.0, 100.0) if "noise_px" in sec else 0.0
    return kw, tuple(cases), noise


def _stereo_section(f: _Fields, data: dict) -> ScenarioStereo | None:
    sec = data["camera"].get("stereo") if isinstance(data.get("camera"), dict) else None
    if sec is None:
        return None
    if not isinstance(sec, dict):
        raise f.fail("camera.stereo", "must be a mapping {baseline_m, noise_px: [u, v], quantisation_px}")
    d, key = ScenarioStereo(), "camera.stereo."
    b = f.number(data, key + "baseline_m", 1e-3, 10.0) if "baseline_m" in sec else d.baseline_m
    noise = tuple(f.vector(data, key + "noise_px", 2, 100.0)) if "noise_px" in sec else d.noise_px
    if min(noise) < 0:
        raise f.fail(key + "noise_px", f"must be >= 0, got {shown(list(noise))}")
    q = f.number(data, key + "quantisation_px", 0.0, 100.0) if "quantisation_px" in sec else 0.0
    return ScenarioStereo(b, (float(noise[0]), float(noise[1])), q)


def _robot_section(f: _Fields, data: dict, X_TC0: Array) -> ScenarioRobot | None:
    sec = data.get("robot")
    if sec is None:
        return None
    if not isinstance(sec, dict):
        raise f.fail("robot", "must be a mapping")
    model = f.get(sec, "model")
    try:
        arm = get_model(model)
    except InputError as exc:
        raise f.fail("robot.model", exc.message) from None
    X_TB = f.pose(sec, "base_in_target")
    q0 = np.deg2rad(f.vector(sec, "q0_deg", 6, 720.0))
    q_min = np.deg2rad(f.vector(sec, "q_min_deg", 6, 720.0)) if "q_min_deg" in sec else arm.q_lo
    q_max = np.deg2rad(f.vector(sec, "q_max_deg", 6, 720.0)) if "q_max_deg" in sec else arm.q_hi
    if np.any(q_min >= q_max) or np.any(q0 <= q_min) or np.any(q0 >= q_max):
        raise f.fail("robot.q0_deg", "must lie strictly inside [q_min_deg, q_max_deg]")
    X_EC = inv(X_TB @ arm.fk(q0)) @ X_TC0  # the camera on the flange, from the initial camera pose
    return ScenarioRobot(model, X_TB, q0, q_min, q_max, X_EC)


def parse_scenario(data: Any, origin: str = "<scenario>") -> Scenario:
    """A Scenario from the parsed YAML mapping; InputError names `origin` and the offending field."""
    f = _Fields(origin)
    if not isinstance(data, dict):
        raise InputError(f"{origin}: not a scenario (expected a mapping at the top level)")
    _refuse_unknown_keys(f, data)
    cam = PinholeCamera(
        f.number(data, "camera.fx", 1.0, MAX_FOCAL_PX), f.number(data, "camera.fy", 1.0, MAX_FOCAL_PX),
        f.number(data, "camera.cx", -MAX_FOCAL_PX, MAX_FOCAL_PX),
        f.number(data, "camera.cy", -MAX_FOCAL_PX, MAX_FOCAL_PX),
        f.integer(data, "camera.width", 1, MAX_IMAGE_PX), f.integer(data, "camera.height", 1, MAX_IMAGE_PX),
    )
    pts = f.get(data, "target.points_m")
    if not isinstance(pts, list) or not 3 <= len(pts) <= MAX_POINTS:
        raise f.fail("target.points_m", f"must be a list of 3 to {MAX_POINTS} points [x, y, z]")
    points_T = np.array([f.as_vector(p, f"target.points_m[{k}]", 3, MAX_DISTANCE_M)
                         for k, p in enumerate(pts)])
    _check_points(points_T, f)
    X0, Xd = f.pose(data, "initial.camera_in_target"), f.pose(data, "desired.camera_in_target")
    for name, X in (("initial", X0), ("desired", Xd)):
        if np.any(transform_points(inv(X), points_T)[:, 2] <= 0):
            raise f.fail(f"{name}.camera_in_target", "puts target points behind the camera")
    name = data.get("name", Path(origin).stem)
    if not isinstance(name, str):
        raise f.fail("name", f"must be a string, got {shown(name)}")
    planner, cases, noise = _planner_section(f, data)
    if "planner" in data:
        _check_goal_margin(f, cam, points_T, Xd, planner.get("margin_px", PlannerConfig.margin_px))
    return Scenario(name, cam, points_T, X0, Xd, str(data.get("source", "")), str(data.get("notes", "")),
                    origin, planner, cases, _robot_section(f, data, X0), _stereo_section(f, data),
                    noise_px=noise)


def _check_goal_margin(f: _Fields, camera: PinholeCamera, points_T: Array, X_TD: Array,
                       margin: float) -> None:
    """A planned scenario's goal view must keep every point the planner's margin inside the image: the plan
    ends there (servo/planning/planner.py). Refused at load, naming the point and by how much."""
    m = camera.border_margin(camera.project(transform_points(inv(X_TD), points_T)))
    j = int(np.argmin(m))
    if m[j] < margin:
        raise f.fail("desired.camera_in_target", f"the goal view puts target point {j} {m[j]:.1f} px from "
                     f"the image edge, {margin - m[j]:.1f} px inside planner.margin_px ({margin:g} px)")


def _check_points(points_T: Array, f: _Fields) -> None:
    """The target must be a target: no point given twice, not all on one line (the image of a line does not
    determine the camera's rotation about it, and the interaction matrix of coincident points is singular)."""
    d = np.linalg.norm(points_T[:, None, :] - points_T[None, :, :], axis=2)
    same = np.argwhere(np.triu(d <= 1e-9 * max(float(d.max()), 1.0), k=1))
    if len(same):
        i, j = same[0]
        raise f.fail(f"target.points_m[{j}]", f"is the same point as target.points_m[{i}]")
    s = np.linalg.svd(points_T - points_T.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-9 * s[0]:
        raise f.fail("target.points_m", "the points are on one line; a target needs points in a plane or 3-D")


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
