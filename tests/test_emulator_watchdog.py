"""The emulator's RTDE watchdog judges the client as a controller on a machine of its own would: by when
its updates arrived (the kernel's receive time), never by when the emulator, starved on a busy host, got
around to reading them; and it still ends the program of a client that truly stopped feeding it.

An in-process Emulator and a plain-socket RTDE client (the real ur-rtde client cannot share a process with
the emulator: its constructors hold the GIL). Starvation of the emulator's reader is made by a socket
whose reads wait first, as a thread kept off the CPU does, while the controller's own thread runs on.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

import pytest

from vservo.sim_backends.ur_emulator.emulator import Emulator, EmulatorOptions
from vservo.sim_backends.ur_emulator.link import wait_until
from vservo.sim_backends.ur_emulator.rtde_watchdog import RtdeWatchdog

HOST = "127.0.0.110"
SCRIPT = "def rtde_control():\n    global reg_offset_int = # int register offset\n0\nend\n"
HEADER = struct.Struct(">HB")
PERIOD_S = 0.1  # the watchdog at 10 Hz, as config/sim.yaml arms it
pytestmark = pytest.mark.sim


# ------------------------------------------------------------------------------ the rule, on one clock
def test_updates_within_a_period_never_expire_it_and_a_longer_gap_does_at_its_deadline():
    wd = RtdeWatchdog("input_int_register_0", 10.0, fed_at=0.0)
    for k in range(1, 50):
        assert wd.fed(0.099 * k) is None
        assert wd.quiet(0.099 * k + 0.05) is None
    last = wd.fed_at
    assert wd.quiet(last + 0.1) is None  # exactly one period: not yet "not updated within"
    assert wd.quiet(last + 0.1 + 1e-6) == pytest.approx(last + 0.1)


def test_updates_read_together_are_judged_by_their_newest_arrival_and_their_number():
    wd = RtdeWatchdog("input_int_register_0", 10.0, fed_at=1.0)
    # 25 updates 10 ms apart queued while the emulator did not read: 250 ms after the last one read
    assert wd.fed(1.25, count=25) is None
    # one update alone, 150 ms after the one before: it came too late, whenever it was read
    assert wd.fed(1.4, count=1) == pytest.approx(1.35)


def test_a_late_update_cannot_hide_a_deadline_already_known_to_have_passed():
    wd = RtdeWatchdog("input_int_register_0", 10.0, fed_at=0.0)
    assert wd.quiet(0.05) is None
    wd.quiet_until = 0.12  # as if the empty socket had been seen at 120 ms and the verdict not yet drawn
    assert wd.fed(0.13, count=13) == pytest.approx(0.1)


# ------------------------------------------------------------------------------ the emulator
class StallingSocket:
    """The emulator's side of the client's connection; `stall(s)`: the next read, once it returns, waits
    `s` before its data is handled (the reader kept off the CPU between its read and the controller)."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self._stall_s = 0.0

    def stall(self, seconds: float) -> None:
        self._stall_s = seconds

    def _wait(self, result):
        s, self._stall_s = self._stall_s, 0.0
        if s > 0:
            time.sleep(s)
        return result

    def recv(self, *args):
        return self._wait(self._sock.recv(*args))

    def recvmsg(self, *args):
        return self._wait(self._sock.recvmsg(*args))

    def __getattr__(self, name):
        return getattr(self._sock, name)


class RawClient:
    """input_int_register_0 and input_double_register_0 written as the control interface writes them."""

    def __init__(self, host: str) -> None:
        self.sock = socket.create_connection((host, 30004), timeout=2.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._request(b"V", struct.pack(">H", 2))
        reply = self._request(b"I", b"input_int_register_0,input_double_register_0")
        assert reply[0] == 1, reply
        self._request(b"S", b"")

    def _request(self, kind: bytes, body: bytes) -> bytes:
        self.sock.sendall(HEADER.pack(HEADER.size + len(body), kind[0]) + body)
        size, _ = HEADER.unpack(self._recv(HEADER.size))
        return self._recv(size - HEADER.size)

    def _recv(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            assert chunk, "the emulator closed the connection"
            buf += chunk
        return buf

    def write(self, cmd: int, value: float = 0.0) -> None:
        body = b"\x01" + struct.pack(">id", cmd, value)
        self.sock.sendall(HEADER.pack(HEADER.size + len(body), ord("U")) + body)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def cell():
    """A playing control script with its watchdog armed at 10 Hz by the client (setWatchdog, then the
    clear command), and the emulator's side of the client's socket, to stall."""
    emu = Emulator(EmulatorOptions(HOST))
    served: list[StallingSocket] = []
    serve = emu.rtde.server.handler

    def handler(sock: socket.socket) -> None:
        served.append(StallingSocket(sock))
        serve(served[-1])

    emu.rtde.server.handler = handler
    emu.start()
    client = None
    try:
        emu.controller.start_program(SCRIPT)
        client = RawClient(HOST)
        client.write(35, 1.0 / PERIOD_S)  # setWatchdog(10)
        assert wait_until(lambda: emu.controller.out_int[0] == 2)  # done
        client.write(0)
        assert wait_until(lambda: emu.controller.out_int[0] == 1)  # ready
        assert emu.controller.summary()["watchdog_hz"] == 1.0 / PERIOD_S
        yield emu, client, served[0]
    finally:
        if client is not None:
            client.close()
        emu.close()


def kick_every(client: RawClient, period_s: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.write(0)
        time.sleep(period_s)


def stopped_by_watchdog(emu: Emulator) -> bool:
    s = emu.controller.summary()
    return not s["program_running"] and "RTDE watchdog" in (s["stop_reason"] or "")


def test_an_emulator_that_reads_late_does_not_blame_a_client_that_kicked_in_time(cell):
    emu, client, served = cell
    kicker = threading.Thread(target=kick_every, args=(client, 0.01, 1.0))
    kicker.start()
    time.sleep(0.3)
    served.stall(0.35)  # the reader kept off the CPU for 3.5 watchdog periods, the controller ticking on
    kicker.join()
    assert emu.controller.summary()["program_running"], emu.controller.summary()["stop_reason"]


def test_a_client_that_stops_kicking_has_its_program_stopped(cell):
    emu, client, _ = cell
    kick_every(client, 0.01, 0.3)
    assert wait_until(lambda: stopped_by_watchdog(emu), 1.0)
    assert emu.controller.summary()["watchdog_hz"] is None  # removed with the program, as UR does


def test_a_client_that_pauses_past_its_period_is_caught_though_it_resumes(cell):
    emu, client, _ = cell
    kick_every(client, 0.01, 0.2)
    time.sleep(0.15)
    kick_every(client, 0.01, 0.3)
    assert stopped_by_watchdog(emu)


def test_a_late_kick_is_caught_even_when_the_emulator_read_it_late(cell):
    emu, client, served = cell
    kick_every(client, 0.01, 0.2)
    served.stall(0.4)  # the next read waits before its kick reaches the controller: no evidence meanwhile
    client.write(0)
    time.sleep(0.15)
    client.write(0)  # 150 ms after the one before, read alone: a controller would have stopped the program
    assert wait_until(lambda: stopped_by_watchdog(emu), 1.0)
