"""`vservo serve` as systemd runs it (issue 4, items 1, 5, 6): a real `vservo serve` process with
NOTIFY_SOCKET set to an AF_UNIX datagram socket of the test, the control API on 127.0.0.1 with a token,
the UR controller emulator on its own address. What the arm did is read from the emulator, never from
the daemon."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.app.cell import X_EC_of, sim_initial_q
from vservo.daemon.config import load_config
from vservo.servo.se3 import pose_distance
from vservo.servo.ur5e import fk
from vservo.sim_backends.ur_emulator.link import EmulatorLink, EmulatorProcess
from vservo.sim_backends.ur_emulator.link import wait_until as link_wait_until

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.67"
TOKEN = "serve-test-token-0123456789"
# the RTDE watchdog at 5 Hz: on this shared 2-core machine the emulator's controller thread can miss
# 100 ms of kicks under load (a known emulator artefact); the 10 Hz trip is tested in test_faults.py
OVERRIDES = [f"robot.host={HOST}", "sim.emulator.start=false", "camera.width=320", "camera.height=240",
             "robot.watchdog_hz=5"]
pytestmark = pytest.mark.sim


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class NotifyListener:
    """The systemd side of sd_notify: every datagram received on the socket, with its arrival time."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.append((time.monotonic(), data.decode()))

    def has(self, line: str) -> bool:
        return any(line in m.splitlines() for _, m in self.messages)

    def wait_for(self, line: str, timeout: float) -> bool:
        return wait_until(lambda: self.has(line), timeout)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


def wait_until(predicate, timeout: float) -> bool:
    return link_wait_until(predicate, timeout, poll=0.05)  # each predicate is an HTTP request


class Api:
    def __init__(self, port: int) -> None:
        self.base = f"http://127.0.0.1:{port}"

    def call(self, method: str, path: str, body: bytes | None = None, token: str | None = TOKEN,
             ) -> tuple[int, object]:
        req = urllib.request.Request(self.base + path, data=body, method=method)
        if token:
            req.add_header("Authorization", f"Bearer {token}")
        if body is not None:
            req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=10) as resp:
                status, raw, kind = resp.status, resp.read(), resp.headers.get("Content-Type", "")
        except urllib.error.HTTPError as exc:
            status, raw, kind = exc.code, exc.read(), exc.headers.get("Content-Type", "")
        return status, (json.loads(raw) if kind.startswith("application/json") else raw.decode())

    def post(self, path: str, data: object) -> tuple[int, object]:
        return self.call("POST", path, json.dumps(data).encode())

    def state(self) -> str:
        return self.call("GET", "/status")[1]["state"]


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serve")
    token_file = tmp / "api-token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)
    notify = NotifyListener(tmp / "notify")
    config = load_config(REPO / "config" / "sim.yaml", OVERRIDES)
    q0 = sim_initial_q(config, config.sim)
    port = free_port()
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp / "notify"), WATCHDOG_USEC="1000000")
    with EmulatorProcess(HOST, initial_q=q0, unlock_delay=0.0) as emu:
        runs = tmp / "runs"
        args = [sys.executable, "-m", "vservo", "serve", "--config", str(REPO / "config" / "sim.yaml"),
                "--api-token-file", str(token_file), "--api-port", str(port),
                *(a for o in OVERRIDES for a in ("--set", o)), "--set", f"record.folder={runs}"]
        proc = subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            assert notify.wait_for("READY=1", 40.0), "no READY=1 from vservo serve"
            yield {"api": Api(port), "proc": proc, "notify": notify, "emu": emu.link, "q0": q0,
                   "config": config, "port": port, "token_file": token_file, "runs": runs}
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate(timeout=10)
            notify.close()


def at_rest(link: EmulatorLink) -> bool:
    return float(np.max(np.abs(link.state()["qd"]))) < 1e-9


def test_unauthenticated_requests_are_refused(cell):
    api = cell["api"]
    assert api.call("GET", "/status", token=None)[0] == 401
    assert api.call("GET", "/status", token="wrong-token-wrong-token")[0] == 401
    assert api.call("POST", "/start", b'{"target_id": 0}', token=None)[0] == 401
    status, body = api.call("GET", "/status")
    assert status == 200 and body["state"] == "ready"


def test_bad_requests_get_4xx_and_never_move_the_arm(cell):
    api, link = cell["api"], cell["emu"]
    q_before = np.asarray(link.state()["q"])
    assert api.call("POST", "/start", b"{not json")[0] == 400
    assert api.call("POST", "/start", b"[1, 2]")[0] == 400
    assert api.post("/start", {"target_id": "zero"})[0] == 400
    assert api.post("/start", {"target_id": 9999})[0] == 422
    assert api.post("/start", {"target_id": 0, "law": "telepathy"})[0] == 422
    behind = {"translation_m": [0, 0, 0.3], "rotation_uthetadeg": [0, 0, 0]}  # camera facing away
    assert api.post("/start", {"target_id": 0, "goal": behind})[0] == 422
    time.sleep(0.3)
    assert api.state() == "ready"
    assert at_rest(link)
    assert np.array_equal(np.asarray(link.state()["q"]), q_before)


def test_start_servos_to_the_goal_and_metrics_follow(cell):
    api, link, config = cell["api"], cell["emu"], cell["config"]
    assert api.post("/start", {"target_id": 0})[0] == 200
    assert wait_until(lambda: api.state() == "converged", 30.0), api.call("GET", "/status")[1]
    # independently of the daemon: the camera pose from the emulator's joints against the goal
    q = np.asarray(link.state()["q"])
    X_BC = fk(q) @ X_EC_of(config)
    X_BD = config.sim.target_in_base.matrix() @ config.goal.camera_in_target.matrix()
    dist_m, angle = pose_distance(X_BC, X_BD)
    assert dist_m < 0.005 and np.rad2deg(angle) < 1.0
    assert at_rest(link)
    metrics = api.call("GET", "/metrics")[1]
    values = {line.rsplit(" ", 1)[0]: float(line.rsplit(" ", 1)[1])
              for line in metrics.splitlines() if line and not line.startswith("#")}
    assert values["vservo_ticks_total"] > 10
    assert values['vservo_state{state="converged"}'] == 1.0
    assert values["vservo_loop_latency_seconds_count"] == values["vservo_ticks_total"]
    assert values["vservo_loop_rate_hz"] > 5.0


def test_every_service_run_is_recorded_and_replays_bit_for_bit(cell):
    """Issue 5: every daemon run writes one MCAP file (record.folder), with the config it really used."""
    from vservo.daemon.app.replay import replay
    from vservo.drivers.recording.reader import read_recording
    from vservo.servo.errors import InputError

    api = cell["api"]
    assert wait_until(lambda: api.state() in ("converged", "ready"), 30.0)
    files = sorted(cell["runs"].glob("run-*.mcap"))
    assert files, "vservo serve wrote no recording"

    def closed() -> bool:  # the run's file is closed just after the state machine says converged
        try:
            return read_recording(files[0]).complete
        except InputError:
            return False

    assert wait_until(closed, 5.0)
    report = replay(read_recording(files[0]))
    assert report.commands > 10
    assert report.commands_match and report.raw_match, report


def test_systemd_watchdog_is_pinged_at_half_its_interval(cell):
    """WATCHDOG_USEC = 1 s: pinged at most every 0.5 s, and never a gap over 1 s (systemd would kill
    the service) from READY=1 to now, through the runs above and the idle time between them."""
    messages = cell["notify"].messages
    ready = next(t for t, m in messages if "READY=1" in m.splitlines())
    pings = [t for t, m in messages if "WATCHDOG=1" in m.splitlines()]
    assert len(pings) >= 3
    gaps = np.diff([ready, *pings, time.monotonic()])
    assert np.all(gaps[1:-1] >= 0.5 - 0.05), gaps  # not more often than half the interval
    assert np.max(gaps) < 1.0, gaps  # and never late enough for systemd to restart the service


def _vservo(cell, *args: str, port: int | None = None) -> tuple[int, list[str], list[str]]:
    """A `vservo` command against the service: exit code, stdout lines, stderr lines."""
    done = subprocess.run([sys.executable, "-m", "vservo", *args, "--api-port", str(port or cell["port"]),
                           "--api-token-file", str(cell["token_file"])], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert "Traceback" not in done.stderr, done.stderr
    return done.returncode, done.stdout.splitlines(), done.stderr.splitlines()


def test_status_start_and_stop_from_the_command_line(cell):
    """`vservo status|start|stop` against the real service: one line each (or --json), exit 0; a refusal
    is one `vservo: error:` line, exit 2 (the request) or 3 (no service there). The arm's motion is read
    from the emulator, how the run ended from its recording."""
    from vservo.drivers.recording import channels as ch
    from vservo.drivers.recording.reader import read_recording

    api, link = cell["api"], cell["emu"]
    assert wait_until(lambda: api.state() in ("converged", "ready"), 30.0)
    code, out, _ = _vservo(cell, "status", "--json")
    reply = json.loads(out[0])
    assert code == 0 and reply["status"] == 200 and reply["state"] == api.state()
    assert set(reply["loop"]) == {"rate_hz", "iterations", "overruns", "frames_dropped", "last_error"}
    before = set(cell["runs"].glob("run-*.mcap"))
    # 20 cm up and 6 cm aside: about 5 s of servoing, stopped after about one
    goal = "{translation_m: [0.05, 0.03, 0.5], rotation_uthetadeg: [180, 0, 0]}"
    code, out, err = _vservo(cell, "start", "--target-id", "0", "--goal", goal)
    assert (code, out) == (0, ["vservo start: servoing onto tag 0 with the configured law, goal "
                               "[0.05, 0.03, 0.5] m, [180, 0, 0] deg"]), err
    assert wait_until(lambda: link.state()["tcp_speed"] > 0.005, 10.0)
    code, out, err = _vservo(cell, "stop", "--reason", "cli test")
    assert (code, out) == (0, ["vservo stop: arm stopped (cli test); the service is ready"]), err
    assert wait_until(lambda: at_rest(link), 2.0)
    transitions = api.call("GET", "/status")[1]["transitions"]
    # the stop's own transition, or the loop's when it ended first ("api-stop: api: cli test")
    assert any(t["reason"].endswith("api: cli test") for t in transitions), [t["reason"] for t in transitions]
    (run,) = set(cell["runs"].glob("run-*.mcap")) - before
    assert wait_until(lambda: read_recording(run, salvage=True).complete, 5.0)
    summary = read_recording(run).values(ch.SUMMARY)[-1]
    assert (summary["converged"], summary["stop_reason"], summary["stop_message"]) == (
        False, "api-stop", "api: cli test"), summary
    code, out, _ = _vservo(cell, "status")
    line = re.fullmatch(r"vservo status: ready; loop (\d+\.\d) Hz; run: (\d+) iterations, \d+ overruns, "
                        r"\d+ frames dropped; last error: none", out[0])
    assert code == 0 and len(out) == 1 and line, out
    assert int(line[2]) == summary["iterations"] == api.call("GET", "/status")[1]["loop"]["iterations"]
    # refused before anything moves: a goal behind the tag (the service's 422), a goal that is no mapping
    q = np.asarray(link.state()["q"])
    code, out, err = _vservo(cell, "start", "--target-id", "0", "--goal",
                             "{translation_m: [0, 0, -0.3], rotation_uthetadeg: [180, 0, 0]}")
    assert code == 2 and len(err) == 1 and err[0].startswith(
        "vservo: error: start refused (422): goal.translation_m z = -0.3 m: the camera must be"), err
    code, out, err = _vservo(cell, "start", "--target-id", "0", "--goal", "[0, 0, 0.3]")
    assert code == 2 and err == ["vservo: error: --goal: expected a mapping {translation_m: [x, y, z], "
                                 "rotation_uthetadeg: [rx, ry, rz]} (the camera pose in the target frame, "
                                 "m and degrees, as goal.camera_in_target in the config)"]
    assert at_rest(link) and np.array_equal(np.asarray(link.state()["q"]), q)
    nobody = free_port()
    code, out, err = _vservo(cell, "status", port=nobody)
    assert code == 3 and err == [f"vservo: error: vservo serve not reachable at 127.0.0.1:{nobody}: "
                                 "Connection refused"]


def test_protective_stop_latches_a_fault_until_the_operator_resets(cell):
    api, link = cell["api"], cell["emu"]
    link.inject("protective-stop")
    assert wait_until(lambda: api.state() == "fault", 5.0)
    assert api.call("GET", "/health", token=None) == (503, {"healthy": False, "state": "fault"})
    reason = api.call("GET", "/status")[1]["fault_reason"]
    assert reason.startswith("protective-stop: the controller reports"), reason
    assert api.post("/start", {"target_id": 0})[0] == 409  # latched: no motion before a reset
    code, out, err = _vservo(cell, "start", "--target-id", "0")
    assert code == 2 and out == [] and len(err) == 1, err
    assert err[0].startswith("vservo: error: start refused (409): cannot go from fault to servoing"), err
    assert at_rest(link)
    reset = [sys.executable, "-m", "vservo", "reset", "--api-port", str(cell["port"]),
             "--api-token-file", str(cell["token_file"])]
    done = subprocess.run(reset, cwd=REPO, capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    assert wait_until(lambda: api.state() == "ready", 10.0), api.call("GET", "/status")[1]
    s = link.state()
    # recovery: protective stop unlocked, control script re-uploaded, RTDE watchdog re-armed
    assert not s["protective_stop"] and s["program_running"] and s["watchdog_hz"] == 5.0
    assert len(s["scripts_sha256"]) >= 2
    again = subprocess.run(reset, cwd=REPO, capture_output=True, text=True, timeout=30)
    assert again.returncode == 2 and "reset refused (409)" in again.stderr  # nothing to reset any more
    assert "Traceback" not in again.stderr


def test_sigterm_while_servoing_stops_the_arm_then_exits_0(cell):
    api, link, proc, notify = cell["api"], cell["emu"], cell["proc"], cell["notify"]
    link.set_q(cell["q0"])
    goal = {"translation_m": [0.0, 0.0, 0.30], "rotation_uthetadeg": [180.0, 0.0, 0.0]}
    assert api.post("/start", {"target_id": 0, "goal": goal})[0] == 200
    assert wait_until(lambda: link.state()["tcp_speed"] > 0.01, 10.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=15) == 0
    assert notify.has("STOPPING=1")
    assert wait_until(lambda: at_rest(link), 1.0)
    assert not link.state()["program_running"]  # stopScript on the way out
