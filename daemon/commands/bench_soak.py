"""`vservo bench soak`: random goals on the simulated cell for N minutes (sim_backends/harness/soak.py):
limit violations, faults, memory growth and loop-time percentiles."""

from __future__ import annotations

import argparse
import json

from vservo.daemon.commands.bench_faults import sim_cell_arguments, sim_cell_config
from vservo.servo.errors import InputError

DEFAULT_HOST = "127.0.0.76"


def register(bench_sub: argparse._SubParsersAction) -> None:
    p = bench_sub.add_parser(
        "soak", help="servo to random goals for N minutes and audit every tick against the limits",
        description="Start a UR controller emulator and servo the simulated cell to random goals, one run "
                    "after the other, for --minutes; every commanded twist and measured state is checked "
                    "against the safety limits by an independent audit. Exit code 0 with zero violations.")
    sim_cell_arguments(p, DEFAULT_HOST)
    p.add_argument("--minutes", type=float, default=30.0, help="how long (default 30)")
    p.add_argument("--seed", type=int, default=0, help="random goals seed")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.set_defaults(func=run_soak)


def run_soak(args: argparse.Namespace) -> int:
    from vservo.daemon.service.signals import StopSignals
    from vservo.sim_backends.harness.soak import soak

    if not args.minutes > 0:
        raise InputError(f"--minutes {args.minutes}: must be positive")
    config = sim_cell_config(args, "sim.emulator.start=true")
    with StopSignals() as signals:  # Ctrl-C ends the soak early, with its figures
        figures = soak(config, args.minutes, seed=args.seed, stop=signals.event)
    if args.json:
        print(json.dumps(figures), flush=True)
    else:
        for key, value in figures.items():
            print(f"{key:24s} {value}", flush=True)
    return 0 if figures["limit_violations"] == 0 else 1
