"""The emulated UR controller: arm state, safety state, RTDE registers and watchdog, and a mirror of the
ur-rtde 1.6.5 control script's main loop (docs/facts/ur-rtde-facts.md, "Mirroring the control script").

No URScript interpreter: the uploaded `rtde_control` program is recognised and its command handshake is
reproduced here. Everything runs under `self.lock`; `step()` advances one controller period.

The RTDE watchdog (rtde_watchdog.py) is judged on `watchdog_clock`, the clock its inputs' arrival times
are given in (the kernel's receive clock in the emulator, which also reports when its sockets are
empty: `note_quiet`); without one, on controller time, every write arriving at the current period.
"""

from __future__ import annotations

import hashlib
import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vservo.servo.kinematics import MODELS, URModel
from vservo.servo.se3 import matrix_to_ur_pose, ur_pose_to_matrix
from vservo.sim_backends.ur_emulator.motion import PROGRAM_STOP_DECEL, PROTECTIVE_STOP_DECEL, Motion
from vservo.sim_backends.ur_emulator.profiles import Profile
from vservo.sim_backends.ur_emulator.rtde_types import N_REGISTERS, register_ref
from vservo.sim_backends.ur_emulator.rtde_watchdog import RtdeWatchdog

Array = NDArray[np.float64]
log = logging.getLogger("ur_emulator.controller")

# command ids of the ur-rtde 1.6.5 control script (rtde.h RobotCommand::Type, rtde_control.script)
CMD_NONE, CMD_SPEEDJ, CMD_SPEEDL, CMD_SERVOJ = 0, 9, 10, 11
CMD_SPEED_STOP, CMD_SERVO_STOP, CMD_PROTECTIVE_STOP = 15, 16, 31
CMD_STOPL, CMD_STOPJ, CMD_SET_WATCHDOG, CMD_STOP_SCRIPT = 33, 34, 35, 255
CMD_SET_TCP, CMD_GET_TCP_OFFSET = 29, 40  # set_tcp(pose); get_tcp_offset() to output float registers 0-5
# real-time ids: processed every period, answered with "ready" (1) instead of "done" (2)
RT_IDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
READY, DONE = 1, 2

SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
ROBOT_POWER_OFF, ROBOT_IDLE, ROBOT_RUNNING = 3, 5, 7
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2
# status bits (RTDE guide): safety bit 0 normal, 2 protective stop, 6 robot e-stop, 7 e-stop;
# robot bit 0 powered, bit 1 program running
SAFETY_BIT_NORMAL, SAFETY_BIT_PROTECTIVE, SAFETY_BIT_ROBOT_ESTOP, SAFETY_BIT_ESTOP = 0, 2, 6, 7
ROBOT_BIT_POWER, ROBOT_BIT_PROGRAM = 0, 1

UNLOCK_REFUSED = (
    "Cannot unlock protective stop until 5s after occurrence. "
    "Always inspect cause of protective stop before unlocking"
)
_OFFSET_INJECTION = re.compile(r"# int register offset\n\s*(\d+)")
_PROGRAM_NAME = re.compile(r"^(?:def|sec)\s+(\w+)\s*\(")


@dataclass
class Program:
    name: str
    sha256: str
    reg_offset: int  # 0, or 24 with FLAG_UPPER_RANGE_REGISTERS
    text: str


def parse_program(text: str) -> Program:
    """Name, hash and injected register offset of an uploaded script."""
    m = _PROGRAM_NAME.match(text)
    off = _OFFSET_INJECTION.search(text)
    return Program(
        name=m.group(1) if m else "<unnamed>",
        sha256=hashlib.sha256(text.encode()).hexdigest(),
        reg_offset=int(off.group(1)) if off else 0,
        text=text,
    )


class Controller:
    def __init__(self, profile: Profile, q0: ArrayLike, unlock_delay: float = 5.0,
                 arm: URModel | None = None, watchdog_clock: Callable[[], float] | None = None) -> None:
        self.lock = threading.RLock()
        self.watchdog_clock = watchdog_clock
        self.profile = profile
        self.arm = arm or MODELS["ur5e"]  # the arm and its TCP offset (arm.X_EP)
        self.dt = profile.dt
        self.unlock_delay = float(unlock_delay)
        self.t = 0.0
        self.ticks = 0
        self.q = np.asarray(q0, dtype=float).copy()
        self.qd = np.zeros(6)
        self.qdd = np.zeros(6)
        self.motion = Motion()
        self.robot_mode = ROBOT_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.estop = False
        self.t_protective_stop = -np.inf  # host-monotonic: the refusal is a wall-clock rule
        self.runtime_state = RUNTIME_STOPPED
        self.program: Program | None = None  # the program playing (or last played)
        self.scripts: list[str] = []  # sha256 of every uploaded script, in order
        self.last_script_text: str | None = None
        self.stop_reason: str | None = None
        self.stop_t: float | None = None  # controller time of the last program stop
        self.watchdog: RtdeWatchdog | None = None
        self.in_int = [0] * N_REGISTERS
        self.in_double = [0.0] * N_REGISTERS
        self.out_int = [0] * N_REGISTERS
        self.out_double = [0.0] * N_REGISTERS
        self.inputs: dict[str, object] = {}  # other writable inputs (external_force_torque, ...)
        self._executing = False  # the script's `executing_cmd`
        self._busy: Callable[[], bool] | None = None  # a blocking command still running
        self._speeding = False  # the script's `is_speeding` (its speed thread keeps re-issuing speedl)
        self._speed_linear = True  # the script's `speed_type == 0`
        self._warned: set[int] = set()
        self._kin_q: Array | None = None
        self._kin: tuple[list[Array], Array] = ([], np.zeros((6, 6)))
        self._elbow_prev = self._kinematics()[0][2][:3, 3]
        self._snapshot = self._make_snapshot()

    def _kinematics(self) -> tuple[list[Array], Array]:
        """(DH frames, geometric Jacobian) at the current q, recomputed only when q changed."""
        if self._kin_q is None or not np.array_equal(self._kin_q, self.q):
            self._kin = (self.arm.joint_frames(self.q), self.arm.jacobian(self.q))
            self._kin_q = self.q.copy()
        return self._kin

    # ---------------------------------------------------------------- inputs from RTDE clients
    def write_inputs(self, values: dict[str, object], arrival: float | None = None) -> None:
        """One input data package: registers and other inputs; feeds the watchdog."""
        self.write_input_batch([values], arrival)

    def write_input_batch(self, packages: list[dict[str, object]], arrival: float | None = None) -> None:
        """Input data packages read together, in order, the newest having arrived at `arrival` (on
        watchdog_clock; None: now). Each write of the watched register is an update of the watchdog."""
        with self.lock:
            updates = 0
            for values in packages:
                for name, value in values.items():
                    ref = register_ref(name)
                    if ref is not None:
                        regs = self.in_int if ref[1] == "int" else self.in_double
                        regs[ref[2]] = value
                    else:
                        self.inputs[name] = value
                    if self.watchdog is not None and name == self.watchdog.register:
                        updates += 1
            if updates and self.watchdog is not None:
                self._judge(self.watchdog.fed(self._watchdog_now() if arrival is None else arrival, updates))

    def note_quiet(self, at: float) -> None:
        """Every input that had arrived by `at` (watchdog_clock) has been written: the watchdog can tell
        whether it expired."""
        with self.lock:
            if self.watchdog is not None:
                self._judge(self.watchdog.quiet(at))

    def _watchdog_now(self) -> float:
        return self.watchdog_clock() if self.watchdog_clock is not None else self.t

    def _judge(self, expired_at: float | None) -> None:
        wd = self.watchdog
        if expired_at is not None and wd is not None:
            late_ms = (self._watchdog_now() - expired_at) * 1e3
            self.stop_program(f"RTDE watchdog: {wd.register} not updated within {wd.period_s:.3g} s")
            log.info("RTDE watchdog expired (judged %.0f ms after its deadline)", late_ms)

    # ---------------------------------------------------------------- programs
    @property
    def playing(self) -> bool:
        return self.runtime_state == RUNTIME_PLAYING

    def start_program(self, text: str) -> Program:
        """A script arrived on port 30003: record its hash and, if it is the control script, run it."""
        program = parse_program(text)
        with self.lock:
            self.scripts.append(program.sha256)
            self.last_script_text = text
            log.info("script %s received: %d bytes, sha256 %s", program.name, len(text), program.sha256)
            if self.playing:
                self.stop_program("replaced by a new script")
            if self.safety_mode != SAFETY_NORMAL or self.robot_mode != ROBOT_RUNNING:
                log.warning(
                    "script %s not started: robot not ready (safety mode %d, robot mode %d)",
                    program.name,
                    self.safety_mode,
                    self.robot_mode,
                )
                return program
            if program.name != "rtde_control":
                log.warning("script %s not emulated: only rtde_control runs", program.name)
                return program
            self._run(program)
        return program

    def _run(self, program: Program) -> None:
        self.program = program
        self.runtime_state = RUNTIME_PLAYING
        self.stop_reason = None
        self._executing, self._busy, self._speeding = False, None, False
        self.out_int[program.reg_offset] = READY  # signal_ready() before the main loop

    def replay_program(self) -> bool:
        """Dashboard `play`: restart the last control script."""
        with self.lock:
            if self.program is None or self.safety_mode != SAFETY_NORMAL or self.robot_mode != ROBOT_RUNNING:
                return False
            if not self.playing:
                self._run(self.program)
            return True

    def stop_program(self, reason: str, decel: float = PROGRAM_STOP_DECEL) -> None:
        """Any program stop: motion decelerates, watchdogs are removed (UR does so on program stop)."""
        with self.lock:
            if self.playing:
                log.info("program stopped: %s", reason)
                self.stop_reason, self.stop_t = reason, self.t
            self.runtime_state = RUNTIME_STOPPED
            self.watchdog = None
            self._busy, self._executing, self._speeding = None, False, False
            self.motion.halt(decel)

    # ---------------------------------------------------------------- safety
    def protective_stop(self, reason: str) -> None:
        with self.lock:
            if self.estop or self.safety_mode == SAFETY_PROTECTIVE_STOP:
                return
            log.warning("protective stop: %s", reason)
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.t_protective_stop = time.monotonic()
            self.stop_program(f"protective stop: {reason}", PROTECTIVE_STOP_DECEL)
            self.stop_reason = f"protective stop: {reason}"

    def unlock_protective_stop(self) -> str | None:
        """None when released (or nothing to release), else the controller's refusal."""
        with self.lock:
            if self.safety_mode != SAFETY_PROTECTIVE_STOP:
                return None
            if time.monotonic() - self.t_protective_stop < self.unlock_delay:
                return UNLOCK_REFUSED
            self.safety_mode = SAFETY_NORMAL
            log.info("protective stop released")
            return None

    def emergency_stop(self) -> None:
        with self.lock:
            log.warning("emergency stop")
            self.estop = True
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.stop_program("emergency stop", PROTECTIVE_STOP_DECEL)
            self.stop_reason = "emergency stop"
            self.robot_mode = ROBOT_POWER_OFF

    def clear_emergency_stop(self) -> None:
        """E-stop button released: safety normal again, the arm stays powered off until power on."""
        with self.lock:
            if self.estop:
                log.info("emergency stop released")
            self.estop = False
            if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                self.safety_mode = SAFETY_NORMAL

    def power(self, on: bool) -> bool:
        with self.lock:
            if not on:
                self.stop_program("power off")
                self.robot_mode = ROBOT_POWER_OFF
                return True
            if self.estop:
                return False
            if self.robot_mode == ROBOT_POWER_OFF:
                self.robot_mode = ROBOT_IDLE
            return True

    def brake_release(self) -> bool:
        with self.lock:
            if self.robot_mode in (ROBOT_IDLE, ROBOT_RUNNING) and not self.estop:
                self.robot_mode = ROBOT_RUNNING
                return True
            return False

    def set_q(self, q: ArrayLike) -> None:
        """Teleport (test setup): the arm stands still at q."""
        q = np.asarray(q, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError("q must be 6 finite joint angles (rad)")
        with self.lock:
            self.q, self.qd, self.qdd = q.copy(), np.zeros(6), np.zeros(6)
            self.motion = Motion()
            self._elbow_prev = self._kinematics()[0][2][:3, 3]
            self._snapshot = self._make_snapshot()

    # ---------------------------------------------------------------- the control script mirror
    def _script_tick(self) -> None:
        """One pass of rtde_control's main loop (rtde_control.script, NODE_CONTROL_LOOP)."""
        assert self.program is not None
        off = self.program.reg_offset
        if self._busy is not None:  # a blocking command (stopl, stopj) is still executing
            if self._busy():
                self._busy = None
                self.out_int[off] = DONE  # signal_done_with_cmd()
            return
        cmd = self.in_int[off]
        if cmd in RT_IDS:
            self._process(cmd, off)
            if self.playing:
                self.out_int[off] = READY
        elif cmd == CMD_NONE:
            self._executing = False
            self.out_int[off] = READY
        elif not self._executing:
            self._executing = True
            self._process(cmd, off)
            if self.playing and self._busy is None:
                self.out_int[off] = DONE

    def _floats(self, off: int, n: int) -> Array:
        return np.array(self.in_double[off : off + n], dtype=float)

    def _stop_motion(self, decel: float, linear: bool) -> None:
        self.motion.stop(decel, linear, self._snapshot["V_B"])
        self._busy = lambda: not self.motion.stopping

    def _process(self, cmd: int, off: int) -> None:
        """process_cmd(cmd) for the commands the emulator models."""
        if cmd == CMD_SPEEDL:
            self._speeding, self._speed_linear = True, True
            self.motion.speedl(self._floats(off, 6), self.in_double[off + 6], self._snapshot["V_B"])
        elif cmd == CMD_SPEEDJ:
            self._speeding, self._speed_linear = True, False
            self.motion.speedj(self._floats(off, 6), self.in_double[off + 6])
        elif cmd == CMD_SPEED_STOP:
            self._speeding = False  # kill speed_thrd, then stopl / stopj by speed_type
            self._stop_motion(self.in_double[off], self._speed_linear)
        elif cmd in (CMD_SERVO_STOP, CMD_STOPL, CMD_STOPJ):
            # servo_stop / exec_stopl_stopj do not kill the speed thread: a running speedl continues
            if not self._speeding:
                self._stop_motion(self.in_double[off], cmd != CMD_STOPJ)
        elif cmd == CMD_PROTECTIVE_STOP:
            self.protective_stop("triggerProtectiveStop")
        elif cmd == CMD_SET_WATCHDOG:
            hz = float(self.in_double[off])
            register = f"input_int_register_{off}"
            self.watchdog = RtdeWatchdog(register, hz, self._watchdog_now()) if hz > 0 else None
            log.info("watchdog armed on %s at %.3g Hz", register, hz)
        elif cmd == CMD_STOP_SCRIPT:
            self.stop_program("stopScript")
        elif cmd == CMD_GET_TCP_OFFSET:
            self.out_double[off : off + 6] = [float(v) for v in matrix_to_ur_pose(self.arm.X_EP)]
        elif cmd == CMD_SET_TCP:
            self.arm = self.arm.with_tcp(ur_pose_to_matrix(self._floats(off, 6)))
            self._kin_q = None
        elif cmd not in self._warned:
            self._warned.add(cmd)
            log.warning("command %d accepted but not emulated (no motion, no result)", cmd)

    # ---------------------------------------------------------------- one controller period
    def step(self) -> dict:
        """Advance one period; returns the new output snapshot. On controller time every input written
        so far has arrived: the watchdog is judged here (with a watchdog_clock, by note_quiet)."""
        with self.lock:
            self.t = (self.ticks + 1) * self.dt
            self.ticks += 1
            if self.watchdog_clock is None:
                self.note_quiet(self.t)
            if self.playing:
                self._script_tick()
            self._integrate()
            self._snapshot = self._make_snapshot()
            return self._snapshot

    def _integrate(self) -> None:
        dt = self.dt
        J = self._kinematics()[1]
        qd_new = self.motion.joint_velocity(J, self.qd, dt)
        over = np.abs(qd_new) > self.arm.qd_cap * (1 + 1e-9)
        if over.any():
            j = int(np.argmax(over))
            self.protective_stop(f"joint {j} speed {np.degrees(qd_new[j]):.1f} deg/s over the limit")
            qd_new = self.motion.joint_velocity(J, self.qd, dt)  # halting from the last valid speed
        q_new = self.q + qd_new * dt
        outside = (q_new < self.arm.q_lo) | (q_new > self.arm.q_hi)
        if outside.any():
            j = int(np.argmax(outside))
            self.protective_stop(f"joint {j} position {np.degrees(q_new[j]):.1f} deg outside its limits")
            q_new = np.clip(q_new, self.arm.q_lo, self.arm.q_hi)
            qd_new = np.zeros(6)  # hard stop at the limit
            self.motion = Motion()
        self.qdd = (qd_new - self.qd) / dt
        self.q, self.qd = q_new, qd_new

    # ---------------------------------------------------------------- outputs
    @property
    def snapshot(self) -> dict:
        with self.lock:
            return self._snapshot

    def _status_bits(self) -> tuple[int, int]:
        safety = 0
        if self.safety_mode == SAFETY_NORMAL:
            safety |= 1 << SAFETY_BIT_NORMAL
        if self.safety_mode == SAFETY_PROTECTIVE_STOP:
            safety |= 1 << SAFETY_BIT_PROTECTIVE
        if self.estop:
            safety |= (1 << SAFETY_BIT_ROBOT_ESTOP) | (1 << SAFETY_BIT_ESTOP)
        robot = 0
        if self.robot_mode != ROBOT_POWER_OFF:
            robot |= 1 << ROBOT_BIT_POWER
        if self.playing:
            robot |= 1 << ROBOT_BIT_PROGRAM
        return robot, safety

    def _make_snapshot(self) -> dict:
        frames, J = self._kinematics()
        X_BP = frames[-1] @ self.arm.X_EP  # the TCP, as a controller reports it
        V_B = J @ self.qd
        elbow = frames[2][:3, 3]
        robot_bits, safety_bits = self._status_bits()
        snap = {
            "t": self.t,
            "q": self.q.copy(),
            "qd": self.qd.copy(),
            "qdd": self.qdd.copy(),
            "tcp_pose": matrix_to_ur_pose(X_BP),
            "V_B": V_B,
            "elbow_position": elbow,
            "elbow_velocity": (elbow - self._elbow_prev) / self.dt,
            "robot_mode": self.robot_mode,
            "safety_mode": self.safety_mode,
            "runtime_state": self.runtime_state,
            "robot_status_bits": robot_bits,
            "safety_status_bits": safety_bits,
            "in_int": list(self.in_int),
            "in_double": list(self.in_double),
            "out_int": list(self.out_int),
            "out_double": list(self.out_double),
            "inputs": dict(self.inputs),
        }
        self._elbow_prev = elbow
        return snap

    def summary(self) -> dict:
        """The sim channel's `state` reply."""
        with self.lock:
            s = self._snapshot
            return {
                "q": s["q"].tolist(),
                "qd": s["qd"].tolist(),
                "t": s["t"],
                "tcp_pose": s["tcp_pose"].tolist(),
                "tcp_speed": float(np.linalg.norm(s["V_B"][:3])),
                "tcp_twist": s["V_B"].tolist(),  # (v, ω) in the base frame, as the controller computes it
                "safety_mode": self.safety_mode,
                "robot_mode": self.robot_mode,
                "runtime_state": self.runtime_state,
                "program_running": self.playing,
                "protective_stop": self.safety_mode == SAFETY_PROTECTIVE_STOP,
                "estop": self.estop,
                "script_sha256": self.scripts[-1] if self.scripts else None,
                "scripts_sha256": list(self.scripts),
                "watchdog_hz": self.watchdog.min_hz if self.watchdog else None,
                "stop_reason": self.stop_reason,
                "stop_t": self.stop_t,
                "profile": self.profile.name,
                "model": self.arm.name,
                "rate_hz": self.profile.rate_hz,
            }
