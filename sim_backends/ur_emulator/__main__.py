"""`python -m vservo.sim_backends.ur_emulator --host 127.0.0.2 [--profile e-series|cb3] ...`

Prints `READY <host>` on stdout once every port listens; exits cleanly on SIGTERM / SIGINT. Logs go to
stderr. Failures end in one line and exit code 3.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading

from vservo.drivers.child_lifetime import raise_priority
from vservo.drivers.stderr_logging import default_format, log_to_stderr
from vservo.servo.errors import VservoError
from vservo.sim_backends.ur_emulator.emulator import Emulator, EmulatorOptions
from vservo.sim_backends.ur_emulator.profiles import PROFILES
from vservo.sim_backends.ur_emulator.sim_channel import SIM_PORT

EMULATOR_NICE = -10


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m vservo.sim_backends.ur_emulator",
        description="UR controller emulator speaking RTDE, dashboard and script ports",
    )
    p.add_argument("--host", required=True, help="address to serve on, e.g. 127.0.0.2")
    p.add_argument("--profile", choices=sorted(PROFILES), default=None,
                   help="controller generation (default: the model's)")
    p.add_argument("--model", default=None,
                   help="the emulated arm (ur_type), e.g. ur10e (default: ur5e, or ur5 with --profile cb3)")
    p.add_argument("--tcp-offset", type=float, nargs=6, metavar="P",
                   help="TCP offset as a UR pose: x y z (m) rx ry rz (rotation vector, rad)")
    p.add_argument("--initial-q", type=float, nargs=6, metavar="Q", help="initial joint angles (rad)")
    p.add_argument("--sim-port", type=int, default=SIM_PORT, help="sim channel port (JSON lines)")
    p.add_argument(
        "--unlock-delay",
        type=float,
        default=5.0,
        help="seconds after a protective stop before the dashboard unlocks it (UR: 5)",
    )
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.add_argument("--parent-pid", type=int, default=None,
                   help="exit when this process is no longer our parent (it died: no orphaned emulators)")
    return p


def parent_gone(parent_pid: int | None) -> bool:
    return parent_pid is not None and os.getppid() != parent_pid


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log_to_stderr(getattr(logging, args.log_level),
                  default_format(f"%(levelname)s ur-emulator[{args.host}] %(name)s: %(message)s"))
    # a controller has a machine of its own: ahead of the host's other work where allowed (before any
    # thread starts, so that every thread has it); its replies are what the client's writes wait for
    raise_priority(EMULATOR_NICE)
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    try:
        emulator = Emulator(EmulatorOptions.from_args(args))
        emulator.start()
    except (VservoError, ValueError) as exc:
        print(f"ur-emulator: error: {exc}", file=sys.stderr)
        return 3
    print(f"READY {args.host}", flush=True)
    while not done.wait(0.5):
        if parent_gone(args.parent_pid):
            logging.getLogger("ur_emulator").warning("parent %d is gone: stopping", args.parent_pid)
            break
    emulator.close()
    logging.getLogger("ur_emulator").info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
