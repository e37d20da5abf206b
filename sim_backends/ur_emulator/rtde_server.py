"""RTDE server (port 30004): protocol version, controller version, output/input recipes, start/pause,
input data packages in, output data packages out at each client's rate (docs/facts/ur-rtde-facts.md).

Output packages are packed by the controller tick thread (`publish`) and written without blocking; a
client that stops reading is dropped once 1 MB is queued for it, as the real controller drops slow clients.

Input packages carry the kernel's receive time of the read that completed them (arrival.py), and the tick
thread asks every period whether the clients' sockets are empty (`check_quiet`): the controller judges its
RTDE watchdog on those, not on when this process got around to reading (rtde_watchdog.py).
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from vservo.sim_backends.ur_emulator.arrival import (
    enable_arrival_stamps,
    kernel_now,
    queued_bytes,
    recv_stamped,
)
from vservo.sim_backends.ur_emulator.controller import Controller
from vservo.sim_backends.ur_emulator.net import TcpServer, close_quietly
from vservo.sim_backends.ur_emulator.rtde_types import (
    TYPE_FORMATS,
    input_type,
    output_type,
    recipe_struct,
    register_ref,
    type_width,
)

log = logging.getLogger("ur_emulator.rtde")

RTDE_PORT = 30004
HEADER = struct.Struct(">HB")
(
    MSG_PROTOCOL_VERSION,
    MSG_CONTROLLER_VERSION,
    MSG_TEXT,
    MSG_DATA,
    MSG_SETUP_OUTPUTS,
    MSG_SETUP_INPUTS,
    MSG_START,
    MSG_PAUSE,
) = (ord(c) for c in "VvMUOISP")
MAX_QUEUED = 1 << 20

Getter = Callable[[dict], object]


def output_getter(name: str) -> Getter:
    """How to read variable `name` out of a controller snapshot."""
    ref = register_ref(name)
    if ref is not None:
        key, i = f"{'in' if ref[0] == 'input' else 'out'}_{ref[1]}", ref[2]
        return lambda s: s[key][i]
    computed: dict[str, Getter] = {
        "timestamp": lambda s: s["t"],
        "actual_q": lambda s: s["q"],
        "target_q": lambda s: s["q"],
        "actual_qd": lambda s: s["qd"],
        "target_qd": lambda s: s["qd"],
        "actual_qdd": lambda s: s["qdd"],
        "target_qdd": lambda s: s["qdd"],
        "actual_TCP_pose": lambda s: s["tcp_pose"],
        "target_TCP_pose": lambda s: s["tcp_pose"],
        "actual_TCP_speed": lambda s: s["V_B"],
        "target_TCP_speed": lambda s: s["V_B"],
        "elbow_position": lambda s: s["elbow_position"],
        "elbow_velocity": lambda s: s["elbow_velocity"],
        "robot_mode": lambda s: s["robot_mode"],
        "safety_mode": lambda s: s["safety_mode"],
        "safety_status": lambda s: s["safety_mode"],
        "runtime_state": lambda s: s["runtime_state"],
        "robot_status_bits": lambda s: s["robot_status_bits"],
        "safety_status_bits": lambda s: s["safety_status_bits"],
    }
    if name in computed:
        return computed[name]
    constants: dict[str, object] = {
        "joint_temperatures": [30.0] * 6,
        "actual_joint_voltage": [48.0] * 6,
        "joint_mode": [253] * 6,
        "actual_tool_accelerometer": [0.0, 0.0, 9.81],
        "speed_scaling": 1.0,
        "target_speed_fraction": 1.0,
        "actual_main_voltage": 48.0,
        "actual_robot_voltage": 48.0,
        "actual_robot_current": 0.5,
        "actual_execution_time": 0.1,
    }
    type_name = output_type(name)
    assert type_name is not None
    zero = 0.0 if "D" in type_name else 0
    default = constants.get(name, [zero] * type_width(type_name) if type_width(type_name) > 1 else zero)
    return lambda s: s["inputs"].get(name, default)


@dataclass
class OutputRecipe:
    names: list[str]
    packer: struct.Struct
    getters: list[tuple[Getter, bool]]  # (getter, is_vector)
    period_ticks: int

    def pack(self, snapshot: dict) -> bytes:
        values: list[object] = [1]
        for get, vector in self.getters:
            v = get(snapshot)
            if vector:
                values.extend(v)  # type: ignore[arg-type]
            else:
                values.append(v)
        body = self.packer.pack(*values)
        return HEADER.pack(HEADER.size + len(body), MSG_DATA) + body


@dataclass
class InputRecipe:
    names: list[str]
    items: list[struct.Struct]  # one unpacker per variable


@dataclass
class RtdeClient:
    sock: socket.socket
    output: OutputRecipe | None = None
    inputs: dict[int, InputRecipe] = field(default_factory=dict)
    started: bool = False
    queued: bytearray = field(default_factory=bytearray)
    lock: threading.Lock = field(default_factory=threading.Lock)
    dead: bool = False
    # held from a read until its packages are written to the controller: an empty socket then means
    # every package that had arrived is in the controller
    rx_lock: threading.Lock = field(default_factory=threading.Lock)

    def send(self, data: bytes) -> None:
        with self.lock:
            self.queued += data
            self._flush_locked()

    def flush(self) -> None:
        with self.lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        if self.dead or not self.queued:
            return
        try:
            n = self.sock.send(self.queued, socket.MSG_DONTWAIT)
            del self.queued[:n]
        except BlockingIOError:
            pass
        except OSError:
            self.dead = True
            return
        if len(self.queued) > MAX_QUEUED:
            log.warning("RTDE client not reading: dropped")
            self.dead = True
            close_quietly(self.sock)


class RtdeServer:
    def __init__(self, host: str, controller: Controller) -> None:
        self.controller = controller
        self.version = controller.profile.version
        self.rate_hz = controller.profile.rate_hz
        self.server = TcpServer("rtde", host, RTDE_PORT, self._serve)
        self._clients: list[RtdeClient] = []
        self._lock = threading.Lock()
        # faults: "silent" sends nothing, "stale" repeats a frozen snapshot
        self.freeze: str | None = None
        self._frozen_snapshot: dict | None = None

    # ------------------------------------------------------------ streaming (tick thread)
    def publish(self, tick: int, snapshot: dict) -> None:
        if self.freeze == "silent":
            return
        if self.freeze == "stale":
            snapshot = self._frozen_snapshot or snapshot
        with self._lock:
            clients = [c for c in self._clients if not c.dead]
            self._clients = clients
        for c in clients:
            rec = c.output
            if c.started and rec is not None and tick % rec.period_ticks == 0:
                c.send(rec.pack(snapshot))
            elif c.queued:
                c.flush()

    def set_freeze(self, mode: str | None) -> None:
        self._frozen_snapshot = self.controller.snapshot if mode == "stale" else None
        self.freeze = mode

    # ------------------------------------------------------------ protocol (one thread per client)
    def check_quiet(self) -> None:
        """Tick thread: when no client that sends inputs has anything unread, nor a read not yet written
        to the controller, tell the controller that every input that had arrived by then is written.
        One period is taken off that moment for the kernel's own delivery of a stamped package to the
        socket (far shorter; also the resolution a controller judges at). A reader mid-read leaves no
        evidence this period: its packages carry their own arrival."""
        with self._lock:
            senders = sorted((c for c in self._clients if c.inputs and not c.dead), key=id)
        held: list[RtdeClient] = []
        try:
            for c in senders:
                if not c.rx_lock.acquire(blocking=False):
                    return
                held.append(c)
            now = kernel_now()
            if all(queued_bytes(c.sock) == 0 for c in senders):
                self.controller.note_quiet(now - self.controller.dt)
        finally:
            for c in held:
                c.rx_lock.release()

    def _serve(self, sock: socket.socket) -> None:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        enable_arrival_stamps(sock)
        client = RtdeClient(sock)
        with self._lock:
            self._clients.append(client)
        poller = select.poll()
        poller.register(sock, select.POLLIN)
        buf = bytearray()
        try:
            while True:
                poller.poll()
                with client.rx_lock:
                    try:
                        data, arrival = recv_stamped(sock)
                    except BlockingIOError:
                        continue
                    if not data:
                        return
                    buf += data
                    inputs = self._handle_complete(client, buf)
                    if inputs:
                        self.controller.write_input_batch(inputs, arrival)
        finally:
            client.dead = True

    def _handle_complete(self, client: RtdeClient, buf: bytearray) -> list[dict[str, object]]:
        """Handle every whole message in `buf` (removed from it); the input packages' values, in order."""
        inputs: list[dict[str, object]] = []
        while len(buf) >= HEADER.size:
            size, kind = HEADER.unpack_from(buf)
            size = max(size, HEADER.size)  # a size below the header's own: the header alone
            if len(buf) < size:
                break
            body = bytes(buf[HEADER.size:size])
            del buf[:size]
            if kind == MSG_DATA:
                values = self._data(client, body)
                if values is not None:
                    inputs.append(values)
            else:
                self._handle(client, kind, body)
        return inputs

    def _reply(self, client: RtdeClient, kind: int, body: bytes) -> None:
        client.send(HEADER.pack(HEADER.size + len(body), kind) + body)

    def _handle(self, client: RtdeClient, kind: int, body: bytes) -> None:
        if kind == MSG_PROTOCOL_VERSION:
            self._reply(client, kind, b"\x01")
        elif kind == MSG_CONTROLLER_VERSION:
            self._reply(client, kind, struct.pack(">IIII", *self.version))
        elif kind == MSG_SETUP_OUTPUTS:
            self._setup_outputs(client, body)
        elif kind == MSG_SETUP_INPUTS:
            self._setup_inputs(client, body)
        elif kind == MSG_START:
            with client.lock:
                client.queued += HEADER.pack(HEADER.size + 1, MSG_START) + b"\x01"
                client.started = True
                client._flush_locked()
        elif kind == MSG_PAUSE:
            client.started = False
            self._reply(client, kind, b"\x01")
        else:
            log.debug("RTDE: ignored message type %r", chr(kind))

    def _setup_outputs(self, client: RtdeClient, body: bytes) -> None:
        (frequency,) = struct.unpack_from(">d", body)
        names = [n for n in body[8:].decode().split(",") if n]
        types = [output_type(n) or "NOT_FOUND" for n in names]
        if "NOT_FOUND" not in types:
            period = max(1, round(self.rate_hz / frequency)) if frequency > 0 else 1
            getters = [(output_getter(n), type_width(t) > 1) for n, t in zip(names, types, strict=True)]
            client.output = OutputRecipe(names, recipe_struct(types), getters, period)
            log.info("RTDE output recipe: %d variables at %.0f Hz", len(names), self.rate_hz / period)
        else:
            log.warning(
                "RTDE output setup with unknown variables: %s",
                [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"],
            )
        self._reply(client, MSG_SETUP_OUTPUTS, b"\x01" + ",".join(types).encode())

    def _setup_inputs(self, client: RtdeClient, body: bytes) -> None:
        names = [n for n in body.decode().split(",") if n]
        types = [input_type(n) or "NOT_FOUND" for n in names]
        recipe_id = 0
        if "NOT_FOUND" not in types:
            recipe_id = len(client.inputs) + 1  # the client hard-codes ids 1, 2, 3, ... in order
            items = [struct.Struct(">" + TYPE_FORMATS[t]) for t in types]
            client.inputs[recipe_id] = InputRecipe(names, items)
        self._reply(client, MSG_SETUP_INPUTS, bytes([recipe_id]) + ",".join(types).encode())

    def _data(self, client: RtdeClient, body: bytes) -> dict[str, object] | None:
        """An input data package's values; None for an unknown recipe."""
        recipe = client.inputs.get(body[0]) if body else None
        if recipe is None:
            log.debug("RTDE: data package for unknown input recipe")
            return None
        values: dict[str, object] = {}
        offset = 1
        for name, item in zip(recipe.names, recipe.items, strict=True):
            if offset + item.size > len(body):
                break  # the client sent fewer values than the recipe holds: keep what arrived
            v = item.unpack_from(body, offset)
            values[name] = v[0] if len(v) == 1 else list(v)
            offset += item.size
        return values
