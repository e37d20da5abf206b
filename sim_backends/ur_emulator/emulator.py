"""One emulated UR controller: the controller model, its three UR ports, the sim channel and the thread
that advances controller time at the profile's rate and streams RTDE data."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from vservo.servo.kinematics import get_model
from vservo.servo.se3 import ur_pose_to_matrix
from vservo.sim_backends.ur_emulator.arrival import kernel_now
from vservo.sim_backends.ur_emulator.controller import Controller
from vservo.sim_backends.ur_emulator.dashboard import Dashboard
from vservo.sim_backends.ur_emulator.joint_mirror import JointMirror
from vservo.sim_backends.ur_emulator.net import TcpServer
from vservo.sim_backends.ur_emulator.profiles import PROFILES
from vservo.sim_backends.ur_emulator.rtde_server import RtdeServer
from vservo.sim_backends.ur_emulator.script_server import ScriptServer
from vservo.sim_backends.ur_emulator.sim_channel import SIM_PORT, SimChannel

log = logging.getLogger("ur_emulator")

# a UR5e pose away from singularities and limits: tool pointing down in front of the base
DEFAULT_Q = np.radians([0.0, -90.0, 90.0, -90.0, -90.0, 0.0])
MAX_CATCH_UP = 25  # periods run back to back after a stall before controller time gives up on wall time


@dataclass(frozen=True)
class EmulatorOptions:
    """What an emulator is started with: its address, the controller generation (default: the arm's), the
    arm (default: the generation's UR5), the controller's TCP offset (a UR pose: x y z m, rotation vector
    rad), the start joints (rad), the sim channel's port and the protective stop's unlock delay (s).
    One object for the emulator, its command line (argv, from_args) and the process that starts it."""

    host: str
    profile: str | None = None
    initial_q: tuple[float, ...] | None = None
    sim_port: int = SIM_PORT
    unlock_delay: float = 5.0
    model: str | None = None
    tcp_offset: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("initial_q", "tcp_offset"):
            value = getattr(self, name)
            if value is not None:
                floats = tuple(float(v) for v in np.asarray(value, dtype=float).ravel())
                object.__setattr__(self, name, floats)

    def argv(self) -> list[str]:
        """The command line `python -m vservo.sim_backends.ur_emulator` takes for these options."""
        args = ["--host", self.host, "--sim-port", str(self.sim_port), "--unlock-delay",
                repr(float(self.unlock_delay))]
        if self.profile is not None:
            args += ["--profile", self.profile]
        if self.model is not None:
            args += ["--model", self.model]
        if self.tcp_offset is not None:
            args += ["--tcp-offset", *map(repr, self.tcp_offset)]
        if self.initial_q is not None:
            args += ["--initial-q", *map(repr, self.initial_q)]
        return args

    @classmethod
    def from_args(cls, args: object) -> EmulatorOptions:
        """From the parsed command line (ur_emulator/__main__.py)."""
        return cls(args.host, args.profile, args.initial_q, args.sim_port, args.unlock_delay,  # type: ignore[attr-defined]
                   args.model, args.tcp_offset)  # type: ignore[attr-defined]


class Emulator:
    def __init__(self, options: EmulatorOptions) -> None:
        host, profile, initial_q = options.host, options.profile, options.initial_q
        sim_port, unlock_delay, model, tcp_offset = (options.sim_port, options.unlock_delay, options.model,
                                                     options.tcp_offset)
        # no model: the UR5 of the profile's generation (ur5e on e-Series, ur5 on CB3)
        arm = get_model(model or ("ur5" if profile == "cb3" else "ur5e"))
        profile = profile or arm.generation
        if profile not in PROFILES:
            raise ValueError(f"unknown profile {profile!r}; known: {', '.join(PROFILES)}")
        if profile != arm.generation:
            raise ValueError(f"a {arm.name} runs on a {arm.generation} controller, not {profile}")
        if tcp_offset is not None:  # UR pose (x, y, z, rx, ry, rz) of the TCP in the flange
            arm = arm.with_tcp(ur_pose_to_matrix(tcp_offset))
        self.host = host
        q0 = DEFAULT_Q if initial_q is None else np.asarray(initial_q, dtype=float)
        # the RTDE watchdog judged on the kernel's receive clock, as a controller of its own would
        self.controller = Controller(PROFILES[profile], q0, unlock_delay, arm, watchdog_clock=kernel_now)
        self.rtde = RtdeServer(host, self.controller)
        self.dashboard = Dashboard(host, self.controller)
        self.script = ScriptServer(host, self.controller)
        self.sim = SimChannel(host, sim_port, self)
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        self.joint_mirror: JointMirror | None = None  # the arm's angles for the simulated camera

    @property
    def ur_servers(self) -> list[TcpServer]:
        return [self.dashboard.server, self.script.server, self.rtde.server]

    def start(self) -> None:
        """Listen on every port (HardwareError when one is taken, or when there is no shared memory for
        the joint mirror) and start controller time."""
        try:
            for s in [*self.ur_servers, self.sim.server]:
                s.listen()
            self.joint_mirror = JointMirror.create(self.host)
        except Exception:
            self.close()
            raise
        self.joint_mirror.publish(self.controller.t, self.controller.q)
        self._ticker = threading.Thread(target=self._run, name="controller", daemon=True)
        self._ticker.start()

    def close(self) -> None:
        self._stop.set()
        for s in [*self.ur_servers, self.sim.server]:
            s.close()
        if self._ticker is not None:
            self._ticker.join(timeout=2.0)
        if self.joint_mirror is not None:
            self.joint_mirror.close(unlink=True)
            self.joint_mirror = None

    def _run(self) -> None:
        dt = self.controller.dt
        next_tick = time.monotonic() + dt
        while not self._stop.is_set():
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            behind = int((time.monotonic() - next_tick) / dt)
            if behind > MAX_CATCH_UP:  # starved for long: resynchronise instead of racing
                log.debug("controller thread %d periods late", behind)
                next_tick = time.monotonic()
                behind = 0
            try:  # the RTDE watchdog, judged on the kernel's clock whatever this thread's delay
                self.rtde.check_quiet()
            except Exception:
                log.exception("RTDE watchdog check failed")
            for _ in range(behind + 1):
                try:
                    snapshot = self.controller.step()
                    self.rtde.publish(self.controller.ticks, snapshot)
                    if self.joint_mirror is not None:
                        self.joint_mirror.publish(snapshot["t"], snapshot["q"])
                except Exception:  # a bug must show in the log, not silently end controller time
                    log.exception("controller period failed")
                next_tick += dt
