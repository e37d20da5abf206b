"""Fault injection: the names the sim channel's `fault` command accepts and what each does."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Protocol

from vservo.sim_backends.ur_emulator.controller import Controller
from vservo.sim_backends.ur_emulator.net import TcpServer
from vservo.sim_backends.ur_emulator.rtde_server import RtdeServer

log = logging.getLogger("ur_emulator.faults")


class FaultTarget(Protocol):
    controller: Controller
    rtde: RtdeServer

    @property
    def ur_servers(self) -> list[TcpServer]: ...


def _freeze(e: FaultTarget, mode: str = "silent", **_: object) -> dict:
    if mode not in ("silent", "stale"):
        raise ValueError("freeze-stream mode must be 'silent' (no packages) or 'stale' (timestamp frozen)")
    e.rtde.set_freeze(mode)
    return {"mode": mode}


def _drop(e: FaultTarget, **_: object) -> dict:
    return {"closed": sum(s.close_clients() for s in e.ur_servers)}


def _refuse(e: FaultTarget, on: bool = True, **_: object) -> dict:
    for s in e.ur_servers:
        if on:
            s.stop_listening()
        else:
            s.listen()
    return {"on": bool(on)}


FAULTS: dict[str, Callable[..., dict]] = {
    "protective-stop": lambda e, **_: e.controller.protective_stop("injected fault") or {},
    "e-stop": lambda e, **_: e.controller.emergency_stop() or {},
    "clear-e-stop": lambda e, **_: e.controller.clear_emergency_stop() or {},
    "freeze-stream": _freeze,
    "unfreeze-stream": lambda e, **_: e.rtde.set_freeze(None) or {},
    "drop-sockets": _drop,
    "refuse-connections": _refuse,
}


def inject(target: FaultTarget, name: str, **kw: object) -> dict:
    """Apply fault `name`; ValueError for an unknown name or argument."""
    if name not in FAULTS:
        raise ValueError(f"unknown fault {name!r}; known: {', '.join(FAULTS)}")
    log.warning("fault injected: %s %s", name, kw or "")
    return FAULTS[name](target, **kw)
