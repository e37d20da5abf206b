"""Logs as journald expects them (drivers/stderr_logging.py): under JOURNAL_STREAM each line starts with
its syslog priority (sd-daemon(3): <3> error, <4> warning, <6> info, <7> debug), without a timestamp;
other libraries' INFO lines show only with -v. A real process writes to a real file descriptor, whose
device and inode are what JOURNAL_STREAM names (journald's stream is a socket; the rule is the same)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.112"

# records at every level from our code and from a library, one of them a traceback
SCRIPT = textwrap.dedent("""
    import logging, sys
    from vservo.daemon.cli import setup_logging
    setup_logging(verbose=sys.argv[1] == "-v")
    ours, lib = logging.getLogger("vservo.daemon.x"), logging.getLogger("OpenGL.acceleratesupport")
    ours.debug("d"); ours.info("i"); ours.warning("w"); ours.error("e"); ours.critical("c")
    try:
        1 / 0
    except ZeroDivisionError:
        ours.exception("boom")
    lib.debug("lib d"); lib.info("No OpenGL_accelerate module loaded"); lib.warning("lib w")
""")


def _journal_env(path: Path, **extra: str) -> dict[str, str]:
    st = os.stat(path)
    return dict(os.environ, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}", **extra)


def _log(tmp_path: Path, flag: str, journal: bool) -> list[str]:
    err = tmp_path / f"stderr{flag}{journal}"
    err.touch()
    env = _journal_env(err) if journal else {k: v for k, v in os.environ.items() if k != "JOURNAL_STREAM"}
    with err.open("w") as f:
        subprocess.run([sys.executable, "-c", SCRIPT, flag], stderr=f, env=env, check=True, timeout=60)
    return err.read_text().splitlines()


def test_under_journald_each_line_carries_its_syslog_priority(tmp_path: Path) -> None:
    lines = _log(tmp_path, "-", journal=True)
    boom = lines.index("<3>ERROR vservo.daemon.x: boom")
    assert lines[:boom] == ["<6>INFO vservo.daemon.x: i", "<4>WARNING vservo.daemon.x: w",
                            "<3>ERROR vservo.daemon.x: e", "<2>CRITICAL vservo.daemon.x: c"]
    tb = lines[boom + 1:-1]
    assert tb[0] == "<3>Traceback (most recent call last):"
    assert tb[-1] == "<3>ZeroDivisionError: division by zero"
    assert all(line.startswith("<3>") for line in tb)  # a traceback's lines keep the record's priority
    # no debug line; the library's INFO line is left out, its warning is not
    assert lines[-1] == "<4>WARNING OpenGL.acceleratesupport: lib w"
    assert not any("OpenGL_accelerate" in line or "DEBUG" in line for line in lines)


def test_with_v_debug_and_library_info_lines_show_at_their_priority(tmp_path: Path) -> None:
    lines = _log(tmp_path, "-v", journal=True)
    assert lines[0] == "<7>DEBUG vservo.daemon.x: d"
    assert lines[-3:] == ["<7>DEBUG OpenGL.acceleratesupport: lib d",
                          "<6>INFO OpenGL.acceleratesupport: No OpenGL_accelerate module loaded",
                          "<4>WARNING OpenGL.acceleratesupport: lib w"]


def test_off_the_journal_lines_have_a_timestamp_and_no_priority(tmp_path: Path) -> None:
    lines = _log(tmp_path, "-", journal=False)
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} INFO vservo\.daemon\.x: i", lines[0]), lines[0]
    assert not any(line.startswith("<") for line in lines)
    assert not any("OpenGL_accelerate" in line for line in lines)


def test_a_journal_stream_that_is_not_stderr_is_not_the_journal(tmp_path: Path) -> None:
    """A child whose stderr was redirected inherits JOURNAL_STREAM, but does not write to the journal."""
    other = tmp_path / "other"
    other.touch()
    err = tmp_path / "stderr"
    with err.open("w") as f:
        subprocess.run([sys.executable, "-c", SCRIPT, "-"], stderr=f, env=_journal_env(other), check=True,
                       timeout=60)
    assert not any(line.startswith("<") for line in err.read_text().splitlines())


@pytest.mark.sim
def test_a_sim_run_under_journald_logs_every_line_with_a_priority(tmp_path: Path) -> None:
    """The real `vservo run` on the simulated cell, its robot-link child included: every stderr line has
    a priority prefix, none a timestamp, and MuJoCo's OpenGL INFO line is not there."""
    err = tmp_path / "stderr"
    err.touch()
    with err.open("w") as f:
        done = subprocess.run([sys.executable, "-m", "vservo", "run", "--config", "config/sim.yaml",
                               "--set", f"robot.host={HOST}", "--set", "camera.width=320",
                               "--set", "camera.height=240"], cwd=REPO, stderr=f, stdout=subprocess.PIPE,
                              text=True, env=_journal_env(err), timeout=180)
    lines = err.read_text().splitlines()
    assert done.returncode == 0, lines
    assert lines and all(re.match(r"<[2-7]>[A-Z]+ \S+: ", line) for line in lines), lines
    assert any(line.startswith("<6>INFO vservo.ur_robot: connected to robot") for line in lines), lines
    assert not any("OpenGL" in line for line in lines), lines
    assert "converged" in done.stdout
