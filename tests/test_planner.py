"""The planner of 002_26c9a03aa09f40ed.txt (Mezouar & Chaumette): its pieces against finite differences
and closed forms, and the paper's findings on the scenarios (fixed seeds: the runs are deterministic)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import yaml

from vservo.servo.errors import InputError
from vservo.servo.features import ideal_pixels, point_interaction
from vservo.servo.laws.registry import make_law
from vservo.servo.planning.homography import decompose, depth_ratios, estimate_homography, image_of
from vservo.servo.planning.planner import (
    Plan,
    PlannerConfig,
    PlanningError,
    plan_known,
    plan_unknown,
)
from vservo.servo.planning.potentials import barrier, parameterisation_jacobian, visibility_gradient
from vservo.servo.planning.trajectory import ImageTrajectory
from vservo.servo.se3 import exp_so3, inv, transform_points
from vservo.sim_backends.scenario import (
    SCENARIO_DIR,
    RunConfig,
    load_scenario,
    parse_scenario,
    planned_benchmark,
    planned_runs,
    run_scenario,
)

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

RNG = np.random.default_rng(20261215)


def _sc(name: str):
    return load_scenario(SCENARIO_DIR / f"{name}.yaml")


def _views(sc):
    X_CT, X_DT = inv(sc.X_TC_initial), inv(sc.X_TC_desired)
    return (sc.camera.project(transform_points(X_CT, sc.points_T)),
            sc.camera.project(transform_points(X_DT, sc.points_T)))


# --- pieces -------------------------------------------------------------------------------------------


def test_barrier_is_zero_outside_its_band_infinite_at_the_wall_and_its_slope_is_the_derivative() -> None:
    w = 20.0
    d = np.array([25.0, 20.0, 10.0, 1.0, 1e-3, 0.0, -1.0])
    V, _ = barrier(d, w)
    assert V[0] == V[1] == 0.0 and np.all(V[2:5] > 0) and np.all(np.isinf(V[5:]))
    assert V[4] > V[3] > V[2]  # grows toward the wall
    x = np.linspace(0.5, 19.5, 40)
    h = 1e-6
    fd = (barrier(x + h, w)[0] - barrier(x - h, w)[0]) / (2 * h)
    assert np.allclose(barrier(x, w)[1], fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("width", [30.0, np.array([[30.0, 5.0, 30.0, 30.0], [30.0, 30.0, 20.0, 30.0],
                                                   [30.0, 30.0, 30.0, 30.0], [30.0, 30.0, 30.0, 12.0]])])
def test_visibility_gradient_matches_finite_differences(width) -> None:
    """One band for every point and wall, or one per point and wall (narrowed at a goal near the edge)."""
    uv = np.array([[30.0, 200.0], [600.0, 25.0], [320.0, 240.0], [15.0, 455.0]])
    bounds = (10.0, 629.5, 10.0, 469.5)
    V, g = visibility_gradient(uv, bounds, width)
    assert V > 0
    fd = np.zeros(8)
    for i in range(8):
        e = np.zeros(8)
        e[i] = 1e-6
        fd[i] = (visibility_gradient(uv + e.reshape(4, 2), bounds, width)[0]
                 - visibility_gradient(uv - e.reshape(4, 2), bounds, width)[0]) / 2e-6
    assert np.allclose(g, fd, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("k", range(5))
def test_parameterisation_jacobian_maps_upsilon_rates_to_the_camera_twist(k: int) -> None:
    """T_c = M Υ̇ (002 §III-C, eq. (20)): the image velocity L M Υ̇ equals finite differences of the
    projection of the poses Υ ± h."""
    sc = _sc("mezouar-planar-large")
    X_DT = inv(sc.X_TC_desired)
    ups = np.concatenate([RNG.normal(size=3) * 0.05, RNG.normal(size=3) * 0.6])

    def xy(u: np.ndarray) -> np.ndarray:
        from vservo.servo.se3 import make_pose

        p = transform_points(inv(make_pose(exp_so3(u[3:]), u[:3])) @ X_DT, sc.points_T)
        return p[:, :2] / p[:, 2:3], p[:, 2]

    m, Z = xy(ups)
    A = point_interaction(m, Z) @ parameterisation_jacobian(ups)
    fd = np.column_stack([(xy(ups + h)[0] - xy(ups - h)[0]).ravel() / 2e-7 for h in np.eye(6) * 1e-7])
    assert np.allclose(A, fd, atol=1e-6)


def _planar_pair(d_star: float = 0.4):
    """A random plane seen from D and from C (R = R_DC, t = t_DC), normal facing D."""
    while True:
        R, t = exp_so3(RNG.normal(size=3) * 0.6), RNG.normal(size=3) * 0.2
        n = np.array([0.0, 0.0, 1.0]) + RNG.normal(size=3) * 0.15
        n /= np.linalg.norm(n)
        m = np.column_stack([RNG.uniform(-0.3, 0.3, (5, 2)), np.ones(5)])
        P = m * (d_star / (m @ n))[:, None]
        Pc = (P - t) @ R
        if np.all(Pc[:, 2] > 0.05):
            return R, t, n, P, Pc


@pytest.mark.parametrize("k", range(8))
def test_homography_decomposition_recovers_the_partial_pose_and_depth_ratios(k: int) -> None:
    """002 eqs. (17)–(19), (22)–(24): G from 5 point pairs, decomposed into R, t/d*, n*; ρ = Z/d*."""
    d = 0.4
    R, t, n, P, Pc = _planar_pair(d)
    ms, mc = P[:, :2] / P[:, 2:3], Pc[:, :2] / Pc[:, 2:3]
    R_e, td_e, n_e = decompose(estimate_homography(ms, mc), ms, mc)
    assert np.allclose(R_e, R, atol=1e-8) and np.allclose(td_e, t / d, atol=1e-8)
    assert np.allclose(n_e, n, atol=1e-8)
    assert np.allclose(depth_ratios(R_e, td_e, n_e, mc), Pc[:, 2] / d, rtol=1e-8)
    assert np.allclose(image_of(R_e, td_e, n_e, np.eye(3), ms), mc, atol=1e-10)


def test_a_non_planar_target_is_refused_by_the_homography() -> None:
    R, t, _, P, Pc = _planar_pair()
    P[0] *= 1.3  # off the plane
    Pc = (P - t) @ R
    with pytest.raises(InputError, match="planar"):
        estimate_homography(P[:, :2] / P[:, 2:3], Pc[:, :2] / Pc[:, 2:3])


def _three_planes(trial: int):
    """Nine points on three random planes seen from D and from a random C (R = R_DC, t = t_DC)."""
    rng = np.random.default_rng(100 + trial)
    while True:
        P = []
        for k in range(3):
            n = np.array([0.0, 0.0, 1.0]) + rng.normal(size=3) * 0.3
            n /= np.linalg.norm(n)
            m = np.column_stack([rng.uniform(-0.3, 0.3, (3, 2)), np.ones(3)])
            P.append(m * ((0.6 + 0.1 * k) / (m @ n))[:, None])
        P = np.vstack(P)
        R, t = exp_so3(rng.normal(size=3) * 0.5), rng.normal(size=3) * 0.2
        Pc = (P - t) @ R
        if np.all(Pc[:, 2] > 0.1):
            return R, t, P, Pc


@pytest.mark.parametrize("trial", range(5))
def test_off_plane_pose_recovers_the_partial_pose_and_parallax_of_a_non_planar_target(trial: int) -> None:
    """002 §IV-A, eqs. (15)–(16), (22)–(25) with β ≠ 0: from nine points on three planes, the homography
    of the plane Π through the three outer points (F, then Hartley & Zisserman's Result 13.6) gives R,
    t/d* (d* the distance of Π from D) and n*; with each point's parallax c = d(M, Π)/Z* the images and
    depth ratios of any other pose are the true projections, to 1e-9."""
    from vservo.servo.planning.homography import off_plane_pose, points_at

    R, t, P, Pc = _three_planes(trial)
    ms, mc = P[:, :2] / P[:, 2:3], Pc[:, :2] / Pc[:, 2:3]
    R_e, td_e, n_e, c, ref = off_plane_pose(ms, mc)
    A = P[ref]
    n = np.cross(A[1] - A[0], A[2] - A[0])
    n *= np.sign(n @ A[0]) / np.linalg.norm(n)  # facing D: n*ᵀ P = d* > 0 on Π
    d = float(n @ A[0])
    assert np.allclose(R_e, R, atol=1e-9) and np.allclose(td_e, t / d, atol=1e-9)
    assert np.allclose(n_e, n, atol=1e-9)
    assert np.allclose(c, (P @ n - d) / P[:, 2], atol=1e-9)  # eq. (16): d(M, Π)/Z*, 0 on Π
    m0, rho0 = points_at(R_e, td_e, n_e, ms, c)
    assert np.allclose(m0, mc, atol=1e-9) and np.allclose(rho0, Pc[:, 2] / d, rtol=1e-9)
    R2, t2 = exp_so3(RNG.normal(size=3) * 0.2), RNG.normal(size=3) * 0.05
    P2 = (P - t2) @ R2
    m2, rho2 = points_at(R2, t2 / d, n_e, ms, c)
    assert np.allclose(m2, P2[:, :2] / P2[:, 2:3], atol=1e-9) and np.allclose(rho2, P2[:, 2] / d, rtol=1e-9)


def test_a_non_planar_target_needs_eight_points() -> None:
    from vservo.servo.planning.homography import off_plane_pose

    _, _, P, Pc = _three_planes(0)
    with pytest.raises(InputError, match="a non-planar target needs at least 8 matched points"):
        off_plane_pose(P[:7, :2] / P[:7, 2:3], Pc[:7, :2] / Pc[:7, 2:3])


def _random_plan(K: int = 40, N: int = 4) -> Plan:
    t = np.arange(K) * 0.05
    S = np.cumsum(RNG.normal(size=(K, N, 2)), axis=0) + 300.0
    Z = 0.5 + 0.1 * np.sin(np.arange(K))[:, None] * np.ones(N)
    return Plan(t, np.zeros((K, 6)), S, Z, "known", 0.0)


def test_image_trajectory_is_c2_at_the_knots_and_natural_at_the_ends() -> None:
    """002 §V, eq. (32): value, slope and curvature of neighbouring cubics agree at every knot to 1e-9;
    the curve passes through every waypoint; the end curvature is zero (natural spline)."""
    plan = _random_plan()
    tr = ImageTrajectory(plan)
    c, T = tr.c, tr.T
    left = [((c[0] * T + c[1]) * T + c[2]) * T + c[3], (3 * c[0] * T + 2 * c[1]) * T + c[2],
            6 * c[0] * T + 2 * c[1]]
    right = [c[3], c[2], 2 * c[1]]
    for lo, hi in zip(left, right, strict=True):
        assert np.max(np.abs(lo[:-1] - hi[1:])) < 1e-9 * max(1.0, np.max(np.abs(hi)))
    assert np.max(np.abs(2 * c[1, 0])) < 1e-9 and np.max(np.abs(left[2][-1])) < 1e-9
    for k in (0, 7, 20, 38):
        s, _, Z = tr.at(float(plan.t[k]))
        assert np.allclose(s, plan.points_px[k], atol=1e-9) and np.allclose(Z, plan.depths_m[k], atol=1e-9)
    t0, h = 0.512, 1e-6
    fd = (tr.at(t0 + h)[0] - tr.at(t0 - h)[0]) / (2 * h)
    assert np.allclose(tr.at(t0)[1], fd, atol=1e-5)


# --- the planner --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def large():
    return _sc("mezouar-planar-large")


def test_without_the_visibility_potential_the_straight_line_leaves_the_image(large) -> None:
    """002 Fig. 11(c): the plan without repulsion is the straight line in Υ and loses the points; the
    planner refuses it instead of returning it."""
    with pytest.raises(PlanningError) as exc:
        plan_known(large.camera, inv(large.X_TC_initial), inv(large.X_TC_desired), large.points_T,
                   PlannerConfig(target="known", gamma=0.0))
    assert exc.value.reason == "wall"


@pytest.mark.parametrize("target", ["known", "unknown"])
def test_plan_keeps_every_point_alpha_inside_and_reaches_the_goal(large, target: str) -> None:
    cfg = PlannerConfig(target=target)
    p_i, p_s = _views(large)
    if target == "known":
        plan = plan_known(large.camera, inv(large.X_TC_initial), inv(large.X_TC_desired), large.points_T, cfg)
    else:
        plan = plan_unknown(large.camera, p_i, p_s, cfg)
    assert plan.min_margin_px >= cfg.margin_px
    assert np.allclose(plan.points_px[0], p_i, atol=1e-6) and np.allclose(plan.points_px[-1], p_s, atol=1e-6)
    assert not np.any(plan.upsilon[-1]) and np.all(plan.depths_m > 0)
    assert np.allclose(np.diff(plan.t), cfg.period_s)


@pytest.mark.parametrize("error", [0.2, 0.5])
def test_unknown_target_plan_with_an_intrinsics_error_still_keeps_alpha(large, error: float) -> None:
    """002 §IV-E, the coarse and bad calibrations: the plan made with the wrong camera still starts at the
    measured image, ends at the goal image and keeps every point α inside."""
    p_i, p_s = _views(large)
    cfg = PlannerConfig()
    plan = plan_unknown(large.camera.with_intrinsics_error(error), p_i, p_s, cfg)
    assert plan.min_margin_px >= cfg.margin_px
    assert np.allclose(plan.points_px[0], p_i, atol=1e-6) and np.allclose(plan.points_px[-1], p_s, atol=1e-6)


def test_unknown_target_image_trajectories_do_not_depend_on_d_star(large) -> None:
    """002 §IV-D: with joint limits off, W = (L M)⁺ does not depend on d*: same image path to 1e-6 px."""
    p_i, p_s = _views(large)
    paths = [plan_unknown(large.camera, p_i, p_s, PlannerConfig(d_star_m=d)).points_px
             for d in (0.2, 0.3, 0.7)]
    assert paths[0].shape == paths[1].shape == paths[2].shape
    assert np.max(np.abs(paths[0] - paths[1])) < 1e-6 and np.max(np.abs(paths[2] - paths[1])) < 1e-6


def _turn_about_the_optical_axis():
    """A fronto-parallel square seen from D (0.4 m) and from C: 120° about the optical axis plus a shift,
    so that δA R δA⁻¹ = R for a focal-length error (δA = diag(k, k, 1)): the paper's assumption (27)."""
    from vservo.servo.camera import PinholeCamera
    from vservo.servo.se3 import make_pose

    cam = PinholeCamera(800.0, 800.0, 320.0, 240.0, 640, 480)
    P = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0.0]])
    X_TD = make_pose(np.eye(3), [0.0, 0.0, -0.4])
    X_TC = X_TD @ make_pose(exp_so3([0.0, 0.0, np.deg2rad(120.0)]), [0.04, -0.03, -0.12])
    return cam, cam.project(transform_points(inv(X_TC), P)), cam.project(transform_points(inv(X_TD), P))


def test_unknown_target_image_trajectories_do_not_depend_on_the_intrinsics_where_27_holds() -> None:
    """002 §IV-D/E: where Ĥ_k = δA H_k δA⁻¹ holds (27), the image trajectories are those of the correct
    camera and d*, to 1e-6 px, for focal errors of −30 %, 20 %, 50 % and d̂* of 0.2 and 0.7 m.

    (27) is an assumption, not a property: for an error that moves the principal point, or a rotation not
    about the optical axis, δA R δA⁻¹ is not a rotation, the decomposition returns another one and the
    planned path differs (on this pair by 38 px with the 20 % error of with_intrinsics_error)."""
    from vservo.servo.camera import PinholeCamera

    cam, p_i, p_s = _turn_about_the_optical_axis()
    ref = plan_unknown(cam, p_i, p_s, PlannerConfig(d_star_m=0.4)).points_px
    for err in (-0.3, 0.2, 0.5):
        wrong = PinholeCamera(cam.fx * (1 + err), cam.fy * (1 + err), cam.cx, cam.cy, cam.width, cam.height)
        for d in (0.2, 0.7):
            path = plan_unknown(wrong, p_i, p_s, PlannerConfig(d_star_m=d)).points_px
            assert path.shape == ref.shape and np.max(np.abs(path - ref)) < 1e-6
    general = plan_unknown(cam.with_intrinsics_error(0.2), p_i, p_s, PlannerConfig(d_star_m=0.4)).points_px
    assert general.shape != ref.shape or np.max(np.abs(general - ref)) > 1.0  # (27) does not hold there
    dA = np.linalg.inv(cam.with_intrinsics_error(0.2).K) @ cam.K
    R = exp_so3([0.5, 1.4, 2.6])  # mezouar-planar-large's rotation
    Rs = dA @ R @ np.linalg.inv(dA)
    assert np.linalg.norm(Rs.T @ Rs - np.eye(3)) > 0.1


@pytest.mark.parametrize("target", ["known", "unknown"])
def test_a_goal_near_the_image_edge_is_reached_the_potential_vanishing_there(target: str) -> None:
    """002 eq. (13) acts within margin + influence of the edge; a goal view with points in that band
    (mezouar-goal-near-edge: 26.2 px from the right edge) was refused as a local minimum: the potential
    still pushed at Υ = 0. Its band is now narrowed to the goal's own distance from each wall: V_s is
    zero at the goal, the plan reaches it keeping every point α inside, and the runs converge."""
    from vservo.servo.planning.potentials import image_distances

    sc = _sc("mezouar-goal-near-edge")
    p_i, p_s = _views(sc)
    cfg = PlannerConfig(target=target)
    near = sc.camera.border_margin(p_s)
    assert cfg.margin_px < np.min(near) < cfg.margin_px + cfg.influence_px  # the goal is in the band
    if target == "known":
        plan = plan_known(sc.camera, inv(sc.X_TC_initial), inv(sc.X_TC_desired), sc.points_T, cfg)
    else:
        plan = plan_unknown(sc.camera, p_i, p_s, cfg)
    assert np.allclose(plan.points_px[-1], p_s, atol=1e-6) and plan.min_margin_px >= cfg.margin_px
    walls = (-0.5 + cfg.margin_px, 639.5 - cfg.margin_px, -0.5 + cfg.margin_px, 479.5 - cfg.margin_px)
    bands = np.minimum(cfg.influence_px, image_distances(p_s, walls))
    V, g = visibility_gradient(p_s, walls, bands)
    assert V == 0.0 and not np.any(g)  # at the goal view
    assert visibility_gradient(p_s, walls, cfg.influence_px)[0] > 0  # the unshaped band acts there
    if target == "unknown":
        for r in planned_runs(sc, RunConfig(seed=1)):
            assert r.converged, (r.calibration_case, r.failure)
            assert r.min_border_margin_px > 0.0 and r.planned_margin_px >= cfg.margin_px


def test_a_goal_inside_the_margin_is_refused_naming_the_edge_and_by_how_much() -> None:
    """No plan can end inside the margin: the planner refuses before its first step, the scenario loader at
    load, each naming the point, the edge and how far inside the margin it is."""
    sc = _sc("mezouar-goal-near-edge")  # its goal is 26.2 px from the right edge
    p_i, p_s = _views(sc)
    with pytest.raises(PlanningError) as exc:
        plan_unknown(sc.camera, p_i, p_s, PlannerConfig(margin_px=30.0))
    assert exc.value.reason == "goal-not-admissible"
    found = re.search(r"point (\d) (\d+\.\d) px from the image's right edge, (\d+\.\d) px inside the "
                      r"planner's 30 px margin", exc.value.message)
    assert found, exc.value.message
    j, dist, inside = int(found.group(1)), float(found.group(2)), float(found.group(3))
    assert dist == pytest.approx(639.5 - p_s[j, 0], abs=0.05)  # printed to 0.1 px
    assert inside == pytest.approx(30.0 - dist, abs=0.11)
    data = yaml.safe_load((SCENARIO_DIR / "mezouar-goal-near-edge.yaml").read_text())
    data["planner"]["margin_px"] = 30.0
    with pytest.raises(InputError, match=r"desired\.camera_in_target.*26\.2 px from the image edge, 3\.8 px "
                       r"inside planner\.margin_px \(30 px\)"):
        parse_scenario(data, "x.yaml")


def test_the_non_planar_unknown_target_of_vii_d_converges_in_its_three_calibrations() -> None:
    """002 §VII-D: nine marks on three planes, no model, 800 waypoints, the displacement t = (−672, −1062,
    ±468) mm, uθ = (30.6°, 56°, 137°), d̂* 0.7/0.5/1.0 m with correct, 20 % and 50 % intrinsics errors:
    the plan starts at the measured image and ends at the goal, and every run converges with every
    point α inside. (Refused before: "needs a planar target".)"""
    sc = _sc("mezouar-nonplanar")
    p_i, p_s = _views(sc)
    plan = plan_unknown(sc.camera, p_i, p_s, PlannerConfig(waypoints=800, d_star_m=0.7))
    assert np.allclose(plan.points_px[0], p_i, atol=1e-6) and np.allclose(plan.points_px[-1], p_s, atol=1e-6)
    assert plan.min_margin_px >= PlannerConfig().margin_px and np.all(plan.depths_m > 0)
    Z_goal = transform_points(inv(sc.X_TC_desired), sc.points_T)[:, 2]
    assert np.allclose(plan.depths_m[-1], Z_goal, rtol=1e-6)  # ρ d̂* with the correct d̂*: the true depths
    runs = planned_runs(sc, RunConfig())
    assert [r.calibration_case for r in runs] == ["correct", "coarse", "bad"]
    for r in runs:
        assert r.converged, (r.calibration_case, r.failure)
        assert r.min_border_margin_px >= PlannerConfig().margin_px and r.final_error_px < 0.5


def test_a_plan_that_cannot_reach_the_goal_fails_with_its_reason(large) -> None:
    args = (large.camera, inv(large.X_TC_initial), inv(large.X_TC_desired), large.points_T)
    with pytest.raises(PlanningError) as exc:
        plan_known(*args, PlannerConfig(target="known", max_steps_factor=1.0))
    assert exc.value.reason == "step-budget" and "step budget" in exc.value.message
    with pytest.raises(PlanningError) as exc:  # the start is not admissible with a 200 px margin
        plan_known(*args, PlannerConfig(target="known", margin_px=200.0))
    assert exc.value.reason == "start-not-admissible"


def test_planner_config_rejects_bad_values() -> None:
    for bad in ({"waypoints": 1}, {"target": "maybe"}, {"margin_px": -1.0}, {"gamma": float("nan")},
                {"d_star_m": 0.0}):
        (key,) = bad
        with pytest.raises(InputError, match=f"^{key}: "):
            PlannerConfig(**bad)


# --- the findings on the scenarios --------------------------------------------------------------------


def test_planned_converges_on_mezouar_planar_large_with_every_point_alpha_inside(large) -> None:
    """002 §VII-B: the planned scheme keeps the target in view with a tracking error < 5 px."""
    alpha = PlannerConfig().margin_px
    (r,) = planned_runs(dataclasses.replace(large, calibration_cases=()), RunConfig(seed=1))
    assert r.converged, r.failure
    assert r.final_error_px < 0.5 and r.min_border_margin_px >= alpha
    assert r.max_tracking_error_px < 5.0


# 002 §VII-C: correct calibration; 20 % intrinsics error with d̂* = 0.2 m; 50 % error with d̂* = 0.7 m
PAPER_TRACKING_BOUND_PX = {"correct": 5.0, "coarse": 5.0, "bad": 10.0}


@pytest.mark.parametrize("case", ["correct", "coarse", "bad"])
def test_planned_calibration_cases_keep_the_papers_tracking_error(large, case: str) -> None:
    """002 §VII-C, the three calibrations of the unknown-target planner (Figs. 13–15): the run converges,
    every point stays α inside the image and the tracking error stays under the paper's bound (the
    scenario's tracking law corrects L̂ by the secant update, servo/planning/secant.py)."""
    (c,) = [c for c in large.calibration_cases if c.name == case]
    (r,) = planned_runs(dataclasses.replace(large, calibration_cases=(c,)), RunConfig(seed=1))
    assert r.converged, r.failure
    assert r.calibration_case == case and r.max_tracking_error_px < PAPER_TRACKING_BOUND_PX[case]
    assert r.min_border_margin_px >= PlannerConfig().margin_px
    # the executed margin beside the planned one: the run lags the plan by at most its tracking error
    # (0.1 px: the spline between two waypoints, and the IBVS after the plan, may dip below them)
    summary = r.summary()
    assert summary["planned_margin_px"] >= PlannerConfig().margin_px
    assert summary["min_border_margin_px"] >= summary["planned_margin_px"] - r.max_tracking_error_px - 0.1


PLANNER_SCENARIOS = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml")
                           if "planner" in yaml.safe_load(p.read_text()))


@pytest.mark.parametrize("name", PLANNER_SCENARIOS)
def test_every_planned_case_converges_in_view_under_corner_noise(name: str) -> None:
    """Issue 25, item 2: with the scenario's ±noise_px (0.5 px) of uniform corner noise, every planned case
    converges with every point in view, its tracking error within twice the noise-free one or 10 px,
    whichever is larger. (The Broyden update of L̂ this replaces lagged 42, 31 and 55 px on
    mezouar-planar-large; the noise-free and noisy runs are the two rows `vservo bench scenarios` prints.)"""
    sc = _sc(name)
    assert sc.noise_px == 0.5
    runs = planned_benchmark(sc, RunConfig())
    clean, noisy = runs[: len(runs) // 2], runs[len(runs) // 2:]
    assert [r.noise_px for r in clean] == [0.0] * len(clean)
    assert [r.noise_px for r in noisy] == [0.5] * len(clean)
    for a, b in zip(clean, noisy, strict=True):
        for r in (a, b):
            assert r.converged and r.min_border_margin_px > 0.0, (name, r.calibration_case, r.noise_px,
                                                                  r.failure)
        assert b.max_tracking_error_px <= max(2.0 * a.max_tracking_error_px, 10.0), (name, b.calibration_case)


def test_the_papers_fixed_model_lags_behind_the_plan_with_a_wrong_calibration(large) -> None:
    """The root cause the secant update removes: with the fixed L̂(Â, d̂*) of eq. (33) the feed-forward
    moves the true image by L L̂⁺ ∂s*/∂t, and −λ e only catches up with a lag: far beyond 5 px."""
    coarse = dataclasses.replace(large, calibration_cases=large.calibration_cases[1:2])
    (fixed,) = planned_runs(coarse, RunConfig(seed=1), secant_rate=0.0)
    (corrected,) = planned_runs(coarse, RunConfig(seed=1))
    assert fixed.max_tracking_error_px > 4 * corrected.max_tracking_error_px
    assert fixed.max_tracking_error_px > 20.0


def test_the_switch_to_ibvs_at_the_end_of_the_plan_keeps_the_secant_correction(large) -> None:
    """After the plan the law is classic IBVS on the goal, with the model it learned along the plan (and
    goes on learning): in the bad case (50 % intrinsics error, d̂* = 0.7 m) the error to the goal falls
    from the switch on. Without the correction it rose from 1.9 to 9.9 px and took 409 more ticks."""
    from vservo.servo.laws.planned import PlannedIBVS

    case = large.calibration_cases[2]
    law = PlannedIBVS(0.5, **{"period_s": 0.05, **large.planner, "d_star_m": case.d_star_m})
    tracking = []
    step = law.step

    def spy(obs, goal):
        out = step(obs, goal)
        tracking.append(bool(out.diagnostics["tracking"]))
        return out

    law.step = spy
    r = run_scenario(large, law, RunConfig(seed=1, intrinsics_error=case.intrinsics_error))
    assert r.converged, r.failure
    end = tracking.index(False)  # the first tick after the plan
    assert not any(tracking[end:])
    after = r.error_px[end:]
    assert np.max(after) <= after[0] + 0.05  # 0.05 px: one tick's step at the switch, not a rise
    assert len(after) < 150  # 58 ticks to converge (10 of them settling), against 409 before


def _secant_run(theta_true: np.ndarray, noise_px: float, windows: int, outlier_at: int | None = None,
                rate: float = 1.0):
    """servo/planning/secant.py fed with the image motion of a camera whose true L̂ has θ = theta_true,
    the law starting from the intrinsics of a 20 %-off camera and a = 1: random twists held for one
    tick of 50 ms each, four points moving as the true model says, measured with uniform noise."""
    from vservo.servo.planning.secant import ModelEstimate, model_matrix

    rng = np.random.default_rng(7)
    est = ModelEstimate(rate, 1)
    est.start(960.0, 960.0, 384.0, 288.0)
    s = np.array([[250.0, 180.0], [390.0, 170.0], [400.0, 300.0], [240.0, 310.0]])
    Z = np.array([0.5, 0.55, 0.6, 0.52])
    t = 0.0
    est.observe(s + rng.uniform(-noise_px, noise_px, s.shape), t)
    for k in range(windows):
        V = np.concatenate([rng.normal(size=3) * 0.03, rng.normal(size=3) * 0.1])
        est.commanded(V, Z)
        s_next = s
        for _ in range(20):  # the motion the estimator's model makes, to its midpoint rule
            s_next = s + (model_matrix(theta_true, (s + s_next) / 2, Z) @ V * 0.05).reshape(-1, 2)
        s, t = s_next, t + 0.05
        seen = s + rng.uniform(-noise_px, noise_px, s.shape)
        if k == outlier_at:
            seen[2] += 50.0  # one corner 50 px off
        est.observe(seen, t)
    return est


THETA_TRUE = np.array([800.0, 820.0, 330.0, 230.0, np.log(0.6)])  # the true camera, d* 0.6 of d̂*


def test_secant_estimate_recovers_the_intrinsics_and_the_depth_scale_without_noise() -> None:
    """Noise-free image motion of the true model: θ converges on it from the 20 %-off camera (at the pace
    the filter's assumed ±0.5 px noise allows: 0.06 px off after 300 windows, 0.005 after 1000)."""
    est = _secant_run(THETA_TRUE, 0.0, 1000)
    assert np.allclose(est.theta, THETA_TRUE, rtol=2e-5, atol=1e-5), est.theta
    assert est.used == 1000 and est.gated == 0


def test_secant_estimate_under_noise_stays_within_its_own_covariance() -> None:
    """±0.5 px corner noise: the estimate is off by no more than its covariance says (the normalised
    error below the 99.9 % point of χ²(5), 20.5: the filter is honest about what the noise leaves), and
    its focal lengths within 2 %, its depth scale within 5 %."""
    est = _secant_run(THETA_TRUE, 0.5, 300)
    d = est.theta - THETA_TRUE
    assert float(d @ np.linalg.solve(est.P, d)) < 20.5
    assert np.all(np.abs(d[:2]) < 0.02 * THETA_TRUE[:2]) and abs(d[4]) < 0.05
    assert est.gated == 0


def test_secant_estimate_ignores_a_window_the_noise_cannot_explain() -> None:
    """A corner 50 px off in one frame (an outlier, or a twist the safety filter held back): the two
    windows it ends and starts are gated, θ is what it would have been without them."""
    clean, hit = _secant_run(THETA_TRUE, 0.5, 60), _secant_run(THETA_TRUE, 0.5, 60, outlier_at=30)
    assert hit.gated == 2 and hit.used == 58
    assert np.allclose(hit.theta, clean.theta, rtol=0.01)
    off = _secant_run(THETA_TRUE, 0.5, 20, rate=0.0)
    fallback = np.zeros((8, 6))
    assert off.model(np.zeros((4, 2)), np.ones(4), fallback) is fallback and off.used == 0


def test_pbvs_on_mezouar_planar_large_is_reported_visibility_lost(large) -> None:
    r = run_scenario(large, make_law("pbvs"))
    assert not r.converged and r.failure == "visibility-lost"
    assert r.summary()["failure"] == "visibility-lost"


def test_joint_limit_case_needs_the_joint_potential() -> None:
    """002 §VII-E: without V_q the planned joint path leaves the range (here wrist 1's software limit);
    with it every joint stays its margin inside the limits, and the run converges."""
    sc = _sc("mezouar-joint-limit")
    assert sc.robot is not None
    robot = sc.robot.kinematics()
    args = (sc.camera, inv(sc.X_TC_initial), inv(sc.X_TC_desired), sc.points_T)
    with pytest.raises(PlanningError) as exc:
        plan_known(*args, PlannerConfig(target="known", chi=0.0), robot, sc.robot.q0)
    assert exc.value.reason == "joint-limit" and "q4" in exc.value.message
    # which end, and by how much: the value, its distance beyond the limit and the limit agree
    found = re.search(r"q4 at waypoint \d+: (-?\d+\.\d\d)° is (\d+\.\d\d)° beyond its upper limit "
                      r"(-?\d+\.\d\d)°", exc.value.message)
    assert found, exc.value.message
    value, excess, limit = (float(g) for g in found.groups())
    assert limit == pytest.approx(np.rad2deg(sc.robot.q_max[3]), abs=0.005) and excess > 0
    assert value - limit == pytest.approx(excess, abs=0.011)  # each printed to 0.005°
    cfg = PlannerConfig(target="known", chi=1.0, joint_margin_rad=np.deg2rad(3.0),
                        joint_influence_rad=np.deg2rad(10.0))
    plan = plan_known(*args, cfg, robot, sc.robot.q0)
    assert np.all(plan.q <= sc.robot.q_max - cfg.joint_margin_rad)
    assert np.all(plan.q >= sc.robot.q_min + cfg.joint_margin_rad)
    (r,) = planned_runs(sc, RunConfig())
    assert r.converged, r.failure
    assert np.all(r.q <= sc.robot.q_max) and np.all(r.q >= sc.robot.q_min)


def test_scenario_loader_refuses_unknown_keys() -> None:
    data = yaml.safe_load((SCENARIO_DIR / "mezouar-planar-large.yaml").read_text())
    for path, where in ((("camera",), "camera.fooo"), ((), "bogus_top"), (("planner",), "planner.wapoints")):
        bad = yaml.safe_load(yaml.safe_dump(data))
        node = bad
        for p in path:
            node = node[p]
        node[where.split(".")[-1]] = 3
        with pytest.raises(InputError, match=where.replace(".", r"\.")):
            parse_scenario(bad, "x.yaml")
    bad = yaml.safe_load(yaml.safe_dump(data))
    bad["planner"]["calibration_cases"][0]["d_star"] = 0.3
    with pytest.raises(InputError, match="d_star"):
        parse_scenario(bad, "x.yaml")


@pytest.mark.parametrize(("change", "reason"), [
    ({"workspace_max_m": (0.85, 0.85, 0.3)}, "workspace"),
    ({"singularity_slow": 5.0, "singularity_stop": 12.0}, "singularity"),
    ({"q_max_rad": (6.3, 6.3, np.deg2rad(125.0), 6.3, 6.3, 6.3)}, "joint-limit"),
])
def test_a_plan_the_safety_limits_refuse_ends_before_any_motion(change: dict, reason: str) -> None:
    """Issue 11: the plan is checked along its joint path before the first twist (TCP box, joint margin,
    condition number); refused, the run ends with one line and the arm never moved."""
    from vservo.servo.laws.planned import PlannedIBVS
    from vservo.servo.planning.check import check_plan
    from vservo.servo.safety.limits import SafetyLimits

    sc = _sc("mezouar-joint-limit")
    robot = sc.robot.kinematics()
    keys = {**sc.planner, "period_s": 0.05}
    ok = PlannedIBVS(robot=robot, limits=SafetyLimits(), **keys)
    assert run_scenario(sc, ok).converged  # the default limits accept this plan
    limits = SafetyLimits(**change)
    law = PlannedIBVS(robot=robot, limits=limits, **keys)
    r = run_scenario(sc, law)
    assert not r.converged and r.failure.startswith("law failed: plan refused")
    assert r.iterations == 0 and len(r.V_C) == 0
    assert np.array_equal(r.X_TC[-1], sc.X_TC_initial) and np.array_equal(r.q[-1], sc.robot.q0)
    assert "\n" not in r.failure
    plan = plan_known(sc.camera, inv(sc.X_TC_initial), inv(sc.X_TC_desired), sc.points_T,
                      PlannerConfig(**keys), robot, sc.robot.q0)
    with pytest.raises(PlanningError) as exc:
        check_plan(plan, robot, limits)
    assert exc.value.reason == reason
    if reason == "joint-limit":  # which end of which joint, and how far (here q0 itself is beyond it)
        found = re.search(r"joint q3 within the (\d+\.\d)° safety margin of its limits: (-?\d+\.\d\d)° is "
                          r"(\d+\.\d\d)° (beyond|inside) its upper limit 125\.00°", exc.value.message)
        assert found, exc.value.message
        margin, value, gap = (float(g) for g in found.groups()[:3])
        sign = 1.0 if found.group(4) == "beyond" else -1.0
        assert margin == pytest.approx(np.rad2deg(limits.joint_margin_rad), abs=0.05)
        assert value - 125.0 == pytest.approx(sign * gap, abs=0.011)


def test_replanning_restarts_from_the_current_view_and_is_bounded(large) -> None:
    """Issue 11: beyond the tracking threshold the law re-plans from the current view (its new plan starts
    at the measured points), at most max_replans times, then stops with a reason."""
    from vservo.servo.laws.planned import PlannedIBVS

    case = large.calibration_cases[1]  # coarse: with the paper's fixed L̂ its error grows beyond 10 px
    sc = dataclasses.replace(large, calibration_cases=(case,), planner={**large.planner, "secant_rate": 0.0})
    (r,) = planned_runs(sc, RunConfig(), replan_threshold_px=10.0, max_replans=2)
    assert not r.converged and "after 2 re-plans" in r.failure
    law = PlannedIBVS(0.5, period_s=0.05, d_star_m=case.d_star_m, replan_threshold_px=10.0, max_replans=50)
    seen = []
    step = law.step

    def spy(obs, goal):
        out = step(obs, goal)
        if out.diagnostics["replans"] > len(seen):
            _, uv = ideal_pixels(obs.points_px, obs.camera)
            seen.append(float(np.max(np.abs(law.plan.points_px[0] - uv))))
        return out

    law.step = spy
    run_scenario(sc, law, RunConfig(intrinsics_error=case.intrinsics_error, max_iterations=200))
    assert seen and max(seen) < 1e-6
    correct = dataclasses.replace(large, calibration_cases=large.calibration_cases[:1])
    (ok,) = planned_runs(correct, RunConfig(), replan_threshold_px=10.0)
    assert ok.converged  # with the correct calibration it never needs to


def test_the_plan_clock_waits_through_a_stall_instead_of_running_ahead_of_a_held_arm(large) -> None:
    """A 2 s stall (late frames, a hold, a loaded machine) with the arm held: the plan's clock advances by
    at most max_clock_step_s (the command timeout) over the gap, so after it the reference is where a
    regular 0.1 s would have put it; a clock that runs on (the old behaviour, an unbounded step) is 2 s
    ahead of the arm, with the tracking error of that."""
    from vservo.servo.laws.base import Observation, goal_from_points

    X_CT, X_DT = inv(large.X_TC_initial), inv(large.X_TC_desired)
    goal = goal_from_points(large.camera, X_DT, large.points_T)
    p_C = transform_points(X_CT, large.points_T)
    start = Observation(points_px=large.camera.project(p_C), camera=large.camera, depths_m=p_C[:, 2],
                        X_CT=X_CT)

    def after_stall(cap_s: float, times: list[float]) -> tuple[float, float]:
        """(τ, tracking error) of the last step, the camera never moving (every step sees the start)."""
        wiring = {"config": PlannerConfig(waypoints=200), "max_clock_step_s": cap_s}
        law = make_law("planned", wiring, gain=0.5)
        for t in times:
            out = law.step(dataclasses.replace(start, t=t), goal)
        return law.plan_time_s, out.diagnostics["tracking_error_px"]

    waits, runs_on = after_stall(0.1, [0.0, 0.04, 2.04]), after_stall(1e9, [0.0, 0.04, 2.04])
    regular = after_stall(0.1, [0.0, 0.04, 0.14])
    assert waits[0] == pytest.approx(0.14) and runs_on[0] == pytest.approx(2.04)
    assert waits[1] == pytest.approx(regular[1], rel=1e-9)
    assert runs_on[1] > 5.0 * waits[1]


def test_bench_reports_each_planned_case_noise_free_and_noisy_beside_the_papers_figure(tmp_path,
                                                                                        capsys) -> None:
    """`vservo bench scenarios --law planned`: a case row noise-free and one with the scenario's
    planner.noise_px, the paper's tracking error printed beside ours; `--planner KEY=VALUE` overrides a
    planner key (checked: a wrong key or value is one line, exit 2)."""
    import json

    from vservo.daemon.cli import main

    data = yaml.safe_load((SCENARIO_DIR / "mezouar-planar-large.yaml").read_text())
    data["planner"]["calibration_cases"] = data["planner"]["calibration_cases"][:1]
    data["planner"]["waypoints"] = 200
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["bench", "scenarios", "--scenario", str(path), "--law", "planned"]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert len(rows) == 2 and "planned[correct]" in rows[0] and "planned[correct, ±0.5px]" in rows[1]
    assert all("(paper <5)" in r and "(plan " in r for r in rows), rows
    assert main(["bench", "scenarios", "--scenario", str(path), "--law", "planned", "--json",
                 "--planner", "gamma=0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r.get("noise_px") for r in out] == [None, 0.5]
    assert [r["paper_tracking_px"] for r in out] == [5.0] * 2
    assert all("no step keeps every point 20 px inside" in r["failure"] for r in out)  # 002 Fig. 11(c)
    for bad, needle in (("gama=1", "expected KEY=VALUE with KEY one of"),
                        ("secant_rate=2", "planner.secant_rate")):
        args = ["bench", "scenarios", "--scenario", str(path), "--law", "planned", "--planner", bad]
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
