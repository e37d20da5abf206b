"""Figures for the UR controller emulator with the real ur-rtde clients (no assertions).

    .venv/bin/python bench/bench_emulator.py [--host 127.0.0.7] [--profile e-series|cb3] [--seconds 3]

Prints: client connect times, packages streamed per second of wall time against the profile rate,
emulator and client CPU use, the non-real-time command round trip (speedStop at standstill), and the
controller-time delay from speedL to the first moving package.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import rtde_control
import rtde_receive

from vservo.sim_backends.ur_emulator.link import EmulatorProcess


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.7")
    ap.add_argument("--profile", default="e-series", choices=["e-series", "cb3"])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    with EmulatorProcess(args.host, profile=args.profile) as emu:
        assert emu.proc is not None
        t0 = time.perf_counter()
        rx = rtde_receive.RTDEReceiveInterface(args.host)
        t1 = time.perf_counter()
        ctrl = rtde_control.RTDEControlInterface(args.host)
        t2 = time.perf_counter()
        print(f"connect: receive {1e3 * (t1 - t0):.1f} ms, control + script upload {1e3 * (t2 - t1):.1f} ms")

        rate = emu.link.state()["rate_hz"]
        cpu0, own0, w0, ts0 = cpu_seconds(emu.proc.pid), os.times(), time.perf_counter(), rx.getTimestamp()
        time.sleep(args.seconds)
        cpu1, own1, w1, ts1 = cpu_seconds(emu.proc.pid), os.times(), time.perf_counter(), rx.getTimestamp()
        wall = w1 - w0
        print(
            f"stream: {(ts1 - ts0) * rate / wall:.1f} packages/s of wall time (profile {rate:.0f} Hz); "
            f"controller/wall clock ratio {(ts1 - ts0) / wall:.4f}"
        )
        own = (own1.user - own0.user) + (own1.system - own0.system)
        print(
            f"cpu: emulator {100 * (cpu1 - cpu0) / wall:.1f} % of a core, "
            f"ur-rtde clients (this process) {100 * own / wall:.1f} %"
        )

        lat = []
        for _ in range(20):
            a = time.perf_counter()
            ctrl.speedStop(10.0)
            lat.append(time.perf_counter() - a)
        print(
            f"speedStop round trip at standstill: median {1e3 * np.median(lat):.2f} ms, "
            f"max {1e3 * np.max(lat):.2f} ms ({1e3 / rate:.0f} ms period)"
        )

        delays = []
        for _ in range(5):
            t_cmd = rx.getTimestamp()
            ctrl.speedL([0.01, 0, 0, 0, 0, 0], 1.0, 0.0)
            while np.linalg.norm(rx.getActualTCPSpeed()) == 0.0:
                pass
            delays.append(rx.getTimestamp() - t_cmd)
            ctrl.speedStop(10.0)
        print(f"speedL → first moving package: median {1e3 * np.median(delays):.1f} ms controller time")
        ctrl.stopScript()
        ctrl.disconnect()
        rx.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main())
