"""An idle service beside mixed load: how many faults it latches by itself (no assertions; the goal is 0).

`vservo serve --config config/sim.yaml` stays READY with no request for `--minutes`, beside `--burners`
CPU burners (`python3 -c 'while True: pass'`), a loop of 64 MB `dd ... conv=fsync` writes and a loop of
short `python3 -c pass` processes. Each fault is counted with its reason and reset through the API
(`POST /reset`, as an operator would), so the soak goes on. Run it in a network namespace of its own (the
emulator binds robot.host):

    unshare -n sh -c 'ip link set lo up; .venv/bin/python bench/bench_idle_soak.py --minutes 10'

Prints one line per fault, then: minutes, load average, faults (by reason), and the robot link's own
"watchdog feed late" lines (a feed over half the watchdog period late; at most one per 10 s).
"""

from __future__ import annotations

import argparse
import collections
import http.client
import json
import os
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PORT = 8642


def mixed_load(burners: int, folder: str) -> list[subprocess.Popen]:
    dd = f"while true; do dd if=/dev/zero of={folder}/dd.bin bs=1M count=64 conv=fsync status=none; done"
    return [*(subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burners)),
            subprocess.Popen(["bash", "-c", dd]),
            subprocess.Popen(["bash", "-c", f"while true; do {sys.executable} -c pass; done"])]


def api(method: str, path: str, token: str) -> dict:
    conn = http.client.HTTPConnection("127.0.0.1", PORT, timeout=10)
    try:
        conn.request(method, path, body=b"" if method == "POST" else None,
                     headers={"Authorization": f"Bearer {token}"})
        return json.loads(conn.getresponse().read() or b"{}")
    finally:
        conn.close()


def wait_ready(token: str, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"vservo serve exited {proc.returncode} before it was ready")
        try:
            if api("GET", "/status", token).get("state") == "ready":
                return
        except OSError:
            pass
        time.sleep(0.5)
    raise SystemExit("vservo serve not ready in time")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--burners", type=int, default=3)
    ap.add_argument("--config", default=str(REPO / "config" / "sim.yaml"))
    args = ap.parse_args()
    faults: collections.Counter[str] = collections.Counter()
    with tempfile.TemporaryDirectory(prefix="vservo-idle-soak-") as folder:
        token_file = Path(folder) / "token"
        token_file.write_text(secrets.token_hex(24) + "\n")
        token_file.chmod(0o600)
        token = token_file.read_text().strip()
        log_path = Path(folder) / "serve.log"
        with open(log_path, "w") as log:
            serve = subprocess.Popen([sys.executable, "-m", "vservo", "serve", "--config", args.config,
                                      "--api-token-file", str(token_file), "--api-port", str(PORT)],
                                     cwd=REPO, stdout=log, stderr=log,
                                     env={**os.environ, "PYTHONPATH": str(REPO)})
        load: list[subprocess.Popen] = []
        try:
            wait_ready(token, serve)
            load = mixed_load(args.burners, folder)
            end = time.monotonic() + args.minutes * 60.0
            while time.monotonic() < end:
                time.sleep(1.0)
                if serve.poll() is not None:
                    raise SystemExit(f"vservo serve exited {serve.returncode}: see {log_path}")
                status = api("GET", "/status", token)
                if status.get("state") == "fault":
                    faults[str(status.get("fault_code"))] += 1  # the StopCode value
                    print(f"{time.strftime('%H:%M:%S')} fault: {status.get('fault_reason')}", flush=True)
                    api("POST", "/reset", token)
                    wait_ready(token, serve)
            loadavg = os.getloadavg()[0]
        finally:
            for p in load:
                p.kill()
                p.wait()
            serve.terminate()
            serve.wait(timeout=30)
        late = [ln for ln in log_path.read_text().splitlines() if "watchdog feed late" in ln]
    print(f"minutes {args.minutes:g}  burners {args.burners}  load avg (1 min) {loadavg:.1f}")
    print(f"faults {sum(faults.values())}" + "".join(f"  {k} {v}" for k, v in faults.most_common()))
    last = f"  (last: {late[-1].split(': ', 1)[-1]})" if late else ""
    print(f"watchdog feed late lines {len(late)}{last}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
