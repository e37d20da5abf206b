"""The serial line-protocol driver against a real pty pair: a device emulator on the master side,
pyserial on the slave side. Closing the master is a cable pull."""

from __future__ import annotations

import os
import select
import threading

import pytest

from vservo.drivers.serial_device import HeartbeatRelay, LightController, SerialLineDevice
from vservo.servo.errors import HardwareError


class FakeRelay:
    """Answers the protocol on the master fd of a pty; `mode` changes its behaviour."""

    def __init__(self, mode: str = "ok") -> None:
        self.master, slave = os.openpty()
        self.port = os.ttyname(slave)
        self._slave = slave  # kept open so the pty lives until the test closes the master
        self.mode = mode
        self.heartbeats: list[int] = []
        self.got_heartbeats = threading.Event()
        self.closed = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _answer(self, line: str) -> str | None:
        word, _, arg = line.partition(" ")
        if self.mode == "silent":
            return None
        if word == "HB":
            self.heartbeats.append(int(arg))
            if len(self.heartbeats) >= 5:
                self.got_heartbeats.set()
            if self.mode == "fault-after-3" and len(self.heartbeats) > 3:
                return "FAULT relay opened: coil current low"
            return f"OK HB {arg}"
        if word == "LIGHT":
            return f"OK LIGHT {min(int(arg), 200)}"  # this light clamps at 200
        if word == "TRIG":
            return "noise before the answer\nOK TRIG"
        if word == "ID":
            return "OK ID fake-relay v1"
        return f"ERR unknown command {word}"

    def _serve(self) -> None:
        buf = b""
        while not self.closed:
            try:
                ready, _, _ = select.select([self.master], [], [], 0.05)
                if not ready:
                    continue
                buf += os.read(self.master, 1024)
            except OSError:
                return
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                answer = self._answer(line.decode().strip())
                if answer is not None:
                    os.write(self.master, answer.encode() + b"\n")

    def pull_cable(self) -> None:
        self.closed = True
        self._thread.join(2)
        os.close(self.master)
        os.close(self._slave)

    def close(self) -> None:
        if not self.closed:
            self.pull_cable()


@pytest.fixture
def relay():
    fake = FakeRelay()
    yield fake
    fake.close()


def test_commands_and_answers(relay):
    dev = SerialLineDevice(relay.port, timeout_s=1.0, name="light")
    light = LightController(dev)
    assert light.identify() == "fake-relay v1"
    assert light.set_level(128) == 128
    assert light.set_level(255) == 200  # the level the device applied
    light.trigger()  # a stray line before the answer is skipped
    with pytest.raises(HardwareError, match="'FOO' refused: unknown command FOO") as info:
        dev.request("FOO")
    assert info.value.reason == "serial-refused"
    with pytest.raises(HardwareError, match=r"outside 0\.\.255"):
        light.set_level(300)
    dev.close()


def test_heartbeats_are_numbered_and_consecutive(relay):
    dev = SerialLineDevice(relay.port, timeout_s=1.0, name="relay")
    hb = HeartbeatRelay(dev, period_s=0.01).start()
    assert relay.got_heartbeats.wait(5)
    hb.stop()
    assert not hb.alive and hb.fault is None
    assert relay.heartbeats[:5] == [0, 1, 2, 3, 4]
    assert hb.sent == len(relay.heartbeats)
    hb.check()
    dev.close()


def test_a_tcdrain_error_on_a_hung_up_port_is_a_fault_not_a_dead_heartbeat_thread(relay):
    """A cable pull can surface in pyserial's flush() as termios.error (tcdrain on a hung-up tty: EIO),
    which is neither OSError nor SerialException: the request is a serial-disconnected fault, and the
    heartbeat thread reports it instead of dying with a traceback (seen once in CI)."""
    import termios

    dev = SerialLineDevice(relay.port, timeout_s=0.5, name="relay")
    faults: list[HardwareError] = []
    hb = HeartbeatRelay(dev, period_s=0.01, on_fault=faults.append).start()
    assert relay.got_heartbeats.wait(5)

    def hung_up() -> None:
        raise termios.error(5, "Input/output error")

    dev._serial.flush = hung_up  # the kernel's answer on a hung-up tty, at the hardware boundary
    hb._thread.join(5)
    assert not hb.alive
    assert len(faults) == 1 and faults[0] is hb.fault and hb.fault.reason == "serial-disconnected"
    with pytest.raises(HardwareError, match="not open"):
        dev.request("ID")


def test_cable_pull_is_a_fault_not_a_hang(relay):
    dev = SerialLineDevice(relay.port, timeout_s=0.5, name="relay")
    faults: list[HardwareError] = []
    hb = HeartbeatRelay(dev, period_s=0.01, on_fault=faults.append).start()
    assert relay.got_heartbeats.wait(5)
    relay.pull_cable()
    hb._thread.join(5)
    assert not hb.alive  # the heartbeat thread ended by itself
    assert len(faults) == 1 and faults[0] is hb.fault
    assert hb.fault.reason in ("serial-disconnected", "serial-timeout")
    with pytest.raises(HardwareError, match=r"relay /dev/pts/\d+: "):
        hb.check()
    with pytest.raises(HardwareError) as info:
        dev.request("ID")
    assert info.value.reason == "serial-disconnected"


def test_device_fault_line_stops_heartbeats():
    fake = FakeRelay("fault-after-3")
    try:
        dev = SerialLineDevice(fake.port, timeout_s=1.0, name="relay")
        hb = HeartbeatRelay(dev, period_s=0.005).start()
        hb._thread.join(5)
        assert not hb.alive
        assert hb.fault.reason == "serial-fault" and "coil current low" in hb.fault.message
        assert hb.sent == 3  # HB 0..2 answered, HB 3 faulted
    finally:
        fake.close()


def test_silent_device_times_out():
    fake = FakeRelay("silent")
    try:
        dev = SerialLineDevice(fake.port, timeout_s=0.1, name="relay")
        with pytest.raises(HardwareError, match=r"no answer to 'HB 0' within 0.1 s") as info:
            dev.request("HB 0")
        assert info.value.reason == "serial-timeout"
    finally:
        fake.close()


def test_missing_port_is_one_clear_error(tmp_path):
    with pytest.raises(HardwareError, match=r"relay .*nope: cannot open") as info:
        SerialLineDevice(str(tmp_path / "nope"), name="relay")
    assert info.value.reason == "serial-unavailable"
