"""A Detector that misbehaves on request, at the detector boundary: one corner jumps (the pose fit is
redone on the moved corners, as a detector would report it) or detection takes too long (an injected
loop overrun). Faults of the camera itself are in sim_backends/faulty_camera.py."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from vservo.drivers.apriltag_cv import tag_poses_CT
from vservo.drivers.interfaces import Detections, Detector, Frame

DETECTOR_FAULTS = ("corner-outlier", "loop-overrun")


class FaultyDetector:
    def __init__(self, detector: Detector, tag_size_m: float, overrun_s: float,
                 jump_px: float = 50.0) -> None:
        self.inner = detector
        self.tag_size_m = tag_size_m
        self.jump_px = jump_px
        # extra processing time per frame under "loop-overrun": over the loop's 3-period budget (100 ms
        # at 30 Hz, daemon/loop.py LoopGuards), with the rest of the tick under the pipeline's
        # frame-interval limit (133 ms); the suite passes suite.overrun_delay_s for its camera rate
        self.overrun_s = overrun_s
        self.fault: str | None = None

    def inject(self, name: str) -> None:
        if name not in DETECTOR_FAULTS:
            raise ValueError(f"unknown detector fault {name!r}; known: {', '.join(DETECTOR_FAULTS)}")
        self.fault = name

    def clear(self) -> None:
        self.fault = None

    def detect(self, frame: Frame) -> Detections:
        found = self.inner.detect(frame)
        if self.fault == "loop-overrun":
            time.sleep(self.overrun_s)
        if self.fault != "corner-outlier":
            return found
        tags = []
        for tag in found.tags:
            corners = np.array(tag.corners, dtype=float)
            corners[0, 0] += self.jump_px  # the top-left corner jumps 50 px to the right
            poses, errors = tag_poses_CT(corners, self.tag_size_m, frame.camera)
            tags.append(replace(tag, corners=corners, poses_CT=poses, reprojection_errors_px=errors))
        return replace(found, tags=tags)
