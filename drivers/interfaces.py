"""The seams between vservo's pure core and the hardware (docs/architecture.md, "Interfaces").

Every driver, real, simulated or replayed, implements one of these protocols; the daemon and the tests
depend only on them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vservo.servo.camera import PinholeCamera
from vservo.servo.robot_state import RobotState

__all__ = ["Camera", "Detection", "Detections", "Detector", "Frame", "Robot", "RobotState", "SizedDetector"]

Array = NDArray[np.float64]


@dataclass
class Frame:
    """One camera image. `t_capture` is host-monotonic seconds (time.monotonic()) at exposure."""

    image: NDArray[np.uint8]  # HxW (mono) or HxWx3 (RGB)
    t_capture: float
    seq: int
    camera: PinholeCamera
    depth_m: NDArray[np.float32] | None = None  # HxW metres aligned to `image`, 0 or NaN = no data
    # a stereo camera: this frame is the left view, `right` the right one (its own image and camera
    # model, same capture), X_RL the calibrated left->right transform (p_R = X_RL p_L, servo/stereo.py)
    right: Frame | None = None
    X_RL: NDArray[np.float64] | None = None


@dataclass
class Detection:
    """One tag. `corners` (4, 2) in OpenCV's pixel-centre convention and OpenCV's corner order
    (top-left, top-right, bottom-right, bottom-left of the marker as drawn by generateImageMarker).
    `poses_CT` holds the IPPE solutions (best first) of the tag pose X_CT; the tag frame has its origin
    at the tag centre, x right, y up, z out of the tag towards the viewer (OpenCV's ArUco convention:
    corners at (−s/2, s/2, 0), (s/2, s/2, 0), (s/2, −s/2, 0), (−s/2, −s/2, 0) in the order above)."""

    tag_id: int
    corners: Array
    poses_CT: list[Array] = field(default_factory=list)
    reprojection_errors_px: list[float] = field(default_factory=list)


@dataclass
class Detections:
    frame_seq: int
    t_capture: float
    tags: list[Detection]

    def find(self, tag_id: int) -> Detection | None:
        return next((d for d in self.tags if d.tag_id == tag_id), None)


@runtime_checkable
class Camera(Protocol):
    camera: PinholeCamera

    def read(self, timeout: float) -> Frame:
        """The next frame; raises HardwareError after `timeout` seconds without one."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class Detector(Protocol):
    def detect(self, frame: Frame) -> Detections: ...


@runtime_checkable
class SizedDetector(Detector, Protocol):
    """A detector that searches faster when told the tag's expected side in pixels (the ROI tracker's
    window search, drivers/tag_roi.py; ArucoTagDetector)."""

    def detect_sized(self, frame: Frame, side_px: float) -> Detections: ...


@runtime_checkable
class Robot(Protocol):
    def connect(self) -> None:
        """Connects and arms the controller-side watchdog; raises HardwareError when unreachable."""
        ...

    def state(self) -> RobotState: ...

    def tcp_offset(self) -> Array:
        """X_EP, the TCP's pose in the flange (4x4), as the controller reported it at connect."""
        ...

    def command_twist(self, V_B: Array, accel: float) -> bool:
        """Commands a TCP twist (v, ω) in the base frame (speedL). False when the robot refused it."""
        ...

    def stop(self, decel: float) -> bool:
        """Decelerates to standstill (speedStop)."""
        ...

    def kick_watchdog(self) -> bool:
        """Feeds the controller's RTDE watchdog between commands (the command channel's keep-alive)."""
        ...

    def restart_control_script(self) -> None:
        """Re-uploads the control script and re-arms the RTDE watchdog (operator reset, recovery);
        HardwareError when the controller refuses."""
        ...

    def independent_stop(self) -> str | None:
        """Stops the arm by a path that does not depend on the RTDE link (the dashboard's `stop`);
        the controller's answer, or None where there is no arm to stop (replay)."""
        ...

    def close(self) -> None: ...
