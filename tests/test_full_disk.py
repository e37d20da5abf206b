"""A recording that cannot be written (a full disk, a file size limit) stops the run with its own reason,
never with an exception: `vservo run` prints its summary, `vservo serve` latches FAULT and keeps
serving, and the file stays readable up to its last chunk. The disk fills for real: the daemon runs
under a file size limit (RLIMIT_FSIZE, what systemd's LimitFSIZE= sets), so its MCAP writes fail with
the kernel's EFBIG."""

from __future__ import annotations

import errno
import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from vservo.drivers.recording.recorder import why_write_failed

REPO = Path(__file__).resolve().parents[1]
RUN_HOST, SERVE_HOST = "127.0.0.101", "127.0.0.102"
LIMIT = 300_000  # bytes: the config, the calibration and about 25 ticks of raw 320x240 frames
SMALL = ["camera.width=320", "camera.height=240", "record.image_encoding=raw"]


def _limited() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of the signal, as under a full disk


def _sets(*overrides: str) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def test_why_a_write_failed_names_a_full_file_system_by_its_mount_point(tmp_path):
    why = why_write_failed(tmp_path / "run.mcap", OSError(errno.ENOSPC, "No space left on device"))
    assert why.startswith("no space left on /") and "KiB free) writing" in why and str(tmp_path) in why


@pytest.mark.sim
def test_vservo_run_on_a_full_disk_stops_with_recording_failed_and_prints_its_summary(tmp_path):
    runs = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, "-m", "vservo", "run", "--config", str(REPO / "config" / "sim.yaml"), "--json",
         *_sets(f"robot.host={RUN_HOST}", f"record.folder={runs}", *SMALL)],
        cwd=REPO, capture_output=True, text=True, timeout=180, preexec_fn=_limited)
    assert "internal error" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert summary["stop_reason"] == "recording-failed", summary
    assert "file size limit" in summary["stop_message"] and summary["extra"]["final_state"] == "fault"
    [path] = runs.glob("run-*.mcap")
    assert summary["recording"] == str(path)
    replay = subprocess.run([sys.executable, "-m", "vservo", "replay", str(path), "--salvage", "--json"],
                            cwd=REPO, capture_output=True, text=True, timeout=120)
    report = json.loads(replay.stdout)
    assert replay.returncode == 0 and report["commands"] >= 1 and report["commands_match"], report


@pytest.mark.sim
def test_a_service_whose_disk_fills_latches_fault_and_keeps_serving(tmp_path):
    from test_serve import Api, free_port, wait_until

    token = "full-disk-test-token-0123456789"
    token_file = tmp_path / "token"
    token_file.write_text(token + "\n")
    token_file.chmod(0o600)
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "vservo", "serve", "--config", str(REPO / "config" / "sim.yaml"),
         "--api-token-file", str(token_file), "--api-port", str(port),
         *_sets(f"robot.host={SERVE_HOST}", f"record.folder={tmp_path / 'runs'}", *SMALL)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_limited)
    api = Api(port)

    def call(method: str, path: str, body: bytes | None = None):
        return api.call(method, path, body, token=token)

    def state() -> str | None:
        try:
            return call("GET", "/status")[1]["state"]
        except OSError:
            return None

    try:
        assert wait_until(lambda: state() == "ready", 60.0), "the service did not come up"
        assert call("POST", "/start", b'{"target_id": 0}')[0] == 200
        assert wait_until(lambda: state() == "fault", 60.0), call("GET", "/status")[1]
        status, body = call("GET", "/status")
        assert status == 200 and body["fault_reason"].startswith("recording-failed: the file size limit")
        assert proc.poll() is None  # still serving
        assert call("POST", "/start", b'{"target_id": 0}')[0] == 409  # latched until a reset
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    assert "internal error" not in err and "Traceback" not in err, err[-2000:]
    assert os.listdir(tmp_path / "runs")
