"""Milliseconds per tick of the stereo camera path against the mono one, at 640x480: rendering (SimCamera
with and without `stereo_baseline_m`) and detection (the tag in the left view, then in the right view's
epipolar band, as daemon/pipeline.py searches it), with the triangulated depth error.

    .venv/bin/python bench/bench_stereo.py [--frames 40]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vservo.sim_backends import ur5e_mjcf

# isort: split

from vservo.daemon.target_views import right_search_view
from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.servo.se3 import make_pose, transform_points
from vservo.servo.stereo import triangulate
from vservo.servo.target import tag_corners_T
from vservo.sim_backends.sim_camera import SettableJoints, SimCamera


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    joints = SettableJoints(ur5e_mjcf.Q_VIEW)
    det = ArucoTagDetector(tag_size_m=0.1)
    X_CT = make_pose(np.diag([1.0, -1.0, -1.0]), [0.03, 0.0, 0.5])
    for baseline in (None, 0.075):
        cam = SimCamera(joints, rate_hz=1000.0, stereo_baseline_m=baseline)
        cam.set_tag_pose_from_camera(X_CT, joints.q)
        cam.read(1.0)
        render, detect, err = [], [], []
        for _ in range(args.frames):
            t0 = time.perf_counter()
            frame = cam.read(1.0)
            t1 = time.perf_counter()
            left = det.detect(frame).find(0)
            if frame.right is not None:
                view, offset = right_search_view(frame, left)
                right = det.detect(view).find(0)
                uv_r = right.corners + offset
                P, _ = triangulate(left.corners, frame.camera, uv_r, frame.camera, frame.X_RL)
                Z = transform_points(cam.true_X_CT(joints.q), tag_corners_T(0.1))[:, 2]
                err.append(float(np.max(np.abs(P[:, 2] / Z - 1))))
            detect.append(time.perf_counter() - t1)
            render.append(t1 - t0)
        cam.close()
        name = "mono" if baseline is None else f"stereo b={baseline} m"
        extra = f", worst depth error {100 * max(err):.3f} %" if err else ""
        ms = 1000 * np.median(render), 1000 * np.median(detect)
        print(f"{name:18s} render {ms[0]:5.1f} ms, detect {ms[1]:5.1f} ms (median of {args.frames}){extra}")


if __name__ == "__main__":
    main()
