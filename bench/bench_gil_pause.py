"""The worst GIL pause of the servo process during a demo run, against half the RTDE watchdog period
(no assertions). Run it inside a network namespace of its own (the emulator binds robot.host):

    unshare -n sh -c 'ip link set lo up; .venv/bin/python bench/bench_gil_pause.py --runs 3 --burners 1'

A heartbeat thread sleeps 1 ms at a time and records the longest gap between two of its wake-ups while
ServoLoop.run runs: any thread of this process (the command channel's keep-alive among them) can have been
starved that long, by the GIL or by a machine too busy to schedule it. The robot is behind the supervised
link child, as `vservo run` has it (`--in-process`: URRobot in this process).
gc.callbacks time every collection, by generation. Prints one line per run and the worst of all runs.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vservo.daemon.app.cell import Wrappers, in_process_robot
from vservo.daemon.app.run import run_once
from vservo.daemon.config import load_config
from vservo.daemon.loop import RunSummary, ServoLoop

REPO = Path(__file__).resolve().parents[1]


class Heartbeat:
    def __init__(self, period_s: float = 0.001) -> None:
        self.period_s = period_s
        self.worst_s = 0.0
        self.armed = threading.Event()  # measured only while ServoLoop.run runs (see measured_loop)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)

    def _run(self) -> None:
        last = time.perf_counter()
        while not self._stop.wait(self.period_s):
            now = time.perf_counter()
            if self.armed.is_set():
                self.worst_s = max(self.worst_s, now - last - self.period_s)
            last = now

    def __enter__(self) -> Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


class CollectionTimes:
    """The longest collection of each generation (gc.callbacks), in seconds, over the whole run."""

    def __init__(self) -> None:
        self.worst = {0: 0.0, 1: 0.0, 2: 0.0}
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            gen = info["generation"]
            self.worst[gen] = max(self.worst[gen], time.perf_counter() - self._t0)

    def __enter__(self) -> CollectionTimes:
        gc.callbacks.append(self)
        return self

    def __exit__(self, *exc) -> None:
        gc.callbacks.remove(self)


@contextlib.contextmanager
def measured_loop(beat: Heartbeat) -> Iterator[None]:
    """Arms the heartbeat for the time ServoLoop.run runs (not while the cell opens or closes)."""
    run = ServoLoop.run

    def timed(self: ServoLoop) -> RunSummary:
        beat.armed.set()
        try:
            return run(self)
        finally:
            beat.armed.clear()

    ServoLoop.run = timed
    try:
        yield
    finally:
        ServoLoop.run = run


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(REPO / "config" / "sim.yaml"))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--burners", type=int, default=0, help="CPU-burning processes beside the runs")
    ap.add_argument("--host", default="127.0.0.61")
    ap.add_argument("--in-process", action="store_true",
                    help="the ur-rtde client in this process (URRobot) instead of the supervised link child "
                         "that `vservo run` uses")
    args = ap.parse_args()
    wrappers = Wrappers(robot=in_process_robot) if args.in_process else None
    config = load_config(args.config, [f"robot.host={args.host}"])
    half_watchdog_ms = 1e3 / (2.0 * config.robot.watchdog_hz)
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.burners)]
    worst = 0.0
    try:
        for i in range(args.runs):
            with Heartbeat() as beat, CollectionTimes() as gct, measured_loop(beat):
                summary = run_once(config, wrappers=wrappers)
            worst = max(worst, beat.worst_s)
            gens = ", ".join(f"gen {g} {1e3 * t:.1f} ms" for g, t in gct.worst.items())
            print(f"run {i + 1}: {summary.stop_reason} after {summary.iterations} ticks; worst GIL pause "
                  f"{1e3 * beat.worst_s:.1f} ms (half the watchdog period {half_watchdog_ms:.0f} ms); "
                  f"longest collection: {gens}", flush=True)
    finally:
        for p in burners:
            p.kill()
            p.wait()
    print(f"worst GIL pause over {args.runs} runs with {args.burners} burner(s): {1e3 * worst:.1f} ms "
          f"against half the watchdog period {half_watchdog_ms:.0f} ms: "
          f"{'within' if 1e3 * worst < half_watchdog_ms else 'OVER'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
