"""`vservo plot` says what it shows: every PNG of a real simulated run (with a controller TCP offset) names
the law and how the run ended; the 3-D plot puts the camera, the tag and the goal pose where the
simulated cell has them; no two labels of any plot overlap (matplotlib's own text extents)."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vservo.daemon.app.run_scene import run_scene, run_title
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.reader import Entry, Recording, read_recording
from vservo.servo.se3 import pose_from_rotvec

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.111"
TCP = "sim.emulator.tcp_offset={translation_m: [0.01, -0.02, 0.15], rotation_uthetadeg: [5, -10, 15]}"


@pytest.fixture(scope="module")
def tcp_run(tmp_path_factory) -> tuple[Path, dict]:
    """`vservo run` of the shipped simulated cell to convergence, recorded, its controller with a TCP
    offset of 15 cm (the robot state then reports the TCP, not the flange)."""
    path = tmp_path_factory.mktemp("plots") / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "vservo", "run", "--config", "config/sim.yaml", "--record",
                           str(path), "--set", f"robot.host={HOST}", "--set", TCP, "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return path, json.loads(proc.stdout)


def _figures(path: Path) -> dict:
    from vservo.daemon.app.plots import figures

    return figures(read_recording(path))


def test_every_plot_names_the_law_and_how_the_run_ended(tcp_run, tmp_path):
    from vservo.daemon.cli import main

    path, summary = tcp_run
    expected = f"ibvs: converged (on the goal after {summary['iterations']} ticks)"
    figs = _figures(path)
    assert sorted(figs) == ["camera_path_3d.png", "feature_errors.png", "feature_paths.png", "twists.png"]
    for name, fig in figs.items():
        assert fig.get_suptitle() == expected, name
    assert main(["plot", str(path), "--out", str(tmp_path / "plots")]) == 0  # the same figures, as PNGs
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(figs)


def test_the_3d_plot_shows_the_camera_tag_and_goal_where_the_cell_has_them(tcp_run):
    """Against the simulated cell's truth (sim.target_in_base, goal.camera_in_target of config/sim.yaml):
    the tag as estimated at the last tick within 1 mm (0.05 mm measured), the goal camera pose within
    5 mm (1.8 mm: the estimate's rotation error over the 0.3 m standoff), the converged camera's last
    origin within 2 mm of the true goal (0.3 mm; without the TCP offset in X_BC it is 150 mm off)."""
    path, _ = tcp_run
    recording = read_recording(path)
    scene = run_scene(recording)
    X_BT = pose_from_rotvec([-0.45, -0.15, 0.10], [0.0, 0.0, 0.0])
    X_BD = X_BT @ pose_from_rotvec([0.0, 0.0, 0.3], np.deg2rad([180.0, 0.0, 0.0]))
    assert scene.target_source == "estimated"
    assert np.linalg.norm(scene.X_BT[:3, 3] - X_BT[:3, 3]) < 1e-3
    assert np.linalg.norm(scene.X_BD[:3, 3] - X_BD[:3, 3]) < 5e-3
    assert np.linalg.norm(scene.camera_path[-1] - X_BD[:3, 3]) < 2e-3
    assert np.allclose(scene.outlines[0].mean(axis=0), scene.X_BT[:3, 3], atol=1e-12)
    fig = _figures(path)["camera_path_3d.png"]
    labels = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"camera origin", "start", "end", "tag 0 (estimated)", "goal camera pose"} <= labels
    goal = next(line for line in fig.axes[0].lines if line.get_label() == "goal camera pose")
    assert np.allclose(np.ravel(goal.get_data_3d()), scene.X_BD[:3, 3])


def _text_boxes(fig, monkeypatch) -> list[tuple[str, object]]:
    """(text, window extent) of every non-empty text artist drawn when the figure is rendered (tick labels
    outside the view limits exist but are not drawn)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    drawn, draw = [], Text.draw

    def recording_draw(self, renderer):
        draw(self, renderer)
        if self.get_visible() and self.get_text().strip():
            drawn.append(self)

    canvas = FigureCanvasAgg(fig)
    with monkeypatch.context() as m:
        m.setattr(Text, "draw", recording_draw)
        canvas.draw()
    renderer = canvas.get_renderer()
    return [(t.get_text(), t.get_window_extent(renderer)) for t in drawn]


def test_no_two_labels_of_any_plot_overlap(tcp_run, monkeypatch):
    for name, fig in _figures(tcp_run[0]).items():
        boxes = _text_boxes(fig, monkeypatch)
        assert len(boxes) > 10, name
        page = fig.bbox
        for text, box in boxes:  # and none is cut off at the figure's edge
            assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1, \
                (name, text)
        for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2):
            assert not box_a.overlaps(box_b), (name, a, b)


def _recording(*entries: tuple[str, object]) -> Recording:
    return Recording(Path("run.mcap"), [Entry(topic, float(i), v) for i, (topic, v) in enumerate(entries)],
                     {}, complete=False)


@pytest.mark.parametrize(("entries", "title"), [
    ([(ch.CONFIG, {"law": {"name": "partitioned"}}),
      (ch.STOP, {"reason": "tag-lost", "code": "tag-lost", "message": "tag not seen for 1 s"})],
     "partitioned: did not converge (tag-lost: tag not seen for 1 s)"),
    ([(ch.CONFIG, {"law": {"name": "ibvs"}}), (ch.STOP, {"reason": "converged", "message": "on the goal"})],
     "ibvs: converged (on the goal)"),
    ([(ch.CONFIG, {"law": {"name": "ibvs"}})], "ibvs: no stop recorded (the recording ends mid-run)"),
    ([(ch.SUMMARY, {"law": "pbvs", "stop_reason": "blocked", "stop_message": "joint 3 at 1.0°" + "." * 200})],
     "pbvs: did not converge (blocked: joint 3 at 1.0°..."),
])
def test_the_title_comes_from_the_summary_else_the_last_stop(entries, title):
    """A recording cut short has no summary: its last /vservo/stop says how it ended, or nothing does; a
    long message is cut to one line."""
    from vservo.daemon.app.run_scene import MAX_TITLE

    got = run_title(_recording(*entries))
    assert got == title or (got.startswith(title) and len(got) == MAX_TITLE and got.endswith("…")), got
