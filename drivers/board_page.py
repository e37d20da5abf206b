"""A printable page of a board for `vservo target render --out F.pdf`: an A4 or Letter vector PDF drawn
with matplotlib (the plots extra), each marker's black cells filled rectangles at true scale (no raster),
with T's axes, a caption and a 100 mm scale bar to check the printer's scale.

Page frame P: millimetres from the page's bottom-left corner, x right, y up (an axes covering the page,
one data unit a millimetre). A point of T's z = 0 plane lands at p_P = o_P + 1000 · p_T (m -> mm): T faces
out of the page, x right, y up (servo/target.py's tag frame). A marker's cell (a, b) (column a from the
left, row b from the top, of `tag_conventions.marker_image`, the one drawing of a marker) spans
x ∈ [a/n − 1/2, (a+1)/n − 1/2]·size, y ∈ [1/2 − (b+1)/n, 1/2 − b/n]·size in its frame M, placed by X_TM."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.drivers.board_print import sheet_box
from vservo.drivers.tag_conventions import marker_image
from vservo.servo.errors import InputError, needs_extra
from vservo.servo.target import Board

Array = NDArray[np.float64]

PAPERS_MM = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}  # ISO 216; ANSI 8.5 x 11 in
PAPER_NAMES = {"a4": "A4", "letter": "Letter"}
EDGE_MM = 10.0  # kept clear: most printers cannot print the page's outer 4-6 mm
AXIS_MM = 18.0  # beside the board: T's x arrow (right) and y arrow (above)
FOOT_MM = 58.0  # below the board: the caption and the scale bar
SCALE_BAR_MM = 100.0
FONT_PT = 8.5
LINE_MM = 4.6  # caption line spacing at FONT_PT


@dataclass
class Page:
    paper: str
    size_mm: tuple[float, float]
    origin_mm: tuple[float, float]  # T's origin in P (from the page's bottom-left corner)
    pdf: bytes

    @property
    def origin_mm_from_top_left(self) -> tuple[float, float]:
        return self.origin_mm[0], self.size_mm[1] - self.origin_mm[1]


def _black_runs(family: str, tag_id: int) -> list[tuple[int, int, int]]:
    """(row b, first column, end column) of each run of black cells of the marker, row by row."""
    cells = marker_image(family, tag_id, 1) < 128
    runs = []
    for b, row in enumerate(cells):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(np.int8), [0]])))
        runs += [(b, int(a0), int(a1)) for a0, a1 in zip(edges[::2], edges[1::2], strict=True)]
    return runs


def marker_rectangles_P(board: Board, family: str, k: int, o_P: Array) -> Array:
    """(R, 4, 2) page corners (mm) of the black rectangles of the board's k-th marker: one per run of
    black cells in a row."""
    size, n = board.sizes_m[k], marker_image(family, board.ids[k], 1).shape[0]
    runs = np.array(_black_runs(family, board.ids[k]), dtype=float).reshape(-1, 3)
    b, a0, a1 = runs[:, 0], runs[:, 1], runs[:, 2]
    x0, x1 = (a0 / n - 0.5) * size, (a1 / n - 0.5) * size
    y_top, y_bottom = (0.5 - b / n) * size, (0.5 - (b + 1) / n) * size
    corners_M = np.stack([np.stack([x0, y_top], -1), np.stack([x1, y_top], -1),
                          np.stack([x1, y_bottom], -1), np.stack([x0, y_bottom], -1)], axis=1)
    X = board.X_TM[k]
    p_T = corners_M @ X[:2, :2].T + X[:2, 3]
    return o_P + 1000.0 * p_T


def _layout(board: Board, family: str, paper: str, margin_m: float | None) -> tuple[Array, Array, Array]:
    """(o_P, box lower-left, box upper-right) in P, mm: the board's sheet box (markers and quiet margin,
    and T's origin) centred across the page, below the room for the y arrow."""
    if paper not in PAPERS_MM:
        raise InputError(f"target render: --paper {paper}: not one of {', '.join(PAPERS_MM)}")
    W, H = PAPERS_MM[paper]
    lo, hi = sheet_box(board, family, margin_m)
    lo, hi = np.minimum(lo, 0.0) * 1000.0, np.maximum(hi, 0.0) * 1000.0  # mm in T, T's origin included
    need = hi - lo
    room = np.array([W - 2 * EDGE_MM - 2 * AXIS_MM, H - 2 * EDGE_MM - AXIS_MM - FOOT_MM])
    if np.any(need > room + 1e-9):
        raise InputError(f"target render: the board needs {need[0]:.1f} x {need[1]:.1f} mm with its margin; "
                         f"the {PAPER_NAMES[paper]} page ({W:g} x {H:g} mm) leaves {room[0]:.1f} x "
                         f"{room[1]:.1f} mm for it beside the axes, caption and scale bar (use smaller "
                         "markers, another --paper, or PNG output, which is the board's own size)")
    box_lo = np.array([(W - need[0]) / 2, H - EDGE_MM - AXIS_MM - need[1]])
    return box_lo - lo, box_lo, box_lo + need


def _ids_text(board: Board) -> str:
    ids = ", ".join(map(str, board.ids[:24])) + (", …" if len(board) > 24 else "")
    return f"id {ids}" if len(board) == 1 else f"ids {ids}"


def _sizes_text(board: Board) -> str:
    sizes = sorted(set(board.sizes_m))
    if len(sizes) == 1:
        return f"marker size {sizes[0] * 1000:.1f} mm (outer black edge)"
    return "marker sizes " + ", ".join(f"{s * 1000:.1f}" for s in sizes) + " mm (outer black edges)"


def _origin_lines(board: Board, origin_top_left: tuple[float, float]) -> list[str]:
    at = [board.ids[k] for k, X in enumerate(board.X_TM) if np.allclose(X[:2, 3], 0.0, atol=1e-9)]
    where = f" (the centre of marker {at[0]})" if at else ""
    x, y = origin_top_left
    return [f"target frame T: origin where the x and y lines cross{where},",
            f"{x:.1f} mm from the page's left edge and {y:.1f} mm from its top; x right, y up, z out of the "
            "page"]


def render_page_pdf(board: Board, family: str, paper: str = "a4", margin_m: float | None = None) -> Page:
    """The board on a page of `paper` (PAPERS_MM) as a one-page vector PDF."""
    o_P, box_lo, box_hi = _layout(board, family, paper, margin_m)
    with needs_extra("plotting"):  # the one message of the plots extra
        from matplotlib import rc_context
        from matplotlib.figure import Figure
        from matplotlib.patches import PathPatch, Polygon, Rectangle
        from matplotlib.path import Path as MplPath

    W, H = PAPERS_MM[paper]
    with rc_context({"font.size": FONT_PT}):
        fig = Figure(figsize=(W / 25.4, H / 25.4))
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_xlim(0.0, W)
        ax.set_ylim(0.0, H)
        ax.set_axis_off()
        for k in range(len(board)):  # one filled path per marker: no seams between its rectangles
            rects = marker_rectangles_P(board, family, k, o_P)
            verts = np.concatenate([np.vstack([r, r[:1]]) for r in rects])
            codes = np.tile([MplPath.MOVETO, *[MplPath.LINETO] * 3, MplPath.CLOSEPOLY], len(rects))
            ax.add_patch(PathPatch(MplPath(verts, codes), facecolor="black", edgecolor="none", lw=0))
        _draw_axes(ax, Polygon, o_P, box_lo, box_hi)
        origin_tl = (float(o_P[0]), float(H - o_P[1]))
        lines = [f"{family}, {len(board)} marker{'s' if len(board) > 1 else ''}; {_sizes_text(board)}",
                 _ids_text(board), *_origin_lines(board, origin_tl),
                 f"print at 100 % (actual size, no fit to page) on {PAPER_NAMES[paper]}; the bar below must "
                 f"measure {SCALE_BAR_MM:g} mm"]
        y = box_lo[1] - 11.0
        for text in lines:
            ax.text(W / 2, y, text, ha="center", va="top")
            y -= LINE_MM
        _draw_scale_bar(ax, Rectangle, W / 2 - SCALE_BAR_MM / 2, y - 6.0)
        buf = io.BytesIO()
        fig.savefig(buf, format="pdf", metadata={"Creator": "vservo target render", "CreationDate": None})
    return Page(paper, (W, H), (float(o_P[0]), float(o_P[1])), buf.getvalue())


def _draw_axes(ax, Polygon, o_P: Array, box_lo: Array, box_hi: Array) -> None:
    """T's x and y axes outside the sheet box (never over a marker or its quiet zone): each axis line from
    a stub on one side of the box to an arrow on the other, on the page's line through T's origin."""
    ox, oy = o_P
    gap, stub, arrow, head = 2.0, 6.0, AXIS_MM - 6.0, 2.2
    kw = {"color": "black", "lw": 0.6}
    ax.plot([box_lo[0] - gap - stub, box_lo[0] - gap], [oy, oy], **kw)
    ax.plot([ox, ox], [box_lo[1] - gap - stub, box_lo[1] - gap], **kw)
    x_end, y_end = box_hi[0] + gap + arrow, box_hi[1] + gap + arrow
    ax.plot([box_hi[0] + gap, x_end], [oy, oy], **kw)
    ax.plot([ox, ox], [box_hi[1] + gap, y_end], **kw)
    h = head / 2
    for tip in ([[x_end + head, oy], [x_end - h, oy + h], [x_end - h, oy - h]],
                [[ox, y_end + head], [ox - h, y_end - h], [ox + h, y_end - h]]):
        ax.add_patch(Polygon(tip, closed=True, facecolor="black", edgecolor="none"))
    ax.text(x_end + head + 1.0, oy, "x", ha="left", va="center")
    ax.text(ox + 1.5, y_end + head, "y", ha="left", va="top")


def _draw_scale_bar(ax, Rectangle, x0: float, y0: float) -> None:
    """A solid bar SCALE_BAR_MM long and 2.5 mm high with its top at y0, 10 mm ticks below it (apart from
    it), labelled 0, 50 and 100 mm."""
    ax.add_patch(Rectangle((x0, y0 - 2.5), SCALE_BAR_MM, 2.5, facecolor="black", edgecolor="none"))
    for i in range(11):
        x = x0 + i * SCALE_BAR_MM / 10
        tall = 2.4 if i % 5 == 0 else 1.4
        ax.add_patch(Rectangle((x - 0.15, y0 - 3.3 - tall), 0.3, tall, facecolor="black", edgecolor="none"))
    for i, label in ((0, "0"), (5, "50"), (10, f"{SCALE_BAR_MM:g} mm")):
        ax.text(x0 + i * SCALE_BAR_MM / 10, y0 - 6.4, label, ha="center", va="top")
