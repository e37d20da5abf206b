"""`vservo target render`: a printable target (a board file, the config's target, or one tag) at true
scale, as PNG (the board's own size, its resolution stored in the file; drivers/board_print.py) or a
vector PDF on A4 or Letter with T's axes, a caption and a scale bar (drivers/board_page.py)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from vservo.daemon.overrides import add_set_argument
from vservo.servo.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("target", help="target tooling: a printable board or tag",
                       description="`render` draws the target at true scale for printing.")
    tsub = p.add_subparsers(dest="target_command", metavar="SUBCOMMAND", required=True)
    r = tsub.add_parser("render", help="write a printable PNG or PDF of a board or a tag at true scale",
                        description="Draw a board file (--board), the target of a cell config (--config), or "
                                    "one tag (--family/--tag-id/--tag-size-mm): a PNG of the board's size at "
                                    "--dpi, or a vector PDF page (--paper) with the target frame's axes, a "
                                    "caption and a 100 mm scale bar. Print at 100 % (no fit-to-page) and "
                                    "measure the bar to check.")
    src = r.add_mutually_exclusive_group()
    src.add_argument("--board", metavar="FILE", help="a board file (as target.board)")
    src.add_argument("--config", metavar="FILE", help="a cell config: its target.board, or its one tag")
    add_set_argument(r)
    r.add_argument("--family", default="36h11", help="tag family / dictionary for --board files without "
                   "one, and for one tag (36h11)")
    r.add_argument("--tag-id", type=int, default=0, help="one tag: its id (0)")
    r.add_argument("--tag-size-mm", type=float, default=100.0, help="one tag: its black border's size (100)")
    r.add_argument("--dpi", type=float, default=300.0, help="PNG: print resolution (300)")
    r.add_argument("--paper", choices=("a4", "letter"), default=None, help="PDF: the page (a4)")
    r.add_argument("--margin-mm", type=float, default=None, help="white margin (default 2 cells)")
    r.add_argument("--out", required=True, help="output file: .png or .pdf")
    r.add_argument("--json", action="store_true", help="print the sheet's (or page's) size and T's origin "
                   "as JSON")
    r.set_defaults(func=render)


def _target(args: argparse.Namespace):
    import numpy as np

    from vservo.servo.target import Board

    if args.board:
        from vservo.daemon.board_config import DETECTOR_FAMILIES, family_refusal, load_board

        if args.family not in DETECTOR_FAMILIES:
            raise InputError(f"target render: --family: {family_refusal(args.family)}")
        board, family, _ = load_board(args.board, args.family)
        return board, family
    if args.config:
        from vservo.daemon.app.cell import target_board
        from vservo.daemon.config import load_config

        config = load_config(args.config, args.overrides)
        t = config.target
        board = target_board(config) or Board([t.tag_id], [t.tag_size_m], [np.eye(4)])
        return board, t.marker_family
    from vservo.daemon.board_config import DETECTOR_FAMILIES, family_refusal
    from vservo.drivers.tag_conventions import dictionary_size

    if args.family not in DETECTOR_FAMILIES:
        raise InputError(f"target render: --family: {family_refusal(args.family)}")
    if not 0 <= args.tag_id < dictionary_size(args.family) or not 0 < args.tag_size_mm <= 2000:
        raise InputError(f"target render: --tag-id must be within 0..{dictionary_size(args.family) - 1} and "
                         "--tag-size-mm within 0..2000")
    return Board([args.tag_id], [args.tag_size_mm / 1000.0], [np.eye(4)]), args.family


def render(args: argparse.Namespace) -> int:
    out = Path(args.out)
    kind = out.suffix.lower()
    if kind not in (".png", ".pdf"):
        raise InputError(f"--out {out}: give a .png or .pdf file")
    if kind == ".png" and args.paper is not None:
        raise InputError("target render: --paper is for PDF output (a PNG is the board's own size)")
    board, family = _target(args)
    margin = None if args.margin_mm is None else args.margin_mm / 1000
    if kind == ".pdf":
        from vservo.drivers.board_page import render_page_pdf

        page = render_page_pdf(board, family, args.paper or "a4", margin)
        data, size_mm, origin_mm = page.pdf, page.size_mm, page.origin_mm_from_top_left
        extra = {"paper": page.paper}
        what = f"a {page.paper.upper() if page.paper == 'a4' else 'Letter'} page, vector"
    else:
        from vservo.drivers.board_print import png_bytes, render_board

        sheet = render_board(board, family, args.dpi, margin)
        w, h = sheet.size_m()
        data, size_mm = png_bytes(sheet), (w * 1000, h * 1000)
        origin_mm = tuple((c + 0.5) / sheet.px_per_m * 1000 for c in sheet.origin_px)
        extra = {"dpi": args.dpi, "pixels": list(sheet.image.shape[::-1])}
        what = f"{size_mm[0]:.1f} x {size_mm[1]:.1f} mm at {args.dpi:g} dpi"
    try:
        out.write_bytes(data)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write ({exc.strerror})") from None
    origin = [round(v, 3) for v in origin_mm]
    info = {"out": str(out), "family": family, "markers": len(board), **extra,
            "size_mm": [round(v, 3) for v in size_mm], "origin_mm_from_top_left": origin}
    if args.json:
        print(json.dumps(info))
    else:
        print(f"vservo target render: {out} ({len(board)} {family} markers, {what}; the target frame's "
              f"origin is {origin[0]:.1f} mm right of and {origin[1]:.1f} mm below the top-left corner)")
    return 0
