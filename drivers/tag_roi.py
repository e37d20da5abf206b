"""ROI tracking around a tag detector: after a detection, the next frame is searched
only in a window around where the tag is predicted to be; the full frame is searched when the tag was
not seen on the last frame or when the window's result fails the checks.

The window runs the wrapped detector itself on a crop (a view of the frame), given the camera with its
principal point moved by the crop's offset: pixel = f·x_d + c, so that camera is exactly the crop's, and
the detector's corner refinement (the edge fit in undistorted pixels) and its IPPE pose are the same
computation as on the full frame. A `SizedDetector` (ArucoTagDetector: `detect_sized`) is told the predicted
side length, and searches the window with one threshold pass sized to it. Corners are shifted back; poses
need no change.

Prediction: the last corners, moved by the image motion the commanded camera twist causes (u̇ = L_px V_C
with the point interaction matrix at the corners' depths, 001_fe7eab1d737ac024.txt eqs. (2)–(3)) when
`note_twist` was called, else by the corners' own velocity over the last two detections.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.drivers.interfaces import Detection, Detections, Detector, Frame, SizedDetector
from vservo.servo.camera import PinholeCamera
from vservo.servo.estimation import depths_from_model
from vservo.servo.features import point_interaction_px
from vservo.servo.target import tag_corners_T

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RoiSettings:
    # window margin around the predicted corners, as a fraction of the tag's size: the prediction missed
    # by at most 2 px on perf.py's drifting tag at 120 fps (velocity only), where 0.25 of a 240 px tag is
    # 60; the window's pixels cost the grey conversion and cv2's threshold and contours (0.5: +0.3 ms)
    margin_frac: float = 0.25
    margin_min_px: float = 24.0  # and at least this (the quiet zone and the subpix/edge-fit reach)
    edge_clearance_px: float = 6.0  # a corner this close to a window edge that is not the image edge fails
    max_reprojection_px: float = 2.0  # a window result whose best IPPE fit is worse fails
    max_window_frac: float = 0.6  # a window larger than this fraction of the frame area: search it all


@dataclass
class RoiStats:
    """How often the window was used, and why the full frame was searched instead."""

    window: int = 0
    full_no_track: int = 0
    full_too_large: int = 0
    full_window_failed: int = 0


class RoiTagDetector:
    """`Detector` wrapping another detector (ArucoTagDetector) with ROI tracking of `tag_id` (or of every
    tag the last full-frame search found, when None)."""

    def __init__(self, detector: Detector, tag_id: int | None = None, tag_size_m: float | None = None,
                 settings: RoiSettings | None = None) -> None:
        self.detector = detector
        # told the tag's size, it searches a window faster (ArucoTagDetector.detect_sized)
        self._sized = detector if isinstance(detector, SizedDetector) else None
        self.tag_id = tag_id
        self.tag_size_m = tag_size_m if tag_size_m is not None else getattr(detector, "tag_size_m", None)
        self.settings = settings or RoiSettings()
        self.stats = RoiStats()
        self.reset()

    def reset(self) -> None:
        self._last: Detection | None = None
        self._last_t: float | None = None
        self._velocity_px_s: Array | None = None  # (4, 2) corner velocity from the last two detections
        self._twist: Array | None = None  # camera twist commanded after the last detection

    def note_twist(self, V_C: Array) -> None:
        """The camera twist (v, ω) commanded after the last frame: used to predict the next window."""
        self._twist = np.asarray(V_C, dtype=float).copy()

    # ------------------------------------------------------------------------------------ prediction
    def predict(self, t: float, camera: PinholeCamera) -> Array | None:
        """Predicted corners (4, 2) at time t, or None without a track."""
        if self._last is None or self._last_t is None:
            return None
        corners = np.asarray(self._last.corners, dtype=float)
        dt = max(t - self._last_t, 0.0)
        if self._twist is not None and self._last.poses_CT and self.tag_size_m:
            Z = depths_from_model(self._last.poses_CT[0], tag_corners_T(self.tag_size_m))
            if np.all(Z > 0):
                xy = camera.pixels_to_normalized(corners)
                return corners + (point_interaction_px(xy, Z, camera) @ self._twist).reshape(-1, 2) * dt
        if self._velocity_px_s is not None:
            return corners + self._velocity_px_s * dt
        return corners

    def window(self, predicted: Array, camera: PinholeCamera) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) of the search window around predicted corners, clipped to the image."""
        st = self.settings
        lo, hi = predicted.min(axis=0), predicted.max(axis=0)
        margin = max(st.margin_min_px, st.margin_frac * float(np.max(hi - lo)))
        if self._velocity_px_s is not None and self._twist is None:
            margin += float(np.max(np.abs(self._velocity_px_s))) / 30.0  # slack for a change of speed
        x0, y0 = np.floor(lo - margin).astype(int)
        x1, y1 = np.ceil(hi + margin).astype(int) + 1
        return max(x0, 0), max(y0, 0), min(x1, camera.width), min(y1, camera.height)

    # ------------------------------------------------------------------------------------- detection
    def detect(self, frame: Frame) -> Detections:
        predicted = self.predict(frame.t_capture, frame.camera)
        result = None
        if predicted is None:
            self.stats.full_no_track += 1
        elif not np.all(np.isfinite(predicted)):
            self.stats.full_window_failed += 1
        else:
            x0, y0, x1, y1 = self.window(predicted, frame.camera)
            area = max(x1 - x0, 0) * max(y1 - y0, 0)
            if area > self.settings.max_window_frac * frame.camera.width * frame.camera.height:
                self.stats.full_too_large += 1
            else:
                side_px = float(np.mean(np.linalg.norm(predicted - np.roll(predicted, 1, axis=0), axis=1)))
                result = self._detect_in(frame, (x0, y0, x1, y1), side_px)
                if result is None:
                    self.stats.full_window_failed += 1
                else:
                    self.stats.window += 1
        if result is None:
            result = self.detector.detect(frame)
        self._update(result)
        return result

    def _detect_in(self, frame: Frame, box: tuple[int, int, int, int], side_px: float) -> Detections | None:
        """The wrapped detector's result on the window (where the tag's sides are about `side_px`), in
        full-frame pixels; None when it fails."""
        x0, y0, x1, y1 = box
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        cam = frame.camera
        crop_cam = dataclasses.replace(cam, cx=cam.cx - x0, cy=cam.cy - y0, width=x1 - x0, height=y1 - y0)
        crop = Frame(image=frame.image[y0:y1, x0:x1], t_capture=frame.t_capture,  # a view: no copy
                     seq=frame.seq, camera=crop_cam,
                     depth_m=None if frame.depth_m is None else frame.depth_m[y0:y1, x0:x1])
        found = self.detector.detect(crop) if self._sized is None else self._sized.detect_sized(crop, side_px)
        want = self._tracked_id()
        tag = found.find(want) if want is not None else None
        if tag is None or not self._passes(tag, box, cam):
            return None
        offset = np.array([x0, y0], dtype=float)
        shifted = [dataclasses.replace(d, corners=np.asarray(d.corners, dtype=float) + offset)
                   for d in found.tags if self._passes(d, box, cam)]
        return Detections(frame.seq, frame.t_capture, shifted)

    def _passes(self, tag: Detection, box: tuple[int, int, int, int], cam: PinholeCamera) -> bool:
        """Corners clear of every window edge that is not an image edge; IPPE fit within bound."""
        st = self.settings
        x0, y0, x1, y1 = box
        c = np.asarray(tag.corners, dtype=float)  # crop pixels
        if c.shape != (4, 2) or not np.all(np.isfinite(c)):
            return False
        w, h = x1 - x0, y1 - y0
        clear = st.edge_clearance_px
        if (x0 > 0 and c[:, 0].min() < clear) or (y0 > 0 and c[:, 1].min() < clear):
            return False
        if x1 < cam.width and c[:, 0].max() > w - 1 - clear:
            return False
        if y1 < cam.height and c[:, 1].max() > h - 1 - clear:
            return False
        errs = tag.reprojection_errors_px
        return not (errs and min(errs) > st.max_reprojection_px)

    def _tracked_id(self) -> int | None:
        if self.tag_id is not None:
            return self.tag_id
        return self._last.tag_id if self._last is not None else None

    def _update(self, result: Detections) -> None:
        want = self.tag_id if self.tag_id is not None else (result.tags[0].tag_id if result.tags else None)
        tag = result.find(want) if want is not None else None
        if tag is None:
            self.reset()
            return
        corners = np.asarray(tag.corners, dtype=float)
        if self._last is not None and self._last_t is not None and result.t_capture > self._last_t:
            self._velocity_px_s = (corners - np.asarray(self._last.corners, dtype=float)) / (
                result.t_capture - self._last_t)
        self._last, self._last_t = tag, result.t_capture
        self._twist = None  # a new twist is noted after this frame's command
