"""Config validation: every wrong key or value gives one line naming the file and the key."""

from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.config import load_config
from vservo.servo.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def test_shipped_sim_config_loads_and_converts_units():
    config = load_config(REPO / "config" / "sim.yaml")
    assert config.robot.host == "127.0.0.1"
    assert config.limits.max_angular_rad_s == pytest.approx(np.deg2rad(45))
    X_TD = config.goal.camera_in_target.matrix()
    np.testing.assert_allclose(X_TD[:3, 3], [0, 0, 0.30])
    # 180° about x: the camera looks down the tag's -z, i.e. at the tag
    np.testing.assert_allclose(X_TD[:3, 2], [0, 0, -1], atol=1e-12)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("robot:\n  hots: 1.2.3.4\n", "robot.hots: unknown key"),
        ("camera:\n  width: wide\n", "camera.width: expected a number"),
        ("camera:\n  driver: webcam\n", "camera.driver: 'webcam' is not one of sim, uvc, oak"),
        ("law:\n  gain: -1\n", "law.gain: must be > 0.0"),
        ("sim:\n  home_q_deg: [1, 2]\n", "sim.home_q_deg: expected 6 values"),
        ("goal:\n  camera_in_target:\n    translation_m: [0, 0, .nan]\n", "must be finite"),
        ("robot: [1, 2]\n", "robot: expected a mapping"),
        ("robot:\n  host: [\n", "not valid YAML at line"),
        ("- a\n- b\n", "expected a mapping of sections"),
    ],
)
def test_bad_config_names_file_and_key(tmp_path, text, expected):
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert expected in message
    assert "\n" not in message
    assert info.value.exit_code == 2


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")


def test_overrides_are_validated_like_the_file(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("law:\n  gain: 1.0\n")
    assert load_config(path, ["law.gain=0.5"]).law.gain == 0.5
    with pytest.raises(ConfigError, match=r"law\.gain: must be > 0\.0"):
        load_config(path, ["law.gain=0"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config(path, ["law.gain"])


def test_hand_eye_comes_from_the_calibration_file_unless_the_config_sets_it(tmp_path):
    from vservo.calib.calibration_file import CalibrationFile
    from vservo.servo.se3 import pose_from_rotvec

    X_EC = pose_from_rotvec([0.01, 0.049, 0.021], np.deg2rad([0.5, -0.3, 89.0]))
    (tmp_path / "cam.yaml").write_text(
        __import__("yaml").safe_dump(CalibrationFile(X_EC=X_EC).to_dict()))
    path = tmp_path / "cell.yaml"
    path.write_text("camera:\n  calibration_file: cam.yaml\n")
    config = load_config(path)
    np.testing.assert_allclose(config.camera.camera_in_flange.matrix(), X_EC, atol=1e-12)
    assert config.camera.calibration_file == str(tmp_path / "cam.yaml")
    explicit = load_config(path, ["camera.camera_in_flange.translation_m=[0, 0, 0.1]"])
    np.testing.assert_allclose(explicit.camera.camera_in_flange.matrix()[:3, 3], [0, 0, 0.1])
    path.write_text("camera:\n  calibration_file: missing.yaml\n")
    with pytest.raises(ConfigError, match=r"calibration_file: .*missing\.yaml: calibration file not found"):
        load_config(path)


def test_shipped_real_cell_example_is_valid(tmp_path):
    text = (REPO / "config" / "cell-example.yaml").read_text()
    (tmp_path / "camera.yaml").write_text("camera: {fx: 900, fy: 900, cx: 639.5, cy: 399.5, "
                                          "width: 1280, height: 800}\n")
    path = tmp_path / "cell.yaml"
    path.write_text(text.replace("/etc/vservo/camera.yaml", "camera.yaml"))
    config = load_config(path)
    assert config.camera.driver == "oak" and config.sim is None
    assert config.limits.max_linear_m_s == 0.10


# --- issue 9 item 3: values that would switch safety off -------------------------------------------------


def _errors(tmp_path, text, overrides=None):
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    assert info.value.exit_code == 2
    lines = info.value.message.splitlines()
    assert all(line.startswith(str(path)) for line in lines)
    return lines


def test_watchdog_slower_than_half_a_second_is_refused(tmp_path):
    # a dead daemon's arm must stop within 0.5 s: the RTDE watchdog period 1/watchdog_hz <= 0.5 s
    (line,) = _errors(tmp_path, "robot:\n  watchdog_hz: 0.001\n")
    assert "robot.watchdog_hz: must be >= 2" in line
    path = tmp_path / "ok.yaml"
    path.write_text("robot:\n  watchdog_hz: 2\n")
    assert 1.0 / load_config(path).robot.watchdog_hz <= 0.5


def test_duplicate_section_is_an_error_naming_both_lines(tmp_path):
    text = "limits:\n  max_linear_m_s: 0.05\nrobot:\n  host: 127.0.0.1\nlimits:\n  max_linear_m_s: 0.5\n"
    (line,) = _errors(tmp_path, text)
    assert "line 5: duplicate key 'limits' (first at line 1)" in line


def test_duplicate_key_inside_a_section_is_an_error(tmp_path):
    (line,) = _errors(tmp_path, "limits:\n  max_linear_m_s: 0.05\n  max_linear_m_s: 0.5\n")
    assert "line 3: duplicate key 'max_linear_m_s' (first at line 2)" in line


def test_yaml_merge_keys_may_still_be_overridden(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("goal:\n  camera_in_target: &p\n    translation_m: [0, 0, 0.3]\n"
                    "    rotation_uthetadeg: [180, 0, 0]\nsim:\n  start_offset:\n    <<: *p\n"
                    "    translation_m: [0.01, 0, 0]\n")
    config = load_config(path)
    assert config.sim.start_offset.translation_m == (0.01, 0.0, 0.0)
    assert config.sim.start_offset.rotation_uthetadeg == (180.0, 0.0, 0.0)


def test_set_of_a_section_merges_into_it(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("limits:\n  max_linear_m_s: 0.05\n  max_angular_deg_s: 10\n")
    config = load_config(path, ["limits={max_linear_m_s: 0.04}"])
    assert config.limits.max_linear_m_s == 0.04
    assert config.limits.max_angular_rad_s == pytest.approx(np.deg2rad(10.0))  # the file's, not 45
    path.write_text("sim:\n  start_offset:\n    translation_m: [0, 0, 0.1]\n"
                    "    rotation_uthetadeg: [1, 2, 3]\n")
    nested = load_config(path, ["sim={start_offset: {translation_m: [0.01, 0, 0]}}"])
    assert nested.sim.start_offset.translation_m == (0.01, 0.0, 0.0)
    assert nested.sim.start_offset.rotation_uthetadeg == (1.0, 2.0, 3.0)  # the file's, kept
    with pytest.raises(ConfigError, match="a section cannot be set to null"):
        load_config(path, ["sim=null"])


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        ("{max_linear: abc}", "law.params.max_linear: expected a number, got 'abc'"),
        ("{max_linear: .nan}", "law.params.max_linear: must be finite"),
        ("{max_angular: -1}", "law.params.max_angular: must be > 0"),
        ("{gain_tz: -5}", "law.params.gain_tz: must be > 0"),
        ("{potential: maybe}", "law.params.potential: expected true or false"),
        ("{rotation_direction: up}", "law.params.rotation_direction: expected one of shortest"),
        ("{mu: 1.0}", "law.params.mu: must be < 1"),
        ("{speed: 3}", "law.params.speed: unknown parameter of partitioned"),
        ("{gain: 3}", "law.params.gain: unknown parameter of partitioned (the gain is law.gain)"),
    ],
)
def test_law_params_are_checked_at_load(tmp_path, params, expected):
    (line,) = _errors(tmp_path, f"law:\n  name: partitioned\n  params: {params}\n")
    assert expected in line


def test_law_params_through_set_are_checked(tmp_path):
    (line,) = _errors(tmp_path, "law:\n  name: ibvs\n", ["law.params.max_linear=.inf"])
    assert "law.params.max_linear: must be finite" in line


def test_every_declared_law_parameter_is_one_the_law_takes():
    """The declarations (servo/laws/params.py) and the constructors agree: each declared parameter, at a
    value inside its bounds, builds the law, and each constructor keyword is declared."""
    import inspect

    from vservo.servo.laws import registry
    from vservo.servo.laws.params import LAW_PARAMS, param_errors
    from vservo.servo.schema import file_fields

    def inside(f):
        m = f.metadata
        if m.get("choices"):
            return m["choices"][0]
        lo = m["ge"] if m.get("ge") is not None else m.get("gt")
        if lo is None:
            return True  # a flag
        hi = m["le"] if m.get("le") is not None else m["lt"]
        return (lo + hi) / 2

    for name in registry.REGISTERED:
        for key, f in file_fields(LAW_PARAMS[name]).items():
            value = inside(f)
            assert param_errors(name, {key: value}) == []
            law = registry.make_law(name, gain=1.0, **{key: value})
            assert law.step  # built
        law = registry.make_law(name)
        accepted = set(inspect.signature(type(law).__init__).parameters) - {"self", "gain", "interaction"}
        if name == "partitioned-nopotential":
            accepted.discard("potential")
        if name == "planned":  # its planner keys come from the planner: section, wired as `config`, and
            # its clock step from loop.command_timeout_s
            accepted -= {"planner", "robot", "config", "limits", "max_clock_step_s"}
        assert accepted == set(file_fields(LAW_PARAMS[name])), name


def test_make_law_refuses_bad_parameters_itself():
    from vservo.servo.laws.registry import make_law

    with pytest.raises(ConfigError, match="max_linear: must be finite"):
        make_law("ibvs", max_linear=float("nan"))


def test_all_errors_of_a_file_are_reported_at_once(tmp_path):
    text = ("robot:\n  watchdog_hz: 0.5\n  hots: x\ncamera:\n  width: wide\n"
            "law:\n  name: ibvs\n  params: {max_linear: abc}\n")
    lines = _errors(tmp_path, text)
    assert len(lines) == 4, lines
    for needle in ("robot.watchdog_hz: must be >= 2", "robot.hots: unknown key", "camera.width: expected a "
                   "number", "law.params.max_linear: expected a number"):
        assert sum(needle in line for line in lines) == 1, (needle, lines)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"robot:\n  host: caf\xe9\n", "not UTF-8 text (byte 0xe9 at offset 18)"),
        ("a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
            f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n" for p, c in zip("abcdef", "bcdefg", strict=True)),
         "aliases expand the document beyond"),
        (b"a: " + b"1" * 400 + b"\n", "a: unknown key"),
        ("robot:\n  watchdog_hz: " + "9" * 400 + "\n", "robot.watchdog_hz: out of range"),
        ("robot:\n  watchdog_hz: " + "9" * 5000 + "\n", "not valid YAML"),
        ("limits: " + "[" * 100 + "]" * 100 + "\n", "nested deeper than"),
        ("a: &a [*a]\n", "an alias refers to itself"),
        ("#" * 300_000, "config file is larger than 256 KB"),
    ],
)
def test_hostile_config_files_end_in_one_line(tmp_path, content, expected):
    path = tmp_path / "cell.yaml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert expected in info.value.message
    assert "\n" not in info.value.message


def test_utf8_bom_is_accepted(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_bytes(b"\xef\xbb\xbfrobot:\n  host: 127.0.0.9\n")
    assert load_config(path).robot.host == "127.0.0.9"


# --- issue 22 item 4: an integer no float can hold is "out of range" for every number key ---------------


def _number_keys(cls: type, path: tuple = ()) -> list[tuple[tuple, type]]:
    """Every int or float leaf of a schema dataclass, as a path of keys (an int n: a list of n zeros then
    the leaf), walking optional sections and lists of sections too."""
    import dataclasses
    import types
    import typing

    from vservo.servo.schema import file_fields

    keys = []
    hints = typing.get_type_hints(cls)
    for key, f in file_fields(cls).items():
        tp, where = hints[f.name], (*path, key)
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            tp = next(a for a in typing.get_args(tp) if a is not type(None))
        if typing.get_origin(tp) is tuple:
            n = f.metadata.get("length") or 1  # a vector's length, or a list's (min, max) count
            tp, where = typing.get_args(tp)[0], (*where, (max(n[0], 1) if isinstance(n, tuple) else n) - 1)
        if dataclasses.is_dataclass(tp):
            keys += _number_keys(tp, where)
        elif tp in (int, float):
            keys.append((where, tp))
    return keys


def _nested(path: tuple, value: object) -> object:
    for key in reversed(path):
        value = [0] * key + [value] if isinstance(key, int) else {key: value}
    return value


def _dotted(path: tuple) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path).lstrip(".")


def test_the_walk_finds_the_number_keys_of_every_section():
    from vservo.daemon.config import Config

    found = {_dotted(p) for p, _ in _number_keys(Config)}
    assert {"camera.width", "loop.converge_frames", "target.tag_id", "planner.waypoints",
            "record.live_view_port", "target.board.grid.first_id", "target.board.markers[0].id",
            "sim.home_q_deg[5]", "robot.frequency_hz"} <= found
    assert len(found) > 60


@pytest.mark.parametrize("value", [10**400, -(10**400), 2**53 + 1, 1e300], ids=["1e400", "-1e400", "2**53+1",
                                                                              "1e300"])
def test_a_number_no_float_holds_is_out_of_range_for_every_key(value):
    from vservo.daemon.config import Config, config_from_dict

    shown = f"{len(str(abs(value)))} digits" if isinstance(value, int) else "1e+300"
    for path, _ in _number_keys(Config):
        with pytest.raises(ConfigError) as info:
            config_from_dict(_nested(path, value), "cell.yaml")
        expected = f"cell.yaml: {_dotted(path)}: out of range ({shown}; at most 2**53 in magnitude)"
        assert expected in info.value.message.splitlines(), info.value.message
        assert info.value.exit_code == 2


def test_the_magnitude_bound_keeps_every_integer_up_to_it():
    from vservo.daemon.config import config_from_dict

    assert config_from_dict({"loop": {"converge_frames": 2**53}}).loop.converge_frames == 2**53
    assert config_from_dict({"loop": {"converge_frames": 7.0}}).loop.converge_frames == 7


# --- issue 22 item 6: scientific notation is a number, in files and in --set --------------------------


@pytest.mark.parametrize(("text", "value"), [("1e3", 1000.0), ("2.5E-1", 0.25), ("1.0e3", 1000.0),
                                             (".5e1", 5.0), ("-0.5e+0", -0.5), ("1_0e2", 1000.0)])
def test_scientific_notation_is_a_number_in_files_and_overrides(tmp_path, text, value):
    path = tmp_path / "cell.yaml"
    path.write_text(f"sim:\n  home_q_deg: [{text}, -90, 90, -90, -90, 0]\n")  # a number without bounds
    assert load_config(path).sim.home_q_deg[0] == value
    assert load_config(REPO / "config" / "sim.yaml",
                       [f"sim.home_q_deg=[0, -90, 90, -90, -90, {text}]"]).sim.home_q_deg[5] == value


def test_a_quoted_exponent_stays_a_string_and_an_overflowing_one_is_refused(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("camera:\n  device: '1e9'\n")
    assert load_config(path).camera.device == "1e9"
    path.write_text("loop:\n  max_duration_s: 1e400\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.message == f"{path}: line 2: 1e400 is out of range for a number"


@pytest.mark.parametrize(("path", "kind"), [("/dev/zero", "a character device"), ("/", "a directory")])
def test_the_calibration_file_reader_refuses_a_device_or_a_folder(path, kind):
    """The one calibration file reader (calib/calibration_file.py; the UVC driver is given its camera)
    goes through the bounded reader: /dev/zero is not read until memory runs out."""
    from vservo.calib.calibration_file import load
    from vservo.servo.errors import InputError

    with pytest.raises(InputError) as info:
        load(path)
    assert info.value.message == f"{path}: calibration file is {kind}, not a file"


# --- issue 22 item 6: robot.frequency_hz is a rate the arm's controller streams at --------------------


@pytest.mark.parametrize(("model", "rate"), [("ur5e", 0), ("ur5e", 7), ("ur5e", -0.5), ("ur5e", 19.9),
                                             ("ur5", 200), ("ur5", 500)])
def test_an_rtde_rate_the_controller_cannot_stream_is_refused_at_load(tmp_path, model, rate):
    path = tmp_path / "cell.yaml"
    path.write_text(f"robot:\n  model: {model}\n  frequency_hz: {rate}\n")
    top, generation = (125, "cb3") if model == "ur5" else (500, "e-series")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.message == (f"{path}: robot.frequency_hz: {rate:g} Hz is not a rate of the {model}'s "
                                  f"{generation} controller: -1 (its own {top} Hz) or 20..{top} Hz (a robot "
                                  "state at least every 50 ms)")


@pytest.mark.parametrize(("model", "rate"), [("ur5e", -1), ("ur5e", 20), ("ur5e", 125), ("ur5e", 500),
                                             ("ur5", 125), ("ur10", 20)])
def test_the_controllers_own_rate_and_the_ones_below_it_load(tmp_path, model, rate):
    path = tmp_path / "cell.yaml"
    path.write_text(f"robot:\n  model: {model}\n  frequency_hz: {rate}\n")
    assert load_config(path).robot.frequency_hz == rate


def test_the_slowest_rate_gives_two_states_within_the_freshness_floor():
    """MIN_RTDE_RATE_HZ against the loop's staleness rule (servo/safety/watchdogs.py): at it, the
    controller's timestamp advances twice within the least time it may stand still."""
    from vservo.servo.safety.watchdogs import MIN_RTDE_RATE_HZ, robot_state_max_stale_s

    assert min(robot_state_max_stale_s(hz) for hz in (1, 30, 120, 240)) >= 2 / MIN_RTDE_RATE_HZ


_PLANE = "{name: table, plane: {point_m: [0, 0, 0], normal: [0, 0, 1]}}"
_BOX = "{name: fixture, box: {center_m: [-0.3, 0.2, 0.2], size_m: [0.1, 0.1, 0.2]}}"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (f"cell:\n  obstacles:\n    - {_PLANE}\n    - {_PLANE}\n",
         "cell.obstacles[1].name: 'table' is used twice"),
        ("cell:\n  obstacles:\n    - {name: a}\n",
         "cell.obstacles[0]: obstacle 'a' needs exactly one of plane, box or capsule (got 0)"),
        (f"cell:\n  obstacles:\n    - {_BOX[:-1]}, plane: {{point_m: [0, 0, 0], normal: [0, 0, 1]}}}}\n",
         "cell.obstacles[0]: obstacle 'fixture' needs exactly one of plane, box or capsule (got 2)"),
        ("cell:\n  obstacles:\n    - {name: table, plane: {point_m: [0, 0, 0], normal: [0, 0, 0]}}\n",
         "cell.obstacles[0].plane.normal: must not be zero"),
        ("cell:\n  obstacles:\n    - {name: camera, capsule: {a_m: [0, 0, 0], b_m: [0, 0, 1], "
         "radius_m: 0.1}}\n",
         "cell.obstacles[0].name: 'camera' names a part of the arm"),
        ("cell:\n  obstacles:\n    - {name: ' ', box: {center_m: [0, 0, 0], size_m: [1, 1, 1]}}\n",
         "cell.obstacles[0].name: must not be empty"),
        ("cell:\n  obstacles:\n    - {name: b, box: {center_m: [0, 0, 0], size_m: [1, 0, 1]}}\n",
         "cell.obstacles[0].box.size_m[1]: must be > 0.0"),
        ("cell:\n  obstacles:\n    - {name: c, capsule: {a_m: [0, 0, 0], b_m: [0, 0, 1], radius_m: -1}}\n",
         "cell.obstacles[0].capsule.radius_m: must be > 0.0"),
        ("cell:\n  tool: {}\n", "cell.tool: needs exactly one of box or capsule"),
        ("cell:\n  camera_body: {box: {center_m: [0, 0, 0], size_m: [1, 1, 1]}, capsule: "
         "{a_m: [0, 0, 0], b_m: [0, 0, 1], radius_m: 0.1}}\n",
         "cell.camera_body: needs exactly one of box or capsule"),
        ("cell:\n  obstacles: {name: a}\n", "cell.obstacles: expected a list"),
        ("cell:\n  fixtures: []\n", "cell.fixtures: unknown key"),
        ("limits:\n  clearance_m: 0\n", "limits.clearance_m: must be >= 0.001"),
    ],
)
def test_bad_cell_shapes_name_file_and_key(tmp_path, text, expected):
    """The cell's obstacles, tool and camera body: types and bounds per key, and the rules across keys
    (one shape each, names unique and not the arm's) in one line naming the key."""
    test_bad_config_names_file_and_key(tmp_path, text, expected)


def test_the_issues_obstacle_forms_load():
    config = load_config(REPO / "config" / "sim.yaml", ["cell.obstacles=[" + ", ".join([
        _PLANE, _BOX, "{name: post, capsule: {a_m: [0.2, 0.2, 0.1], b_m: [0.2, 0.2, 0.6], radius_m: 0.03}}",
        "{name: turned, box: {center_m: [0, 0.5, 0.2], size_m: [0.1, 0.1, 0.2], "
        "rotation_uthetadeg: [0, 0, 30]}}"]) + "]"])
    kinds = [(o.name, type(o.shape).__name__) for o in config.cell.obstacles]
    assert kinds == [("table", "PlaneShape"), ("fixture", "BoxShape"), ("post", "CapsuleShape"),
                     ("turned", "BoxShape")]
    np.testing.assert_allclose(config.cell.obstacles[3].shape.rotation() @ [1, 0, 0],
                               [np.cos(np.pi / 6), np.sin(np.pi / 6), 0], atol=1e-12)
