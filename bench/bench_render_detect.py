"""Milliseconds per rendered frame (SimCamera, MuJoCo on the CPU) and per detection (ArucoTagDetector),
with the corner error against the ground truth, at 640x480 and 1280x800.

    .venv/bin/python bench/bench_render_detect.py [--frames 40]

Compare with docs/facts/sim-vision-notes.md (5 / 13 ms per render, 1.5 / 3.3 ms per detection).
Corner refinements compared: cornerSubPix, cornerSubPix + edge-line fit (the default), cv2 AprilTag.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vservo.sim_backends import ur5e_mjcf

# isort: split

from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.servo.se3 import exp_so3, make_pose, pose_distance, transform_points
from vservo.servo.target import tag_corners_T
from vservo.servo.ur5e import fk
from vservo.sim_backends.sim_camera import SimCamera

SIZES = ((640, 480), (1280, 800))
REFINEMENTS = ("subpix", "edges", "apriltag")
TAG_SIZE = 0.1


def _views(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Random tag poses X_CT in front of the camera: 0.2–0.7 m, tilts up to 35°, any in-plane angle."""
    views = []
    for _ in range(n):
        tilt = np.deg2rad(rng.uniform(-35, 35, 2))
        spin = exp_so3([0, 0, rng.uniform(-np.pi, np.pi)])
        R = np.diag([1.0, -1.0, -1.0]) @ exp_so3([tilt[0], tilt[1], 0]) @ spin
        views.append(make_pose(R, [*rng.uniform(-0.02, 0.02, 2), rng.uniform(0.2, 0.7)]))
    return views


def bench(width: int, height: int, n: int) -> None:
    q = ur5e_mjcf.Q_VIEW.copy()
    t0 = time.perf_counter()
    cam = SimCamera(lambda: q, width=width, height=height, tag_size_m=TAG_SIZE, rate_hz=1e6)
    cam.read(timeout=1.0)  # creates the renderer
    t_setup = time.perf_counter() - t0
    X_BC = fk(q) @ cam.X_EC
    shots, render_ms = [], []
    for X_CT in _views(n, np.random.default_rng(0)):
        cam.set_tag_pose(X_BC @ X_CT)
        t0 = time.perf_counter()
        frame = cam.read(timeout=1.0)
        render_ms.append((time.perf_counter() - t0) * 1e3)
        shots.append((frame, X_CT))
    cam.close()
    render = np.median(render_ms)
    print(f"{width}x{height}: renderer setup {t_setup * 1e3:.0f} ms, render {render:.1f} ms/frame")
    # detectors interleaved frame by frame, so a busy machine slows them alike
    detectors = {r: ArucoTagDetector(tag_size_m=TAG_SIZE, corner_refine=r) for r in REFINEMENTS}
    stats = {r: {"ms": [], "px": [], "mm": [], "deg": [], "missed": 0} for r in REFINEMENTS}
    for frame, X_CT in shots:
        truth = cam.camera.project(transform_points(X_CT, tag_corners_T(TAG_SIZE)))
        for refine, detector in detectors.items():
            st = stats[refine]
            t0 = time.perf_counter()
            tag = detector.detect(frame).find(0)
            st["ms"].append((time.perf_counter() - t0) * 1e3)
            if tag is None:
                st["missed"] += 1
                continue
            st["px"].append(np.sqrt(np.mean(np.sum((tag.corners - truth) ** 2, axis=1))))
            dp, dr = pose_distance(X_CT, tag.poses_CT[0])
            st["mm"].append(dp * 1e3)
            st["deg"].append(np.rad2deg(dr))
    for refine, st in stats.items():
        print(
            f"  {refine:>8}: detect+IPPE {np.median(st['ms']):5.2f} ms | "
            f"corner RMS mean {np.mean(st['px']):.3f} max {np.max(st['px']):.3f} px | "
            f"pose error median {np.median(st['mm']):.2f} mm {np.median(st['deg']):.2f}° | "
            f"missed {st['missed']}/{n}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="frames per size (default 40)")
    args = parser.parse_args()
    for width, height in SIZES:
        bench(width, height, args.frames)


if __name__ == "__main__":
    main()
