"""Bad input ends within 10 s in one clear line and a non-zero exit code, never a traceback."""

import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def vservo(*args: str, timeout: float = 20.0) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "vservo", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)
    return proc, time.monotonic() - t0


def assert_one_clear_line(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("vservo: ")]
    assert len(lines) == 1, proc.stderr
    # "internal error" is the CLI's last resort for an exception nobody turned into a clear message
    assert "internal error" not in lines[0], proc.stderr
    for needle in needles:
        assert needle in lines[0]


def test_missing_config(tmp_path):
    proc, _ = vservo("run", "--config", str(tmp_path / "absent.yaml"))
    assert proc.returncode == 2
    assert_one_clear_line(proc, "absent.yaml", "config file not found")


def test_malformed_config(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("robot:\n  host: 127.0.0.1\n  watchdog_hz: often\n")
    proc, _ = vservo("run", "--config", str(path))
    assert proc.returncode == 2
    assert_one_clear_line(proc, "cell.yaml", "robot.watchdog_hz", "expected a number")


def test_unknown_law_names_the_key(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("law:\n  name: telepathy\n")
    proc, _ = vservo("run", "--config", str(path))
    assert proc.returncode == 2
    assert_one_clear_line(proc, "cell.yaml", "law", "telepathy")


@pytest.mark.sim
def test_no_robot_at_the_configured_address(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text((REPO / "config" / "sim.yaml").read_text())
    proc, elapsed = vservo("run", "--config", str(path), "--set", "robot.host=127.0.0.59",
                           "--set", "sim.emulator.start=false", "--set", "robot.connect_timeout_s=3")
    assert elapsed < 10.0
    assert proc.returncode == 3
    assert_one_clear_line(proc, "127.0.0.59", "unreachable")


def test_help_lists_commands():
    proc, _ = vservo("--help")
    assert proc.returncode == 0
    assert "run" in proc.stdout


# --- issue 9: every bad input ends in one line per error and exit 2, never "internal error" -----------


def assert_bad_input(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert "internal error" not in proc.stderr
    assert_one_clear_line(proc, *needles)


def test_each_error_of_a_config_gets_its_own_line(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("robot:\n  watchdog_hz: 0.001\nlaw:\n  params: {max_linear: abc}\n")
    proc, _ = vservo("run", "--config", str(path))
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.startswith("vservo: ")]
    assert len(lines) == 2, proc.stderr
    assert all(line.startswith(f"vservo: error: {path}: ") for line in lines)
    assert "robot.watchdog_hz" in lines[0] and "law.params.max_linear" in lines[1]


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"robot:\n  host: \xff\xfe\n", "not UTF-8 text"),
        (b"limits:\n  max_linear_m_s: 0.05\nlimits:\n  max_linear_m_s: 0.5\n", "duplicate key 'limits'"),
        (b"a: &a ['x', 'x', 'x', 'x', 'x', 'x', 'x', 'x', 'x', 'x']\n" + b"".join(
            f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n".encode() for p, c in zip("abcdefgh", "bcdefghi",
                                                                                  strict=True))
         + b"law:\n  params: {notes: *i}\n", "aliases expand the document beyond"),
        (b"robot:\n  watchdog_hz: " + b"9" * 400 + b"\n", "out of range"),
    ],
)
def test_hostile_config_is_refused_in_one_line(tmp_path, content, needle):
    path = tmp_path / "cell.yaml"
    path.write_bytes(content)
    proc, _ = vservo("run", "--config", str(path), "--record", str(tmp_path / "run.mcap"))
    assert_bad_input(proc, str(path), needle)
    assert not (tmp_path / "run.mcap").exists()


def test_the_clear_line_check_refuses_an_internal_error():
    """Issue 9 item 8: the CLI's last-resort line must not count as the clear message a test asks for."""
    internal = subprocess.CompletedProcess(
        ["vservo"], 1, "", "vservo: internal error: LinAlgError: SVD did not converge (rerun with --debug)\n")
    with pytest.raises(AssertionError):
        assert_one_clear_line(internal, "SVD")
    clear = subprocess.CompletedProcess(["vservo"], 2, "", "vservo: error: cell.yaml: line 3: bad value\n")
    assert_one_clear_line(clear, "line 3")


# --- issue 22 item 4: inputs that ended in "internal error" ------------------------------------------

HUGE = "1" + "0" * 400  # an integer no float can hold


@pytest.mark.parametrize("key", ["camera.width", "loop.converge_frames", "target.tag_id", "planner.waypoints",
                                 "record.live_view_port"])
def test_an_integer_of_400_digits_is_out_of_range(key):
    proc, _ = vservo("config", "show", "--config", "config/sim.yaml", "--set", f"{key}={HUGE}")
    assert_bad_input(proc, f"{key}: out of range (401 digits")


def test_a_board_files_first_id_of_400_digits_is_out_of_range(tmp_path):
    board = tmp_path / "board.yaml"
    board.write_text(f"grid: {{rows: 2, cols: 2, marker_size_m: 0.045, gap_m: 0.01, first_id: {HUGE}}}\n")
    proc, _ = vservo("target", "render", "--board", str(board), "--out", str(tmp_path / "b.png"))
    assert_bad_input(proc, str(board), "grid.first_id: out of range (401 digits")
    assert not (tmp_path / "b.png").exists()


# --- issue 22 item 6: a file of another kind is named, never printed ---------------------------------


def _password_file(path: Path) -> Path:
    """30 lines shaped like /etc/shadow; every line's secret ("HASH…") starts after its 17th character."""
    path.write_text("".join(f"user{i:02d}:$6$SALT{i:02d}$HASH{i:02d}secret:20228:0:99999:7:::\n"
                            for i in range(30)))
    return path


FILE_ROLES = {  # (file, a folder for outputs) -> the command line that reads the file as one of its kind
    "config": lambda f, _: ("config", "show", "--config", f),
    "board of a config": lambda f, _: ("config", "show", "--config", "config/sim.yaml", "--set",
                                       f"target.board={f}"),
    "board file": lambda f, out: ("target", "render", "--board", f, "--out", f"{out}/board.png"),
    "scenario": lambda f, _: ("bench", "scenarios", "--scenario", f),
    "calibration file": lambda f, _: ("config", "show", "--config", "config/sim.yaml", "--set",
                                      f"camera.calibration_file={f}"),
}


@pytest.mark.parametrize("role", [r for r in FILE_ROLES if r != "calibration file"])
def test_a_password_file_given_as_any_file_is_one_short_line(tmp_path, role):
    secret = _password_file(tmp_path / "shadow")
    proc, _ = vservo(*FILE_ROLES[role](str(secret), tmp_path))
    assert_bad_input(proc, str(secret), "key")
    assert "HASH" not in proc.stderr and "user01" not in proc.stderr, proc.stderr
    assert "'user00:$6$SALT00'…" in proc.stderr  # the one excerpt: 16 characters, quoted


@pytest.mark.parametrize("role", list(FILE_ROLES))
@pytest.mark.parametrize(("path", "kind"), [("/dev/zero", "a character device"), ("/", "a directory")])
def test_a_device_or_a_folder_given_as_a_file_is_named_by_its_kind(tmp_path, role, path, kind):
    proc, _ = vservo(*FILE_ROLES[role](path, tmp_path))
    assert_bad_input(proc, f"{path}: ", f"is {kind}, not a file")
    if role in ("board of a config", "calibration file"):
        key = "target.board" if "board" in role else "camera.calibration_file"
        assert_one_clear_line(proc, f"config/sim.yaml: {key}: {path}: ")


def test_record_into_a_directory_says_it_is_one(tmp_path):
    proc, _ = vservo("run", "--config", "config/sim.yaml", "--record", str(tmp_path))
    assert_bad_input(proc, f"{tmp_path}: is a directory; give a file path (e.g. {tmp_path / 'run.mcap'})")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("margin", ["nan", "inf", "-inf", "-10", "-1000", "1001"])
def test_a_margin_outside_0_to_1000_mm_is_refused(tmp_path, margin):
    out = tmp_path / "tag.png"
    proc, _ = vservo("target", "render", f"--margin-mm={margin}", "--out", str(out))
    assert_bad_input(proc, "target render: the margin must be within 0..1000 mm, got ")
    assert not out.exists()


# --- issue 22 item 4: tokens and addresses no HTTP request can carry --------------------------------

GOOD_TOKEN = b"Zm9vYmFyLXJhbmRvbS1ieXRlcy0wMTIzNDU2Nzg5\n"


def _token_file(tmp_path: Path, content: bytes) -> str:
    path = tmp_path / "token"
    path.write_bytes(content)
    path.chmod(0o600)
    return str(path)


@pytest.mark.parametrize("command", ["serve", "reset", "status", "start", "stop"])
@pytest.mark.parametrize(("content", "needle"), [
    (b"\xff\xfeZm9vYmFyLXJhbmRvbS1ieXRlcw\n", "not UTF-8 text (byte 0xff at offset 0)"),
    ("Zm9vYmFyLXJhbmRvbS1ieXRlcy0€\n".encode(), "API token must be printable ASCII without spaces"),
])
def test_a_token_file_no_request_can_carry_is_refused_at_start(tmp_path, command, content, needle):
    token = _token_file(tmp_path, content)
    args = {"serve": ["--config", "config/sim.yaml"], "start": ["--target-id", "0", "--api-port", "9"]}.get(
        command, ["--api-port", "9"])
    proc, _ = vservo(command, *args, "--api-token-file", token)
    assert_bad_input(proc, token, needle)


@pytest.mark.parametrize(("flag", "value", "needle"), [
    ("--api-host", "bad host name", "--api-host 'bad host name': not a host name or address"),
    ("--api-port", "70000", "--api-port 70000: not a port number"),
])
@pytest.mark.parametrize("command", [["reset"], ["status"], ["start", "--target-id", "0"], ["stop"]])
def test_a_service_command_to_an_address_that_is_none_is_bad_input(tmp_path, flag, value, needle, command):
    proc, _ = vservo(*command, "--api-token-file", _token_file(tmp_path, GOOD_TOKEN), f"{flag}={value}")
    assert_bad_input(proc, needle)
