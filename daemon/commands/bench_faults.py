"""`vservo bench faults`: the fault-injection suite on the emulator and the rendered camera
(sim_backends/harness/faults/suite.py), one JSON object per fault with --json."""

from __future__ import annotations

import argparse
import json

from vservo.daemon.overrides import add_set_argument
from vservo.servo.errors import InputError

DEFAULT_HOST = "127.0.0.77"


def register(bench_sub: argparse._SubParsersAction) -> None:
    from vservo.sim_backends.harness.faults.collision import COLLISION_CASES
    from vservo.sim_backends.harness.faults.suite import CONTINUING_FAULTS, FAULT_NAMES

    p = bench_sub.add_parser(
        "faults", help="inject each fault into a servoing simulated cell and time the stop",
        description="Start a UR controller emulator, servo the simulated cell and inject each fault while "
                    "the arm moves; print the time from fault to standstill (from the emulator's joint "
                    "speeds), the final state and the recorded reason. Exit code 0 when every fault "
                    "ended in standstill within its bound.")
    sim_cell_arguments(p, DEFAULT_HOST)
    p.add_argument("--fault", action="append", choices=FAULT_NAMES + CONTINUING_FAULTS + COLLISION_CASES,
                   metavar="NAME",
                   help=f"fault to inject (repeatable; default all of: {', '.join(FAULT_NAMES)}); "
                        f"{', '.join(CONTINUING_FAULTS)}: half a board's markers covered, the run must "
                        "converge with no hold within the limits (needs --set target.board=board_2x2.yaml); "
                        f"{', '.join(COLLISION_CASES)}: the arm driven into the cell or itself must stop "
                        "before limits.clearance_m with the pair named (docs/collision.md)")
    p.add_argument("--in-process", action="store_true",
                   help="the ur-rtde client in this process and daemon-kill kills `vservo run` (default: "
                        "the robot behind the child-process link, daemon-kill kills `vservo serve`)")
    p.add_argument("--json", action="store_true", help="one JSON object per fault, one per line")
    p.set_defaults(func=run_faults)


def sim_cell_arguments(p: argparse.ArgumentParser, default_host: str) -> None:
    """--config, --set and --host of the benchmarks that run the simulated cell on an emulator."""
    p.add_argument("--config", default=None,
                   help="sim cell config (default: the shipped demo cell, vservo.config sim.yaml)")
    add_set_argument(p)
    p.add_argument("--host", default=default_host, help=f"emulator address (default {default_host})")


def sim_cell_config(args: argparse.Namespace, *overrides: str):
    """The sim config with `overrides`, then the user's --set values, then the emulator host."""
    from vservo.daemon.config import load_config

    if not args.host.startswith("127."):
        raise InputError(f"--host {args.host}: the emulator runs on a loopback address only")
    if args.config is None:
        from vservo.config import shipped

        args.config = str(shipped("sim.yaml"))
    config = load_config(args.config, [*overrides, *args.overrides, f"robot.host={args.host}"])
    if config.sim is None:
        raise InputError(f"{args.config}: a simulated cell needs a sim section")
    return config


def run_faults(args: argparse.Namespace) -> int:
    from vservo.daemon.app.cell import sim_initial_q
    from vservo.sim_backends.harness.faults.collision import COLLISION_CASES
    from vservo.sim_backends.harness.faults.suite import (
        CONTINUING_FAULTS,
        FAULT_NAMES,
        SUITE_OVERRIDES,
        FaultSuite,
    )
    from vservo.sim_backends.ur_emulator.link import EmulatorProcess

    config = sim_cell_config(args, *SUITE_OVERRIDES, "sim.emulator.start=false")
    overrides = [*SUITE_OVERRIDES, *args.overrides, f"robot.host={args.host}", "sim.emulator.start=false"]
    ok = True
    with EmulatorProcess(args.host, profile=config.sim.emulator.profile,
                         initial_q=sim_initial_q(config, config.sim), unlock_delay=0.0):
        suite = FaultSuite(config, overrides, supervised=not args.in_process)
        for name in args.fault or FAULT_NAMES:
            if name in CONTINUING_FAULTS:
                c = suite.run_continuing(name)
                ok &= c.ok
                print(json.dumps(c.to_json()) if args.json else
                      f"{c.fault:20s} converged={c.converged!s:5s} target holds={c.target_holds} "
                      f"markers used after the fault={c.markers_used} peak speed={c.peak_limit_fraction:.2f} "
                      f"of the limit end={c.end_reason}", flush=True)
                continue
            if name in COLLISION_CASES:
                k = suite.run_collision(name)
                ok &= k.ok
                print(json.dumps(k.to_json()) if args.json else
                      f"{k.case:20s} ok={k.ok!s:5s} end={k.end_reason}: {k.message}; closest "
                      f"{k.min_distance_m * 1e3:.1f} mm ({k.closest[0]} vs {k.closest[1]}; MuJoCo "
                      f"{k.min_distance_mujoco_m * 1e3:.1f} mm), clearance {k.clearance_m * 1e3:g} mm",
                      flush=True)
                continue
            r = suite.run_one(name)
            ok &= r.ok
            if args.json:
                print(json.dumps(r.to_json()), flush=True)
            else:
                latency = "never" if r.stop_latency_ms is None else f"{r.stop_latency_ms:7.1f} ms"
                print(f"{r.fault:20s} standstill={r.standstill!s:5s} latency={latency} "
                      f"(bound {r.bound_ms:.0f} ms) final={r.final_state:8s} reason={r.reason}", flush=True)
    return 0 if ok else 1
