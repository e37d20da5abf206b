"""Camera and robot drivers that play a recording back (tests and `vservo replay` run without hardware).

`ReplayCamera.read` returns the recorded frames in order; `ReplayRobot.state` returns the robot state
recorded in the same tick as the frame the camera handed out last, and `command_twist` / `stop` are
kept in `ReplayRobot.commands` for comparison with the recorded ones; `RecordedDetector` returns the
recorded detections of a frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.drivers.interfaces import Detections, Frame, RobotState
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.reader import Recording, Tick
from vservo.servo.camera import PinholeCamera
from vservo.servo.errors import HardwareError, InputError

Array = NDArray[np.float64]

END_OF_RECORDING = "end-of-recording"


@dataclass
class Command:
    """A command the replayed pipeline gave: a twist (speedL) or a stop (`V_B` None)."""

    tick: int  # index of the recorded tick it was given in
    V_B: Array | None
    accel: float


class ReplayCamera:
    def __init__(self, recording: Recording, frame_topic: str = ch.FRAME) -> None:
        self.ticks: Sequence[Tick] = recording.ticks(frame_topic)
        if not self.ticks:
            raise InputError(f"{recording.path}: the recording holds no frames on {frame_topic}")
        self.camera: PinholeCamera = self.ticks[0].frame.camera
        self.index = -1  # tick of the frame handed out last

    @property
    def remaining(self) -> int:
        return len(self.ticks) - 1 - self.index

    @property
    def current(self) -> Tick:
        if self.index < 0:
            raise HardwareError("replay: no frame has been read yet", reason="replay-not-started")
        return self.ticks[self.index]

    def read(self, timeout: float) -> Frame:
        """The next recorded frame; HardwareError with reason "end-of-recording" after the last."""
        if self.remaining <= 0:
            raise HardwareError(f"replay: end of recording after {len(self.ticks)} frames",
                                reason=END_OF_RECORDING)
        self.index += 1
        self.camera = self.ticks[self.index].frame.camera
        return self.ticks[self.index].frame

    def close(self) -> None:
        pass


class ReplayRobot:
    """Recorded robot states, paced by a ReplayCamera (the state of the tick of its last frame)."""

    def __init__(self, camera: ReplayCamera, state_topic: str = ch.ROBOT_STATE) -> None:
        self.cam = camera
        self.state_topic = state_topic
        self.commands: list[Command] = []
        self.connected = False

    def connect(self) -> None:
        self.connected = True

    def state(self) -> RobotState:
        tick = self.cam.current
        state = tick.get(self.state_topic)
        if state is None:
            raise HardwareError(f"replay: tick {self.cam.index} (frame {tick.frame.seq}) has no robot state",
                                reason="replay-no-state")
        return state

    def command_twist(self, V_B: Array, accel: float) -> bool:
        self.commands.append(Command(self.cam.index, np.array(V_B, dtype=float), float(accel)))
        return True

    def stop(self, decel: float) -> bool:
        self.commands.append(Command(self.cam.index, None, float(decel)))
        return True

    def kick_watchdog(self) -> bool:
        return True  # a recording has no controller watchdog to feed

    def restart_control_script(self) -> None:
        """Nothing to restart in a recording."""

    def independent_stop(self) -> str | None:
        return None  # no arm moves in a replay

    def close(self) -> None:
        self.connected = False


class RecordedDetector:
    """`Detector` that hands back the detections recorded with each frame (matched by frame seq), so a
    JPEG recording, whose decoded pixels differ from what the live detector saw, still replays the rest
    of the pipeline exactly."""

    def __init__(self, recording: Recording, detections_topic: str = ch.DETECTIONS,
                 frame_topic: str = ch.FRAME) -> None:
        self._by_seq: dict[int, Detections] = {}
        for tick in recording.ticks(frame_topic):
            dets = tick.get(detections_topic)
            if dets is not None:
                self._by_seq[tick.frame.seq] = dets

    def detect(self, frame: Frame) -> Detections:
        dets = self._by_seq.get(frame.seq)
        if dets is None:
            raise InputError(f"replay: no detections recorded for frame {frame.seq}")
        return dets
