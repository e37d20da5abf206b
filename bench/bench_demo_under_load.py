"""The demo (`vservo run --config config/sim.yaml`) beside CPU-burning processes: how many runs converge
(no assertions). Run it inside a network namespace of its own (the emulator binds robot.host):

    unshare -n sh -c 'ip link set lo up; .venv/bin/python bench/bench_demo_under_load.py --burners 1 2'

Each burner is `python3 -c 'while True: pass'`, started before the runs and killed after them. Prints one
line per run (its stop reason), then the table: burners, runs, converged; and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def demo_run(config: str, host: str) -> tuple[bool, str]:
    """One `vservo run --json`: (converged, stop reason or why there is no summary)."""
    proc = subprocess.run([sys.executable, "-m", "vservo", "run", "--config", config, "--json",
                           "--set", f"robot.host={host}"], cwd=REPO, capture_output=True, text=True,
                          timeout=180, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        last = proc.stderr.strip().splitlines()[-1:] or ["(nothing on stderr)"]
        return False, f"exit {proc.returncode}: {last[0]}"
    return bool(summary["converged"]), f"{summary['stop_reason']} after {summary['iterations']} ticks"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(REPO / "config" / "sim.yaml"))
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--burners", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--host", default="127.0.0.63")
    args = ap.parse_args()
    rows = []
    for n in args.burners:
        burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
        converged = 0
        try:
            for i in range(args.runs):
                ok, why = demo_run(args.config, args.host)
                converged += ok
                print(f"burners {n} run {i + 1}: {'converged' if ok else 'FAILED'} ({why})", flush=True)
        finally:
            for p in burners:
                p.kill()
                p.wait()
        rows.append((n, args.runs, converged, os.getloadavg()[0]))
    print(f"{'burners':>7} {'runs':>5} {'converged':>9} {'load avg (1 min)':>17}")
    for n, runs, ok, load in rows:
        print(f"{n:>7} {runs:>5} {ok:>9} {load:>17.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
