"""The pose-space potential-field planner of 002_26c9a03aa09f40ed.txt (§II-B, §III, §IV).

The camera path is a sequence of parameters Υ_k = (t, θu) of the current camera in the desired one
(X_DC; t divided by d* in the unknown-target version), built by the transition equation (1)

    Υ_{k+1} = Υ_k + ε F/‖F‖,   F = F_Υ + γ F_s + χ F_q                               (eq. (7))

with F_Υ = −Υ (eq. (11)), F_s = −(L M)⁺ ∇_s V_s (eqs. (8), (14)) and F_q = −M⁺ J ∇_q V_q (eq. (8)),
ε = ‖Υ_i‖/N constant. Without repulsion the camera moves on a straight line in D. The joint path
follows q_{k+1} = q_k + J⁺(q_k) M (Υ_{k+1} − Υ_k) (§III-C). A plan that does not reach Υ = 0 (step
budget spent, a local minimum, a wall that cannot be kept) raises PlanningError: no partial plans.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError, VservoError
from vservo.servo.features import point_interaction
from vservo.servo.planning.homography import (
    decompose,
    depth_ratios,
    estimate_homography,
    fits_one_homography,
    image_of,
    off_plane_pose,
    points_at,
)
from vservo.servo.planning.potentials import (
    image_distances,
    joint_gradient,
    parameterisation_jacobian,
    visibility_gradient,
)
from vservo.servo.schema import setting, validate
from vservo.servo.se3 import exp_so3, inv, log_so3, make_pose, transform_points

Array = NDArray[np.float64]

TARGETS: tuple[str, ...] = ("known", "unknown")


class PlanningError(VservoError):
    """No plan reaches the goal within the constraints; `reason` says why (one word)."""

    exit_code = 1
    stop_code = "plan-refused"  # the run ends (HOLD), nothing latched: the arm never moved


@dataclass(frozen=True)
class PlannerConfig:
    """The planner's settings (SI units, pixels; a config's `planner:` section and a scenario's give the
    joint bands in degrees). Invalid values raise SettingsError naming the key."""

    waypoints: int = setting(default=500, ge=10, le=100_000, help="N: the step ε = ‖Υ_i‖/N")
    target: Literal["known", "unknown"] = setting(default="unknown", help="known: poses from the tag pose; "
                                                  "unknown: from the homography (§IV)")
    d_star_m: float = setting(default=0.3, gt=0.0, le=100.0, help="d̂*, the estimated distance of the "
                              "target plane from the desired camera")
    margin_px: float = setting(default=20.0, ge=0.0, le=1e4, help="α: every planned point stays this far "
                               "inside the image (eqs. 13–14)")
    influence_px: float = setting(default=40.0, gt=0.0, le=1e4, help="width of the band beyond the margin "
                                  "where V_s acts")
    damping: float = setting(default=0.2, ge=0.0, le=10.0, help="F_s through a damped (L M)⁺, μ = "
                             "damping·σ_max (0: the paper's pseudo-inverse)")
    gamma: float = setting(default=1.0, ge=0.0, le=1e6, help="γ: weight of the visibility force (eq. 7)")
    chi: float = setting(default=1.0, ge=0.0, le=1e6, help="χ: weight of the joint-limit force (eq. 7); "
                         "0 turns V_q off")
    joint_margin_rad: float = setting(default=float(np.deg2rad(5.0)), ge=0.0, le=90.0, unit="deg",
                                      help="every planned joint stays this far from its limit")
    joint_influence_rad: float = setting(default=float(np.deg2rad(20.0)), gt=0.0, le=180.0, unit="deg",
                                         help="band beyond the margin where V_q acts")
    period_s: float = setting(default=0.05, gt=0.0, le=10.0, help="T: time between waypoints, the timing "
                              "law of §V (eq. 32)")
    max_steps_factor: float = setting(default=5.0, ge=1.0, le=1000.0, help="step budget: this many times N")
    replan_threshold_px: float = setting(default=0.0, ge=0.0, le=1e4, help="the law re-plans from the "
                                         "current view beyond this tracking error (0: off) ...")
    max_replans: int = setting(default=3, ge=0, le=100, help="... at most this many times, then stops")
    secant_rate: float = setting(default=0.0, ge=0.0, le=1.0, help="β of the tracking law's estimate of "
                                 "L̂'s intrinsics and depth scale (servo/planning/secant.py; 0: the paper's "
                                 "fixed L̂) ...")
    secant_window: int = setting(default=1, ge=1, le=10_000, help="... over the image displacement of "
                                 "this many ticks (more: less noise, later)")
    stall_window: int = setting(default=100, ge=2, le=1_000_000, help="local minimum: over this many steps "
                                "the path moved less than ...")
    stall_fraction: float = setting(default=0.1, gt=0.0, le=1.0, help="... this fraction of the distance "
                                    "it stepped (it oscillates in place)")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class RobotKinematics:
    """What the planner needs of the arm: flange pose X_BE = fk(q), the flange Jacobian (v of the flange
    point, ω; base components) = jacobian(q), joint limits and the camera on the flange X_EC. Pass
    servo/ur5e.py's fk and jacobian (or any UR model's)."""

    fk: Callable[[Array], Array]
    jacobian: Callable[[Array], Array]
    q_min: Array
    q_max: Array
    X_EC: Array

    def camera_pose(self, q: ArrayLike) -> Array:
        return self.fk(np.asarray(q, dtype=float)) @ self.X_EC

    def camera_jacobian(self, q: ArrayLike) -> Array:
        """J_C with V_C = J_C q̇: the camera twist (v of the camera origin, ω), camera components."""
        q = np.asarray(q, dtype=float)
        X_BE = self.fk(q)
        J = self.jacobian(q)
        R_BC = X_BE[:3, :3] @ self.X_EC[:3, :3]
        r = X_BE[:3, :3] @ self.X_EC[:3, 3]  # flange → camera origin, base components
        v_C = J[:3] + np.cross(J[3:].T, r).T  # v_C = v_E + ω × r
        return np.vstack([R_BC.T @ v_C, R_BC.T @ J[3:]])


@dataclass
class Plan:
    """A planned path: waypoint k at time t[k]. `depths_m` is Z (known target) or ρ d̂* (unknown)."""

    t: Array  # (K,)
    upsilon: Array  # (K, 6)
    points_px: Array  # (K, N, 2) ideal pixels of the planning camera
    depths_m: Array  # (K, N)
    target: str
    min_margin_px: float  # smallest planned distance of a point to the image edge
    q: Array | None = None  # (K, 6) planned joint path, when a robot was given
    shortened_steps: int = 0  # steps halved to keep a wall
    scale_m: float = 1.0  # metres per unit of Υ's translation: 1 (known target) or d̂* (unknown)
    info: dict[str, float] = field(default_factory=dict)


class _KnownTarget:
    """Υ = (ᴰt_C, θu); images by projecting the target model (eq. (9))."""

    d_star = 1.0

    def __init__(self, camera: PinholeCamera, X_DT: Array, points_T: Array) -> None:
        self.camera, self.X_DT, self.points_T = camera, X_DT, points_T

    def view(self, ups: Array) -> tuple[Array, Array]:
        X_CT = inv(make_pose(exp_so3(ups[3:]), ups[:3])) @ self.X_DT
        p = transform_points(X_CT, self.points_T)
        Z = p[:, 2]
        if np.any(Z <= 0):
            return np.full((p.shape[0], 2), np.nan), Z
        return self.camera.project(p, distort=False), Z


class _UnknownTarget:
    """Υ = (ᴰt_C/d*, θu); images by the homography of the plane Π (eqs. (22)–(24)) and, for points off
    it, their parallax c = d(M, Π)/Z* along Rᵀ t_d (eqs. (24)–(25)); depths ρ d̂*."""

    def __init__(self, camera: PinholeCamera, n: Array, goal_px: Array, d_star: float,
                 parallax: Array | None = None) -> None:
        self.camera, self.n, self.goal_px, self.d_star = camera, n, goal_px, d_star
        self.parallax = parallax  # None: a planar target
        self.m_star = camera.pixels_to_normalized(goal_px, undistort=False)

    def view(self, ups: Array) -> tuple[Array, Array]:
        R = exp_so3(ups[3:])
        if self.parallax is not None:
            m, rho = points_at(R, ups[:3], self.n, self.m_star, self.parallax)
            return self.camera.normalized_to_pixels(m, distort=False), rho * self.d_star
        uv = image_of(R, ups[:3], self.n, self.camera.K, self.goal_px)
        rho = depth_ratios(R, ups[:3], self.n, self.camera.pixels_to_normalized(uv, undistort=False))
        return uv, rho * self.d_star


def _image_walls(camera: PinholeCamera, margin: float) -> tuple[float, float, float, float]:
    # the image spans [−0.5, w − 0.5] × [−0.5, h − 0.5] (PinholeCamera.border_margin); walls α inside
    return (-0.5 + margin, camera.width - 0.5 - margin, -0.5 + margin, camera.height - 0.5 - margin)


def plan_known(camera: PinholeCamera, X_CT: ArrayLike, X_DT: ArrayLike, points_T: ArrayLike,
               cfg: PlannerConfig, robot: RobotKinematics | None = None,
               q0: ArrayLike | None = None) -> Plan:
    """Known target (§III): Υ_i from the tag poses in the initial and the desired view."""
    X_DC = np.asarray(X_DT, dtype=float) @ inv(X_CT)
    ups = np.concatenate([X_DC[:3, 3], log_so3(X_DC[:3, :3])])
    model = _KnownTarget(camera, np.asarray(X_DT, dtype=float), np.asarray(points_T, dtype=float))
    return plan_path(model, ups, camera, cfg, robot, q0)


def plan_unknown(camera: PinholeCamera, points_px: ArrayLike, goal_px: ArrayLike, cfg: PlannerConfig,
                 robot: RobotKinematics | None = None, q0: ArrayLike | None = None) -> Plan:
    """Unknown target (§IV): for a planar one, G from the initial and desired images, H = Â⁻¹ G Â
    (eq. (17)), decomposed into R, t_d, n* (eq. (18)); for a non-planar one (points that fit no
    homography, at least 8), the homography of the plane Π through three of them and each point's
    parallax (eqs. (15), (24)–(25); homography.py off_plane_pose), d* then the distance of Π. d̂* only
    scales M (eq. (20)) and the depths."""
    p_i, p_s = np.asarray(points_px, dtype=float), np.asarray(goal_px, dtype=float)
    m_i = camera.pixels_to_normalized(p_i, undistort=False)
    m_s = camera.pixels_to_normalized(p_s, undistort=False)
    parallax = None
    if fits_one_homography(p_s, p_i):
        K = camera.K
        R, t_d, n = decompose(np.linalg.inv(K) @ estimate_homography(p_s, p_i) @ K, m_s, m_i)
    else:
        R, t_d, n, parallax, _ = off_plane_pose(m_s, m_i)
    ups = np.concatenate([t_d, log_so3(R)])
    model = _UnknownTarget(camera, n, p_s, cfg.d_star_m, parallax)
    return plan_path(model, ups, camera, cfg, robot, q0)


def plan_path(model: _KnownTarget | _UnknownTarget, ups_i: Array, camera: PinholeCamera,
              cfg: PlannerConfig, robot: RobotKinematics | None = None,
              q0: ArrayLike | None = None) -> Plan:
    """The transition equation (1) from Υ_i to Υ = 0, with the joint path when a robot is given."""
    if (robot is None) != (q0 is None):
        raise InputError("joint planning needs both the robot kinematics and the initial joints q0")
    walls = _image_walls(camera, cfg.margin_px)
    q_lo = q_hi = np.zeros(0)  # no joint bounds without a robot
    if robot is not None:
        q_lo = np.asarray(robot.q_min, dtype=float) + cfg.joint_margin_rad
        q_hi = np.asarray(robot.q_max, dtype=float) - cfg.joint_margin_rad
    use_joints = robot is not None and cfg.chi > 0

    def admissible(uv: Array, Z: Array, q: Array | None) -> bool:
        if np.any(~np.isfinite(uv)) or np.any(Z <= 0) or np.any(image_distances(uv, walls) <= 0):
            return False
        return not (use_joints and q is not None and (np.any(q <= q_lo) or np.any(q >= q_hi)))

    ups = np.asarray(ups_i, dtype=float)
    q = None if q0 is None else np.asarray(q0, dtype=float)
    uv, Z = model.view(ups)
    if not admissible(uv, Z, q):
        near = float(np.min(image_distances(uv, walls))) + cfg.margin_px if np.all(np.isfinite(uv)) else -1.0
        what = (f"a point {near:.1f} px from the image edge (margin {cfg.margin_px:g} px)"
                if near <= cfg.margin_px else "a joint within the margin of its limit")
        raise PlanningError(f"the initial view is outside the acceptable set: {what}",
                            reason="start-not-admissible")
    bands = _goal_bands(model, walls, cfg)
    eps = float(np.linalg.norm(ups)) / cfg.waypoints
    path, views, depths, joints = [ups], [uv], [Z], [q]
    shortened, walked = 0, [0.0]  # walked[k]: path length stepped up to waypoint k
    max_steps = int(cfg.max_steps_factor * cfg.waypoints)
    W = int(cfg.stall_window)
    for k in range(max_steps):
        norm = float(np.linalg.norm(ups))
        step_to: Array | None
        if norm <= eps:  # the last step lands on the goal Υ* = 0
            step_to = np.zeros(6)
            tuv, tZ = model.view(step_to)
            tq = _joint_step(robot, model, q, ups, step_to)
        else:
            F = -ups  # eq. (11)
            M = parameterisation_jacobian(ups, model.d_star)
            _, g_s = visibility_gradient(uv, walls, bands)
            if cfg.gamma > 0 and np.any(g_s):
                # s in normalised coordinates, as the paper's L (§II): ∇_xy V_s = f ∇_uv V_s
                L = point_interaction(camera.pixels_to_normalized(uv, undistort=False), Z)
                g_xy = (g_s.reshape(-1, 2) * np.array([camera.fx, camera.fy])).ravel()
                F = F - cfg.gamma * _damped_pinv(L @ M, cfg.damping) @ g_xy  # eqs. (8), (14)
            if use_joints and robot is not None and q is not None:
                _, g_q = joint_gradient(q, q_lo, q_hi, cfg.joint_influence_rad)
                if np.any(g_q):
                    F = F - cfg.chi * np.linalg.solve(M, robot.camera_jacobian(q) @ g_q)  # eq. (8)
            nF = float(np.linalg.norm(F))
            if nF < 1e-12:
                raise PlanningError(f"local minimum at waypoint {k}: the forces cancel (‖Υ‖ = {norm:.4g})",
                                    reason="local-minimum")
            step_to = None
            step = eps
            for _ in range(10):  # halve the step when a full one would jump over a wall
                trial = ups + step * F / nF
                tuv, tZ = model.view(trial)
                tq = _joint_step(robot, model, q, ups, trial)
                if admissible(tuv, tZ, tq):
                    step_to = trial
                    break
                step /= 2
                shortened += 1
            if step_to is None:
                raise PlanningError(f"waypoint {k}: no step keeps every point {cfg.margin_px:g} px inside "
                                    "the image and every joint inside its margin", reason="wall")
        ups, uv, Z, q = step_to, tuv, tZ, tq
        if not admissible(uv, Z, q):
            raise PlanningError("the goal view is outside the acceptable set (a point within "
                                f"{cfg.margin_px:g} px of the image edge)", reason="goal-not-admissible")
        path.append(ups)
        views.append(uv)
        depths.append(Z)
        joints.append(q)
        if not np.any(ups):
            break
        walked.append(walked[-1] + float(np.linalg.norm(path[-1] - path[-2])))
        if len(path) > W and np.linalg.norm(path[-1] - path[-1 - W]) < cfg.stall_fraction * (
                walked[-1] - walked[-1 - W]):
            raise PlanningError(f"local minimum near waypoint {k}: the path oscillates in place "
                                f"(‖Υ‖ = {float(np.linalg.norm(ups)):.4g})", reason="local-minimum")
    else:
        raise PlanningError(f"step budget spent: {max_steps} steps without reaching the goal "
                            f"(‖Υ‖ = {float(np.linalg.norm(ups)):.4g})", reason="step-budget")
    Q = None if robot is None else np.array(joints)
    if Q is not None and robot is not None:
        _check_joints(Q, robot)
    S = np.array(views)
    margin = float(np.min(image_distances(S.reshape(-1, 2), _image_walls(camera, 0.0))))
    t = np.arange(len(path), dtype=np.float64) * np.float64(cfg.period_s)
    return Plan(t, np.array(path), S, np.array(depths), _target_name(model),
                margin, Q, shortened, model.d_star, {"epsilon": eps})


_WALL_NAMES = ("left", "right", "top", "bottom")  # the order of image_distances


def _goal_bands(model: _KnownTarget | _UnknownTarget, walls: tuple[float, float, float, float],
                cfg: PlannerConfig) -> Array:
    """(N, 4) band widths of V_s, per point and wall: `influence_px`, narrowed to the goal point's own
    distance from the wall where it is closer, so that V_s vanishes at the goal view (Υ = 0) and the
    attraction alone brings the path there. A goal point at or beyond a wall (inside the margin) makes
    the goal unreachable for the plan: PlanningError naming the point, the edge and by how much."""
    uv, Z = model.view(np.zeros(6))
    if np.any(~np.isfinite(uv)) or np.any(Z <= 0):
        raise PlanningError("the goal view puts a target point behind the camera",
                            reason="goal-not-admissible")
    d = image_distances(uv, walls)
    if np.any(d <= 0):
        j, w = (int(v) for v in np.unravel_index(int(np.argmin(d)), d.shape))
        raise PlanningError(f"the goal view puts point {j} {d[j, w] + cfg.margin_px:.1f} px from the image's "
                            f"{_WALL_NAMES[w]} edge, {-d[j, w]:.1f} px inside the planner's "
                            f"{cfg.margin_px:g} px margin: the plan cannot end there (lower "
                            "planner.margin_px or move the goal)", reason="goal-not-admissible")
    return np.minimum(cfg.influence_px, d)


def _damped_pinv(A: Array, damping: float) -> Array:
    """Damped least-squares inverse Aᵀ(AAᵀ + μ²I)⁻¹ with μ = damping · σ_max(A); damping 0 is A⁺.

    The paper's F_s uses (L M)⁺. With a small target image L is ill-conditioned (t_x against ω_y, t_y
    against ω_x) and A⁺ amplifies those weakly observable modes by 1/σ: on mezouar-planar-large with a
    20 % intrinsics error the path then drifts away along them (‖Υ‖ from 3.6 to 17 in 5 N steps). Damping
    at 0.2 σ_max keeps the dominant directions and the dominance property of eq. (6) for them."""
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    mu = damping * sv[0]
    return (Vt.T * (sv / (sv**2 + mu**2))) @ U.T


def _target_name(model: _KnownTarget | _UnknownTarget) -> str:
    return "known" if isinstance(model, _KnownTarget) else "unknown"


def _joint_step(robot: RobotKinematics | None, model: _KnownTarget | _UnknownTarget, q: Array | None,
                ups: Array, ups_next: Array) -> Array | None:
    """q_{k+1} = q_k + J⁺(q_k) M (Υ_{k+1} − Υ_k) (§III-C; M(d̂*) of eq. (20) for an unknown target)."""
    if robot is None or q is None:
        return None
    T_c = parameterisation_jacobian(ups, model.d_star) @ (ups_next - ups)
    return q + np.linalg.pinv(robot.camera_jacobian(q)) @ T_c


def _check_joints(Q: Array, robot: RobotKinematics) -> None:
    lo, hi = np.asarray(robot.q_min, dtype=float), np.asarray(robot.q_max, dtype=float)
    out = (lo > Q) | (hi < Q)
    if np.any(out):
        k, j = (int(v) for v in np.argwhere(out)[0])
        where = beyond_limit(float(Q[k, j]), float(lo[j]), float(hi[j]))
        raise PlanningError(f"the planned joint path leaves the range of joint q{j + 1} at waypoint {k}: "
                            f"{where}", reason="joint-limit")


def beyond_limit(q: float, lo: float, hi: float) -> str:
    """Where joint angle q (rad) is against the range [lo, hi]: which end, and by how much (degrees)."""
    end, limit = ("upper", hi) if abs(q - hi) < abs(q - lo) else ("lower", lo)
    gap = np.rad2deg(q - limit) * (1.0 if end == "upper" else -1.0)  # > 0: beyond the end
    where = f"{gap:.2f}° beyond" if gap > 0 else f"{-gap:.2f}° inside"
    return f"{np.rad2deg(q):.2f}° is {where} its {end} limit {np.rad2deg(limit):.2f}°"
