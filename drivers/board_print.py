"""A printable board: its markers drawn at true scale on a white sheet, a PNG with its resolution in the
file, for `vservo target render` (the PDF page is drivers/board_page.py).

Each marker is drawn by drivers/tag_conventions.py `marker_image` (the one drawing, so the printed
corner order is the one the detector reports) and placed by the affine map of its pixels onto the sheet:
marker pixel centres (a, b) -> M (x right, y up) -> T through X_TM -> sheet pixels (u right, v down, the
pixel-centre convention). Markers must lie in T's z = 0 plane, facing +z (one sheet of paper)."""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vservo.drivers.tag_conventions import marker_cells, marker_image
from vservo.servo.errors import InputError
from vservo.servo.target import Board

Array = NDArray[np.float64]
M_PER_INCH = 0.0254
MAX_MARGIN_M = 1.0


@dataclass
class Sheet:
    image: NDArray[np.uint8]  # grey, top row first
    dpi: float
    origin_px: tuple[float, float]  # where T's origin lies on the sheet (pixel-centre convention)

    @property
    def px_per_m(self) -> float:
        return self.dpi / M_PER_INCH

    def size_m(self) -> tuple[float, float]:
        h, w = self.image.shape
        return w / self.px_per_m, h / self.px_per_m

    def to_px(self, p_T: Array) -> Array:
        """Sheet pixels (pixel-centre convention) of points of T's z = 0 plane."""
        p = np.asarray(p_T, dtype=float)[..., :2]
        return np.stack([self.origin_px[0] + p[..., 0] * self.px_per_m,
                         self.origin_px[1] - p[..., 1] * self.px_per_m], axis=-1)


def check_flat(board: Board) -> None:
    """Refuses a board whose markers are not all in T's z = 0 plane facing +z (one sheet of paper)."""
    for k, X in enumerate(board.X_TM):
        if abs(X[2, 3]) > 1e-9 or X[2, 2] < 1 - 1e-9:
            raise InputError(f"target render: marker id {board.ids[k]} is not in the board's z = 0 plane "
                             "facing +z; only a flat board prints on one sheet")


def sheet_box(board: Board, family: str, margin_m: float | None = None) -> tuple[Array, Array]:
    """(lower-left, upper-right) corners in T's x, y (m) of the sheet: the markers and a white margin
    around them (default: two cells of the smallest marker, the quiet zone detectors need)."""
    if margin_m is not None and not 0 <= margin_m <= MAX_MARGIN_M:  # a negative one crops the markers
        raise InputError(f"target render: the margin must be within 0..{MAX_MARGIN_M * 1000:g} mm, got "
                         f"{margin_m * 1000:g} mm")
    check_flat(board)
    margin = 2 * min(board.sizes_m) / marker_cells(family) if margin_m is None else float(margin_m)
    p = board.corners_T()[:, :2]
    return p.min(axis=0) - margin, p.max(axis=0) + margin


def render_board(board: Board, family: str, dpi: float = 300.0, margin_m: float | None = None) -> Sheet:
    """The board on a white sheet at `dpi`, with a white margin of `margin_m` (0 .. MAX_MARGIN_M; default:
    two cells of the smallest marker, the quiet zone detectors need) around the markers."""
    if not 50 <= dpi <= 2400:
        raise InputError(f"target render: dpi must be within 50..2400, got {dpi:g}")
    cells = marker_cells(family)
    s = dpi / M_PER_INCH
    lo, hi = sheet_box(board, family, margin_m)
    width, height = (int(np.ceil((hi[0] - lo[0]) * s)), int(np.ceil((hi[1] - lo[1]) * s)))
    if width * height > 20000 * 20000:
        raise InputError(f"target render: {width}x{height} px is too large; lower the dpi")
    # sheet pixel u of T's x: pixel 0 spans [lo_x, lo_x + 1/s), its centre at u = 0
    origin = (-lo[0] * s - 0.5, hi[1] * s - 0.5)
    sheet = np.full((height, width), 255, dtype=np.uint8)
    for k, tag_id in enumerate(board.ids):
        size = board.sizes_m[k]
        cell_px = max(4, int(np.ceil(size / cells * s)) * 2)  # drawn finer than the sheet, then resampled
        drawn = marker_image(family, tag_id, cell_px)
        n = drawn.shape[0]
        R, t = board.X_TM[k][:2, :2], board.X_TM[k][:2, 3]
        # marker pixel (a, b) -> M: x = ((a + 0.5)/n − 0.5)·size, y = (0.5 − (b + 0.5)/n)·size
        A_M = np.array([[size / n, 0.0, (0.5 / n - 0.5) * size], [0.0, -size / n, (0.5 - 0.5 / n) * size]])
        A_T = np.hstack([R @ A_M[:, :2], (R @ A_M[:, 2] + t)[:, None]])
        A_px = np.array([[s, 0.0], [0.0, -s]]) @ A_T + np.array([[0, 0, origin[0]], [0, 0, origin[1]]])
        # warped into the window of the sheet it covers only (the whole sheet per marker is O(n²))
        ends = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]]) @ A_px[:, :2].T
        ends += A_px[:, 2]  # the marker image's outer edges on the sheet, one pixel more each way
        u0, v0 = np.clip(np.floor(ends.min(axis=0)).astype(int) - 1, 0, [width, height])
        u1, v1 = np.clip(np.ceil(ends.max(axis=0)).astype(int) + 2, 0, [width, height])
        window = A_px - np.array([[0, 0, u0], [0, 0, v0]])
        placed = cv2.warpAffine(drawn, window, (int(u1 - u0), int(v1 - v0)), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=255)
        np.minimum(sheet[v0:v1, u0:u1], placed, out=sheet[v0:v1, u0:u1])
    return Sheet(sheet, float(dpi), origin)


def png_bytes(sheet: Sheet) -> bytes:
    """PNG of the sheet with a pHYs chunk (pixels per metre), so that printing it at 100 % gives the
    true size."""
    ok, png = cv2.imencode(".png", sheet.image)
    if not ok:
        raise InputError("target render: PNG encoding failed")
    data = png.tobytes()
    ppm = round(sheet.px_per_m)
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    return data[:33] + chunk + data[33:]  # after the 8-byte signature and the 25-byte IHDR chunk
