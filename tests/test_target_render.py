"""Issue 15 item 5, issue 24 item 8: `vservo target render` draws a board at true scale: the real detector
finds every marker in the PNG where the board puts it (to 0.3 px at 300 dpi), the PNG says its resolution;
the PDF is a vector A4 or Letter page whose print (poppler's raster) decodes at true scale against its
own 100 mm scale bar."""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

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


def test_a_tilted_board_is_refused(tmp_path: Path, capsys) -> None:
    tilted = tmp_path / "tilted.yaml"
    tilted.write_text("markers:\n  - {id: 1, size_m: 0.05}\n"
                      "  - {id: 2, size_m: 0.05, X_TM: {translation_m: [0.1, 0, 0], "
                      "rotation_uthetadeg: [0, 30, 0]}}\n")
    for out in ("board.pdf", "board.png"):
        assert main(["target", "render", "--board", str(tilted), "--out", str(tmp_path / out)]) == 2
        assert "marker id 2 is not in the board's z = 0 plane" in capsys.readouterr().err


# -- the vector PDF page ---------------------------------------------------------------------------

PAGE_PT = {"a4": (595.28, 841.89), "letter": (612.0, 792.0)}  # ISO 216 A4, ANSI Letter, in 1/72 in


def _page_content(pdf: bytes) -> bytes:
    """The page's content stream, inflated."""
    n = int(re.search(rb"/Contents (\d+) 0 R", pdf)[1])
    body = re.search(rb"\n%d 0 obj\n(.*?)endobj" % n, pdf, re.S)[1]
    return zlib.decompress(re.search(rb"stream\r?\n(.*?)\r?\nendstream", body, re.S)[1])


def _raster(pdf_path: Path, dpi: int) -> np.ndarray:
    """The page as poppler's pdftoppm rasterizes it (grey, `dpi`), an independent reader of the PDF."""
    assert shutil.which("pdftoppm"), "pdftoppm is missing: run `make setup` (it installs poppler-utils)"
    subprocess.run(["pdftoppm", "-r", str(dpi), "-gray", str(pdf_path), str(pdf_path.with_suffix(""))],
                   check=True, timeout=60)
    return cv2.imread(str(pdf_path.with_suffix("")) + "-1.pgm", cv2.IMREAD_GRAYSCALE)


def _scale_bar_px(image: np.ndarray, dpi: int) -> float:
    """The length in pixels of the page's scale bar: the one dark blob far longer than it is high."""
    _, _, stats, _ = cv2.connectedComponentsWithStats((image < 128).astype(np.uint8))
    bars = [s for s in stats[1:] if s[cv2.CC_STAT_WIDTH] > 20 * s[cv2.CC_STAT_HEIGHT]
            and s[cv2.CC_STAT_WIDTH] > 50 / 25.4 * dpi]
    assert len(bars) == 1, bars
    return float(bars[0][cv2.CC_STAT_WIDTH])


def _black_runs(family_dict: int, tag_id: int) -> int:
    """Runs of black cells, row by row, of OpenCV's own drawing of the marker (one cell a pixel)."""
    d = cv2.aruco.getPredefinedDictionary(family_dict)
    cells = cv2.aruco.generateImageMarker(d, tag_id, d.markerSize + 2, borderBits=1) < 128
    starts = [np.count_nonzero(np.diff(np.concatenate([[0], row.astype(int), [0]])) == 1) for row in cells]
    return int(sum(starts))


@pytest.mark.parametrize("paper", ["a4", "letter"])
def test_the_pdf_is_a_vector_page_whose_print_decodes_at_true_scale(tmp_path: Path, capsys, paper) -> None:
    """Printed at 200 dpi by poppler: the detector decodes the tag's id, and its side measured against the
    page's 100 mm scale bar is the tag's 60 mm, to 0.25 mm (2 px at 200 dpi: the bar's and the tag's ends
    are each found to about half a pixel)."""
    out = tmp_path / "tag.pdf"
    assert main(["target", "render", "--family", "36h11", "--tag-id", "7", "--tag-size-mm", "60", "--paper",
                 paper, "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    pdf = out.read_bytes()
    box = [float(v) for v in re.search(rb"/MediaBox \[ ?0 0 ([\d.]+) ([\d.]+) ?\]", pdf).groups()]
    assert np.allclose(box, PAGE_PT[paper], atol=0.01)
    assert info["size_mm"] == pytest.approx([v / 72 * 25.4 for v in box], abs=0.01)
    # vector: no image anywhere, and the marker's black cells are filled paths (one per run of cells)
    content = _page_content(pdf)
    assert b"/Subtype /Image" not in pdf and b" Do" not in content and b"BI" not in content.split()
    assert content.count(b" m\n") >= _black_runs(cv2.aruco.DICT_APRILTAG_36h11, 7)
    dpi = 200
    image = _raster(out, dpi)
    assert image.shape == (round(box[1] / 72 * dpi), round(box[0] / 72 * dpi))
    h, w = image.shape
    found = ArucoTagDetector("36h11", compute_pose=False).detect(
        Frame(image, 0.0, 0, PinholeCamera(1000.0, 1000.0, w / 2, h / 2, w, h)))
    assert [t.tag_id for t in found.tags] == [7]
    corners = found.tags[0].corners
    side_px = np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1))
    bar_px = _scale_bar_px(image, dpi)
    assert abs(bar_px - 100 / 25.4 * dpi) < 1.5  # the page itself is at scale
    assert abs(side_px / bar_px * 100 - 60.0) < 0.25
    # the tag's centre (T's origin) is where the command says, from the page's top-left corner
    centre_mm = (corners.mean(axis=0) + 0.5) / dpi * 25.4
    assert np.allclose(centre_mm, info["origin_mm_from_top_left"], atol=25.4 / dpi)


def test_a_board_page_decodes_every_marker_and_a_board_too_large_is_refused(tmp_path: Path, capsys) -> None:
    out = tmp_path / "board.pdf"
    assert main(["target", "render", "--board", str(BOARD_FILE), "--out", str(out)]) == 0
    assert "vector" in capsys.readouterr().out
    image = _raster(out, 150)
    h, w = image.shape
    found = ArucoTagDetector("36h11", compute_pose=False).detect(
        Frame(image, 0.0, 0, PinholeCamera(1000.0, 1000.0, w / 2, h / 2, w, h)))
    assert sorted(t.tag_id for t in found.tags) == [0, 1, 2, 3]
    assert main(["target", "render", "--tag-size-mm", "200", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        "vservo: error: target render: the board needs 300.0 x 300.0 mm with its margin; the A4 page (210 x "
        "297 mm) leaves 154.0 x 201.0 mm for it beside the axes, caption and scale bar (use smaller markers, "
        "another --paper, or PNG output, which is the board's own size)")
    assert main(["target", "render", "--paper", "letter", "--out", str(tmp_path / "t.png")]) == 2
    assert "--paper is for PDF output" in capsys.readouterr().err
