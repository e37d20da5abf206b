"""Hooking a recorder into a daemon run: where the file goes and what is written before the first tick
(the loop, daemon/loop.py, writes the ticks)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from vservo.daemon.config import Config
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.codec import bounded_jsonable
from vservo.drivers.recording.recorder import Recorder, default_run_path
from vservo.servo.errors import InputError
from vservo.servo.kinematics.ur import URModel
from vservo.servo.schema import si_values


def check_runnable(config: Config) -> None:
    """What the cell would refuse before any device opens (the law and its parameters, the safety limits
    with the camera rate), checked before a recording is created: a refused config leaves no file."""
    from vservo.daemon.app.cell import law_from_config, make_safety

    law_from_config(config)
    make_safety(config)


def open_run_recorder(config: Config, path: str | Path | None = None, *,
                      live_view: bool = False, X_EP: np.ndarray | None = None) -> Recorder | None:
    """The run's recorder: at `path` (`vservo run --record PATH`), else a new file in `record.folder`,
    else none. The config and the calibration used are its first messages."""
    if path is None and config.record.folder is None and not live_view:
        return None
    check_runnable(config)
    if path is None:
        folder = config.record.folder or "."
        path = default_run_path(folder)
    try:
        config_json = bounded_jsonable(recorded_config_message(config))
    except ValueError as exc:
        raise InputError(f"{config.source}: cannot record the config: {exc}") from None
    recorder = Recorder(path, image_encoding=config.record.image_encoding, live_view=live_view,
                        live_port=config.record.live_view_port)
    if recorder.live_port is not None:
        print(f"vservo: live view on ws://127.0.0.1:{recorder.live_port} (Foxglove: Open connection; "
              "layout: config/foxglove-layout.json)", file=sys.stderr, flush=True)
    recorder.write(ch.CONFIG, 0.0, config_json)
    recorder.write(ch.CALIBRATION, 0.0, calibration_message(config, X_EP))
    return recorder


def recorded_config_message(config: Config) -> dict:
    """The config as a recording keeps it: field names and SI values (servo/schema.py si_values), so that
    replay builds the very same numbers; `units` says so, `source` names the file it came from."""
    return {"units": "si", "source": config.source, **si_values(config)}


def write_scene(recorder: Recorder, config: Config, arm: URModel) -> None:
    """The connected cell's fixed frames, URDF and collision model (Recorder.write_scene): `arm` carries
    the controller's TCP offset."""
    from vservo.servo.collision.model import collision_model

    tag_id = None if config.target.board is not None else config.target.tag_id
    collision = collision_model(arm.name, config.cell, config.limits.clearance_m)
    if config.camera.mount == "fixed":  # the camera on its stand, the goal where the marker should be
        from vservo.daemon.mount_config import desired_marker_in_camera, fixed_poses

        X_CM = desired_marker_in_camera(config)
        recorder.write_scene(arm, config.camera.camera_in_flange.matrix(), tag_id,
                             None if X_CM is None else np.linalg.inv(X_CM), X_BC=fixed_poses(config)[0],
                             collision=collision)
        return
    recorder.write_scene(arm, config.camera.camera_in_flange.matrix(), tag_id,
                         config.goal.camera_in_target.matrix(), collision=collision)


def calibration_message(config: Config, X_EP: np.ndarray | None = None) -> dict:
    """The calibration the run used (a fixed camera's: X_BC and X_EM besides); X_EP, the controller's
    TCP offset, once the robot is connected (written again then: replay needs it to command the same TCP
    twists)."""
    message: dict = {"X_EC": config.camera.camera_in_flange.matrix(),
                     "camera_calibration_file": config.camera.calibration_file, "mount": config.camera.mount}
    if config.camera.mount == "fixed":  # the camera in the base and the marker on the flange it watches
        from vservo.daemon.mount_config import fixed_poses

        message["X_BC"], message["X_EM"] = fixed_poses(config)
    if X_EP is not None:
        message["X_EP"] = np.asarray(X_EP, dtype=float)
    return message


def recorded_tcp_offset(values: list) -> np.ndarray | None:
    """The last X_EP among a recording's calibration messages (None: recorded before TCP offsets)."""
    found = [v["X_EP"] for v in values if isinstance(v, dict) and v.get("X_EP") is not None]
    return np.asarray(found[-1], dtype=float) if found else None
