"""Stereo as Cervera's 3-D sensor (001_fe7eab1d737ac024.txt Sec. 2.2, 4.2): triangulation and its
covariance against the rectified closed form and finite differences, a χ² test of the covariance, the
disparity law on two real views, and the stereo Table 2 scenario."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml
from scipy import stats

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.features import disparity_feature
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.laws.cervera import Disparity, Points3D, PoseFp
from vservo.servo.se3 import exp_se3, exp_so3, inv, log_se3, make_pose, transform_points
from vservo.servo.stereo import StereoView, fit_pose, rectified_baseline, triangulate
from vservo.sim_backends.scenario import (
    SCENARIO_DIR,
    RunConfig,
    ScenarioStereo,
    load_scenario,
    parse_scenario,
    run_scenario,
)

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them

CAM = PinholeCamera(300.0, 450.0, 99.5, 99.5, 200, 200)
B = 0.118
X_RL = make_pose(None, [-B, 0.0, 0.0])  # rectified: right camera 118 mm along the left one's x
SQUARE = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], [0, 0, 0]], float) * 0.055
TABLE2 = SCENARIO_DIR / "cervera-table2-stereo.yaml"  # Table 2's poses and its target, a tetrahedron
TABLE2_SQUARE = SCENARIO_DIR / "cervera-table2-stereo-square.yaml"  # Sec. 4.2's planar square instead


def _views(p_L: np.ndarray, X: np.ndarray = X_RL, cam: PinholeCamera = CAM) -> tuple[np.ndarray, np.ndarray]:
    return cam.project(p_L), cam.project(transform_points(X, p_L))


def _numeric_jacobian(uv_l: np.ndarray, uv_r: np.ndarray, X: np.ndarray, cam: PinholeCamera,
                      h: float = 1e-4) -> np.ndarray:
    """∂p/∂(u_l, v_l, u_r, v_r) per point (N, 3, 4) by central differences of `triangulate`."""
    J = np.zeros((uv_l.shape[0], 3, 4))
    for k in range(4):
        d = np.zeros((uv_l.shape[0], 4))
        d[:, k] = h
        plus = triangulate(uv_l + d[:, :2], cam, uv_r + d[:, 2:], cam, X)[0]
        minus = triangulate(uv_l - d[:, :2], cam, uv_r - d[:, 2:], cam, X)[0]
        J[:, :, k] = (plus - minus) / (2 * h)
    return J


def test_rectified_triangulation_matches_the_closed_form() -> None:
    """Parallel rig: Z = f_u b / d, X = Z x_l, Y = Z y_l, σ_Z = Z² / (f_u b) · √2 σ_u."""
    p = np.array([[0.02, -0.03, 0.3], [-0.05, 0.04, 0.6], [0.0, 0.0, 1.0]])
    uv_l, uv_r = _views(p)
    sigma = (0.7, 1.3)
    P, C = triangulate(uv_l, CAM, uv_r, CAM, X_RL, sigma)
    d = uv_l[:, 0] - uv_r[:, 0]
    Z = CAM.fx * B / d
    np.testing.assert_allclose(P[:, 2], Z, rtol=1e-12)
    np.testing.assert_allclose(P, p, atol=1e-12)
    np.testing.assert_allclose(np.sqrt(C[:, 2, 2]), Z**2 / (CAM.fx * B) * np.sqrt(2) * sigma[0], rtol=1e-9)


@pytest.mark.parametrize("rectified", [True, False])
def test_covariance_is_the_first_order_propagation(rectified: bool) -> None:
    """C = J Σ Jᵀ with J the finite-difference derivative of the triangulation, also off the epipolar
    line (noisy pixels: the least-squares residual is not zero) and for a general (verged) rig."""
    rng = np.random.default_rng(3)
    X = X_RL if rectified else make_pose(exp_so3([0.02, -0.15, 0.03]), [-0.09, 0.004, 0.01])
    cam = CAM if rectified else PinholeCamera(300, 450, 99.5, 99.5, 200, 200, (-0.2, 0.05, 0.001, 0, 0))
    p = np.column_stack([rng.uniform(-0.1, 0.1, (6, 2)), rng.uniform(0.3, 1.0, 6)])
    uv_l, uv_r = _views(p, X, cam)
    uv_l, uv_r = uv_l + rng.normal(0, 1.5, uv_l.shape), uv_r + rng.normal(0, 1.5, uv_r.shape)
    sigma = np.array([0.8, 1.6])
    _, C = triangulate(uv_l, cam, uv_r, cam, X, sigma)
    J = _numeric_jacobian(uv_l, uv_r, X, cam)
    expected = J @ np.diag(np.tile(sigma**2, 2)) @ J.transpose(0, 2, 1)
    np.testing.assert_allclose(C, expected, rtol=2e-5, atol=1e-14)


def test_covariance_is_consistent_with_the_observed_error_chi2() -> None:
    """200 frames of the square at 0.3–1 m, Gaussian pixel noise (σ_u, σ_v) = (1, 2)/√3 (the paper's
    ±1/±2 px uniform noise's σ): Σ eᵀ C⁻¹ e over frames and corners follows χ²(3·N) (two-sided 0.1 %)."""
    rng = np.random.default_rng(13)
    sigma = np.array([1.0, 2.0]) / np.sqrt(3)
    total, dof = 0.0, 0
    for _ in range(200):
        t = [*rng.uniform(-0.03, 0.03, 2), rng.uniform(0.3, 1.0)]
        X_CT = make_pose(exp_so3(rng.uniform(-0.3, 0.3, 3)), t)
        p = transform_points(X_CT, SQUARE)
        uv_l, uv_r = _views(p)
        uv_l, uv_r = uv_l + rng.normal(0, sigma, uv_l.shape), uv_r + rng.normal(0, sigma, uv_r.shape)
        P, C = triangulate(uv_l, CAM, uv_r, CAM, X_RL, sigma)
        e = P - p
        total += float(np.einsum("ni,nij,nj->", e, np.linalg.inv(C), e))
        dof += 3 * len(p)
    assert stats.chi2.ppf(0.0005, dof) < total < stats.chi2.ppf(0.9995, dof), (total, dof)


def test_unrectified_or_mismatched_pairs_are_refused_by_the_disparity_feature() -> None:
    assert rectified_baseline(X_RL, CAM, CAM) == pytest.approx(B)
    with pytest.raises(InputError, match="not rectified"):
        rectified_baseline(make_pose(exp_so3([0, 0.01, 0]), [-B, 0, 0]), CAM, CAM)
    with pytest.raises(InputError, match="equal"):
        rectified_baseline(X_RL, CAM, dataclasses.replace(CAM, fx=301.0))
    with pytest.raises(InputError, match="do not match"):
        triangulate(np.zeros((4, 2)), CAM, np.zeros((3, 2)), CAM, X_RL)


def test_fit_pose_recovers_the_pose_from_points() -> None:
    X = make_pose(exp_so3([0.3, -2.0, 1.1]), [0.1, -0.2, 0.7])
    np.testing.assert_allclose(fit_pose(SQUARE, transform_points(X, SQUARE)), X, atol=1e-12)


def _stereo_obs_goal(X_CT: np.ndarray, X_DT: np.ndarray) -> tuple[Observation, Goal]:
    p, p_s = transform_points(X_CT, SQUARE), transform_points(X_DT, SQUARE)
    uv_l, uv_r = _views(p)
    obs = Observation(uv_l, CAM, p[:, 2], X_CT, stereo=StereoView(uv_r, CAM, X_RL))
    return obs, Goal(CAM.project(p_s), p_s[:, 2], X_DT)


def test_disparity_law_on_real_views_is_the_rig_law_moved_to_the_left_camera() -> None:
    """The feature measured from two views (eq. 12) is the mono law's virtual rig centred on M = L + b/2:
    the twist equals Ad(X_LM) V_M, V_M the virtual-rig law on the points seen from M; and the rig
    centroid moves straight, ṗ = λ(p* − p) (eq. 11 via 15)."""
    X_CT = make_pose(exp_so3([0.1, -0.3, 0.6]), [0.02, 0.01, 0.55])
    X_DT = make_pose(exp_so3([0.0, 0.2, -0.2]), [-0.01, 0.02, 0.45])
    obs, goal = _stereo_obs_goal(X_CT, X_DT)
    V_L = Disparity(0.5).step(obs, goal).V_C
    X_ML = make_pose(None, [-B / 2, 0, 0])
    pm, pm_s = transform_points(X_ML @ X_CT, SQUARE), transform_points(X_ML @ X_DT, SQUARE)
    mono = Observation(CAM.project(pm), CAM, pm[:, 2])
    V_M = Disparity(0.5, baseline_m=B).step(mono, Goal(CAM.project(pm_s), pm_s[:, 2])).V_C
    np.testing.assert_allclose(V_L[3:], V_M[3:], atol=1e-12)
    np.testing.assert_allclose(V_L[:3], V_M[:3] + np.cross([B / 2, 0, 0], V_M[3:]), atol=1e-12)
    c, c_s = transform_points(X_CT, SQUARE).mean(0), transform_points(X_DT, SQUARE).mean(0)
    np.testing.assert_allclose(-V_L[:3] - np.cross(V_L[3:], c), 0.5 * (c_s - c), atol=1e-12)


def test_disparity_law_reads_the_right_view() -> None:
    """A disparity that says the target is farther (right view shifted left) makes the law approach."""
    X = make_pose(None, [0.0, 0.0, 0.5])
    obs, goal = _stereo_obs_goal(X, X)
    assert np.linalg.norm(Disparity(0.5).step(obs, goal).V_C) < 1e-12
    obs.stereo.points_px = obs.stereo.points_px + np.array([5.0, 0.0])  # smaller disparity: farther
    assert Disparity(0.5).step(obs, goal).V_C[2] > 0


# --- the stereo Table 2 case (scenario file) ----------------------------------------------------------


def test_table2_stereo_scenario_is_the_papers_rig() -> None:
    sc = load_scenario(TABLE2)
    assert (sc.camera.fx, sc.camera.fy, sc.camera.width, sc.camera.height) == (300, 450, 200, 200)
    assert sc.stereo == ScenarioStereo(0.118, (1.0, 2.0), 1.0)
    assert len(sc.points_T) == 4  # Sec. 4.3: "four points which define a tetrahedron"
    assert np.linalg.matrix_rank(sc.points_T[1:] - sc.points_T[0]) == 3  # not coplanar
    assert len(load_scenario(TABLE2_SQUARE).points_T) == 5  # Sec. 4.2: an 11 cm square and its centre


def test_scenario_stereo_keys_are_checked() -> None:
    data = yaml.safe_load(TABLE2.read_text())
    data["camera"]["stereo"]["noise"] = [1, 2]
    with pytest.raises(InputError, match=r"bad.yaml: camera.stereo.noise: unknown key"):
        parse_scenario(data, "bad.yaml")
    data["camera"]["stereo"] = {"baseline_m": -0.1}
    with pytest.raises(InputError, match=r"bad.yaml: camera.stereo.baseline_m: must be >= 0.001"):
        parse_scenario(data, "bad.yaml")


@pytest.mark.parametrize("scenario", [TABLE2, TABLE2_SQUARE], ids=["tetrahedron", "square"])
@pytest.mark.parametrize("law", [Points3D(0.5), PoseFp(0.5)], ids=lambda law: law.name)
def test_table2_stereo_converges_on_a_straight_centroid_line(law, scenario) -> None:
    """Sec. 4.2 noise (±1 px u, ±2 px v uniform, both views), 200×200 grid, λ = 0.5, points and pose from
    triangulation: converges below 1 px, the target centroid on a straight line in the camera frame
    (eqs. 11, 26) within 2 % of the path, on Table 2's tetrahedron and on Sec. 4.2's square."""
    sc = load_scenario(scenario)
    r = run_scenario(sc, law, RunConfig(tolerance_px=1.0, seed=7))
    assert r.converged, r.failure
    assert r.final_error_px < 1.0
    assert r.centroid_line_deviation < 0.02


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_table2_stereo_disparity_converges_below_1px_under_the_papers_noise(seed: int) -> None:
    """The disparity law (eq. (36), L of eq. (15) at the current features) on Table 2's case with its own
    target, the tetrahedron, under Sec. 4.2's stereo noise and grid: below 1 px, without a runaway. (On
    the planar square it stops at a local minimum instead: the tests below.)"""
    r = run_scenario(load_scenario(TABLE2), Disparity(0.5), RunConfig(tolerance_px=1.0, seed=seed))
    assert r.converged, r.failure
    assert r.final_error_px < 1.0
    assert r.max_retreat_ratio < 1.05


def _table2_without_tilt() -> object:
    """The square on Table 2's poses with the desired rotation (0, 26, −50)° instead of (−6, 26, −50)°, rig
    aimed at the target at Table 2's distance. With the 6° about x the noise-free disparity law stops at
    a local minimum of its own feature error (test below)."""
    R = exp_so3(np.deg2rad([0.0, 26.0, -50.0]))
    d = float(np.linalg.norm([-0.304, 0.251, -0.366]))
    return dataclasses.replace(load_scenario(TABLE2_SQUARE), X_TC_desired=make_pose(R, R @ [-B / 2, 0, -d]))


def _disparity_cost(X_TC: np.ndarray, X_TC_goal: np.ndarray, points_T: np.ndarray) -> float:
    """‖s − s*‖² with s of eq. (12) from the two ideal views of a left camera at X_TC (independent of
    the law's A: pixels of both cameras, then eq. (12))."""
    def s(X: np.ndarray) -> np.ndarray:
        return disparity_feature(*_views(transform_points(inv(X), points_T)))
    return float(np.sum((s(X_TC) - s(X_TC_goal)) ** 2))


def test_table2_stereo_disparity_stops_at_a_local_minimum_of_its_feature_error() -> None:
    """With Sec. 4.2's planar square on Table 2's poses, noise-free and unquantised, the paper's law (eq.
    (36) with L of eq. (15) at the current features, as 001 Sec. 2.1-2.2 prescribe) stops at 2.3 px: a
    true local minimum of ‖s − s*‖² (gradient zero, Hessian positive definite, a barrier towards the
    goal), 8 cm and 9° from the goal. Gauss-Newton on that cost cannot leave it, so < 1 px is out of reach
    for this law with this target. (Table 2 is the pose experiment of Sec. 4.3, whose target is a
    tetrahedron: the stereo Table 2 case, on which disparity converges, above.)"""
    sc = load_scenario(TABLE2_SQUARE)
    sc = dataclasses.replace(sc, stereo=ScenarioStereo(B, (0.0, 0.0), 0.0))
    r = run_scenario(sc, Disparity(0.5), RunConfig(tolerance_px=1.0, max_iterations=1500,
                                                  stall_iterations=5000))
    assert r.failure == "not converged after 1500 iterations"
    assert 2.2 < r.final_error_px < 2.4
    X, goal = r.X_TC[-1], sc.X_TC_desired
    assert np.linalg.norm(X[:3, 3] - goal[:3, 3]) > 0.04  # not the goal, not a slow approach to it
    cost = lambda xi: _disparity_cost(X @ exp_se3(xi, 1.0), goal, sc.points_T)  # noqa: E731
    h, I6 = 1e-4, np.eye(6)
    grad = np.array([(cost(h * I6[i]) - cost(-h * I6[i])) / (2 * h) for i in range(6)])
    grad0 = np.array([(_disparity_cost(sc.X_TC_initial @ exp_se3(h * I6[i], 1.0), goal, sc.points_T)
                       - _disparity_cost(sc.X_TC_initial @ exp_se3(-h * I6[i], 1.0), goal, sc.points_T))
                      / (2 * h) for i in range(6)])
    assert np.linalg.norm(grad) < 1e-6 * np.linalg.norm(grad0)
    H = np.array([[(cost(h * (I6[i] + I6[j])) - cost(h * (I6[i] - I6[j])) - cost(h * (I6[j] - I6[i]))
                    + cost(-h * (I6[i] + I6[j]))) / (4 * h * h) for j in range(6)] for i in range(6)])
    assert np.min(np.linalg.eigvalsh((H + H.T) / 2)) > 0
    xi = log_se3(inv(X) @ goal)  # the geodesic to the goal climbs before it reaches the zero there
    along = [cost(a * xi) for a in np.linspace(0.0, 1.0, 11)]
    assert max(along) > 100 * along[0] and along[-1] < 1e-12 < along[0]


def test_table2_stereo_disparity_converges_on_the_grid() -> None:
    """disparity with its features from the two quantised views (200×200 grid) converges below 1 px,
    the rig centroid on a straight line (eq. 11 holds for the disparity feature, Sec. 2.2)."""
    sc = _table2_without_tilt()
    sc = dataclasses.replace(sc, stereo=dataclasses.replace(sc.stereo, noise_px=(0.0, 0.0)))
    r = run_scenario(sc, Disparity(0.5), RunConfig(tolerance_px=1.0))
    assert r.converged, r.failure
    assert r.final_error_px < 1.0
    assert r.centroid_line_deviation < 0.02


@pytest.mark.parametrize("tilt_deg", [0.0, -6.0], ids=["without-6deg", "table2"])
def test_table2_stereo_disparity_under_the_papers_noise_stays_bounded_above_1px(tilt_deg: float) -> None:
    """On the planar square, under the paper's noise (Sec. 4.2) disparity settles at 2-2.6 px RMS and does
    not reach 1 px, with or without the 6° about x, bounded and without a runaway. The feature weighs
    depth 1/(2F_u) as much as x (eq. (14)), so the target's tilt has three weak directions in L (σ
    0.06-0.19 against 66) where noise displaces the camera by 7-9° (measured on 6 seeds). Asserted:
    bounded, not below 1 px."""
    sc = _table2_without_tilt() if tilt_deg == 0.0 else load_scenario(TABLE2_SQUARE)
    r = run_scenario(sc, Disparity(0.5),
                     RunConfig(tolerance_px=1.0, max_iterations=1200, stall_iterations=5000, seed=3))
    assert r.failure == "not converged after 1200 iterations"
    tail = r.error_px[600:]
    assert float(np.min(tail)) > 1.0 and float(np.mean(tail)) < 3.5
    assert r.max_retreat_ratio < 1.2


# --- the daemon's pipeline: the right view detected, matched and triangulated ---------------------------


class _TwoViewDetector:
    """Corners of a tag at X_CT in whichever view the frame is (the right one's image is all ones), in
    the frame's own pixels (a window of the image has its own principal point)."""

    def __init__(self, X_CT: np.ndarray, right_seen: bool = True, X_RL_seen: np.ndarray = X_RL) -> None:
        self.X_CT, self.right_seen, self.right_shapes, self.X_RL_seen = X_CT, right_seen, [], X_RL_seen

    def detect(self, frame):
        from vservo.drivers.interfaces import Detection, Detections
        from vservo.servo.target import tag_corners_T

        p = transform_points(self.X_CT, tag_corners_T(0.1))
        is_right = bool(frame.image[0, 0])
        if is_right:
            self.right_shapes.append(frame.image.shape)
        if is_right and not self.right_seen:
            return Detections(frame.seq, frame.t_capture, [])
        uv = frame.camera.project(transform_points(self.X_RL_seen, p) if is_right else p)
        return Detections(frame.seq, frame.t_capture, [Detection(0, uv)])


def _stereo_tick(detector, depth_source: str, law: str = "points3d"):
    from vservo.daemon.pipeline import Pipeline, PipelineSettings
    from vservo.drivers.interfaces import Frame
    from vservo.servo.laws.registry import make_law
    from vservo.servo.robot_state import RobotState
    from vservo.servo.safety.filter import SafetyFilter
    from vservo.servo.safety.limits import SafetyLimits

    settings = PipelineSettings(tag_id=0, tag_size_m=0.1, X_EC=np.eye(4), X_TD=make_pose(None, [0, 0, 0.4]),
                                converge_px=0.01, converge_frames=3, tag_lost_timeout_s=0.3,
                                depth_source=depth_source)
    pipe = Pipeline(detector, make_law(law, gain=0.5), SafetyFilter(SafetyLimits(period_s=0.05)), settings)
    frame = Frame(np.zeros((200, 200), np.uint8), 1.0, 0, CAM)
    frame.right, frame.X_RL = Frame(np.ones((200, 200), np.uint8), 1.0, 0, CAM), X_RL
    state = RobotState(q=np.zeros(6), qd=np.zeros(6), X_BE=np.eye(4), V_B=np.zeros(6), timestamp=0.0,
                       t_received=1.0)
    return pipe.tick(frame, state, 1.0)


def test_pipeline_triangulates_the_tag_matched_in_the_right_view() -> None:
    from vservo.servo.target import tag_corners_T

    X_CT = make_pose(exp_so3([2.9, 0.2, 0.1]), [0.03, -0.02, 0.6])
    detector = _TwoViewDetector(X_CT)
    out = _stereo_tick(detector, "stereo")
    obs = out.observation
    (h, w), = detector.right_shapes  # searched in the epipolar band of the left corners only
    assert h < 200 and w < 200
    assert obs.stereo is not None and out.hold is None
    np.testing.assert_allclose(obs.depths_m, transform_points(X_CT, tag_corners_T(0.1))[:, 2], rtol=1e-9)
    np.testing.assert_allclose(obs.X_CT, X_CT, atol=1e-9)  # no IPPE pose given: fitted to the points
    assert _stereo_tick(_TwoViewDetector(X_CT), "tag-pose").observation.depths_m is None


@pytest.mark.parametrize("law", ["disparity", "points3d"])
def test_pipeline_rejects_a_right_view_match_without_disparity(law: str) -> None:
    """A right view that sees the tag where the left one does (d = 0: a wrong match, or the left image
    twice) is an outlier the arm holds on, never a division by zero in eq. (12)."""
    X_CT = make_pose(exp_so3([2.9, 0.2, 0.1]), [0.03, -0.02, 0.6])
    out = _stereo_tick(_TwoViewDetector(X_CT, X_RL_seen=np.eye(4)), "stereo", law=law)
    assert out.observation is None and np.all(out.V_B_cmd == 0) and out.stop_reason is None
    assert out.hold is not None and out.hold.message == "stereo match rejected"
    obs, goal = _stereo_obs_goal(X_CT, X_CT)
    obs.stereo.points_px = obs.points_px.copy()
    with pytest.raises(InputError, match="disparity of 0 px"):
        Disparity(0.5).step(obs, goal)


def test_pipeline_holds_when_the_right_view_misses_the_tag() -> None:
    X_CT = make_pose(exp_so3([2.9, 0.2, 0.1]), [0.03, -0.02, 0.6])
    out = _stereo_tick(_TwoViewDetector(X_CT, right_seen=False), "stereo", law="disparity")
    assert out.observation is None and np.all(out.V_B_cmd == 0)
    assert out.hold is not None and "right view" in out.hold.message


@pytest.mark.parametrize(("overrides", "message"), [
    (["camera.depth_source=stereo"], "camera.depth_source: 'stereo' needs camera.stereo: true"),
    (["camera.depth_source=sonar"], "camera.depth_source: 'sonar' is not one of tag-pose, depth-map, stereo"),
    (["camera.stereo=true", "camera.driver=uvc"], "camera.stereo: the uvc driver has one view"),
    (["camera.stereo_noise_px=[1.0]"], "camera.stereo_noise_px: expected 2 values"),
    (["camera.stereo=true", "camera.roi_tracking=true"], "camera.roi_tracking: not with camera.stereo"),
    (["camera.stereo_baseline_m=0"], "camera.stereo_baseline_m: must be > 0.0"),
])
def test_stereo_config_is_checked_at_load(overrides: list[str], message: str) -> None:
    from pathlib import Path

    from vservo.daemon.config import load_config
    from vservo.servo.errors import ConfigError

    sim = Path(__file__).resolve().parents[1] / "config" / "sim.yaml"
    with pytest.raises(ConfigError) as info:
        load_config(sim, overrides)
    assert message in info.value.message and "\n" not in info.value.message
    good = load_config(sim, ["camera.stereo=true", "camera.depth_source=stereo"])
    assert good.camera.depth_source == "stereo"


def test_a_stereo_frame_is_recorded_and_replayed_with_its_right_view(tmp_path) -> None:
    """Replay ticks the pipeline on recorded frames: a stereo run's frames keep their right view, its
    camera and X_RL (raw encoding: bit for bit), so the replayed disparity law sees what the live one did."""
    from vservo.drivers.interfaces import Frame
    from vservo.drivers.recording import Recorder, read_recording
    from vservo.drivers.recording import channels as ch
    from vservo.drivers.recording.replay import ReplayCamera

    rng = np.random.default_rng(2)
    left, right = (rng.integers(0, 255, (200, 200), dtype=np.uint8) for _ in range(2))  # CAM's size
    cam_r = dataclasses.replace(CAM, fx=301.0)
    frame = Frame(left, 2.5, 9, CAM)
    frame.right, frame.X_RL = Frame(right, 2.5, 9, cam_r), X_RL
    path = tmp_path / "stereo.mcap"
    with Recorder(path, image_encoding="raw") as rec:
        rec.write(ch.FRAME, frame.t_capture, frame)
        rec.write(ch.FRAME, 2.6, Frame(left, 2.6, 10, CAM))  # a mono frame stays mono
    camera = ReplayCamera(read_recording(path))
    back, mono = camera.read(0.1), camera.read(0.1)
    np.testing.assert_array_equal(back.right.image, right)
    assert back.right.camera == cam_r and back.right.seq == 9 and back.right.t_capture == 2.5
    np.testing.assert_array_equal(back.X_RL, X_RL)
    assert mono.right is None and mono.X_RL is None
