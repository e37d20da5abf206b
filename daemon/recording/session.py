"""Hooking a recorder into a daemon run: where the file goes, what is written before the first tick,
and the tick times replay needs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from daemon.config import Config
from daemon.recording import channels as ch
from daemon.recording.codec import to_jsonable
from daemon.recording.recorder import Recorder, default_run_path
from drivers.interfaces import Frame, RobotState


def open_run_recorder(config: Config, path: str | Path | None = None, *,
                      live_view: bool = False) -> Recorder | None:
    """The run's recorder: at `path` (`vservo run --record PATH`), else a new file in `record.folder`,
    else none. The config and the calibration used are its first messages."""
    if path is None and config.record.folder is None and not live_view:
        return None
    if path is None:
        folder = config.record.folder or "."
        path = default_run_path(folder)
    recorder = Recorder(path, image_encoding=config.record.image_encoding, live_view=live_view)
    recorder.write(ch.CONFIG, 0.0, to_jsonable(config))
    recorder.write(ch.CALIBRATION, 0.0, {
        "X_EC": config.camera.camera_in_flange.matrix(),
        "camera_calibration_file": config.camera.calibration_file,
    })
    return recorder


class TickTimeTap:
    """A pipeline that records, before each tick, the `now` it is ticked with (the safety filter's dt
    depends on it, so replay needs it to be bit-identical). Everything else is the wrapped pipeline's."""

    def __init__(self, pipeline: Any, write: Any) -> None:
        self._pipeline = pipeline
        self._write = write

    def tick(self, frame: Frame, robot_state: RobotState, now: float) -> Any:
        self._write(ch.TICK, frame.t_capture, {"now": now, "frame_seq": frame.seq})
        return self._pipeline.tick(frame, robot_state, now)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pipeline, name)
