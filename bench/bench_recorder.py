"""Recorder and reader cost per frame: JPEG vs raw, 640x480 and 1280x800, with detections, robot state
and twists written as the loop writes them. Prints figures; asserts nothing.

    .venv/bin/python bench/bench_recorder.py [--frames 60]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from vservo.drivers.interfaces import Detection, Detections, Frame, RobotState
from vservo.drivers.recording import Recorder, read_recording
from vservo.drivers.recording import channels as ch
from vservo.servo.camera import PinholeCamera


def scene(width: int, height: int) -> np.ndarray:
    """A textured RGB frame with a tag (JPEG cost depends on content: not a flat image)."""
    rng = np.random.default_rng(0)
    img = cv2.resize(rng.integers(60, 200, (height // 16, width // 16, 3), dtype=np.uint8), (width, height))
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                           0, height // 3, borderBits=1)
    y, x = height // 3, width // 3
    img[y: y + marker.shape[0], x: x + marker.shape[1]] = marker[..., None]
    return img


def run(width: int, height: int, encoding: str, n: int, folder: Path) -> dict[str, float]:
    cam = PinholeCamera(500.0, 500.0, width / 2 - 0.5, height / 2 - 0.5, width, height)
    img = scene(width, height)
    path = folder / f"{encoding}-{width}x{height}.mcap"
    state = RobotState(np.zeros(6), np.zeros(6), np.eye(4), np.zeros(6), 0.0, 0.0)
    t0 = time.perf_counter()
    with Recorder(path, image_encoding=encoding) as rec:
        for i in range(n):
            t = 1.0 + i / 30
            rec.write(ch.FRAME, t, Frame(img, t, i, cam))
            rec.write(ch.DETECTIONS, t, Detections(i, t, [Detection(0, np.random.rand(4, 2) * 100)]))
            rec.write(ch.ROBOT_STATE, t, state)
            rec.write(ch.TWIST_RAW, t, np.zeros(6))
            rec.write(ch.TWIST_CMD, t, np.zeros(6))
    write_ms = (time.perf_counter() - t0) / n * 1e3
    t0 = time.perf_counter()
    frames = len(read_recording(path).frames)
    read_ms = (time.perf_counter() - t0) / n * 1e3
    assert frames == n
    return {"write_ms": write_ms, "read_ms": read_ms, "kb_per_frame": path.stat().st_size / n / 1024}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        print(f"{'size':>10} {'encoding':>8} {'write ms/tick':>14} {'read ms/frame':>14} {'kB/frame':>9}")
        for w, h in ((640, 480), (1280, 800)):
            res = {enc: run(w, h, enc, args.frames, Path(d)) for enc in ("jpeg", "raw")}
            for enc, r in res.items():
                print(f"{w}x{h:>4} {enc:>8} {r['write_ms']:14.2f} {r['read_ms']:14.2f} "
                      f"{r['kb_per_frame']:9.1f}")
            raw, jpeg = res["raw"], res["jpeg"]
            print(f"{'':>10} raw/jpeg size ratio {raw['kb_per_frame'] / jpeg['kb_per_frame']:.1f}, "
                  f"write-time ratio {raw['write_ms'] / jpeg['write_ms']:.2f}")


if __name__ == "__main__":
    main()
