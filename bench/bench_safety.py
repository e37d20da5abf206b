"""Microseconds per safety-filter tick (free motion, near the wrist singularity, at a workspace wall)
and per control-API request on 127.0.0.1, against the 33 ms frame budget at 30 Hz.
Run: .venv/bin/python bench/bench_safety.py [--ticks N] [--requests N]"""

from __future__ import annotations

import argparse
import http.client
import time

import numpy as np

from vservo.bench.perf import state
from vservo.daemon.api.metrics import ServoMetrics
from vservo.daemon.api.server import ControlServer
from vservo.drivers.interfaces import RobotState
from vservo.servo import ur5e
from vservo.servo.safety import SafetyFilter, SafetyLimits

TOKEN = "bench-token-0123456789"


def per_tick_us(rs: RobotState, V: np.ndarray, ticks: int) -> float:
    f = SafetyFilter(SafetyLimits())
    t0 = time.perf_counter()
    for k in range(ticks):
        f.apply(V, rs, k / 30.0)
    return (time.perf_counter() - t0) / ticks * 1e6


class _Target:
    def __init__(self) -> None:
        self.m = ServoMetrics(states=["idle", "ready"])

    def status(self) -> dict:
        return {"state": "ready", "fault_reason": None}

    def start(self, target_id, goal, law) -> None:
        return None

    def stop(self, reason: str) -> None:
        return None

    def reset(self) -> None:
        return None

    def metrics(self) -> str:
        return self.m.render()


def per_request_ms(requests: int, path: str) -> float:
    with ControlServer(_Target(), TOKEN) as server:
        host, port = server.address
        t0 = time.perf_counter()
        for _ in range(requests):
            conn = http.client.HTTPConnection(host, port, timeout=10)
            conn.request("GET", path, headers={"Authorization": f"Bearer {TOKEN}"})
            conn.getresponse().read()
            conn.close()
        return (time.perf_counter() - t0) / requests * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--requests", type=int, default=200)
    args = ap.parse_args()
    home = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    near_wrist = np.r_[home[:4], 0.35, 0.0]  # cond(J) ≈ 23: the singularity slow-down is active
    V = np.array([0.1, -0.05, 0.02, 0.0, 0.1, 0.2])
    cases = {
        "free motion": (state(home), V),
        "near singularity": (state(near_wrist), -ur5e.jacobian(near_wrist) @ np.r_[0, 0, 0, 0, 0.05, 0]),
        "at a wall": (state(home, np.array([0.85, 0.0, 0.3])), V),
    }
    print(f"{'safety filter':18s} {'us/tick':>8s} {'% of 33 ms':>10s}")
    for name, (rs, twist) in cases.items():
        us = per_tick_us(rs, twist, args.ticks)
        print(f"{name:18s} {us:8.0f} {us / 333.3:10.2f}")
    print(f"{'control API':18s} {'ms/req':>8s}")
    for path in ("/status", "/metrics"):
        print(f"GET {path:14s} {per_request_ms(args.requests, path):8.2f}")


if __name__ == "__main__":
    main()
