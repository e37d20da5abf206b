"""An eye-to-hand run recorded and replayed on this machine: `vservo run --record` on the fixed-camera
cell (the absolute goal, then the relative task with its goal made from the part's marker every tick),
replayed bit for bit (the comparison fails with another gain); the recording carries the mount, X_BC and
X_EM, the 3-D scene puts the camera in the base, and the plots draw the fixed camera and the tool
marker's path."""

import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from vservo.bench.bench_eye_to_hand import task_config
from vservo.config import shipped
from vservo.daemon.app.run import run_once
from vservo.daemon.config import load_config
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording import read_recording, robot_scene

HOST = "127.0.0.139"
pytestmark = [pytest.mark.sim, pytest.mark.numerics]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two short recorded runs (raw images, 2 s at most): the shipped cell, and the relative task."""
    folder = tmp_path_factory.mktemp("e2h")
    short = [f"robot.host={HOST}", "loop.max_duration_s=2", "record.image_encoding=raw"]
    absolute = load_config(shipped("sim-fixed.yaml"), short)
    relative = task_config("relative", HOST, 0.0, 0.0, short)
    out = {}
    for name, config in (("absolute", absolute), ("relative", relative)):
        path = folder / f"{name}.mcap"
        summary = run_once(config, record=str(path))
        assert summary.recording == str(path) and summary.iterations >= 10, summary
        out[name] = (config, path, summary)
    return out


@pytest.mark.parametrize("name", ["absolute", "relative"])
def test_an_eye_to_hand_run_replays_bit_for_bit(runs, name, replays_bit_for_bit):
    config, path, summary = runs[name]
    recorded = replays_bit_for_bit(path, summary)
    assert recorded.camera.mount == "fixed"
    np.testing.assert_array_equal(recorded.camera.camera_in_base.matrix(),
                                  config.camera.camera_in_base.matrix())


def test_the_recording_and_its_plots_show_the_fixed_camera(runs, tmp_path, capsys):
    from vservo.daemon.app.run_scene import run_scene
    from vservo.daemon.cli import main
    from vservo.servo.ur5e import fk

    config, path, _ = runs["absolute"]
    rec = read_recording(path)
    calibration = rec.first(ch.CALIBRATION)
    assert calibration["mount"] == "fixed"
    np.testing.assert_array_equal(calibration["X_BC"], config.camera.camera_in_base.matrix())
    np.testing.assert_array_equal(calibration["X_EM"], config.target.marker_in_flange.matrix())
    # the Foxglove scene: the camera hangs from the base at X_BC (robot_scene.fixed_transforms), the goal
    # marker pose from the camera's optical frame
    parents = {}
    with path.open("rb") as f:
        for schema, _, message in make_reader(f).iter_messages(topics=[ch.TF_STATIC]):
            for t in DecoderFactory().decoder_for("protobuf", schema)(message.data).transforms:
                parents[t.child_frame_id] = t.parent_frame_id
    assert parents[robot_scene.CAMERA] == robot_scene.BASE
    assert parents[robot_scene.GOAL] == robot_scene.CAMERA_OPTICAL
    scene = run_scene(rec)
    np.testing.assert_array_equal(scene.X_BC, config.camera.camera_in_base.matrix())
    # the path is the tool marker's: its last point is the marker on the final flange pose
    X_EM = config.target.marker_in_flange.matrix()
    last = rec.values(ch.ROBOT_STATE)[-1]
    np.testing.assert_allclose(scene.camera_path[-1], (fk(last.q) @ X_EM)[:3, 3], atol=1e-6)
    assert main(["plot", str(path), "--out", str(tmp_path / "plots"), "--json"]) == 0
    files = json.loads(capsys.readouterr().out)["files"]
    img = cv2.imread(next(f for f in files if f.endswith("camera_path_3d.png")))
    assert img is not None and img.std() > 5
