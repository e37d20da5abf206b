"""The papers' findings, reproduced by the scenario runner, and the runner's own mechanics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import InputError
from vservo.servo.laws.base import Goal, LawOutput, Observation
from vservo.servo.laws.registry import LAW_NAMES, make_law
from vservo.servo.se3 import exp_se3, exp_so3, make_pose
from vservo.sim_backends.scenario import (
    SCENARIO_DIR,
    RunConfig,
    Scenario,
    builtin_scenarios,
    line_deviation,
    load_scenario,
    parse_scenario,
    run_scenario,
)

pytestmark = pytest.mark.numerics  # results decided by rounding: .ci/run reruns them


def _sc(name: str) -> Scenario:
    return load_scenario(SCENARIO_DIR / f"{name}.yaml")


@pytest.fixture(scope="module")
def table1() -> dict[str, object]:
    sc = _sc("cervera-table1")
    return {n: run_scenario(sc, make_law(n)) for n in ("ibvs", "points3d", "pose")}


@pytest.mark.parametrize("alpha", [0.3, 1.0, 2.0, 2.5])
def test_ibvs_retreat_matches_corke_model(alpha: float) -> None:
    """000 eq. (7): d_max / d = 1 / cos(α/2) for a pure rotation α about the optical axis."""
    sc = _sc("corke-rotation-0.3rad")
    sc = dataclasses.replace(sc, X_TC_desired=make_pose(exp_so3([0, 0, alpha]), sc.X_TC_initial[:3, 3]))
    r = run_scenario(sc, make_law("ibvs"))
    assert r.converged
    assert r.max_retreat_ratio == pytest.approx(1 / np.cos(alpha / 2), rel=0.10)


def test_chaumette_conundrum() -> None:
    sc = _sc("chaumette-conundrum")
    classic = run_scenario(sc, make_law("ibvs"))
    assert not classic.converged and "retreat" in classic.failure
    part = run_scenario(sc, make_law("partitioned"))
    assert part.converged and part.final_error_px < 0.5
    assert part.max_retreat_ratio < 1.01
    drift = np.linalg.norm(part.X_TC[:, :3, 3] - sc.X_TC_initial[:3, 3], axis=1)
    assert drift.max() < 0.01  # 000 Fig. 6(c): Cartesian translation essentially zero


def test_boundary_potential_keeps_points_in_the_image() -> None:
    sc = _sc("corke-boundary-rotation")
    with_potential = run_scenario(sc, make_law("partitioned"))
    without = run_scenario(sc, make_law("partitioned", potential=False))
    assert with_potential.converged and with_potential.min_border_margin_px >= 0
    assert without.min_border_margin_px < 0
    assert with_potential.max_retreat_ratio > 1.05  # it kept them inside by retreating (eq. 15)


@pytest.mark.parametrize("law", ["points3d", "pose"])
def test_cervera_centroid_moves_on_a_straight_line(table1: dict, law: str) -> None:
    """001 eqs. (11) and (26): the target centroid moves on a straight line in the camera frame."""
    r = table1[law]
    assert r.converged
    assert r.centroid_line_deviation < 0.01
    assert r.path_length_ratio < table1["ibvs"].path_length_ratio
    assert table1["ibvs"].centroid_line_deviation > 0.1  # classic IBVS does not do this


def _small_scenario() -> Scenario:
    cam = PinholeCamera(600.0, 600.0, 320.0, 240.0, 640, 480)
    P = np.array([[-0.05, -0.05, 0], [0.05, -0.05, 0], [0.05, 0.05, 0], [-0.05, 0.05, 0]])
    X_TD = make_pose(np.eye(3), [0.0, 0.0, -0.4])
    X_TC = X_TD @ make_pose(exp_so3(np.deg2rad([6.0, -5.0, 6.0])), [0.012, -0.01, 0.012])  # 9.9°, 1.9 cm
    return Scenario("small", cam, P, X_TC, X_TD)


@pytest.mark.parametrize("law", LAW_NAMES)
def test_every_law_converges_on_small_displacements_with_noise(law: str) -> None:
    r = run_scenario(_small_scenario(), make_law(law), RunConfig(noise_px=1.0, seed=3))
    assert r.converged, r.failure
    assert r.final_error_px < 0.5


@pytest.mark.parametrize("law", ["ibvs", "partitioned", "pose"])
def test_taught_goal_survives_intrinsics_error_and_quantisation(law: str) -> None:
    """The goal is a taught image: laws reach it with a 20 % intrinsics error (poses are estimated with
    the same wrong camera, 002 Sec. IV-E) and 0.5 px quantisation."""
    cfg = RunConfig(intrinsics_error=0.2, quantisation_px=0.5, seed=2)
    r = run_scenario(_small_scenario(), make_law(law), cfg)
    assert r.converged and r.final_error_px < 0.5


@pytest.mark.parametrize("law", ["depth2d", "points3d"])
def test_per_corner_depth_from_a_depth_camera(law: str) -> None:
    cfg = RunConfig(noise_px=1.0, depth_source="image", depth_noise_m=0.002, seed=5)
    r = run_scenario(_small_scenario(), make_law(law), cfg)
    assert r.converged and r.final_error_px < 0.5


class _Constant:
    name = "constant"

    def __init__(self, V: np.ndarray) -> None:
        self.V = V

    def reset(self) -> None:
        pass

    def step(self, observation: Observation, goal: Goal) -> LawOutput:
        return LawOutput(self.V.copy(), 0.0)


def test_runner_integrates_exactly_on_se3() -> None:
    sc = _sc("cervera-table1")
    V = np.array([0.01, -0.02, 0.005, 0.1, -0.05, 0.2]) / 4  # small enough to keep every point in view
    r = run_scenario(sc, _Constant(V), RunConfig(max_iterations=30, dt=0.1))
    assert r.failure.startswith("not converged")
    np.testing.assert_allclose(r.X_TC[-1], sc.X_TC_initial @ exp_se3(V, 3.0), atol=1e-12)


def test_runner_stops_runaways() -> None:
    sc = _sc("cervera-table1")
    ahead = run_scenario(sc, _Constant(np.array([0, 0, 1.0, 0, 0, 0])), RunConfig(dt=1.0))  # in one tick
    assert "behind the camera" in ahead.failure
    back = run_scenario(sc, _Constant(np.array([0, 0, -1.0, 0, 0, 0])))
    assert "retreat" in back.failure and back.max_retreat_ratio > 5
    idle = run_scenario(sc, _Constant(np.zeros(6)), RunConfig(stall_iterations=20))
    assert "no progress" in idle.failure and idle.iterations == 21  # best at tick 0, given up at tick 21


def test_line_deviation() -> None:
    path = np.array([[0, 0, 0], [0.5, 0.1, 0], [1, 0, 0]], float)
    assert line_deviation(path, np.array([1.0, 0, 0])) == pytest.approx(0.1)
    assert line_deviation(path[:1], path[0]) is None


def test_builtin_scenarios_load() -> None:
    names = {load_scenario(p).name for p in builtin_scenarios()}
    assert {"cervera-table1", "chaumette-conundrum", "corke-boundary-rotation"} <= names
    sc = _sc("cervera-table1")
    assert sc.X_TC_desired[:3, 3] == pytest.approx([-0.225, 0.249, -0.408])


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["camera"].pop("fx"), "camera.fx"),
        (lambda d: d["camera"].update(width=-3), "camera.width"),
        (lambda d: d["target"]["points_m"].__setitem__(1, [0.0, "a", 0.0]), "target.points_m[1][1]"),
        (lambda d: d["initial"]["camera_in_target"].update(translation_m=[0, 0]),
         "initial.camera_in_target.translation_m"),
        (lambda d: d["desired"]["camera_in_target"].update(translation_m=[0, 0, 5.0]),
         "desired.camera_in_target"),
    ],
)
def test_malformed_scenarios_name_the_field(edit, field: str) -> None:
    data = yaml.safe_load((SCENARIO_DIR / "chaumette-conundrum.yaml").read_text())
    edit(data)
    with pytest.raises(InputError) as info:
        parse_scenario(data, "bad.yaml")
    assert info.value.message.startswith(f"bad.yaml: {field}: ")
    assert "\n" not in info.value.message


def test_unreadable_scenarios(tmp_path) -> None:
    with pytest.raises(InputError, match=r"none\.yaml: scenario not found"):
        load_scenario(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: [1, 2\n")
    with pytest.raises(InputError, match=r"bad\.yaml: not valid YAML at line"):
        load_scenario(bad)


def test_cli_json_and_plots(tmp_path, capsys) -> None:
    import json

    from vservo.daemon.cli import main

    f = str(SCENARIO_DIR / "chaumette-conundrum.yaml")
    code = main(["bench", "scenarios", "--law", "ibvs", "--law", "partitioned", "--scenario", f, "--json",
                 "--plot", str(tmp_path)])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["scenario"], r["law"]) for r in rows] == [("chaumette-conundrum", "ibvs"),
                                                         ("chaumette-conundrum", "partitioned")]
    for key in ("converged", "iterations", "final_error_px", "max_retreat_ratio", "min_border_margin_px",
                "path_length_ratio"):
        assert all(key in r for r in rows)
    assert rows[0]["converged"] is False and rows[1]["converged"] is True
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["chaumette-conundrum_ibvs.png", "chaumette-conundrum_partitioned.png"]
    assert (tmp_path / pngs[0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_malformed_scenario_is_one_line_exit_2(tmp_path, capsys) -> None:
    from vservo.daemon.cli import main

    data = yaml.safe_load((SCENARIO_DIR / "cervera-table1.yaml").read_text())
    data["desired"]["camera_in_target"]["rotation_uthetadeg"] = [7.0, "x", -70.0]
    bad = tmp_path / "broken.yaml"
    bad.write_text(yaml.safe_dump(data))
    code = main(["bench", "scenarios", "--scenario", str(bad)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1
    assert str(bad) in err and "desired.camera_in_target.rotation_uthetadeg" in err


# --- issue 9 item 6/7: scenario values and resource bounds ---------------------------------------------


def _conundrum() -> dict:
    return yaml.safe_load((SCENARIO_DIR / "chaumette-conundrum.yaml").read_text())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["target"].update(points_m=[[-0.5, -0.5, 0.0]] * 4),
         "target.points_m[1]: is the same point as target.points_m[0]"),
        (lambda d: d["target"]["points_m"].append([0.5, 0.5, 0.0]),
         "target.points_m[4]: is the same point as target.points_m[2]"),
        (lambda d: d["target"].update(points_m=[[0.1 * i, 0.2 * i, 0.0] for i in range(4)]),
         "target.points_m: the points are on one line"),
        (lambda d: d["camera"].update(width=0.5), "camera.width: expected an integer, got 0.5"),
        (lambda d: d["camera"].update(height=480.5), "camera.height: expected an integer"),
        (lambda d: d["camera"].update(width=10**12), "camera.width: must be <= 100000"),
        (lambda d: d["camera"].update(fx=1e-300), "camera.fx: must be >= 1.0"),
        (lambda d: d["camera"].update(cx=1e300), "camera.cx: out of range"),
        (lambda d: d["target"].update(points_m=[[1e200 * x for x in p] for p in d["target"]["points_m"]]),
         "target.points_m[0][0]: out of range"),
        (lambda d: d["initial"]["camera_in_target"].update(rotation_uthetadeg=[1e300, 0, 0]),
         "initial.camera_in_target.rotation_uthetadeg[0]: out of range"),
        (lambda d: d["target"].update(points_m=[[0.01 * (i % 100), 0.01 * (i // 100), 0.0]
                                                for i in range(10_000)]),
         "target.points_m: expected 3 to 1000 items, got 10000"),
    ],
)
def test_degenerate_scenarios_are_refused(tmp_path, edit, message) -> None:
    data = _conundrum()
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, default_flow_style=True, width=10**9))
    with pytest.raises(InputError) as info:
        load_scenario(path)
    lines = info.value.message.splitlines()  # every wrong value, one line each
    assert all(line.startswith(f"{path}: ") for line in lines) and message in lines[0], lines


def _bomb(levels: int = 9) -> str:
    lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 10)}]" for k in range(1, levels)]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (lambda text: (_bomb() + text.replace("notes: ", "notes: *a8\nnotes_: ")).encode(),
         "aliases expand the document beyond"),
        (lambda text: text.encode().replace(b"Pure rotation", b"Pure rotat\xe9on"), "not UTF-8 text"),
        (lambda text: (text + "name: again\n").encode(), "duplicate key 'name' (first at line 1)"),
        (lambda text: (text + "# " + "x" * 300_000 + "\n").encode(), "scenario is larger than 256 KB"),
    ],
)
def test_hostile_scenario_files_are_refused_quickly(tmp_path, content, message) -> None:
    path = tmp_path / "bad.yaml"
    path.write_bytes(content((SCENARIO_DIR / "chaumette-conundrum.yaml").read_text()))
    with pytest.raises(InputError) as info:
        load_scenario(path)
    assert message in info.value.message and "\n" not in info.value.message


def test_cli_refuses_identical_points_in_one_line(tmp_path, capsys) -> None:
    from vservo.daemon.cli import main

    data = _conundrum()
    data["target"]["points_m"] = [[0.0, 0.0, 0.0]] * 4
    path = tmp_path / "same.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["bench", "scenarios", "--law", "ibvs", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is the same point as" in err[0]
