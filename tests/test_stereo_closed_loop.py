"""Issue 13 end to end: `vservo run --config config/sim.yaml --set camera.stereo=true --set
law.name=disparity` in the simulated cell (MuJoCo stereo pair -> detector in both views -> disparity from
the two views, or points triangulated for points3d -> ur-rtde -> emulator), judged by the final camera
pose from the emulator's joints."""

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from tests.test_closed_loop import assert_converged_onto_goal
from vservo.daemon.app.cell import Wrappers
from vservo.daemon.app.run import run_once
from vservo.daemon.config import load_config

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.sim


class CountingDetector:
    """The real detector, noting the frame number of each image it is given (a stereo frame's left and
    right views carry the same one)."""

    def __init__(self, inner) -> None:
        self.inner, self.seqs = inner, []

    def detect(self, frame):
        self.seqs.append(frame.seq)
        return self.inner.detect(frame)


@pytest.mark.parametrize(("law", "depth_source", "host"),
                         [("disparity", "depth-map", "127.0.0.61"), ("points3d", "stereo", "127.0.0.62")])
def test_stereo_run_converges_onto_the_goal_pose(law: str, depth_source: str, host: str) -> None:
    config = load_config(REPO / "config" / "sim.yaml", [
        f"robot.host={host}", "camera.stereo=true", f"law.name={law}",
        f"camera.depth_source={depth_source}", "loop.max_duration_s=40",
    ])
    spy: list[CountingDetector] = []
    wrappers = Wrappers(detector=lambda d: spy.append(CountingDetector(d)) or spy[-1])
    summary = run_once(config, wrappers=wrappers)
    assert summary.law == law
    assert_converged_onto_goal(config, summary)
    # every frame looked at was searched in both views (a late frame on a loaded machine is not looked at)
    views = Counter(spy[0].seqs)
    assert set(views.values()) == {2}, views
    assert len(views) > summary.iterations // 2
    assert np.isfinite(summary.final_error_px)


def test_a_recorded_stereo_run_replays_bit_for_bit(tmp_path) -> None:
    """The recording keeps each frame's right view: replay (detections rerun, or recorded ones for the
    left view with the right view detected again) reproduces every command of the live run."""
    from vservo.daemon.app.replay import replay
    from vservo.drivers.recording import read_recording

    config = load_config(REPO / "config" / "sim.yaml", [
        "robot.host=127.0.0.63", "camera.stereo=true", "law.name=disparity", "record.image_encoding=raw",
        "loop.max_duration_s=40",
    ])
    path = tmp_path / "stereo.mcap"
    assert run_once(config, record=str(path)).converged
    for mode in ("rerun", "recorded"):
        report = replay(read_recording(path), detections=mode)
        assert report.commands_match and report.raw_match and report.mismatches == 0, (mode, report)
        assert report.frames > 20
