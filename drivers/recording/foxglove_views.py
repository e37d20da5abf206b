"""Foxglove companion messages: what the Foxglove app draws (image annotations, camera calibration,
3-D transforms). They are views of the vservo messages; the reader never needs them."""

from __future__ import annotations

import numpy as np
from foxglove.messages import (
    CameraCalibration,
    Color,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Quaternion,
    TextAnnotation,
    Vector3,
)
from scipy.spatial.transform import Rotation

from vservo.drivers.interfaces import Detections
from vservo.drivers.recording.images import timestamp
from vservo.servo.camera import PinholeCamera
from vservo.servo.laws.base import Goal

_GREEN = Color(r=0.1, g=0.9, b=0.2, a=1.0)
_MAGENTA = Color(r=1.0, g=0.2, b=0.9, a=1.0)
_ORANGE = Color(r=1.0, g=0.6, b=0.1, a=1.0)


def camera_calibration(camera: PinholeCamera, t: float, frame_id: str) -> CameraCalibration:
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    return CameraCalibration(
        timestamp=timestamp(t), frame_id=frame_id, width=camera.width, height=camera.height,
        distortion_model="plumb_bob", D=[float(d) for d in camera.dist],
        K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def _points(uv: np.ndarray) -> list[Point2]:
    return [Point2(x=float(u), y=float(v)) for u, v in np.asarray(uv, dtype=float)]


def detection_annotations(detections: Detections, t: float) -> ImageAnnotations:
    """Each tag as a closed outline through its corners, labelled with its id at corner 0."""
    ts = timestamp(t)
    outlines = [
        PointsAnnotation(timestamp=ts, type=PointsAnnotationType.LineLoop, points=_points(d.corners),
                         outline_color=_GREEN, thickness=2.0)
        for d in detections.tags
    ]
    labels = [
        TextAnnotation(timestamp=ts, position=_points(d.corners[:1])[0], text=f"id {d.tag_id}",
                       font_size=14.0, text_color=_GREEN, background_color=Color(a=0.5))
        for d in detections.tags
    ]
    return ImageAnnotations(timestamp=ts, points=outlines, texts=labels)


def goal_annotations(goal: Goal, t: float) -> ImageAnnotations:
    """The desired feature points as dots joined in order."""
    ts = timestamp(t)
    pts = _points(goal.points_px)
    return ImageAnnotations(timestamp=ts, points=[
        PointsAnnotation(timestamp=ts, type=PointsAnnotationType.LineLoop, points=pts,
                         outline_color=_MAGENTA, thickness=1.0),
        PointsAnnotation(timestamp=ts, type=PointsAnnotationType.Points, points=pts,
                         outline_color=_MAGENTA, thickness=6.0),
    ])


def plan_annotations(points_px: np.ndarray, t: float) -> ImageAnnotations:
    """The planned image path of each point (K, N, 2) as a line strip, its end as a dot."""
    ts = timestamp(t)
    paths = np.asarray(points_px, dtype=float)
    strips = [PointsAnnotation(timestamp=ts, type=PointsAnnotationType.LineStrip, points=_points(paths[:, j]),
                               outline_color=_ORANGE, thickness=1.0) for j in range(paths.shape[1])]
    ends = PointsAnnotation(timestamp=ts, type=PointsAnnotationType.Points, points=_points(paths[-1]),
                            outline_color=_ORANGE, thickness=5.0)
    return ImageAnnotations(timestamp=ts, points=[*strips, ends])


def frame_transform(X_AB: np.ndarray, t: float, parent: str, child: str) -> FrameTransform:
    x, y, z, w = Rotation.from_matrix(np.asarray(X_AB, dtype=float)[:3, :3]).as_quat()
    p = np.asarray(X_AB, dtype=float)[:3, 3]
    return FrameTransform(timestamp=timestamp(t), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                          rotation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))


def transforms(items: list[FrameTransform]) -> FrameTransforms:
    return FrameTransforms(transforms=items)


def joint_state(t: float, names: tuple[str, ...], q: np.ndarray, qd: np.ndarray) -> dict:
    """A sensor_msgs/JointState as JSON (rad, rad/s): what Foxglove's URDF layer moves the arm by."""
    ts = timestamp(t)
    return {"header": {"stamp": {"sec": ts.sec, "nsec": ts.nsec}, "frame_id": ""}, "name": list(names),
            "position": [float(v) for v in q], "velocity": [float(v) for v in qd], "effort": []}
