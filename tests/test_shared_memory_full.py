"""Issue 22 item 6: a /dev/shm too small or full for the simulated cell's shared files (the render
process's frame ring, the emulator's joint mirror) is one line naming the cause, exit 3, and leaves no
file behind, never a SIGBUS in whichever process first wrote a page of a sparse file. Each run gets a
/dev/shm of its own, 1 MB (a private mount namespace: needs the right to mount, as in tools/isolated)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from vservo.sim_backends.shared_file import create_shared_file

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.109"


def _can_mount() -> bool:
    try:
        return subprocess.run(["unshare", "--mount", "--propagation", "private", "mount", "-t", "tmpfs",
                               "tmpfs", "/mnt"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


needs_mount = pytest.mark.skipif(not _can_mount(), reason="needs a private mount namespace (root)")


def run_on_small_shm(*args: str, fill: bool) -> tuple[subprocess.CompletedProcess, list[str]]:
    """`vservo run --config config/sim.yaml ARGS` with a 1 MB /dev/shm (filled up first when `fill`);
    returns the process and what /dev/shm holds after it."""
    script = ("mount -t tmpfs -o size=1m tmpfs /dev/shm && "
              + ("head -c 1048576 /dev/zero > /dev/shm/filler 2>/dev/null; " if fill else "")
              + '"$@"; code=$?; echo "SHM:$(ls -A /dev/shm | tr "\\n" " ")"; exit $code')
    proc = subprocess.run(["unshare", "--mount", "--propagation", "private", "bash", "-c", script, "run",
                           sys.executable, "-m", "vservo", "run", "--config", "config/sim.yaml",
                           "--set", f"robot.host={HOST}", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    left = proc.stdout.rpartition("SHM:")[2].split()
    return proc, left


def one_line(proc: subprocess.CompletedProcess) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.startswith("vservo: ")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


@pytest.mark.sim
@needs_mount
def test_a_shm_too_small_for_the_frame_ring_is_no_shared_memory_not_a_killed_renderer():
    proc, left = run_on_small_shm("--set", "sim.camera_timing=free-running", fill=False)
    assert proc.returncode == 3
    assert one_line(proc) == ("vservo: error: sim camera: no shared memory for its frames: No space left on "
                              "device")
    assert left == []


@pytest.mark.sim
@needs_mount
def test_a_full_shm_at_the_emulators_start_names_the_cause_and_leaves_no_joints_file():
    proc, left = run_on_small_shm(fill=True)
    assert proc.returncode == 3
    assert one_line(proc) == (f"vservo: error: UR emulator on {HOST} exited: ur-emulator: error: emulator "
                              "joint mirror: no shared memory in /dev/shm for the arm's joint angles: No "
                              "space left on device")
    assert left == ["filler"]


def test_a_shared_file_has_its_blocks_when_it_is_made():
    """Reserved (posix_fallocate), not sparse: the space is taken at creation, where it can be refused."""
    size = 3 * 2**20 + 123
    path = create_shared_file(size, prefix="vservo-test-")
    try:
        st = os.stat(path)
        assert st.st_size == size and st.st_blocks * 512 >= size
    finally:
        os.unlink(path)
