"""Control API over real HTTP on 127.0.0.1 (port 0) and a unix socket, with a fake daemon behind it:
auth, validation (4xx never reaches the target), commands reach it, metrics parse as Prometheus text."""

from __future__ import annotations

import http.client
import json
import os
import string
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from vservo.daemon.api.auth import read_token
from vservo.daemon.api.control import DaemonControl, bind_metrics
from vservo.daemon.api.metrics import ServoMetrics
from vservo.daemon.api.requests import GoalSpec
from vservo.daemon.api.server import ControlServer, unix_connection_socket
from vservo.daemon.state_machine import State, StateMachine
from vservo.servo.errors import ConfigError, HardwareError, InputError
from vservo.servo.se3 import pose_from_rotvec
from vservo.servo.stop_reason import StopCode

TOKEN = "s3cret-token-0123456789"


class FakeDaemon:
    """Records every call; a real StateMachine decides what is allowed."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.sm = StateMachine()
        self.sm.transition(State.CONNECTING, "test")
        self.sm.transition(State.READY, "test")
        self.now = 0.0  # the metrics' clock (host time, s)
        self.m = ServoMetrics(states=[s.value for s in State], clock=lambda: self.now)

    def status(self) -> dict[str, Any]:
        return {"state": self.sm.state.value, "fault_reason": self.sm.fault_reason}

    def start(self, target_id: int, goal: GoalSpec | None, law: str | None) -> dict[str, Any]:
        if law not in (None, "ibvs"):
            raise InputError(f"unknown law '{law}'")
        self.sm.transition(State.SERVOING, f"api start {target_id}")
        self.calls.append(("start", target_id, goal, law))
        return {"law": law or "ibvs"}

    def stop(self, reason: str) -> None:
        self.calls.append(("stop", reason))

    def reset(self) -> None:
        self.sm.reset()
        self.calls.append(("reset",))

    def metrics(self) -> str:
        self.m.set_state(self.sm.state.value)
        return self.m.render()


@pytest.fixture
def api():
    daemon = FakeDaemon()
    with ControlServer(daemon, TOKEN) as server:
        yield server, daemon


def call(server: ControlServer, method: str, path: str, body: Any = None, token: str | None = TOKEN,
         raw: bytes | None = None, headers: dict[str, str] | None = None) -> tuple[int, Any, str]:
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=10)
    hdrs = dict(headers or {})
    if token:
        hdrs["Authorization"] = f"Bearer {token}"
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    if data is not None:
        hdrs.setdefault("Content-Type", "application/json")
    conn.request(method, path, body=data, headers=hdrs)
    resp = conn.getresponse()
    text = resp.read().decode()
    kind = resp.getheader("Content-Type", "")
    conn.close()
    return resp.status, json.loads(text) if kind == "application/json" else text, kind


GOAL = {"translation_m": [0.0, 0.01, 0.3], "rotation_uthetadeg": [180.0, 0.0, 0.0]}


@pytest.mark.parametrize("token", [None, "wrong-token-0123456789", TOKEN + "x"])
@pytest.mark.parametrize("method, path", [("GET", "/status"), ("GET", "/metrics"), ("POST", "/start"),
                                          ("POST", "/stop"), ("GET", "/nowhere")])
def test_without_the_token_nothing_happens(api, token, method: str, path: str) -> None:
    server, daemon = api
    status, body, _ = call(server, method, path, {"target_id": 0} if method == "POST" else None, token=token)
    assert status == 401 and "token" in body["error"]
    assert daemon.calls == []


def test_start_stop_reset_reach_the_target(api) -> None:
    server, daemon = api
    status, body, _ = call(server, "POST", "/start", {"target_id": 3, "goal": GOAL, "law": "ibvs"})
    assert (status, body) == (200, {"ok": True, "target_id": 3, "law": "ibvs"})
    _, target_id, goal, law = daemon.calls[0]
    # the config's convention (goal.camera_in_target): camera 0.3 m above the tag, looking down at it
    X_TD = pose_from_rotvec(GOAL["translation_m"], np.deg2rad(GOAL["rotation_uthetadeg"]))
    np.testing.assert_allclose(goal.X_TD(), X_TD, atol=1e-15)
    np.testing.assert_allclose(goal.X_DT()[:3, 3], [0.0, 0.01, 0.3], atol=1e-12)
    assert (target_id, law) == (3, "ibvs")
    assert call(server, "GET", "/status")[1] == {"state": "servoing", "fault_reason": None}
    assert call(server, "POST", "/stop", {"reason": "shift end"})[0] == 200
    assert call(server, "POST", "/stop")[0] == 200  # no body: default reason
    assert daemon.calls[1:] == [("stop", "api: shift end"), ("stop", "api: operator stop")]
    daemon.sm.fault("protective-stop")
    status, body, _ = call(server, "GET", "/health")
    assert status == 503 and body == {"healthy": False, "state": "fault"}
    assert call(server, "POST", "/reset")[0] == 200 and daemon.calls[-1] == ("reset",)
    assert call(server, "GET", "/health")[:2] == (200, {"healthy": True, "state": "idle"})


@pytest.mark.parametrize("token", [None, "wrong-token-0123456789", TOKEN])
def test_health_needs_no_token_and_tells_only_the_state(api, token) -> None:
    """A liveness probe (systemd, a load balancer) has no token; it learns up or down and the state,
    never a fault's reason (that is GET /status, with the token)."""
    server, daemon = api
    assert call(server, "GET", "/health", token=token)[:2] == (200, {"healthy": True, "state": "ready"})
    daemon.sm.fault("protective-stop: the controller reports a protective stop")
    assert call(server, "GET", "/health", token=token)[:2] == (503, {"healthy": False, "state": "fault"})
    assert call(server, "GET", "/status", token=token)[0] == (200 if token == TOKEN else 401)
    assert call(server, "POST", "/health", token=token)[0] == (405 if token == TOKEN else 401)
    assert daemon.calls == []


@pytest.mark.parametrize("method, path, allow", [
    ("GET", "/start", "POST"), ("GET", "/stop", "POST"), ("GET", "/reset", "POST"),
    ("POST", "/status", "GET"), ("POST", "/metrics", "GET"), ("PUT", "/start", "POST"),
    ("DELETE", "/status", "GET"), ("PATCH", "/stop", "POST")])
def test_another_method_on_an_endpoint_is_405_with_allow(api, method: str, path: str, allow: str) -> None:
    server, daemon = api
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=10)
    body = b'{"target_id": 0}' if method != "GET" else None
    conn.request(method, path, body=body, headers={"Authorization": f"Bearer {TOKEN}",
                                                   "Content-Type": "application/json"})
    resp = conn.getresponse()
    error = json.loads(resp.read())["error"]
    conn.close()
    assert (resp.status, resp.getheader("Allow")) == (405, allow)
    assert error == f"{path} takes {allow}, not {method}"
    assert daemon.calls == [] and daemon.sm.state is State.READY
    assert call(server, method, path, token=None)[0] == 401  # the token first, as everywhere


@pytest.mark.parametrize("raw, expected", [
    (b"{not json", 400), (b"[1, 2]", 400), (b'{"target_id": NaN}', 400), (b"\xff\xfe", 400),
    (b'{"target_id": "3"}', 400), (b'{"target_id": 3.0}', 400), (b'{"target_id": true}', 400),
    (b'{}', 400), (b'{"target_id": 1, "speed": 9}', 400), (b'{"target_id": -1}', 422),
    (b'{"target_id": 587}', 422), (b'{"target_id": 1, "law": "IBVS; rm -rf"}', 400),
    (b'{"target_id": 1, "law": "nope"}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0], "rotation_uthetadeg": [180, 0, 0]}}', 400),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0, 0.01], "rotation_uthetadeg": [180, 0, 0]}}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0, -0.3], "rotation_uthetadeg": [180, 0, 0]}}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0, 9], "rotation_uthetadeg": [180, 0, 0]}}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [3, 0, 0.3], "rotation_uthetadeg": [180, 0, 0]}}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0, 0.3], "rotation_uthetadeg": [200, 0, 0]}}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0, 0.3], "rotation_uthetadeg": [0, 0, 0]}}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0, 1e999], "rotation_uthetadeg": [180, 0, 0]}}', 422),
    (b'{"target_id": 1, "goal": {"translation_m": [0, 0, 0.3], "rotation_uthetadeg": [180, true, 0]}}', 400),
    (b'{"target_id": 1, "goal": "home"}', 400),
])
def test_bad_start_requests_get_4xx_and_never_reach_the_target(api, raw: bytes, expected: int) -> None:
    server, daemon = api
    status, body, _ = call(server, "POST", "/start", raw=raw)
    assert status == expected and body["error"] and "\n" not in body["error"]
    assert daemon.calls == [] and daemon.sm.state is State.READY


def test_protocol_errors(api) -> None:
    server, daemon = api
    assert call(server, "GET", "/nowhere")[0] == 404
    assert call(server, "DELETE", "/status")[0] == 405
    assert call(server, "PUT", "/nowhere")[0] == 404
    assert call(server, "POST", "/start", raw=b"x" * (70 * 1024))[0] == 413
    assert call(server, "POST", "/start", raw=b"target_id=1",
                headers={"Content-Type": "application/x-www-form-urlencoded"})[0] == 415
    assert call(server, "POST", "/stop", {"reason": ""})[0] == 400
    assert call(server, "POST", "/reset", {"now": True})[0] == 400
    assert daemon.calls == []


def test_state_conflicts_are_409_with_the_reason(api) -> None:
    server, daemon = api
    assert call(server, "POST", "/reset")[:1] == (409,)  # nothing to reset
    daemon.sm.fault("emergency-stop")
    status, body, _ = call(server, "POST", "/start", {"target_id": 0})
    assert status == 409 and "emergency-stop" in body["error"]


def test_metrics_are_prometheus_text(api) -> None:
    server, daemon = api
    for k in range(31):  # 30 Hz ticks with 40 ms latency, one overrun
        daemon.m.observe_tick(100.0 + k / 30.0, latency_s=0.04, overrun=(k == 5), frames_dropped=k % 2)
    daemon.now = 101.0 + 1 / 30.0  # one period after the last tick
    daemon.m.count_fault("protective-stop")
    daemon.m.count_fault('odd "reason"\nwith newline')  # not a stop code: counted as unclassified
    daemon.m.count_safety("speed-capped")
    daemon.m.count_safety('odd "status"\nwith newline')  # label values are escaped
    status, text, kind = call(server, "GET", "/metrics")
    assert status == 200 and kind.startswith("text/plain; version=0.0.4")
    fams = {f.name: f for f in text_string_to_metric_families(text)}
    assert fams["vservo_loop_rate_hz"].samples[0].value == pytest.approx(30.0)
    lat = {(s.name, s.labels.get("le")): s.value for s in fams["vservo_loop_latency_seconds"].samples}
    assert lat[("vservo_loop_latency_seconds_bucket", "0.033")] == 0
    assert lat[("vservo_loop_latency_seconds_bucket", "0.05")] == 31
    assert lat[("vservo_loop_latency_seconds_bucket", "+Inf")] == 31
    assert lat[("vservo_loop_latency_seconds_sum", None)] == pytest.approx(31 * 0.04)
    faults = {s.labels["reason"]: s.value for s in fams["vservo_faults"].samples}
    assert faults == {"protective-stop": 1, "unclassified": 1}
    safety = {s.labels["status"]: s.value for s in fams["vservo_safety_interventions"].samples}
    assert safety == {"speed-capped": 1, 'odd "status"\nwith newline': 1}
    states = {s.labels["state"]: s.value for s in fams["vservo_state"].samples}
    assert states["ready"] == 1 and sum(states.values()) == 1 and len(states) == len(State)
    assert fams["vservo_loop_overruns"].samples[0].value == 1
    assert fams["vservo_frames_dropped"].samples[0].value == 15


def test_metrics_carry_the_build_and_the_process(api) -> None:
    """vservo_build_info names this install (importlib.metadata, not the daemon's word for it), and the
    process collector describes the serving process: its open file descriptors as /proc/self/fd lists
    them (the scrape itself opens a few sockets: a margin of 10)."""
    import platform
    import time
    from importlib.metadata import version

    server, _ = api
    fams = {f.name: f for f in text_string_to_metric_families(call(server, "GET", "/metrics")[1])}
    build = fams["vservo_build_info"].samples
    expected = {"version": version("vservo"), "ur_rtde": version("ur-rtde"),
                "python": platform.python_version()}
    assert [(s.labels, s.value) for s in build] == [(expected, 1.0)]
    fds = fams["process_open_fds"].samples[0].value
    assert abs(fds - len(os.listdir("/proc/self/fd"))) <= 10
    assert 0 < fams["process_start_time_seconds"].samples[0].value < time.time()
    assert fams["process_cpu_seconds"].samples[0].value > 0
    assert fams["process_resident_memory_bytes"].samples[0].value > 1 << 20


def test_loop_rate_drops_to_zero_once_the_loop_stops_ticking(api) -> None:
    """Issue 9 item 4: a stopped loop must not look healthy by keeping its last rate."""
    server, daemon = api

    def rate() -> float:
        fams = {f.name: f for f in text_string_to_metric_families(call(server, "GET", "/metrics")[1])}
        return fams["vservo_loop_rate_hz"].samples[0].value

    for k in range(31):
        daemon.m.observe_tick(100.0 + k / 30.0)
    daemon.now = 101.2
    assert rate() == pytest.approx(30.0)
    daemon.now = 102.5  # 1.5 s without a tick
    assert rate() == 0.0


def test_unix_socket_api(tmp_path: Path) -> None:
    daemon = FakeDaemon()
    path = tmp_path / "api.sock"
    with ControlServer(daemon, TOKEN, unix_socket=path):
        assert oct(path.stat().st_mode & 0o777) == "0o660"

        class UnixConnection(http.client.HTTPConnection):
            def connect(self) -> None:
                self.sock = unix_connection_socket(path)

        conn = UnixConnection("localhost")
        conn.request("POST", "/start", body=b'{"target_id": 5}',
                     headers={"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"})
        resp = conn.getresponse()
        assert resp.status == 200 and json.loads(resp.read())["target_id"] == 5
        conn.close()
    assert daemon.calls == [("start", 5, None, None)] and not path.exists()


def test_refuses_a_non_loopback_host() -> None:
    with pytest.raises(ConfigError, match="loopback"):
        ControlServer(FakeDaemon(), TOKEN, host="0.0.0.0")


def test_token_file_rules(tmp_path: Path) -> None:
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    os.chmod(f, 0o600)
    assert read_token(f) == TOKEN
    os.chmod(f, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        read_token(f)
    f.write_text("short")
    os.chmod(f, 0o600)
    with pytest.raises(ConfigError, match="at least 16"):
        read_token(f)
    with pytest.raises(ConfigError, match="cannot read"):
        read_token(tmp_path / "missing")


@pytest.mark.parametrize(("content", "message"), [
    ("abcdefghijklmnop€".encode(), "API token must be printable ASCII without spaces: character 17 is not"),
    (b"s3cret token 0123456789\n", "API token must be printable ASCII without spaces: character 7 is not"),
    (b"\xff\xfes3cret-token-0123456789\n", "not UTF-8 text (byte 0xff at offset 0)"),
    (b"s3cret-token-01234\t56789", "character 19 is not"),
    (b"s3cret\n-token-0123456789", "at least 16 characters"),  # the first line is the token
])
def test_a_token_no_http_client_can_send_is_refused_without_quoting_it(tmp_path: Path, content, message):
    """Issue 22 item 4: a "€" token was accepted, and every request got 401 (an HTTP header carries
    bytes; a client encodes "€" as UTF-8 or cannot send it at all)."""
    f = tmp_path / "token"
    f.write_bytes(content)
    os.chmod(f, 0o600)
    with pytest.raises(ConfigError) as info:
        read_token(f)
    assert info.value.message.startswith(f"{f}: ") and message in info.value.message
    assert "s3cret" not in info.value.message and "abcdefghijklmnop" not in info.value.message


def test_the_guessability_estimate_is_the_entropy_of_random_characters() -> None:
    """Random characters: about log2(alphabet) bits each (4 for hex, 6 for base64; the frequency estimate
    of a short sample is a little less). Repeats and runs: 0 bits."""
    from vservo.daemon.api.auth import estimated_bits

    rng = np.random.default_rng(3)
    for alphabet, bits in (("0123456789abcdef", 4.0), (string.ascii_letters + string.digits + "+/", 6.0)):
        token = "".join(rng.choice(list(alphabet), 4096))
        assert estimated_bits(token) == pytest.approx(4096 * bits, rel=0.01)
    assert estimated_bits("a" * 40) == estimated_bits(string.ascii_lowercase) == 0.0
    assert estimated_bits("ab" * 20) == pytest.approx(40.0, rel=0.01)  # about a bit a character: a or b


# ---------------------------------------------------------------- the daemon-side glue

def make_control(fail_start: Exception | None = None):
    sm, m = StateMachine(), ServoMetrics(states=[s.value for s in State])
    bind_metrics(sm, m)
    started, stopped = [], []

    def on_start(req) -> None:
        if fail_start:
            raise fail_start
        started.append(req)

    control = DaemonControl(sm, m, on_start, stopped.append)
    sm.transition(State.CONNECTING, "boot")
    sm.transition(State.READY, "connected")
    return control, sm, started, stopped


def test_daemon_control_over_http_moves_the_state_machine() -> None:
    control, sm, started, stopped = make_control()
    with ControlServer(control, TOKEN) as server:
        assert call(server, "POST", "/start", {"target_id": 2, "goal": GOAL})[:2] == (200, {
            "ok": True, "target_id": 2, "state": "servoing"})
        assert started[0].target_id == 2 and started[0].law is None
        assert call(server, "POST", "/start", {"target_id": 2})[0] == 409  # already servoing
        assert call(server, "POST", "/stop", {"reason": "door opened"})[0] == 200
        assert stopped == ["api: door opened"] and sm.state is State.READY
        sm.fault("protective-stop", code=StopCode.PROTECTIVE_STOP)
        assert call(server, "POST", "/stop")[0] == 200 and stopped[-1] == "api: operator stop"
        status = call(server, "GET", "/status")[1]
        assert status["state"] == "fault" and status["transitions"][-1]["reason"] == "protective-stop"
        text = call(server, "GET", "/metrics")[1]
        fams = {f.name: f for f in text_string_to_metric_families(text)}
        assert {s.labels["reason"]: s.value for s in fams["vservo_faults"].samples} == {"protective-stop": 1}
        assert {s.labels["state"] for s in fams["vservo_state"].samples if s.value == 1} == {"fault"}
        assert call(server, "POST", "/reset")[0] == 200 and sm.state is State.IDLE


def test_status_gives_the_loop_figures_of_the_run_and_the_last_error() -> None:
    """GET /status: the loop rate now, the current run's iterations, overruns and dropped frames (counted
    from its POST /start), and the last fault, which a reset does not erase."""
    from datetime import UTC, datetime

    control, sm, _, _ = make_control()
    clock = [0.0]
    control._metrics._clock = lambda: clock[0]
    m = control._metrics
    for k in range(10):  # a run before this one: not counted in the figures
        m.observe_tick(k / 10.0, overrun=True, frames_dropped=3)
    with ControlServer(control, TOKEN) as server:
        assert call(server, "GET", "/status")[1]["loop"]["last_error"] is None
        assert call(server, "POST", "/start", {"target_id": 1})[0] == 200
        for k in range(31):
            m.observe_tick(100.0 + k / 30.0, overrun=(k % 10 == 0), frames_dropped=k % 2)
        clock[0] = 101.0 + 1 / 30.0
        loop = call(server, "GET", "/status")[1]["loop"]
        assert loop == {"rate_hz": pytest.approx(30.0), "iterations": 31, "overruns": 4,
                        "frames_dropped": 15, "last_error": None}
        before = datetime.now(UTC).replace(microsecond=0)
        sm.fault("protective-stop: the controller reports a protective stop", code=StopCode.PROTECTIVE_STOP)
        assert call(server, "POST", "/reset")[0] == 200
        clock[0] = 103.0  # 2 s without a tick: the loop is not running
        loop = call(server, "GET", "/status")[1]["loop"]
    error = loop["last_error"]
    assert loop["rate_hz"] == 0.0 and loop["iterations"] == 31
    assert (error["reason"], error["code"]) == ("protective-stop: the controller reports a protective stop",
                                                "protective-stop")
    assert before <= datetime.fromisoformat(error["at_utc"]) <= datetime.now(UTC)


def test_a_reset_waits_for_the_recovery_and_says_when_it_did_not_end() -> None:
    """DaemonControl(recovers=True).reset answers with the first READY or FAULT after the reset; none
    within reset_wait_s is a 503 naming the state it is still in."""
    import threading

    sm, metrics = StateMachine(), ServoMetrics(states=[s.value for s in State])
    control = DaemonControl(sm, metrics, lambda req: None, lambda reason: None, recovers=True,
                            reset_wait_s=0.2)
    sm.fault("protective-stop", code=StopCode.PROTECTIVE_STOP)
    with pytest.raises(HardwareError, match=r"the recovery has not ended after 0.2 s \(state idle\)"):
        control.reset()
    sm.fault("protective-stop", code=StopCode.PROTECTIVE_STOP)
    idle = threading.Event()
    sm.add_listener(lambda t: idle.set() if t.dst is State.IDLE else None)

    def recover() -> None:  # what the daemon's main thread does after a reset
        idle.wait(10.0)
        sm.transition(State.CONNECTING, "recovering")
        sm.fault("reset: unlock refused", code=StopCode.PROTECTIVE_STOP)

    threading.Thread(target=recover, daemon=True).start()
    waiting = DaemonControl(sm, metrics, lambda req: None, lambda reason: None, recovers=True)
    with pytest.raises(HardwareError, match="the fault is latched again: reset: unlock refused"):
        waiting.reset()
    assert sm.state is State.FAULT


def test_a_start_the_loop_refuses_stops_the_arm_and_returns_to_ready() -> None:
    control, sm, _, stopped = make_control(HardwareError("camera unplugged"))
    with ControlServer(control, TOKEN) as server:
        status, body, _ = call(server, "POST", "/start", {"target_id": 1})
    assert status == 503 and body["error"] == "camera unplugged"
    assert sm.state is State.READY and stopped == ["start refused: camera unplugged"]


def test_fault_metrics_have_a_bounded_set_of_reason_labels() -> None:
    """Free-text fault messages must never become label values (unbounded cardinality)."""
    sm, metrics = StateMachine(), ServoMetrics(states=[s.value for s in State])
    bind_metrics(sm, metrics)
    codes = list(StopCode)
    for k in range(100):
        sm.fault(f"stop number {k}: something different each time", code=codes[k % 7])
        sm.reset()
    fams = {f.name: f for f in text_string_to_metric_families(metrics.render())}
    labels = {s.labels["reason"] for s in fams["vservo_faults"].samples}
    assert labels == {c.value for c in codes[:7]}
    assert sum(s.value for s in fams["vservo_faults"].samples) == 100


# -- the real service behind the API (issue 9 items 2 and 4) ------------------------------------------
# ServoDaemon in this process, its main thread in a thread of the test, the real cell (emulator, MuJoCo
# camera, detector, supervised robot link) and the real ControlServer: what FakeDaemon cannot show.

REAL_HOST = "127.0.0.48"
REAL_OVERRIDES = [f"robot.host={REAL_HOST}", "sim.emulator.start=false", "camera.width=320",
                  "camera.height=240", "loop.tag_lost_timeout_s=3.0"]
# camera distances (m) straight above the tag, centred on the principal point, at which IPPE_SQUARE gave
# NaN poses for the rendered 320×240 corners (a scan of 150 distances from 0.26 to 0.40 m found these; it
# found 0.2609…, 0.3126…, 0.3295…, 0.3323… with the bilinear edge fit before the pixel-band one)
FRONTO_PARALLEL_NAN_Z = (0.30322147651006714, 0.3295302013422819, 0.39436241610738254)


@pytest.fixture(scope="module")
def service(ur_emulator_factory):
    import threading

    from vservo.daemon.app.cell import sim_initial_q
    from vservo.daemon.config import load_config
    from vservo.daemon.serve import ServoDaemon
    from vservo.daemon.service.lifecycle import ServiceLifecycle
    from vservo.daemon.service.sdnotify import Notifier

    repo = Path(__file__).resolve().parents[1]
    config = load_config(repo / "config" / "sim.yaml", REAL_OVERRIDES)
    q0 = sim_initial_q(config, config.sim)
    emu = ur_emulator_factory(REAL_HOST, initial_q=q0, unlock_delay=0.0)
    daemon = ServoDaemon(config)
    lc = ServiceLifecycle(notifier=Notifier({}))
    errors: list[BaseException] = []

    def main() -> None:
        try:
            daemon.main(lc)
        except BaseException as exc:  # the test asserts the service never ends by itself
            errors.append(exc)

    thread = threading.Thread(target=main, name="servo-daemon-main", daemon=True)
    thread.start()
    with ControlServer(daemon.control, TOKEN) as server:
        assert wait_for(lambda: daemon.sm.state is State.READY or not thread.is_alive(), 60.0), errors
        yield {"server": server, "daemon": daemon, "thread": thread, "errors": errors, "emu": emu.link,
               "config": config, "q0": q0}
        lc.stop_event.set()
        thread.join(timeout=10.0)
        daemon.safe_stop("test over")


def wait_for(predicate, timeout: float) -> bool:
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return bool(predicate())


def state_of(server: ControlServer) -> str:
    return call(server, "GET", "/status")[1]["state"]


def alive(service) -> bool:
    return service["thread"].is_alive() and not service["errors"]


def q_above_tag(config, z: float) -> np.ndarray:
    """Joint angles that put the camera at the goal orientation, z metres straight above the tag."""
    from vservo.daemon.app.cell import X_EC_of
    from vservo.servo.se3 import inv
    from vservo.servo.ur5e import ik

    X_TD = config.goal.camera_in_target.matrix().copy()
    X_TD[:3, 3] = (0.0, 0.0, z)
    X_BE = config.sim.target_in_base.matrix() @ X_TD @ inv(X_EC_of(config))
    return ik(X_BE, np.deg2rad(config.sim.home_q_deg))


def ippe_is_nan_on(frame) -> bool:
    """What the detector gave before issue 9: raw IPPE_SQUARE on the refined corners."""
    import cv2

    from vservo.drivers.apriltag_cv import ArucoTagDetector, tag_corners_T

    tag = ArucoTagDetector(tag_size_m=0.1, compute_pose=False).detect(frame).find(0)
    assert tag is not None
    _, _, _, errors = cv2.solvePnPGeneric(tag_corners_T(0.1), tag.corners.reshape(4, 1, 2), frame.camera.K,
                                         np.asarray(frame.camera.dist, float), flags=cv2.SOLVEPNP_IPPE_SQUARE)
    return not np.all(np.isfinite(errors))


@pytest.mark.sim
def test_two_starts_on_a_fronto_parallel_centred_tag_leave_the_service_running(service) -> None:
    """Issue 9 item 2: with the camera straight above the tag, centred, IPPE gave NaN poses, NaN depths
    reached the IBVS pinv (LinAlgError) and the service process ended. Two POST /start in a row now
    converge and the service keeps serving."""
    server, daemon, emu, config = service["server"], service["daemon"], service["emu"], service["config"]
    camera = daemon._cell.parts.camera
    z_nan = None
    for z in FRONTO_PARALLEL_NAN_Z:
        emu.set_q(q_above_tag(config, z))
        camera.read(1.0)  # a frame rendered before set_q may still be queued
        if ippe_is_nan_on(camera.read(1.0)):
            z_nan = z
            break
    assert z_nan is not None, "no listed distance makes IPPE return NaN any more: rescan the distances"
    goal = {"translation_m": [0.0, 0.0, z_nan], "rotation_uthetadeg": [180.0, 0.0, 0.0]}
    for _ in range(2):
        status, body, _ = call(server, "POST", "/start", {"target_id": 0, "goal": goal})
        assert status == 200, body
        assert wait_for(lambda: state_of(server) not in ("servoing", "holding"), 30.0)
        assert state_of(server) == "converged", call(server, "GET", "/status")[1]
        assert alive(service), service["errors"]


@pytest.mark.sim
def test_a_reset_answers_with_the_recoverys_outcome(service, tmp_path: Path) -> None:
    """Issue 22 item 6: POST /reset answered 200 before the recovery was tried, and `vservo reset` said
    "fault cleared" while the unlock of the protective stop was refused a moment later. Now the answer is
    the outcome: 503 with the refusal (exit 3), or 200 once READY."""
    import subprocess
    import sys

    server, emu = service["server"], service["emu"]
    emu.configure(unlock_delay=600.0)  # the controller refuses the unlock (UR: within 5 s of the stop)
    try:
        emu.inject("protective-stop")
        assert wait_for(lambda: state_of(server) == "fault", 5.0)
        token = tmp_path / "token"
        token.write_text(TOKEN + "\n")
        token.chmod(0o600)
        done = subprocess.run([sys.executable, "-m", "vservo", "reset", "--api-port", str(server.address[1]),
                               "--api-token-file", str(token)], capture_output=True, text=True, timeout=120)
        lines = [line for line in done.stderr.splitlines() if line.startswith("vservo")]
        assert done.returncode == 3 and len(lines) == 1, done.stderr
        assert lines[0].startswith("vservo: error: reset failed (503): reset: the recovery failed, the fault "
                                   "is latched again: reset: "), lines[0]
        assert "unlock" in lines[0] and state_of(server) == "fault"
    finally:
        emu.configure(unlock_delay=0.0)
    status, body, _ = call(server, "POST", "/reset")
    assert (status, body["state"]) == (200, "ready") and state_of(server) == "ready", body


@pytest.mark.sim
def test_an_exception_inside_a_run_latches_fault_and_the_service_keeps_serving(service, monkeypatch) -> None:
    """Issue 9 item 2: any exception in a run (not only VservoError) is a latched FAULT, the arm stops,
    and the service answers and recovers after a reset."""
    from vservo.servo.laws.ibvs import ClassicIBVS

    server, emu = service["server"], service["emu"]
    emu.set_q(service["q0"])

    def broken_step(self, obs, goal):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(ClassicIBVS, "step", broken_step)
    assert call(server, "POST", "/start", {"target_id": 0})[0] == 200
    assert wait_for(lambda: state_of(server) == "fault", 10.0)
    status = call(server, "GET", "/status")[1]
    assert status["fault_reason"].startswith("exception:LinAlgError"), status
    assert alive(service), service["errors"]
    assert wait_for(lambda: float(np.max(np.abs(emu.state()["qd"]))) < 1e-9, 2.0)
    monkeypatch.undo()
    assert call(server, "POST", "/reset")[0] == 200
    assert wait_for(lambda: state_of(server) == "ready", 15.0), call(server, "GET", "/status")[1]
    assert call(server, "POST", "/start", {"target_id": 0})[0] == 200
    assert wait_for(lambda: state_of(server) not in ("servoing", "holding"), 30.0)
    assert state_of(server) == "converged", call(server, "GET", "/status")[1]


@pytest.mark.sim
def test_start_while_a_run_holds_is_409_and_after_the_run_it_is_carried_out(service) -> None:
    """Issue 9 item 4: POST /start while a run holds (tag out of view) answered 200 and was never
    carried out; it is a 409 like a start while servoing. Once that run has ended (tag lost) a start is
    carried out: the arm servos to the goal. Then the loop rate falls to 0 while idle."""
    server, daemon, emu = service["server"], service["daemon"], service["emu"]
    q_away = np.asarray(service["q0"], dtype=float) + np.array([0.0, 0.0, 0.0, 0.0, 1.2, 0.0])
    emu.set_q(q_away)  # the camera looks away from the tag
    assert call(server, "POST", "/start", {"target_id": 0})[0] == 200
    assert wait_for(lambda: state_of(server) == "holding", 10.0), call(server, "GET", "/status")[1]
    assert daemon._loop is not None  # the run is in progress, holding
    status, body, _ = call(server, "POST", "/start", {"target_id": 0})
    assert status == 409 and "holding" in body["error"], body
    assert wait_for(lambda: daemon._loop is None, 10.0)  # the run ends: tag lost for 3 s
    assert state_of(server) == "holding"
    emu.set_q(service["q0"])
    assert call(server, "POST", "/start", {"target_id": 0})[0] == 200
    assert wait_for(lambda: state_of(server) == "converged", 30.0), call(server, "GET", "/status")[1]
    assert wait_for(lambda: daemon._loop is None, 5.0)

    def rate() -> float:
        fams = {f.name: f for f in text_string_to_metric_families(call(server, "GET", "/metrics")[1])}
        return fams["vservo_loop_rate_hz"].samples[0].value

    assert wait_for(lambda: rate() == 0.0, 3.0)


# --- issue 22 item 6: one rule for a goal, in the config and in the API -------------------------------

GOALS = {  # (translation_m, rotation_uthetadeg) -> refused?
    "the default": (([0, 0, 0.3], [180, 0, 0]), False),
    "tilted, off axis": (([0.2, -0.1, 0.5], [170, 20, 5]), False),
    "behind the tag": (([0, 0, -0.3], [180, 0, 0]), True),
    "too close": (([0, 0, 0.01], [180, 0, 0]), True),
    "too far": (([0, 0, 9], [180, 0, 0]), True),
    "off the axis": (([3, 0, 0.3], [180, 0, 0]), True),
    "looking away": (([0, 0, 0.3], [0, 0, 0]), True),
    "an angle over 180°": (([0, 0, 0.3], [200, 0, 0]), True),
}


@pytest.mark.parametrize("name", list(GOALS))
def test_a_goal_the_api_refuses_is_refused_in_a_config_too(tmp_path: Path, name: str) -> None:
    from vservo.daemon.api.requests import RequestError, parse_goal
    from vservo.daemon.config import load_config
    from vservo.daemon.goal_bounds import GoalBounds, goal_problem

    (translation, rotation), refused = GOALS[name]
    path = tmp_path / "cell.yaml"
    path.write_text(f"goal:\n  camera_in_target:\n    translation_m: {translation}\n"
                    f"    rotation_uthetadeg: {rotation}\n")
    goal = {"translation_m": translation, "rotation_uthetadeg": rotation}
    if not refused:
        assert parse_goal(goal, GoalBounds()).translation_m == tuple(translation)
        assert load_config(path).goal.camera_in_target.translation_m == tuple(translation)
        return
    with pytest.raises(RequestError) as api:
        parse_goal(goal, GoalBounds())
    with pytest.raises(ConfigError) as config:
        load_config(path)
    key, what = goal_problem(translation, rotation)
    assert api.value.status == 422 and api.value.message.endswith(what)  # the same words: one rule
    assert config.value.message == f"{path}: goal.camera_in_target{'.' + key if key else ''}: {what}"
