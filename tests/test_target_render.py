"""Issue 15 item 5: `vservo target render` draws a board at true scale: the real detector finds every
marker in the PNG where the board puts it (to 0.3 px at 300 dpi), the PNG says its resolution, and the
PDF's page is the sheet's true size."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import cv2
import numpy as np

from vservo.daemon.board_config import load_board
from vservo.daemon.cli import main
from vservo.drivers.apriltag_cv import ArucoTagDetector
from vservo.drivers.board_print import render_board
from vservo.drivers.interfaces import Frame
from vservo.servo.camera import PinholeCamera
from vservo.servo.se3 import pose_from_rotvec
from vservo.servo.target import Board

REPO = Path(__file__).resolve().parents[1]
BOARD_FILE = REPO / "config" / "board_2x2.yaml"


def test_the_rendered_board_puts_every_marker_at_its_true_place_and_size(tmp_path: Path, capsys) -> None:
    out = tmp_path / "board.png"
    assert main(["target", "render", "--board", str(BOARD_FILE), "--dpi", "300", "--out", str(out),
                 "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    data = out.read_bytes()
    at = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[at + 4: at + 13])
    assert unit == 1 and ppm_x == ppm_y == round(300 / 0.0254)
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    board, family, _ = load_board(BOARD_FILE)
    sheet = render_board(board, family, 300.0)
    assert np.array_equal(image, sheet.image)
    h, w = image.shape
    assert info["pixels"] == [w, h]
    camera = PinholeCamera(1000.0, 1000.0, w / 2, h / 2, w, h)
    found = ArucoTagDetector(family, compute_pose=False).detect(Frame(image, 0.0, 0, camera))
    assert sorted(t.tag_id for t in found.tags) == board.ids
    # independently of the sheet's own mapping: marker 0's top-left corner lies one margin (2 cells,
    # 11.25 mm) right of and below the sheet's top-left edge, pixel-centre convention (edge at -0.5)
    edge_px = 2 * 0.045 / 8 * sheet.px_per_m - 0.5
    assert np.allclose(found.find(0).corners[0], [edge_px, edge_px], atol=0.3)
    centre_mm = [w / sheet.px_per_m * 500, h / sheet.px_per_m * 500]  # the board is centred on T
    assert np.allclose(info["origin_mm_from_top_left"], centre_mm, atol=25.4 / 300)
    for tag in found.tags:
        k = board.index(tag.tag_id)
        expected = sheet.to_px(board.marker_corners_T(k))
        assert np.max(np.linalg.norm(tag.corners - expected, axis=1)) < 0.3
        side_m = np.linalg.norm(tag.corners[1] - tag.corners[0]) / sheet.px_per_m
        assert abs(side_m - board.sizes_m[k]) < 0.1e-3  # true scale: within 0.1 mm


def test_markers_turned_in_the_board_plane_are_drawn_where_their_poses_say() -> None:
    board = Board([5, 7], [0.04, 0.03], [pose_from_rotvec([0, 0, 0], np.deg2rad([0, 0, 30])),
                                         pose_from_rotvec([0.06, 0.01, 0], np.deg2rad([0, 0, -100]))])
    sheet = render_board(board, "aruco_5x5_50", 300.0)
    h, w = sheet.image.shape
    camera = PinholeCamera(1000.0, 1000.0, w / 2, h / 2, w, h)
    found = ArucoTagDetector("aruco_5x5_50", compute_pose=False).detect(Frame(sheet.image, 0.0, 0, camera))
    assert sorted(t.tag_id for t in found.tags) == [5, 7]
    for tag in found.tags:  # corner 0 is the marker's own top-left, wherever it is turned to
        expected = sheet.to_px(board.marker_corners_T(board.index(tag.tag_id)))
        assert np.max(np.linalg.norm(tag.corners - expected, axis=1)) < 0.3


def test_the_pdf_page_is_the_sheets_true_size_and_a_tilted_board_is_refused(tmp_path: Path, capsys):
    out = tmp_path / "board.pdf"
    assert main(["target", "render", "--board", str(BOARD_FILE), "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    box = re.search(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", out.read_bytes())
    w_mm, h_mm = (float(v) / 72 * 25.4 for v in box.groups())
    assert abs(w_mm - info["size_mm"][0]) < 0.01 and abs(h_mm - info["size_mm"][1]) < 0.01
    # markers 45 mm + 10 mm gap, 2 cells (11.25 mm) margins: 122.5 mm wide, to one pixel at 300 dpi
    assert abs(w_mm - (2 * 45 + 10 + 2 * 11.25)) < 25.4 / 300
    tilted = tmp_path / "tilted.yaml"
    tilted.write_text("markers:\n  - {id: 1, size_m: 0.05}\n"
                      "  - {id: 2, size_m: 0.05, X_TM: {translation_m: [0.1, 0, 0], "
                      "rotation_uthetadeg: [0, 30, 0]}}\n")
    assert main(["target", "render", "--board", str(tilted), "--out", str(out)]) == 2
    assert "marker id 2 is not in the board's z = 0 plane" in capsys.readouterr().err
