"""The systemd watchdog during a reconnect: `vservo serve` under a real NOTIFY_SOCKET with
WATCHDOG_USEC=2 s; the robot's sockets are dropped (the link faults), an operator `vservo reset` makes the
service reconnect (a new link child, new ur-rtde clients: seconds), and no gap between two WATCHDOG=1
pings may exceed the 2 s systemd would kill the service after."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_serve import TOKEN, Api, NotifyListener, free_port, wait_until

from vservo.daemon.app.cell import sim_initial_q
from vservo.daemon.config import load_config
from vservo.sim_backends.ur_emulator.link import EmulatorProcess

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.88"
OVERRIDES = [f"robot.host={HOST}", "sim.emulator.start=false", "camera.width=320", "camera.height=240",
             "robot.watchdog_hz=5"]
WATCHDOG_S = 2.0
pytestmark = pytest.mark.sim


def test_reset_after_a_dropped_link_keeps_the_systemd_watchdog_fed(tmp_path):
    token_file = tmp_path / "api-token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)
    notify = NotifyListener(tmp_path / "notify")
    config = load_config(REPO / "config" / "sim.yaml", OVERRIDES)
    port = free_port()
    env = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify"), WATCHDOG_USEC=str(int(WATCHDOG_S * 1e6)))
    with EmulatorProcess(HOST, initial_q=sim_initial_q(config, config.sim), unlock_delay=0.0) as emu:
        args = [sys.executable, "-m", "vservo", "serve", "--config", str(REPO / "config" / "sim.yaml"),
                "--api-token-file", str(token_file), "--api-port", str(port),
                *(a for o in OVERRIDES for a in ("--set", o))]
        proc = subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        api = Api(port)
        try:
            assert notify.wait_for("READY=1", 60.0), "no READY=1 from vservo serve"
            emu.link.inject("drop-sockets")
            assert wait_until(lambda: api.state() == "fault", 10.0)
            scripts_before = len(emu.link.state()["scripts_sha256"])
            reset = [sys.executable, "-m", "vservo", "reset", "--api-port", str(port),
                     "--api-token-file", str(token_file)]
            done = subprocess.run(reset, cwd=REPO, capture_output=True, text=True, timeout=30)
            assert done.returncode == 0, done.stderr
            assert wait_until(lambda: api.state() == "ready", 40.0), api.call("GET", "/status")[1]
            assert len(emu.link.state()["scripts_sha256"]) > scripts_before  # a new link uploaded again
            t_ready = next(t for t, m in notify.messages if "READY=1" in m.splitlines())
            pings = [t_ready] + [t for t, m in notify.messages if "WATCHDOG=1" in m.splitlines()]
            gaps = np.diff(sorted(pings))
            print(f"watchdog pings: {len(pings)}, largest gap {gaps.max():.2f} s")
            assert gaps.max() < WATCHDOG_S, gaps
        finally:
            if proc.poll() is None:
                proc.terminate()
            _, err = proc.communicate(timeout=20)
            notify.close()
    assert "reconnect" in err or "recover" in err, err[-2000:]
