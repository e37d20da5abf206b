"""`vservo check` (the preflight), `vservo config schema` and `vservo config show`, through the real CLI
(and the real emulator where a robot is needed)."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from vservo.daemon.check import check_token
from vservo.daemon.config import load_config
from vservo.daemon.config_tools import json_schema, unit_of

REPO = Path(__file__).resolve().parents[1]


def vservo(*args: str, timeout: float = 120.0) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "vservo", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)
    return proc, time.monotonic() - t0


@pytest.mark.sim
def test_check_of_the_sim_cell_is_all_ok():
    proc, _ = vservo("check", "--config", "config/sim.yaml", "--set", "robot.host=127.0.0.86", "--json")
    report = json.loads(proc.stdout)
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert proc.returncode == 0 and report["ok"], proc.stdout
    for name in ("config", "calibration", "sim.egl", "goal", "sim.emulator", "robot",
                 "robot.remote_control", "robot.model", "robot.tcp_offset", "tag"):
        assert statuses[name] == "ok", (name, report)
    # the rendered camera's rate depends on this machine's CPU: ok, or a warning on a loaded one
    assert statuses["camera"] in ("ok", "warn"), report
    assert "fx 415.7" in next(c["detail"] for c in report["checks"] if c["name"] == "camera")


@pytest.mark.parametrize(("overrides", "status", "needle"), [
    ([], "ok", "reachable by ur5e"),
    (["robot.model=ur3e"], "fail", "no joint solution for ur3e (reach about 0.54 m)"),
    (["limits.workspace_max_m=[0.85, 0.85, 0.3]"], "fail", "outside the workspace box"),
])
def test_check_knows_whether_the_simulated_goal_is_reachable(overrides, status, needle):
    """The goal's flange pose by IK, judged against the arm's reach, the joint limits less their margin,
    the workspace box; and the joint solution it finds really puts the camera on the goal."""
    from vservo.daemon.app.cell import X_EC_of
    from vservo.daemon.check import check_goal
    from vservo.servo.kinematics import get_model
    from vservo.servo.se3 import pose_distance

    config = load_config(REPO / "config" / "sim.yaml", overrides)
    check = check_goal(config)
    assert check.status == status and needle in check.detail, check.line()
    if status == "ok":
        q = np.deg2rad([float(v) for v in check.detail.split("[")[1].split("]")[0].split(",")])
        X_BC = get_model("ur5e").flange(q) @ X_EC_of(config)
        X_BD = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix()
        assert pose_distance(X_BC, X_BD)[0] < 1e-3  # to the printed 0.1° of each joint


def test_check_names_a_silent_robot_within_10_s():
    """A robot host that accepts connections and never answers (the worst case: no refusal to react
    to). The preflight's RTDE probe gives up after its timeout and names the robot check."""
    host = "127.0.0.87"
    listeners = []
    try:
        for port in (30004, 29999, 30003):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
            s.listen(8)
            listeners.append(s)
        proc, elapsed = vservo("check", "--config", "config/sim.yaml", "--set",
                               f"robot.host={host}",
                               "--set", "sim.emulator.start=false", "--json", timeout=60)
    finally:
        for s in listeners:
            s.close()
    report = json.loads(proc.stdout)
    robot = next(c for c in report["checks"] if c["name"] == "robot")
    assert proc.returncode == 3 and not report["ok"]
    assert robot["status"] == "fail" and host in robot["detail"] and robot["fix"]
    print(f"check of a silent robot: {elapsed:.1f} s")
    assert elapsed < 10.0  # issue 10: within 10 s when something is unreachable


def test_check_of_an_invalid_config_fails_on_the_config_line():
    proc, _ = vservo("check", "--config", "config/sim.yaml", "--set", "robot.model=ur15")
    assert proc.returncode == 2
    assert proc.stdout.startswith("fail config: config/sim.yaml: robot.model: robot model ur15 is not "
                                  "supported")


def test_token_file_mode(tmp_path):
    token = tmp_path / "token"
    token.write_text("Zm9vYmFyLXJhbmRvbS1ieXRlcy0wMTIzNDU2Nzg5\n")
    os.chmod(token, 0o644)
    assert check_token(str(token)).status == "fail"
    os.chmod(token, 0o600)
    assert check_token(str(token)).status == "ok"
    assert check_token(str(tmp_path / "none")).status == "fail"


@pytest.mark.parametrize(("content", "status", "detail"), [
    (b"secret\n", "fail", "API token must be at least 16 characters"),  # `serve` refuses it
    ("abcdefghijklmnop€\n".encode(), "fail", "printable ASCII without spaces: character 17 is not"),
    (b"\xff\xfeabcdefghijklmnopqrstu\n", "fail", "not UTF-8 text"),
    (b"aaaaaaaaaaaaaaaaaaaaaaaa\n", "warn", "the token is guessable (about 0 bits from 24 characters"),
    (b"abcdefghijklmnopqrstuvwxyz\n", "warn", "the token is guessable (about 0 bits"),
])
def test_check_reads_the_token_as_serve_does_and_warns_of_a_guessable_one(tmp_path, content, status, detail):
    """Issue 22 item 4: `check` said ok for tokens `serve` refuses or that never match a request."""
    token = tmp_path / "token"
    token.write_bytes(content)
    os.chmod(token, 0o600)
    check = check_token(str(token))
    assert check.status == status and detail in check.detail, check
    assert "head -c 32 /dev/urandom | base64" in check.fix


def _validate(schema: dict, data, path: str = "") -> None:
    """A small JSON Schema check (the keywords json_schema emits), independent of the loader."""
    if "anyOf" in schema:
        errors = []
        for option in schema["anyOf"]:
            try:
                return _validate(option, data, path)
            except AssertionError as exc:
                errors.append(str(exc))
        raise AssertionError(f"{path}: {errors}")
    if "enum" in schema:
        assert data in schema["enum"], path
        return
    kind = schema["type"]
    checks = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}
    if kind in checks:
        assert isinstance(data, checks[kind]), (path, data)
    else:
        assert isinstance(data, int | float) and not isinstance(data, bool), (path, data)
        assert kind != "integer" or float(data).is_integer(), path
        assert data >= schema.get("minimum", -float("inf")) and data <= schema.get("maximum", float("inf"))
        assert data > schema.get("exclusiveMinimum", -float("inf")), path
    if kind == "object" and "properties" in schema:
        assert set(data) <= set(schema["properties"]), (path, set(data) - set(schema["properties"]))
        for key, value in data.items():
            _validate(schema["properties"][key], value, f"{path}.{key}")
    if kind == "array":
        assert schema.get("minItems", 0) <= len(data) <= schema.get("maxItems", 10**9), path
        for i, item in enumerate(data):
            _validate(schema["items"], item, f"{path}[{i}]")


def test_config_schema_accepts_the_shipped_configs_and_refuses_a_bad_one():
    proc, _ = vservo("config", "schema")
    schema = json.loads(proc.stdout)
    assert proc.returncode == 0 and schema == json.loads(json.dumps(json_schema("config")))
    for name in ("sim.yaml", "cell-example.yaml"):
        _validate(schema, yaml.safe_load((REPO / "config" / name).read_text()))
    bad = yaml.safe_load((REPO / "config" / "sim.yaml").read_text())
    bad["camera"]["rate_hz"] = 0  # the loader says: must be > 0
    with pytest.raises(AssertionError):
        _validate(schema, bad)
    bad = yaml.safe_load((REPO / "config" / "sim.yaml").read_text())
    bad["robot"]["hots"] = "x"
    with pytest.raises(AssertionError):
        _validate(schema, bad)


def test_config_show_prints_the_effective_config_with_units():
    proc, _ = vservo("config", "show", "--config", "config/sim.yaml", "--set", "robot.model=ur10e",
                     "--set", "law.gain=0.7")
    assert proc.returncode == 0, proc.stderr
    shown = yaml.safe_load(proc.stdout)  # the unit comments are YAML comments
    config = load_config(REPO / "config" / "sim.yaml", ["robot.model=ur10e", "law.gain=0.7"])
    assert shown["robot"]["model"] == "ur10e" and shown["law"]["gain"] == 0.7
    assert shown["limits"]["joint_margin_deg"] == pytest.approx(np.degrees(config.limits.joint_margin_rad))
    assert "  max_angular_deg_s: 45.0  # deg/s" in proc.stdout.splitlines()
    assert "  rate_hz: 30.0  # Hz" in proc.stdout.splitlines()
    assert unit_of("max_linear_accel_m_s2") == "m/s²" and unit_of("tag_id") is None


def test_the_service_unit_and_its_install_files():
    """What systemd reads: no restart on a config error, the token as a credential, the user."""
    unit = (REPO / "config" / "vservo.service").read_text()
    keys = [line.split("=", 1) for line in unit.splitlines() if "=" in line and not line.startswith("#")]
    values = {k: v for k, v in keys}
    assert values["RestartPreventExitStatus"] == "2"
    assert values["LoadCredential"] == "api-token:/etc/vservo/api-token"
    assert "--api-token-file %d/api-token" in values["ExecStart"]
    assert values["User"] == "vservo" and "plugdev" in values["SupplementaryGroups"]
    sysusers = (REPO / "config" / "vservo.sysusers").read_text()
    assert any(line.startswith("u vservo ") for line in sysusers.splitlines())
    rules = (REPO / "config" / "99-vservo-oak.rules").read_text()
    assert 'ATTRS{idVendor}=="03e7"' in rules and 'GROUP="plugdev"' in rules
    layout = json.loads((REPO / "config" / "foxglove-layout.json").read_text())
    assert "/camera/image" in json.dumps(layout)


def test_serve_takes_the_token_from_the_systemd_credential(tmp_path, monkeypatch):
    from vservo.daemon.commands.serve import token_file
    from vservo.servo.errors import InputError

    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path))
    assert token_file(None) == str(tmp_path / "api-token")
    assert token_file("/etc/x") == "/etc/x"
    monkeypatch.delenv("CREDENTIALS_DIRECTORY")
    with pytest.raises(InputError, match="LoadCredential"):
        token_file(None)


def test_global_flags_after_the_subcommand_and_version():
    proc, _ = vservo("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("vservo ")
    proc, _ = vservo("config", "show", "--config", "nothere.yaml", "-v")
    assert proc.returncode == 2 and "vservo: error: nothere.yaml: config file not found" in proc.stderr
    proc, _ = vservo("config", "show", "--config", "nothere.yaml", "--debug")
    assert "Traceback" in proc.stderr  # --debug after the subcommand took effect


def test_live_view_serves_on_the_configured_port_and_says_where(tmp_path, capfd):
    from vservo.daemon.app.recording import open_run_recorder
    from vservo.daemon.config import config_from_dict

    assert config_from_dict({}).record.live_view_port == 8765  # Foxglove's usual port
    with socket.socket() as s:  # a port free right now
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = config_from_dict({"record": {"live_view_port": port}})
    recorder = open_run_recorder(config, tmp_path / "run.mcap", live_view=True)
    try:
        assert recorder.live_port == port
        with socket.create_connection(("127.0.0.1", port), timeout=2.0):
            pass  # the Foxglove websocket server listens
    finally:
        recorder.close()
    assert f"vservo: live view on ws://127.0.0.1:{port}" in capfd.readouterr().err


# --- collision safety: the start and the current joints against the cell's shapes -------------------


def _raised_table(config) -> str:
    """A --set value: a table 5 mm under the camera's optical centre at the simulated start."""
    from vservo.daemon.app.cell import X_EC_of, sim_initial_q
    from vservo.servo.kinematics import get_model

    z = (get_model("ur5e").flange(sim_initial_q(config, config.sim)) @ X_EC_of(config))[2, 3] - 0.005
    return f"cell.obstacles=[{{name: table, plane: {{point_m: [0, 0, {z:.4f}], normal: [0, 0, 1]}}}}]"


def test_the_start_pose_is_checked_against_the_clearance():
    from vservo.daemon.check import check_start

    config = load_config(REPO / "config" / "sim.yaml")
    ok = check_start(config)
    assert ok.status == "ok" and "the start pose: nearest " in ok.detail and "clearance 10 mm" in ok.detail
    raised = load_config(REPO / "config" / "sim.yaml", [_raised_table(config)])
    bad = check_start(raised)
    assert bad.status == "fail" and " vs table, " in bad.detail and "inside limits.clearance_m" in bad.detail


@pytest.mark.sim
def test_check_refuses_a_start_already_inside_the_clearance():
    config = load_config(REPO / "config" / "sim.yaml")
    proc, _ = vservo("check", "--config", "config/sim.yaml", "--set", "robot.host=127.0.0.121",
                     "--set", _raised_table(config), "--json")
    report = json.loads(proc.stdout)
    by_name = {c["name"]: c for c in report["checks"]}
    assert proc.returncode != 0 and not report["ok"], proc.stdout
    assert by_name["collision.start"]["status"] == "fail", by_name["collision.start"]
    assert "camera vs table" in by_name["collision.start"]["detail"], by_name["collision.start"]
    # the emulated arm's joints, read over RTDE as on a real cell, are inside it too
    assert by_name["collision.joints"]["status"] == "fail", by_name["collision.joints"]


def test_config_show_prints_the_collision_model():
    proc, _ = vservo("config", "show", "--config", "config/sim.yaml")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "# collision model of the ur5e in this cell (docs/collision.md):" in lines
    assert "#   camera (link 6): capsule r 18 mm, [-0.030, 0.050, 0.005] to [0.030, 0.050, 0.005] m" in lines
    assert any(line.startswith("#   table (base frame): plane through") for line in lines)
    assert any(line.endswith("pairs checked, clearance 10 mm") for line in lines)
