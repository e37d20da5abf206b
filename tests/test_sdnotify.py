"""sd_notify against a real AF_UNIX datagram socket given as NOTIFY_SOCKET, and the service lifecycle in
a child process: READY, WATCHDOG pings, then SIGTERM/SIGINT → STOPPING, the arm stopped, exit 0."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from vservo.daemon.service.sdnotify import Notifier, watchdog_interval_s

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(10.0)  # a safety net against a hang, not a speed assertion
    yield sock, path
    sock.close()


def receive(sock: socket.socket) -> str:
    return sock.recv(4096).decode()


def test_messages_arrive_as_datagrams(notify_socket) -> None:
    sock, path = notify_socket
    n = Notifier({"NOTIFY_SOCKET": path})
    assert n.enabled and n.ready("cell up") and n.watchdog() and n.stopping() and n.status("x=1")
    assert [receive(sock) for _ in range(4)] == ["READY=1\nSTATUS=cell up", "WATCHDOG=1", "STOPPING=1",
                                                 "STATUS=x=1"]
    n.close()


def test_abstract_namespace_socket() -> None:
    name = f"vservo-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(10.0)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).ready()
        assert receive(sock) == "READY=1"
    finally:
        sock.close()


def test_without_systemd_everything_is_a_no_op(tmp_path: Path) -> None:
    assert not Notifier({}).ready()
    assert not Notifier({"NOTIFY_SOCKET": "relative/path"}).enabled
    # a socket path nobody listens on: logged, never raised
    assert not Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")}).watchdog()


def test_watchdog_interval_is_for_this_pid_only() -> None:
    assert watchdog_interval_s({"WATCHDOG_USEC": "2000000"}) == 2.0
    assert watchdog_interval_s({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())}) == 0.5
    assert watchdog_interval_s({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_interval_s({"WATCHDOG_USEC": "junk"}) is None


def test_from_environ_hides_the_socket_from_children(notify_socket) -> None:
    _, path = notify_socket
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "PATH": "/bin"}
    n = Notifier.from_environ(env)
    assert n.enabled and n.watchdog_s == 1.0 and env == {"PATH": "/bin"}


CHILD = textwrap.dedent("""
    import sys, time
    from vservo.daemon.service.lifecycle import run_service

    def main(lc):
        lc.ready("servoing")
        while not lc.stop_event.wait(0.01):
            lc.tick()

    def safe_stop(reason):
        print("speedStop after", reason, flush=True)

    sys.exit(run_service(main, safe_stop))
""")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_service_stops_the_arm_on_signal_and_exits_0(notify_socket, signum: int) -> None:
    sock, path = notify_socket
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000", "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert receive(sock) == "READY=1\nSTATUS=servoing"
        assert receive(sock) == "WATCHDOG=1"  # pinged at half of WatchdogSec while the loop ticks
        child.send_signal(signum)
        messages = []
        while not messages or messages[-1] == "WATCHDOG=1":
            messages.append(receive(sock))
        name = signal.Signals(signum).name
        assert messages[-1] == f"STOPPING=1\nSTATUS=stopping: {name}"
        out, _ = child.communicate(timeout=10)
    finally:
        child.kill()
    assert child.returncode == 0
    assert out.strip() == f"speedStop after {name}"


# ---------------------------------------------------------------- the shipped unit file

UNIT = ROOT / "config" / "vservo.service"


def unit_settings() -> dict[str, str]:
    settings, section = {}, ""
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
        elif line and not line.startswith("#"):
            key, _, value = line.partition("=")
            settings[f"{section}.{key}"] = value
    return settings


PRODUCTION_VSERVO = "/opt/vservo/venv/bin/vservo"  # docs/service.md, "Production install"


def test_unit_execstart_is_the_installed_entry_point_with_arguments_serve_accepts() -> None:
    """ExecStart runs the `vservo` console script of the production venv (pyproject's [project.scripts]),
    and the CLI parses its arguments as `vservo serve` with the config and token paths."""
    import shlex
    import tomllib

    from vservo.daemon.cli import build_parser

    exe, *args = shlex.split(unit_settings()["Service.ExecStart"])
    assert exe == PRODUCTION_VSERVO
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts[Path(exe).name] == "vservo.daemon.cli:main"
    parsed = build_parser().parse_args(args)
    assert parsed.command == "serve"
    assert parsed.config == "/etc/vservo/cell.yaml"
    # the token arrives as a systemd credential (%d: the credentials directory), from a root-only file
    assert str(parsed.api_token_file) == "%d/api-token"
    assert unit_settings()["Service.LoadCredential"] == "api-token:/etc/vservo/api-token"


def test_unit_is_a_notify_service_with_watchdog_and_restart() -> None:
    s = unit_settings()
    assert s["Service.Type"] == "notify" and s["Service.NotifyAccess"] == "main"
    assert s["Service.Restart"] == "on-failure" and s["Service.KillSignal"] == "SIGTERM"
    assert float(s["Service.WatchdogSec"].removesuffix("s")) > 0


NO_SYSTEMD_ANALYZE = pytest.mark.skipif(not shutil.which("systemd-analyze"), reason=(
    "systemd-analyze is not installed (Debian: apt-get install systemd)"))


def _unit_here(tmp_path: Path) -> Path:
    """The unit with ExecStart at this checkout's entry point (systemd checks that it exists)."""
    text = UNIT.read_text().replace(PRODUCTION_VSERVO, str(Path(sys.executable).parent / "vservo"))
    unit = tmp_path / "vservo.service"
    unit.write_text(text)
    return unit


@NO_SYSTEMD_ANALYZE
def test_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    done = subprocess.run(["systemd-analyze", "verify", str(_unit_here(tmp_path))], capture_output=True,
                          text=True, timeout=60)
    # systemd-analyze exits 0 on "Failed to parse ..., ignoring" lines: any output is a defect
    assert done.returncode == 0 and not done.stderr.strip() and not done.stdout.strip(), done.stderr


def test_lifecycle_pings_at_half_the_watchdog_interval(notify_socket) -> None:
    from vservo.daemon.service.lifecycle import ServiceLifecycle

    sock, path = notify_socket
    lc = ServiceLifecycle(Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"}), clock=lambda: 0.0)
    lc.ready()
    sent = [t for t in (0.1, 0.49, 0.5, 0.7, 0.99, 1.0, 1.6) if lc.tick(now=t)]
    assert sent == [0.5, 1.0, 1.6]
    assert [receive(sock) for _ in range(4)] == ["READY=1"] + ["WATCHDOG=1"] * 3
    assert not ServiceLifecycle(Notifier({}), clock=lambda: 0.0).tick(now=5.0)  # no WatchdogSec: silent


MAX_EXPOSURE = 3.5
CELL_DEVICES = {"char-usb_device:rw", "char-video4linux:rw", "char-ttyUSB:rw", "char-ttyACM:rw"}


@NO_SYSTEMD_ANALYZE
def test_unit_sandboxing_scores_at_most_3_5_and_still_reaches_the_cells_devices(tmp_path: Path) -> None:
    """`systemd-analyze security --offline=yes` (it scored 8.2 EXPOSED without the sandboxing), and
    systemd's own reading of the device list: closed, with the OAK over USB (/dev/bus/usb), UVC cameras
    (/dev/video*) and USB serial adapters, and /dev not private (PrivateDevices= would hide them)."""
    done = subprocess.run(["systemd-analyze", "security", "--offline=yes", "--no-pager",
                           str(_unit_here(tmp_path))], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    score = re.search(r"Overall exposure level for vservo\.service: (\d+\.\d+)", done.stdout)
    assert score, done.stdout
    print(f"systemd-analyze security: {score[1]} (at most {MAX_EXPOSURE})")
    assert float(score[1]) <= MAX_EXPOSURE, done.stdout
    lines = {m[1]: line for line in done.stdout.splitlines() if (m := re.match(r"\S+ (\w+)=", line))}
    acl = lines["DeviceAllow"]
    assert "Service has a device ACL" in acl and set(acl.split(":", 1)[1].split()) >= CELL_DEVICES, acl
    assert lines["PrivateDevices"].startswith("✗"), lines["PrivateDevices"]
