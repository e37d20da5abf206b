"""Issue 15 item 3: the simulated cell servoing on a 2x2 board (config/board_2x2.yaml) through the real
path (rendered frames, detector, board PnP, IBVS, safety filter, ur-rtde client, emulator). Half the
board covered mid-run (FaultyCamera "partial-occlusion"): the run goes on without a hold and converges,
and the recording says which markers each tick used. The whole board covered: a hold, then tag-lost."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.app.cell import Wrappers
from vservo.daemon.app.run import run_once
from vservo.daemon.cli import main
from vservo.daemon.config import load_config
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.reader import read_recording
from vservo.sim_backends.faulty_camera import FaultyCamera
from vservo.sim_backends.harness.faults.suite import SUITE_OVERRIDES, suite_on

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.sim
TARGET_HOLDS = {"tag-lost", "detection-outlier"}
COVER_AT_FRAME = 15  # well before convergence (about 60 frames from sim.yaml's start offset)


class CoverAfter(FaultyCamera):
    """Injects `fault` once COVER_AT_FRAME frames were read."""

    def __init__(self, camera, rate_hz: float, fault: str, cover_ids: list[int]) -> None:
        super().__init__(camera, rate_hz, cover_ids=cover_ids)
        self.pending = fault
        self.reads = 0

    def read(self, timeout: float):
        self.reads += 1
        if self.reads == COVER_AT_FRAME:
            self.inject(self.pending)
        return super().read(timeout)


def _run(host: str, fault: str, tmp_path: Path):
    config = load_config(REPO / "config" / "sim.yaml", [
        f"robot.host={host}", "target.board=board_2x2.yaml", "loop.max_duration_s=30",
        *SUITE_OVERRIDES])  # 320x240, as the fault suite: the run, not a starved 2-core machine
    cover = [0, 3]  # a diagonal half of the board
    wrappers = Wrappers(camera=lambda camera: CoverAfter(camera, config.camera.rate_hz, fault, cover))
    summary = run_once(config, record=str(tmp_path / "run.mcap"), wrappers=wrappers)
    return summary, read_recording(tmp_path / "run.mcap")


def test_half_the_board_covered_mid_run_converges_with_no_hold(tmp_path: Path, capsys) -> None:
    summary, recording = _run("127.0.0.61", "partial-occlusion", tmp_path)
    assert summary.converged, summary
    assert summary.final_error_px < 1.0
    # no hold for the target: the loop never lost it (a late frame or a command timeout of a loaded
    # machine would be the timing watchdogs' holds, not the target's)
    holds = summary.extra["holds"]
    assert holds[-1] == "converged" and not set(holds) & TARGET_HOLDS, holds
    ticks = [v for v in recording.values(ch.TICK) if "markers_used" in v]  # none on a late frame
    before = [tuple(v["markers_used"]) for v in ticks if v["frame_seq"] < COVER_AT_FRAME - 1]
    after = [tuple(v["markers_used"]) for v in ticks if v["frame_seq"] >= COVER_AT_FRAME]
    assert set(before) == {(0, 1, 2, 3)} and set(after) == {(1, 2)}  # all four, then the uncovered two
    assert len(after) > 20 and all(v["markers_rejected"] == [] for v in ticks)
    # the recorded config carries the board: replay rebuilds the same pipeline, command for command
    assert main(["replay", str(tmp_path / "run.mcap"), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["commands_match"] and replayed["mismatches"] == 0 and replayed["complete"]
    # `vservo plot` follows every marker of the board (it compared one tag's corners with the board's
    # 16 goal points and failed), the covered ones ending where the cover came
    from vservo.daemon.app.plots import _servoed_ids, _tracks

    assert main(["plot", str(tmp_path / "run.mcap"), "--out", str(tmp_path / "plots")]) == 0
    assert (tmp_path / "plots" / "feature_errors.png").stat().st_size > 0
    _, corners = _tracks(recording.ticks(), _servoed_ids(recording))
    seqs = np.array([tick.frame.seq for tick in recording.ticks()])
    assert corners.shape == (len(seqs), 16, 2)
    looked_at = ~np.isnan(corners[:, 4, 0])  # marker 1 (never covered) seen: not a late frame
    covered = np.isnan(corners[:, [0, 12], 0]).all(axis=1)  # markers 0 and 3: rows 0-3 and 12-15
    before, after = looked_at & (seqs < COVER_AT_FRAME - 1), looked_at & (seqs >= COVER_AT_FRAME)
    assert before.sum() > 10 and not covered[before].any() and covered[after].all()


def test_the_whole_board_covered_holds_then_stops_with_tag_lost(tmp_path: Path) -> None:
    summary, recording = _run("127.0.0.62", "tag-occluded", tmp_path)
    assert not summary.converged
    assert summary.stop_reason == "tag-lost"
    # the first hold for the target is tag-lost (a slow tick on a loaded machine may hold the arm for the
    # timing watchdogs first: command-timeout, frame-late, as in the partial-occlusion run above)
    target_holds = [h for h in summary.extra["holds"] if h in TARGET_HOLDS]
    assert target_holds[0] == "tag-lost" and summary.extra["final_state"] == "holding", summary.extra["holds"]
    after = [v for v in recording.values(ch.TICK) if v["frame_seq"] >= COVER_AT_FRAME and "markers_used" in v]
    assert after and all(v["markers_used"] == [] for v in after)


def test_the_fault_suite_partial_occlusion_converges_within_the_limits() -> None:
    """The suite's own run (`vservo bench faults --fault partial-occlusion`): covered once the arm moves,
    the run converges on the other half with no hold for the target and the TCP within the limits."""
    with suite_on("127.0.0.63", REPO / "config" / "sim.yaml", ["target.board=board_2x2.yaml"]) as suite:
        result = suite.run_continuing("partial-occlusion")
    assert result.covered == [0, 2]
    assert result.converged and result.end_reason == "converged", result
    assert result.target_holds == [] and not result.ended_early, result
    assert result.markers_used == [[1, 3]]  # after the fault: the uncovered half only
    assert 0.0 < result.peak_limit_fraction <= 1.01
    assert result.ok
