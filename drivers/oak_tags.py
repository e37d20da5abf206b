"""Tags found by the OAK's own AprilTag node (`camera.tag_detector: oak-device`): the `Detector` that
hands the pipeline the device's result for the frame just read, its corners refined on the host by the
same edge fit the OpenCV detector uses (drivers/apriltag_cv.py) and its poses from IPPE, so both
detectors give the pipeline corners of one accuracy. The device does the search on the whole frame,
which at 1280x800 and 120 fps is most of a host detector's work; the host keeps the edge fit
(a few hundred µs a tag) and the pose.

A frame whose group came without the tag result (or with the result of another frame) has no tags: the
pipeline holds as for a lost tag, it never pairs corners with the wrong image."""

from __future__ import annotations

from collections.abc import Callable

from vservo.drivers.apriltag_cv import finish_detection, to_gray
from vservo.drivers.interfaces import Detection, Detections, Frame
from vservo.drivers.tag_conventions import marker_cells


class DeviceTagDetector:
    """`Detector` over detections someone else made for each frame: `device_result()` returns the
    Detections that came with the frame last read (OakCamera.detections), or None."""

    def __init__(self, device_result: Callable[[], Detections | None], family: str = "36h11",
                 tag_size_m: float = 0.1, tag_sizes_m: dict[int, float] | None = None,
                 fit_edges: bool = True) -> None:
        self._device_result = device_result
        self.cells = marker_cells(family)
        self.tag_size_m = float(tag_size_m)
        self.tag_sizes_m = {int(k): float(v) for k, v in (tag_sizes_m or {}).items()}
        self.fit_edges = fit_edges

    def detect(self, frame: Frame) -> Detections:
        found = self._device_result()
        tags: list[Detection] = []
        if found is not None and found.frame_seq == frame.seq:
            gray = to_gray(frame.image) if self.fit_edges and found.tags else None
            for tag in found.tags:
                size = self.tag_sizes_m.get(tag.tag_id, self.tag_size_m)
                done = finish_detection(gray, tag.tag_id, tag.corners, frame.camera, self.cells, size)
                if done is not None:
                    tags.append(done)
        return Detections(frame.seq, frame.t_capture, tags)
