"""Time of a board's load-time checks (daemon/board_config.py BoardConfig.problems: ids, then overlaps in
O(n log n), servo/target.py Board.overlapping) for square grids of 10x10 up to 100x100 markers, with gaps
(no candidate pairs), touching (the 8-neighbours are candidates) and overlapping; and of printing the
largest valid grid (48x48 of 36h10) at 300 dpi (drivers/board_print.py render_board).

    .venv/bin/python bench/bench_board_check.py [--sizes 10 30 48 100]
"""

from __future__ import annotations

import argparse
import time

from vservo.daemon.board_config import BoardConfig, GridConfig
from vservo.drivers.board_print import render_board
from vservo.servo.target import Board


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 48, 100])
    args = p.parse_args()
    print(f"{'grid':>8s} {'markers':>7s} {'gap mm':>7s} {'overlapping() s':>15s} {'result':>12s}")
    for n in args.sizes:
        for gap in (0.002, 0.0, -0.001):
            board = Board.grid(n, n, 0.01, gap)
            t0 = time.perf_counter()
            result, elapsed = board.overlapping(), time.perf_counter() - t0
            print(f"{n:>4d}x{n:<3d} {n * n:7d} {gap * 1000:7.1f} {elapsed:15.3f} {result!s:>12s}")
    for n, family in ((48, "36h10"), (100, "36h11")):
        config = BoardConfig(grid=GridConfig(rows=n, cols=n, marker_size_m=0.01, gap_m=0.002), family=family)
        t0 = time.perf_counter()
        errors = list(config.problems())
        print(f"BoardConfig.problems {n}x{n} {family}: {time.perf_counter() - t0:.3f} s, {errors or 'valid'}")
    t0 = time.perf_counter()
    sheet = render_board(Board.grid(48, 48, 0.01, 0.002), "36h10", 300.0)
    print(f"render_board 48x48 36h10 at 300 dpi: {time.perf_counter() - t0:.3f} s, {sheet.image.shape} px")


if __name__ == "__main__":
    main()
