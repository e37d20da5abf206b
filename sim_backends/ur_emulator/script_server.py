"""Primary/secondary script port (30003): receives URScript programs (`def name(): ... end`), hashes
each one and hands it to the controller. The socket stays open for later uploads (reuploadScript)."""

from __future__ import annotations

import logging
import re
import socket

from vservo.sim_backends.ur_emulator.controller import Controller
from vservo.sim_backends.ur_emulator.net import TcpServer, read_lines

log = logging.getLogger("ur_emulator.script")

SCRIPT_PORT = 30003
_HEAD = re.compile(r"^(def|sec)\s+\w+\s*\(")


class ScriptServer:
    def __init__(self, host: str, controller: Controller) -> None:
        self.controller = controller
        self.server = TcpServer("script", host, SCRIPT_PORT, self._serve)

    def _serve(self, sock: socket.socket) -> None:
        lines: list[str] = []
        for line in read_lines(sock):
            if not lines:
                if _HEAD.match(line):
                    lines.append(line)
                elif line.strip():
                    log.warning("script port: ignored line outside a program: %.60s", line)
                continue
            lines.append(line)
            if line.rstrip() == "end":  # a top-level `end` closes the program (bodies are indented)
                self.controller.start_program("\n".join(lines) + "\n")
                lines = []
