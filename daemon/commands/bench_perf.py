"""`vservo bench perf`: per-stage median and p99 (µs) of the control step and its neighbours, each as a
ratio to a plain-numpy IBVS step timed in the same run (bench/perf.py)."""

from __future__ import annotations

import argparse
import json

from vservo.daemon.overrides import add_set_argument
from vservo.servo.errors import InputError

DEFAULT_HOST = "127.0.0.78"


def register(bench_sub: argparse._SubParsersAction) -> None:
    p = bench_sub.add_parser(
        "perf", help="time every stage of a control tick against a plain-numpy IBVS step",
        description="Median and p99 in µs per stage: every law's step, the safety filter, the pose choice, "
                    "the pipeline tick without detection, tag detection full-frame and with ROI tracking "
                    "at 640x480 and 1280x800 on rendered frames (with the corner error against the ground "
                    "truth), the planner's stages when there is a planner, and the frame-capture to speedL "
                    "latency in the simulated cell (UR emulator + rendered camera; skipped with a note when "
                    "it cannot start). Each with its ratio to a plain-numpy IBVS step timed in the same "
                    "run, interleaved call by call.")
    p.add_argument("--json", action="store_true",
                   help='print a JSON list of {"stage", "median_us", "p99_us", "ratio_to_numpy_ibvs", ...}')
    p.add_argument("--calls", type=int, default=2000, help="timed calls per stage (default 2000)")
    p.add_argument("--frames", type=int, default=30, help="rendered frames per detection size (default 30)")
    p.add_argument("--stage", default=None, metavar="PREFIX",
                   help="only the stages whose name starts with PREFIX (law, safety, detect, e2e, …)")
    p.add_argument("--no-cell", action="store_true", help="skip the simulated cell (no emulator started)")
    p.add_argument("--cell-seconds", type=float, default=6.0, help="simulated cell run length (default 6 s)")
    p.add_argument("--host", default=DEFAULT_HOST, help=f"emulator address (default {DEFAULT_HOST})")
    add_set_argument(p)
    p.set_defaults(func=run_perf)


def run_perf(args: argparse.Namespace) -> int:
    from vservo.bench.perf import run

    if args.calls < 10 or args.frames < 2 or not args.cell_seconds > 0:
        raise InputError("--calls must be at least 10, --frames at least 2, --cell-seconds positive")
    if not args.host.startswith("127."):
        raise InputError(f"--host {args.host}: the emulator runs on a loopback address only")
    results = run(calls=args.calls, frames=args.frames, cell=not args.no_cell, host=args.host,
                  cell_seconds=args.cell_seconds, cell_overrides=args.overrides, only=args.stage)
    if args.json:
        print(json.dumps([r.to_json() for r in results], indent=1), flush=True)
        return 0
    print(f"{'stage':34s} {'median µs':>10s} {'p99 µs':>10s} {'× numpy IBVS':>13s}  notes")
    for r in results:
        def fmt(v: float | None, spec: str) -> str:
            return format(v, spec) if v is not None else "-".rjust(int(spec.split(".")[0]))

        notes = " ".join(f"{k}={v}" for k, v in r.extra.items())
        print(f"{r.stage:34s} {fmt(r.median_us, '10.1f')} {fmt(r.p99_us, '10.1f')} "
              f"{fmt(r.ratio_to_numpy_ibvs, '13.2f')}  {notes}", flush=True)
    return 0
