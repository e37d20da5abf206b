"""Issue 15: any AprilTag family or ArUco dictionary, and rigid boards of markers. On rendered frames
through the real detector: every family's corners within 0.1 px, the board's pose from one PnP over its
markers, an outlier marker rejected, the pipeline servoing on the markers it sees (with the goal's
matching subset) and holding when too few are seen. Bad board files are refused through the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.board_target import goal_from_board
from vservo.daemon.cli import main
from vservo.daemon.pipeline import Pipeline, PipelineSettings
from vservo.drivers.apriltag_cv import FAMILIES, ArucoTagDetector, tag_poses_CT
from vservo.drivers.board_pose import fit_board
from vservo.drivers.interfaces import Detections, RobotState
from vservo.drivers.tag_conventions import dictionary_size
from vservo.servo.laws.registry import make_law
from vservo.servo.safety.filter import SafetyFilter
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.se3 import exp_so3, inv, make_pose, pose_distance, transform_points
from vservo.servo.stop_reason import StopCode
from vservo.servo.target import Board, tag_corners_T
from vservo.servo.ur5e import fk
from vservo.sim_backends import ur5e_mjcf
from vservo.sim_backends.sim_camera import SettableJoints, SimCamera

R_FACING = np.diag([1.0, -1.0, -1.0])
X_CT_TILTED = make_pose(R_FACING @ exp_so3(np.deg2rad((20.0, -15.0, 35.0))), (0.02, -0.01, 0.35))
BOARD = Board.grid(2, 2, marker_size_m=0.05, gap_m=0.01, first_id=3)


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


@pytest.fixture(scope="module")
def joints() -> SettableJoints:
    return SettableJoints(ur5e_mjcf.Q_VIEW)


@pytest.fixture(scope="module")
def board_cam(joints: SettableJoints):
    camera = SimCamera(joints, rate_hz=1000.0, board=BOARD)
    camera.set_tag_pose_from_camera(X_CT_TILTED, joints.q)
    yield camera
    camera.close()


def _detector() -> ArucoTagDetector:
    return ArucoTagDetector("36h11", tag_sizes_m=dict(zip(BOARD.ids, BOARD.sizes_m, strict=True)))


@pytest.mark.sim
@pytest.mark.parametrize("family", list(FAMILIES))
def test_every_family_and_dictionary_is_detected_with_corner_error_below_a_tenth_of_a_pixel(
        joints: SettableJoints, family: str) -> None:
    tag_id = dictionary_size(family) - 1  # the last id: the whole dictionary is drawn and decoded
    camera = SimCamera(joints, tag_size_m=0.1, rate_hz=1000.0, tag_family=family, tag_id=tag_id)
    try:
        camera.set_tag_pose_from_camera(X_CT_TILTED, joints.q)
        frame = camera.read(1.0)
        truth = camera.camera.project(transform_points(camera.true_X_CT(joints.q), tag_corners_T(0.1)))
    finally:
        camera.close()
    found = ArucoTagDetector(family, tag_size_m=0.1).detect(frame)
    assert [t.tag_id for t in found.tags] == [tag_id]
    assert _rms(found.tags[0].corners, truth) < 0.1


@pytest.mark.sim
def test_board_markers_render_where_the_board_says_and_one_pnp_gives_its_pose(
        board_cam: SimCamera, joints: SettableJoints) -> None:
    frame = board_cam.read(1.0)
    found = _detector().detect(frame)
    X_CT = board_cam.true_X_CT(joints.q)
    assert sorted(t.tag_id for t in found.tags) == BOARD.ids
    for tag in found.tags:  # each marker's corners where X_CT · X_TM puts them
        k = BOARD.index(tag.tag_id)
        truth = board_cam.camera.project(transform_points(X_CT, BOARD.marker_corners_T(k)))
        assert _rms(tag.corners, truth) < 0.1
    fit = fit_board(found, BOARD, frame.camera, max_reprojection_px=4.0)
    assert sorted(fit.used) == [0, 1, 2, 3] and fit.rejected == []
    dp, dtheta = pose_distance(X_CT, fit.X_CT)
    assert dp < 5e-4 and np.rad2deg(dtheta) < 0.2
    assert fit.error_px < 0.1


@pytest.mark.sim
def test_a_marker_that_disagrees_with_the_board_is_rejected(board_cam: SimCamera, joints: SettableJoints):
    frame = board_cam.read(1.0)
    found = _detector().detect(frame)
    bad = found.tags[1]
    bad.corners = bad.corners + np.array([25.0, -10.0])  # a marker 27 px off where the board puts it
    bad.poses_CT, bad.reprojection_errors_px = tag_poses_CT(bad.corners, 0.05, frame.camera)
    fit = fit_board(found, BOARD, frame.camera, max_reprojection_px=4.0)
    assert [BOARD.ids[k] for k in fit.rejected] == [bad.tag_id]
    assert len(fit.used) == 3
    dp, dtheta = pose_distance(board_cam.true_X_CT(joints.q), fit.X_CT)
    assert dp < 1e-3 and np.rad2deg(dtheta) < 0.3


def _pipeline(min_markers: int = 2, depth_source: str = "depth-map") -> Pipeline:
    X_EC = ur5e_mjcf.DEFAULT_X_EC
    X_TD = make_pose(R_FACING.T, (0.0, 0.0, 0.3))
    settings = PipelineSettings(tag_id=0, tag_size_m=0.05, X_EC=X_EC, X_TD=X_TD, converge_px=0.01,
                                converge_frames=3, tag_lost_timeout_s=0.3, board=BOARD,
                                min_markers=min_markers, depth_source=depth_source)
    safety = SafetyFilter(SafetyLimits(period_s=1 / 30, max_dt_s=0.1))
    return Pipeline(_detector(), make_law("ibvs", gain=1.0), safety, settings)


def _state(q: np.ndarray, t: float) -> RobotState:
    return RobotState(q=q.copy(), qd=np.zeros(6), X_BE=fk(q), V_B=np.zeros(6), timestamp=t, t_received=t)


@pytest.mark.sim
def test_the_pipeline_servos_on_the_markers_it_sees_with_the_goals_matching_subset(
        board_cam: SimCamera, joints: SettableJoints) -> None:
    pipeline = _pipeline(min_markers=2)
    board_cam.hide_markers([3, 6])  # half the board covered
    try:
        frame = board_cam.read(1.0)
    finally:
        board_cam.hide_markers([])
    result = pipeline.tick(frame, _state(joints.q, frame.t_capture), frame.t_capture)
    assert result.hold is None and result.stop_reason is None
    assert sorted(result.markers_used) == [4, 5] and result.markers_rejected == ()
    assert result.observation.points_px.shape == (8, 2)
    # the law compared them with the desired view of the same two markers
    goal = goal_from_board(frame.camera, inv(pipeline.settings.X_TD), BOARD)
    rows = [4 * BOARD.index(i) + c for i in result.markers_used for c in range(4)]
    expected = _rms(result.observation.points_px, goal.points_px[rows])
    assert result.error_px == pytest.approx(expected, rel=1e-6)
    assert np.any(result.V_B_cmd)
    dp, _ = pose_distance(board_cam.true_X_CT(joints.q), result.observation.X_CT)
    assert dp < 1e-3


@pytest.mark.sim
@pytest.mark.parametrize("depth_source", ["depth-map", "tag-pose"])
def test_board_corner_depths_come_from_the_depth_image_only_when_depth_source_says_so(
        board_cam: SimCamera, joints: SettableJoints, depth_source: str) -> None:
    """camera.depth_source: tag-pose means the board pose's depths even when the frame has a depth image
    (here one that says 2 m everywhere); depth-map takes the image's."""
    from dataclasses import replace

    frame = board_cam.read(1.0)
    frame = replace(frame, depth_m=np.full(frame.image.shape[:2], 2.0, np.float32))
    result = _pipeline(depth_source=depth_source).tick(frame, _state(joints.q, frame.t_capture),
                                                       frame.t_capture)
    depths = result.observation.depths_m
    if depth_source == "depth-map":
        assert np.allclose(depths, 2.0)
    else:
        points_C = transform_points(result.observation.X_CT, np.zeros((1, 3)))
        assert np.all(np.abs(depths - points_C[0, 2]) < 0.05)  # the board's corners, near its centre


@pytest.mark.sim
def test_fewer_markers_than_min_markers_is_a_hold_then_tag_lost(board_cam: SimCamera, joints: SettableJoints):
    pipeline = _pipeline(min_markers=3)
    board_cam.hide_markers([3, 6])
    try:
        frames = [board_cam.read(1.0) for _ in range(2)]
    finally:
        board_cam.hide_markers([])
    first = pipeline.tick(frames[0], _state(joints.q, 0.0), frames[0].t_capture)
    assert first.hold is not None and first.hold.code is StopCode.TAG_LOST and first.stop_reason is None
    assert not np.any(first.V_B_cmd)
    later = Detections(frames[1].seq, frames[0].t_capture + 1.0, [])  # past tag_lost_timeout_s
    pipeline.detector.detect = lambda frame: later  # type: ignore[method-assign]
    last = pipeline.tick(frames[1], _state(joints.q, 1.0), frames[0].t_capture + 1.0)
    assert last.stop_reason is not None and last.stop_reason.code is StopCode.TAG_LOST


class _ShiftOne:
    """The real detector, with marker `tag_id` reported 20 px off (its pose refitted, as a detector
    would): a wrong decode or a marker stuck on top of the board."""

    def __init__(self, inner: ArucoTagDetector, tag_id: int) -> None:
        self.inner, self.tag_id = inner, tag_id

    def detect(self, frame):
        found = self.inner.detect(frame)
        for tag in found.tags:
            if tag.tag_id == self.tag_id:
                tag.corners = tag.corners + np.array([20.0, 0.0])
                tag.poses_CT, tag.reprojection_errors_px = tag_poses_CT(tag.corners, 0.05, frame.camera)
        return found


@pytest.mark.sim
def test_the_pipeline_rejects_an_outlier_marker_and_holds_when_too_few_agree(
        board_cam: SimCamera, joints: SettableJoints) -> None:
    frame = board_cam.read(1.0)
    pipeline = _pipeline(min_markers=3)
    pipeline.detector = _ShiftOne(_detector(), 5)
    result = pipeline.tick(frame, _state(joints.q, frame.t_capture), frame.t_capture)
    assert result.markers_rejected == (5,) and result.markers_used == (3, 4, 6)
    assert result.hold is None and np.any(result.V_B_cmd)
    pipeline = _pipeline(min_markers=4)  # the three that agree are too few now
    pipeline.detector = _ShiftOne(_detector(), 5)
    result = pipeline.tick(frame, _state(joints.q, frame.t_capture), frame.t_capture)
    assert result.hold is not None and result.hold.code is StopCode.DETECTION_OUTLIER
    assert result.markers_rejected == (5,) and not np.any(result.V_B_cmd)


BAD_BOARDS = {
    "duplicate-ids": ("markers:\n  - {id: 1, size_m: 0.05}\n"
                      "  - {id: 1, size_m: 0.05, X_TM: {translation_m: [0.1, 0, 0]}}\n",
                      "markers[1].id: duplicate id 1"),
    "overlapping": ("markers:\n  - {id: 1, size_m: 0.05}\n"
                    "  - {id: 2, size_m: 0.05, X_TM: {translation_m: [0.04, 0.01, 0], "
                    "rotation_uthetadeg: [0, 0, 45]}}\n",
                    "markers: markers[0] (id 1) and markers[1] (id 2) overlap"),
    "unknown-dictionary": ("family: aruco_9x9_50\n"
                           "grid: {rows: 2, cols: 2, marker_size_m: 0.05, gap_m: 0.01}\n",
                           "family: unknown tag family 'aruco_9x9_50'"),
    "id-outside-the-dictionary": ("family: aruco_4x4_50\ngrid: {rows: 2, cols: 2, "
                                  "marker_size_m: 0.05, gap_m: 0.01, first_id: 48}\n",
                                  "grid: id 50 is not in aruco_4x4_50"),
}


@pytest.mark.parametrize("case", list(BAD_BOARDS))
def test_a_bad_board_file_is_refused_with_one_line_and_exit_2(tmp_path: Path, capsys, case: str) -> None:
    text, expected = BAD_BOARDS[case]
    (tmp_path / "board.yaml").write_text(text)
    (tmp_path / "cell.yaml").write_text("target: {board: board.yaml}\n")
    code = main(["config", "show", "--config", str(tmp_path / "cell.yaml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    cell, board = tmp_path / "cell.yaml", tmp_path / "board.yaml"
    assert err[0].startswith(f"vservo: error: {cell}: target.board: {board}: ")
    assert expected in err[0]


def test_a_good_board_file_loads_and_a_bad_family_or_id_of_one_tag_is_refused(tmp_path: Path, capsys):
    (tmp_path / "board.yaml").write_text("markers:\n  - {id: 1, size_m: 0.05}\n"
                                         "  - {id: 2, size_m: 0.05, X_TM: {translation_m: [0.06, 0, 0]}}\n")
    (tmp_path / "cell.yaml").write_text("target: {family: aruco_original, board: board.yaml}\n")
    assert main(["config", "show", "--config", str(tmp_path / "cell.yaml")]) == 0
    for target, expected in (("{family: 36h12}", "target.family: unknown tag family '36h12'"),
                             ("{family: 16h5, tag_id: 30}", "target.tag_id: 30 is not in 16h5 (ids 0..29)")):
        (tmp_path / "cell.yaml").write_text(f"target: {target}\n")
        capsys.readouterr()
        assert main(["config", "show", "--config", str(tmp_path / "cell.yaml")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0]


@pytest.mark.sim
def test_a_2x2_boards_pose_error_is_at_least_1_5_times_smaller_than_one_tags() -> None:
    """bench/bench_board_accuracy.py's comparison (printed there), asserted loosely: 40 rendered views at
    0.5 m with 3 grey levels of noise; measured 4.0x (translation) and 2.2x (rotation)."""
    from vservo.sim_backends.harness.board_accuracy import compare

    tag, board = compare(frames=40, distance_m=0.5, noise_std=3.0, seed=0)
    assert tag.frames == board.frames == 40
    assert tag.median_translation_mm >= 1.5 * board.median_translation_mm
    assert tag.median_rotation_deg >= 1.5 * board.median_rotation_deg


# --- issue 22 item 5: the overlap check in O(n log n), against an independent method -----------------


def _first_overlap_by_area(board: Board) -> tuple[int, int] | None:
    """The first pair in board order of coplanar markers whose squares share an area (OpenCV's convex
    polygon intersection, in the first one's plane), by comparing every pair."""
    import cv2

    for i in range(len(board)):
        for j in range(i + 1, len(board)):
            X = board.X_TM[i]
            n = X[:3, 2]
            p_j = board.marker_corners_T(j)
            if abs(abs(n @ board.X_TM[j][:3, 2]) - 1) > 1e-9 or np.max(np.abs((p_j - X[:3, 3]) @ n)) > 1e-9:
                continue
            unit = min(board.sizes_m[i], board.sizes_m[j])  # OpenCV's tolerances are absolute: scale to 1
            a, b = ((p - X[:3, 3]) @ X[:3, :2] / unit for p in (board.marker_corners_T(i), p_j))
            area, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
            if area > 1e-6:
                return i, j
    return None


def _random_board(rng: np.random.Generator, n: int, spread_m: float) -> Board:
    """n markers of sizes 2 mm .. 0.2 m (several size classes), each in one of three planes (two parallel,
    one tilted), turned at random about its normal."""
    planes = [np.eye(4), make_pose(np.eye(3), [0, 0, 0.05]), make_pose(exp_so3([0.4, 0.2, 0]), [0, 0, 0])]
    X_TM = []
    for _ in range(n):
        turn, p = exp_so3([0, 0, rng.uniform(-np.pi, np.pi)]), [*rng.uniform(-spread_m, spread_m, 2), 0]
        X_TM.append(planes[rng.integers(3)] @ make_pose(turn, p))
    return Board(list(range(n)), list(np.exp(rng.uniform(np.log(0.002), np.log(0.2), n))), X_TM)


@pytest.mark.parametrize("seed", range(40))
def test_the_first_overlapping_pair_is_the_one_every_pair_compared_finds(seed: int) -> None:
    rng = np.random.default_rng(seed)
    board = _random_board(rng, int(rng.integers(2, 40)), float(rng.choice([0.3, 1.0, 5.0])))
    assert board.overlapping() == _first_overlap_by_area(board)


@pytest.mark.parametrize(("gap_m", "expected"), [(0.002, None), (0.0, None), (-0.0005, (0, 1))])
def test_a_grid_overlaps_only_when_its_gap_is_negative(gap_m: float, expected) -> None:
    board = Board.grid(12, 9, 0.01, gap_m)  # touching edges (gap 0) do not count
    assert board.overlapping() == _first_overlap_by_area(board) == expected


def test_one_overlap_deep_in_a_large_board_is_found() -> None:
    board = Board.grid(40, 40, 0.01, 0.002)
    X = board.X_TM[1234].copy()
    X[:3, :3] = exp_so3([0, 0, 0.3])
    X[0, 3] += 0.006  # into its right neighbour (pitch 12 mm, half-diagonal 7 mm)
    board.X_TM[1234] = X
    assert board.overlapping() == (1234, 1235)


def test_a_touching_grids_candidate_pairs_are_its_neighbours_only() -> None:
    """Bounding boxes (grown by the tolerance) of a gap-0 grid meet exactly for the 8-neighbours:
    rows·(cols−1) + (rows−1)·cols + 2·(rows−1)·(cols−1) pairs, not n²/2; with a gap, none."""
    from vservo.servo.target import _nearby_pairs

    rows, cols = 100, 100
    for gap, expected in ((0.0, rows * (cols - 1) + (rows - 1) * cols + 2 * (rows - 1) * (cols - 1)),
                          (0.002, 0)):
        board = Board.grid(rows, cols, 0.01, gap)
        corners = np.asarray([board.marker_corners_T(k) for k in range(len(board))])
        pairs = _nearby_pairs(corners, 1e-9)
        assert len(pairs) == expected
        r, c = np.divmod(pairs, cols)
        assert np.all(np.abs(r[:, 0] - r[:, 1]) <= 1) and np.all(np.abs(c[:, 0] - c[:, 1]) <= 1)


def test_a_board_with_an_id_out_of_range_is_refused_before_its_geometry(monkeypatch) -> None:
    from vservo.daemon.board_config import BoardConfig, GridConfig

    def never(self, tol_m=1e-9):
        raise AssertionError("the overlap check ran on a board whose ids are wrong")

    monkeypatch.setattr(Board, "overlapping", never)
    board = BoardConfig(grid=GridConfig(rows=100, cols=100, marker_size_m=0.01, gap_m=0.002), family="36h11")
    assert list(board.problems()) == [("grid", "id 587 is not in 36h11 (ids 0..586)")]
