"""Soak benchmark: random goals in simulation for N minutes; prints limit violations,
faults, memory growth and loop-time p99. The same as `vservo bench soak`.
Run: .venv/bin/python bench/soak.py --minutes 30 [--json]"""

from __future__ import annotations

import sys

from vservo.daemon.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "soak", *sys.argv[1:]]))
