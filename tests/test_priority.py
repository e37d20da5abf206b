"""The processes that drive the arm run ahead of other work on the host where the system allows it: the
CLI's run, serve and calib capture at SERVO_NICE (their loop works to the frame period and the command
timeout), other commands at the nice they were started with. The robot link's child and the emulator
are checked in tests/test_robot_link.py."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from vservo.daemon.app.priority import SERVO_NICE

REPO = Path(__file__).resolve().parents[1]
CHECK = ("import os, sys\n"
         "from vservo.daemon.cli import main\n"
         "sys.argv = ['vservo', *sys.argv[1:]]\n"
         "main()\n"
         "print('NICE', os.getpriority(os.PRIO_PROCESS, 0), flush=True)\n")


def _may_lower_nice() -> bool:
    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
    return os.geteuid() == 0 or soft == resource.RLIM_INFINITY or 20 - soft <= SERVO_NICE


def nice_after(*command: str) -> int:
    """The nice value of a `vservo COMMAND` process once the command returned (a config that does not
    exist ends it at once, after the priority was set)."""
    proc = subprocess.run([sys.executable, "-c", CHECK, *command], cwd=REPO, capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("NICE ")]
    assert line, (proc.stdout, proc.stderr)
    return int(line[0].split()[1])


@pytest.mark.skipif(not _may_lower_nice(), reason="may not lower nice (not root, no RLIMIT_NICE)")
def test_commands_that_drive_the_arm_run_ahead_of_other_work(tmp_path):
    missing = str(tmp_path / "missing.yaml")
    assert nice_after("run", "--config", missing) == SERVO_NICE
    assert nice_after("serve", "--config", missing, "--api-token-file", missing) == SERVO_NICE
    assert nice_after("calib", "capture", "--config", missing, "--out", str(tmp_path / "d")) == SERVO_NICE
    assert nice_after("config", "show", "--config", missing) == os.getpriority(os.PRIO_PROCESS, 0)
