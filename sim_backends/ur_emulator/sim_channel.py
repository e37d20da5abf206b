"""The sim channel (not a UR port, 30100 by default): newline-delimited JSON requests and replies for
tests, the simulated camera and fault injection. Every reply carries "ok"; failures carry "error".

  {"cmd": "state"}                    -> q, qd, t, tcp_pose, tcp_speed, safety_mode, robot_mode,
                                         runtime_state, program_running, protective_stop, estop,
                                         script_sha256, scripts_sha256, watchdog_hz, stop_reason, stop_t
  {"cmd": "set_q", "q": [6]}          teleport (the arm stands still there)
  {"cmd": "fault", "name": ..., ...}  see faults.FAULTS (freeze-stream takes mode, refuse-connections on)
  {"cmd": "script"}                   -> text of the last uploaded script
  {"cmd": "config", "unlock_delay": s} protective-stop unlock refusal time
  {"cmd": "mirror"}                   -> path: the joint angles in shared memory (joint_mirror.py)
"""

from __future__ import annotations

import json
import logging
import socket
from typing import Protocol

from vservo.sim_backends.ur_emulator.controller import Controller
from vservo.sim_backends.ur_emulator.faults import FaultTarget, inject
from vservo.sim_backends.ur_emulator.joint_mirror import JointMirror
from vservo.sim_backends.ur_emulator.net import TcpServer, read_lines

log = logging.getLogger("ur_emulator.sim")

SIM_PORT = 30100


class Emulated(FaultTarget, Protocol):
    controller: Controller
    joint_mirror: JointMirror | None


class SimChannel:
    def __init__(self, host: str, port: int, emulator: Emulated) -> None:
        self.emulator = emulator
        self.server = TcpServer("sim", host, port, self._serve)

    def _serve(self, sock: socket.socket) -> None:
        for line in read_lines(sock):
            if line.strip():
                sock.sendall((json.dumps(self.handle(line)) + "\n").encode())

    def handle(self, line: str) -> dict:
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("request must be a JSON object")
            return {"ok": True, **self._dispatch(request)}
        except (ValueError, TypeError, KeyError) as exc:
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}

    def _dispatch(self, request: dict) -> dict:
        c = self.emulator.controller
        cmd = request.get("cmd")
        if cmd == "state":
            return c.summary()
        if cmd == "set_q":
            c.set_q(request["q"])
            return {}
        if cmd == "script":  # the text of the last uploaded script, to check its hash independently
            return {"text": c.last_script_text}
        if cmd == "config":
            if "unlock_delay" in request:
                c.unlock_delay = float(request["unlock_delay"])
            return {"unlock_delay": c.unlock_delay}
        if cmd == "mirror":
            if self.emulator.joint_mirror is None:
                raise ValueError("the controller is not running")
            return {"path": self.emulator.joint_mirror.path}
        if cmd == "fault":
            kw = {k: v for k, v in request.items() if k not in ("cmd", "name")}
            return inject(self.emulator, str(request["name"]), **kw)
        raise ValueError(f"unknown cmd {cmd!r} (state, set_q, script, config, fault, mirror)")
