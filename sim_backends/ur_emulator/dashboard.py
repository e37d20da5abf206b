"""Dashboard server (port 29999): one command per line, one reply line each (the subset ur-rtde and an
operator use; docs/facts/ur-rtde-facts.md, "Dashboard")."""

from __future__ import annotations

import logging
import socket

from vservo.sim_backends.ur_emulator.controller import (
    ROBOT_IDLE,
    ROBOT_POWER_OFF,
    ROBOT_RUNNING,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    Controller,
)
from vservo.sim_backends.ur_emulator.net import TcpServer, read_lines

log = logging.getLogger("ur_emulator.dashboard")

DASHBOARD_PORT = 29999
GREETING = "Connected: Universal Robots Dashboard Server"
SERIAL_NUMBER = "20235500042"
SAFETY_NAMES = {SAFETY_NORMAL: "NORMAL", SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}
ROBOT_MODE_NAMES = {ROBOT_POWER_OFF: "POWER_OFF", ROBOT_IDLE: "IDLE", ROBOT_RUNNING: "RUNNING"}


class Dashboard:
    def __init__(self, host: str, controller: Controller) -> None:
        self.controller = controller
        self.server = TcpServer("dashboard", host, DASHBOARD_PORT, self._serve)

    def _serve(self, sock: socket.socket) -> None:
        sock.sendall((GREETING + "\n").encode())
        for line in read_lines(sock):
            command = line.strip()
            if not command:
                continue
            reply = self.answer(command)
            log.debug("dashboard %r -> %r", command, reply)
            sock.sendall((reply + "\n").encode())
            if command == "quit":
                return

    def answer(self, command: str) -> str:
        c = self.controller
        cmd = command.lower()
        if cmd == "polyscopeversion":
            return c.profile.polyscope_version
        if cmd == "get serial number":
            return SERIAL_NUMBER
        if cmd == "is in remote control":
            return "true"
        if cmd == "get robot model":
            return c.arm.dashboard_name  # the size only ("UR5" for ur5 and ur5e): the version tells e
        if cmd == "stop":
            c.stop_program("dashboard stop")
            return "Stopped"
        if cmd == "play":
            return "Starting program" if c.replay_program() else "Failed to execute: play"
        if cmd == "unlock protective stop":
            refusal = c.unlock_protective_stop()
            return refusal or "Protective stop releasing"
        if cmd == "power on":
            return "Powering on" if c.power(True) else "Failed to execute: power on"
        if cmd == "power off":
            c.power(False)
            return "Powering off"
        if cmd == "brake release":
            return "Brake releasing" if c.brake_release() else "Failed to execute: brake release"
        if cmd == "close safety popup":
            return "closing safety popup"
        if cmd == "close popup":
            return "closing popup"
        if cmd == "restart safety":
            return "Restarting safety"
        if cmd in ("safetystatus", "safetymode"):
            label = "Safetystatus" if cmd == "safetystatus" else "Safetymode"
            return f"{label}: {SAFETY_NAMES.get(c.safety_mode, str(c.safety_mode))}"
        if cmd == "robotmode":
            return f"Robotmode: {ROBOT_MODE_NAMES.get(c.robot_mode, str(c.robot_mode))}"
        if cmd == "running":
            return f"Program running: {'true' if c.playing else 'false'}"
        if cmd == "programstate":
            name = c.program.name if c.program else "<unnamed>"
            return f"{'PLAYING' if c.playing else 'STOPPED'} {name}"
        if cmd == "quit":
            return "Disconnected"
        return f"could not understand: '{command}'"
