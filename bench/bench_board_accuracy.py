"""Pose error of a 2x2 board against one tag of the same marker size at the same distance, on rendered
frames with sensor noise (sim_backends/harness/board_accuracy.py), median over the views.

    .venv/bin/python bench/bench_board_accuracy.py [--frames 40] [--distance 0.5] [--noise 3]
"""

from __future__ import annotations

import argparse

from vservo.sim_backends.harness.board_accuracy import compare


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--distance", type=float, default=0.5, help="m along the optical axis")
    p.add_argument("--noise", type=float, default=3.0, help="Gaussian sensor noise, grey levels")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    rows = compare(args.frames, args.distance, noise_std=args.noise, seed=args.seed)
    print(f"{'target':10s} {'frames':>6s} {'median |dp| mm':>15s} {'median angle deg':>17s}")
    for r in rows:
        print(f"{r.target:10s} {r.frames:6d} {r.median_translation_mm:15.3f} {r.median_rotation_deg:17.3f}")
    tag, board = rows
    print(f"board / tag: translation {tag.median_translation_mm / board.median_translation_mm:.2f}x, "
          f"rotation {tag.median_rotation_deg / board.median_rotation_deg:.2f}x smaller")


if __name__ == "__main__":
    main()
