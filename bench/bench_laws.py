"""Milliseconds per control-law step, per law, on a 4-corner tag observation (pure numpy; the daemon's
budget is one camera frame, 33 ms at 30 Hz). Run: .venv/bin/python bench/bench_laws.py [--steps N]"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vservo.servo.camera import PinholeCamera
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.laws.registry import LAW_NAMES, make_law
from vservo.servo.se3 import exp_so3, make_pose, transform_points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    cam = PinholeCamera(600.0, 600.0, 319.5, 239.5, 640, 480, dist=(-0.1, 0.02, 0.0, 0.0, 0.0))
    tag = np.array([[-0.05, 0.05, 0], [0.05, 0.05, 0], [0.05, -0.05, 0], [-0.05, -0.05, 0]])
    X_DT = make_pose(np.eye(3), [0.0, 0.0, 0.4])
    X_CT = make_pose(exp_so3([0.1, -0.2, 0.6]), [0.03, -0.02, 0.5])
    p, p_s = transform_points(X_CT, tag), transform_points(X_DT, tag)
    obs = Observation(cam.project(p), cam, p[:, 2], X_CT)
    goal = Goal(cam.project(p_s), p_s[:, 2], X_DT)
    base = None
    print(f"{'law':14s} {'ms/step':>8s} {'vs ibvs':>8s}")
    for name in LAW_NAMES:
        law = make_law(name)
        law.step(obs, goal)
        t0 = time.perf_counter()
        for _ in range(args.steps):
            law.step(obs, goal)
        ms = (time.perf_counter() - t0) / args.steps * 1e3
        base = base or ms
        print(f"{name:14s} {ms:8.3f} {ms / base:8.2f}")


if __name__ == "__main__":
    main()
