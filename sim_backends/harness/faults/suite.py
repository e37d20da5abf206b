"""The fault-injection suite: for each fault, servo a simulated cell (UR controller emulator + rendered
camera + the real ur-rtde client), inject the fault while the arm moves, and measure the time from the
injection to standstill from the emulator's own joint speeds (sampled over its sim channel, not through
the daemon). Every fault must end in standstill within two frame periods plus the watchdog period,
plus the braking time from the speed the arm had (v / stop deceleration; the bound of the issue counts
reaction time only).

Faults: camera (sim_backends/faulty_camera.py), detector (sim_backends/harness/faults/injectors.py),
controller (the emulator's fault injection) and `daemon-kill` (kill -9 of a `vservo serve` or `vservo run`
process: its robot-link child must stop the arm)."""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import signal
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Self

import numpy as np

from vservo.daemon.app.cell import Cell, Wrappers, in_process_robot, sim_initial_q
from vservo.daemon.app.run import make_loop
from vservo.daemon.config import Config, load_config
from vservo.daemon.loop import LoopGuards, ServoLoop
from vservo.daemon.state_machine import State, StateMachine
from vservo.drivers.child_command import module_command
from vservo.drivers.recording import channels as ch
from vservo.drivers.robot_link.dashboard import Dashboard
from vservo.drivers.robot_link.proxy import supervised_robot
from vservo.servo.errors import HardwareError, InputError, VservoError
from vservo.servo.kinematics import get_model
from vservo.servo.robot_state import REST_RAD_S
from vservo.servo.stop_reason import StopCode, StopReason
from vservo.sim_backends.faulty_camera import CAMERA_FAULTS, CONTINUING_CAMERA_FAULTS, FaultyCamera
from vservo.sim_backends.harness.faults.injectors import DETECTOR_FAULTS, FaultyDetector
from vservo.sim_backends.ur_emulator.link import EmulatorLink, EmulatorProcess

log = logging.getLogger(__name__)

EMULATOR_FAULTS = {  # suite name -> (emulator fault, arguments)
    "robot-stream-frozen": ("freeze-stream", {"mode": "stale"}),
    "sockets-dropped": ("drop-sockets", {}),
    "protective-stop": ("protective-stop", {}),
    "e-stop": ("e-stop", {}),
}
FAULT_NAMES = ("camera-stall", "frame-drop", "tag-occluded", "corner-outlier", "nan-depth",
               "robot-stream-frozen", "sockets-dropped", "protective-stop", "e-stop", "loop-overrun",
               "daemon-kill")
# Applied before the user's --set values. 320x240 quarters the rendering and detection work, so that the
# suite measures the daemon, not a starved 2-core machine; a stop deceleration of 4 (m/s², rad/s²) lets
# speedStop, which blocks until standstill, finish from the ~0.27 rad/s the sim arm reaches within the
# 100 ms RTDE watchdog period (with the sim.yaml default of 2 the controller stops the program
# mid-brake: still a standstill, but the program must be re-uploaded).
# Faults the servo must ride through (no hold, convergence, the same limits) rather than stop on; they
# need a board target (`--set target.board=board_2x2.yaml`): half its markers are covered mid-run.
CONTINUING_FAULTS = CONTINUING_CAMERA_FAULTS
TARGET_HOLDS = (StopCode.TAG_LOST, StopCode.DETECTION_OUTLIER)
SUITE_OVERRIDES = ("camera.width=320", "camera.height=240", "robot.stop_decel_m_s2=4")
MOVING = 0.02  # inject once the TCP moves at least this fast (m/s or rad/s)
EARLY_END = "run ended before the fault"


def overrun_delay_s(rate_hz: float, command_timeout_s: float) -> float:
    """The processing time the loop-overrun fault adds to each tick: just over the loop's overrun budget
    (3 periods, daemon/loop.py LoopGuards), which the sleep alone exceeds, so every tick overruns. The
    rest of the tick (render, detection, command) comes on top and must stay under the pipeline's
    frame-interval limit (4 periods), or the run would end on late frames before five overruns in a row
    end it: the delay is the budget plus 3 ms, no more."""
    return LoopGuards.for_rate(rate_hz, command_timeout_s).overrun.budget_s + 0.003


@dataclass
class FaultResult:
    fault: str
    stop_latency_ms: float | None  # injection → standstill (None: never at rest)
    final_state: str
    reason: str  # the first stop or hold after the injection
    standstill: bool  # at rest at the end, and stayed at rest
    bound_ms: float  # 2 frame periods + watchdog period + braking from speed_at_fault
    speed_at_fault: float  # max(|v| m/s, |ω| rad/s) of the TCP when the fault hit
    within_bound: bool
    reaction_ms: float | None = None  # injection → the arm braking (decelerating like a stop)
    end_reason: str = ""  # why the run ended (or "loop still blocked")
    reasons: list[str] = field(default_factory=list)  # every stop, hold and transition reason after it
    ended_early: bool = False  # the run had ended before the fault could hit it
    t_fault: float = 0.0  # host-monotonic time of the injection (for checks on samples of one's own)

    @property
    def ok(self) -> bool:
        """The fault hit a moving run, and the arm came to rest within the bound and stayed there. A run
        that had ended before the fault tested nothing: never a pass."""
        return self.standstill and self.within_bound and not self.ended_early

    def to_json(self) -> dict:
        d = asdict(self)
        d["stop_latency_ms"] = None if self.stop_latency_ms is None else round(self.stop_latency_ms, 1)
        d["bound_ms"] = round(self.bound_ms, 1)
        d["ok"] = self.ok
        return d


@dataclass
class ContinuingResult:
    """A fault the run must ride through: did it converge, with no hold for the target, within the
    limits, and on which markers after the fault."""

    fault: str
    converged: bool
    end_reason: str
    target_holds: list[str]  # holds for the target (tag-lost, detection-outlier) after the fault
    holds: list[str]  # every stop and hold after the fault
    covered: list[int]
    markers_used: list[list[int]]  # the set of markers each tick after the fault rested on (distinct)
    peak_limit_fraction: float  # max over the run of max(|v| / max_linear, |ω| / max_angular)
    ended_early: bool = False

    @property
    def ok(self) -> bool:
        return (self.converged and not self.target_holds and not self.ended_early
                and self.peak_limit_fraction <= 1.01)

    def to_json(self) -> dict:
        return {**asdict(self), "peak_limit_fraction": round(self.peak_limit_fraction, 4), "ok": self.ok}


def _tcp_speeds(state: dict) -> tuple[float, float]:
    """(|v| m/s, |ω| rad/s) of the TCP twist J(q)·qd, from an emulator state."""
    V = get_model(state.get("model", "ur5e")).jacobian(np.asarray(state["q"], dtype=float)) \
        @ np.asarray(state["qd"], dtype=float)
    return float(np.linalg.norm(V[:3])), float(np.linalg.norm(V[3:]))


def _braking_speed(state: dict) -> float:
    """max(|v|, |ω|) of the TCP twist, from an emulator state."""
    return max(_tcp_speeds(state))


class _ServoRun:
    """One servo run of the suite in a thread of its own: the cell with the suite's camera and detector
    wrappers, its loop, and how it ended (the summary, or the error, latched as a FAULT)."""

    def __init__(self, config: Config, supervised: bool, wrappers: Wrappers, name: str,
                 stop: threading.Event | None = None, tap=None) -> None:
        self.config, self.supervised, self.wrappers = config, supervised, wrappers
        self.stop, self.tap = stop, tap
        self.sm = StateMachine()
        self.loop: ServoLoop | None = None
        self.summary = None
        self.error: str | None = None
        self.thread = threading.Thread(target=self._servo, name=f"fault-{name}", daemon=True)

    def _servo(self) -> None:
        sm = self.sm
        try:
            sm.transition(State.CONNECTING, "fault suite")
            robot = supervised_robot if self.supervised else in_process_robot
            with Cell(self.config, replace(self.wrappers, robot=robot)) as cell:
                sm.transition(State.READY, "connected")
                self.loop = make_loop(cell.parts, self.config, sm, self.stop, tap=self.tap)
                self.summary = self.loop.run()
        except VservoError as exc:
            self.error = exc.reason
            if sm.state is not State.FAULT:
                sm.fault(str(exc.stop_reason), code=exc.stop_reason.code)
        except Exception as exc:  # recorded, never a traceback for the suite's user
            why = StopReason.from_error(exc)
            self.error = str(why)
            sm.fault(str(why), code=why.code)

    def stops_since(self, t: float) -> list[StopReason]:
        """Every stop and hold of the run from host time t on."""
        return [why for ts, why in (self.loop.stops if self.loop else []) if ts >= t]

    def end_reason(self, still: str) -> str:
        """Why the run ended; `still` when it has not."""
        return self.summary.stop_reason if self.summary else str(self.error or still)

    @property
    def ended_early(self) -> bool:
        return not self.thread.is_alive() or self.sm.state not in (State.SERVOING, State.HOLDING)


class EmulatorSampler:
    """Reads the emulator's state every `period_s` in a thread of its own, handing each to `sample`; a
    state the emulator cannot give (HardwareError) is skipped."""

    name = "emulator-sampler"

    def __init__(self, link: EmulatorLink, period_s: float = 0.004) -> None:
        self.link, self.period_s = link, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                s = self.link.state()
            except HardwareError:
                continue
            self.sample(s)

    def sample(self, state: dict) -> None:
        raise NotImplementedError


class SpeedProbe(EmulatorSampler):
    """Samples the emulator's joint speeds every `period_s` in a thread: (host time, max |qd|, braking
    speed), the braking speed being max(|v|, |ω|) of the TCP twist J(q)·qd, since speedStop(a)
    decelerates both at a (sim_backends/ur_emulator/motion.py ramp_twist)."""

    name = "fault-probe"

    def __init__(self, link: EmulatorLink, period_s: float = 0.004,
                 speed: Callable[[dict], float] | None = None) -> None:
        super().__init__(link, period_s)
        self.speed = speed or _braking_speed  # of one emulator state
        self.samples: list[tuple[float, float, float]] = []

    def sample(self, state: dict) -> None:
        qd = np.asarray(state["qd"], dtype=float)
        self.samples.append((time.monotonic(), float(np.max(np.abs(qd))), self.speed(state)))

    def speed_before(self, t: float) -> float:
        before = [v for ts, _, v in self.samples if ts <= t]
        return before[-1] if before else 0.0

    def wait_moving(self, speed: float, timeout: float, alive: threading.Thread | None = None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.samples and self.samples[-1][2] >= speed:
                return True
            if alive is not None and not alive.is_alive():
                return False
            time.sleep(self.period_s)
        return False

    def wait_peak(self, timeout: float) -> None:
        """Waits while the TCP speeds up (at most `timeout`), so faults hit a fast-moving arm."""
        deadline, best = time.monotonic() + timeout, 0.0
        while time.monotonic() < deadline:
            time.sleep(0.05)
            v = self.samples[-1][2] if self.samples else 0.0
            if v < best:
                return
            best = v

    def braking_since(self, t_fault: float, decel: float) -> float | None:
        """When the arm is first seen decelerating at least half as hard as a stop (`decel`) after
        t_fault: the reaction, as distinct from the law's own gentle slow-down near its goal. The last
        sample before the fault starts the search, so a stop completed within one sampling period (the
        controller's own protective stop) is seen too; the time returned is the sample that shows the
        braking, an upper bound on its start."""
        before = [(ts, v) for ts, _, v in self.samples if ts < t_fault][-1:]
        after = before + [(ts, v) for ts, _, v in self.samples if ts >= t_fault]
        for (t0, v0), (t1, v1) in itertools.pairwise(after):
            if t1 > t0 and (v0 - v1) / (t1 - t0) >= 0.5 * decel:
                return t0 if t0 >= t_fault else t1
        return None

    def rest_since(self, t_fault: float) -> float | None:
        """Start of the final stretch at rest after t_fault (None when the last sample moves)."""
        after = [(ts, qd) for ts, qd, _ in self.samples if ts >= t_fault]
        if not after or after[-1][1] >= REST_RAD_S:
            return None
        since = after[-1][0]
        for ts, qd in reversed(after):
            if qd >= REST_RAD_S:
                break
            since = ts
        return since


@contextlib.contextmanager
def suite_on(host: str, config_path: str | os.PathLike[str], extra: Sequence[str] = (),
             supervised: bool = True) -> Iterator[FaultSuite]:
    """A FaultSuite on its own emulator at `host`, started for it and stopped after: the config at
    `config_path` with the suite's overrides (SUITE_OVERRIDES, then `extra`), the arm at the cell's start."""
    overrides = [*SUITE_OVERRIDES, *extra, f"robot.host={host}", "sim.emulator.start=false"]
    config = load_config(config_path, overrides)
    if config.sim is None:
        raise HardwareError("fault suite: needs a sim config (emulator and rendered camera)")
    q0 = sim_initial_q(config, config.sim)
    with EmulatorProcess(host, profile=config.sim.emulator.profile, initial_q=q0, unlock_delay=0.0):
        yield FaultSuite(config, overrides, supervised=supervised)


class FaultSuite:
    """Runs faults on one emulator at `config.robot.host` (started by the caller, sim.emulator.start
    false). `overrides` are the --set values `config` was loaded with (for the daemon-kill subprocess)."""

    def __init__(self, config: Config, overrides: list[str] | None = None, settle_s: float = 0.3,
                 supervised: bool = True) -> None:
        if config.sim is None:
            raise HardwareError("fault suite: needs a sim config (emulator and rendered camera)")
        self.config = config
        self.overrides = list(overrides or [])
        self.link = EmulatorLink(config.robot.host)
        self.dashboard = Dashboard(config.robot.host)
        self.q0 = sim_initial_q(config, config.sim)
        self.settle_s = settle_s
        self._blocked: threading.Thread | None = None
        # supervised (default): the robot behind the child-process link (as `vservo serve` and `vservo
        # run` run it), and the daemon killed is a `vservo serve`; else the in-process client (URRobot),
        # whose blocked calls (frozen stream) leave a run, its camera and its EGL context behind in this
        # process, and the daemon killed is a `vservo run`
        self.supervised = supervised
        period = 1.0 / config.camera.rate_hz
        self.reaction_bound_s = 2.0 * period + 1.0 / config.robot.watchdog_hz

    def run(self, names: list[str] | tuple[str, ...] = FAULT_NAMES) -> list[FaultResult]:
        return [self.run_one(name) for name in names]

    def run_collision(self, name: str):
        """A collision case (faults/collision.py COLLISION_CASES): the arm driven into the cell or itself
        must stop before the clearance with the pair named."""
        from vservo.sim_backends.harness.faults.collision import run_case

        return run_case(self, name)

    def run_one(self, name: str, attempts: int = 3) -> FaultResult:
        """One fault; a run that ended, or held, before the fault could hit a moving arm (a healthy run
        stopped by load, e.g. a late frame) is retried up to `attempts` times (the last is reported)."""
        if name not in FAULT_NAMES:
            raise ValueError(f"unknown fault {name!r}; known: {', '.join(FAULT_NAMES)}")
        for _ in range(attempts):
            self.heal()
            result = self._daemon_kill() if name == "daemon-kill" else self._in_process(name)
            if not result.ended_early and result.speed_at_fault >= MOVING:
                break  # else the run held (a late frame on a loaded machine) just when the fault hit
        return result

    def run_continuing(self, name: str) -> ContinuingResult:
        """A fault the run must ride through (CONTINUING_FAULTS): injected once the arm moves, then the
        run is left to end by itself (converged, or its own stop)."""
        if name not in CONTINUING_FAULTS:
            raise ValueError(f"unknown continuing fault {name!r}; known: {', '.join(CONTINUING_FAULTS)}")
        config = self.config
        if config.target.board is None:
            raise InputError(f"fault {name}: needs a board target (--set target.board=board_2x2.yaml)")
        ids = config.target.board.board().ids
        covered = ids[::2]  # every other marker: half the board
        self.heal()
        lim = config.limits

        def limit_fraction(state: dict) -> float:
            v, w = _tcp_speeds(state)
            return max(v / lim.max_linear_m_s, w / lim.max_angular_rad_s)

        camera_box: list[FaultyCamera] = []
        ticks: list[tuple[float, list[int]]] = []

        def wrap_camera(camera):
            camera_box.append(FaultyCamera(camera, config.camera.rate_hz, cover_ids=covered))
            return camera_box[0]

        def tap(channel: str, t: float, message: object) -> None:
            if channel == ch.TICK and isinstance(message, dict) and "markers_used" in message:
                ticks.append((t, list(message["markers_used"])))  # none on a late frame

        run = _ServoRun(config, self.supervised, Wrappers(camera=wrap_camera), name, tap=tap)
        with SpeedProbe(self.link, speed=limit_fraction) as probe:
            run.thread.start()
            probe.wait_moving(MOVING, timeout=8.0, alive=run.thread)
            t_fault = time.monotonic()
            early = run.ended_early
            camera_box[0].inject(name)
            run.thread.join(timeout=config.loop.max_duration_s + 10.0)
        camera_box[0].clear()
        holds = run.stops_since(t_fault)
        used = sorted({tuple(m) for t, m in ticks if t >= t_fault + 0.1})  # a frame in flight at t_fault
        return ContinuingResult(
            fault=name, converged=bool(run.summary and run.summary.converged),
            end_reason=run.end_reason("loop still running"),
            target_holds=[h.label for h in holds if h.code in TARGET_HOLDS], holds=[h.label for h in holds],
            covered=covered, markers_used=[list(m) for m in used],
            peak_limit_fraction=max((v for _, _, v in probe.samples), default=0.0), ended_early=early)

    # ------------------------------------------------------------ emulator between faults
    def heal(self) -> None:
        """Clears every injected controller fault and puts the arm back at the start pose, at rest. A
        run still blocked in a robot call (frozen stream) returns once the stream flows again and ends
        on its latched fault; it is waited for, so that its last calls cannot reach the next run."""
        link = self.link
        link.inject("unfreeze-stream")
        if self._blocked is not None:
            self._blocked.join(timeout=5.0)
            self._blocked = None
        link.inject("refuse-connections", on=False)
        link.inject("clear-e-stop")
        link.configure(unlock_delay=0.0)
        for command in ("unlock protective stop", "close safety popup", "power on", "brake release"):
            self.dashboard.command(command)
        link.set_q(self.q0)

    # ------------------------------------------------------------ in-process faults
    def _in_process(self, name: str) -> FaultResult:
        config = self.config
        camera_box: list[FaultyCamera] = []
        detector_box: list[FaultyDetector] = []

        def wrap_camera(camera):
            camera_box.append(FaultyCamera(camera, config.camera.rate_hz))
            return camera_box[0]

        def wrap_detector(detector):
            detector_box.append(FaultyDetector(detector, config.target.tag_size_m,
                                               overrun_s=overrun_delay_s(config.camera.rate_hz,
                                                                         config.loop.command_timeout_s)))
            return detector_box[0]

        stop = threading.Event()
        run = _ServoRun(config, self.supervised, Wrappers(camera=wrap_camera, detector=wrap_detector), name,
                        stop=stop)
        with SpeedProbe(self.link) as probe:
            run.thread.start()
            if probe.wait_moving(MOVING, timeout=8.0, alive=run.thread):
                probe.wait_peak(1.0)
            t_fault = time.monotonic()
            early = run.ended_early
            self._inject(name, camera_box, detector_box)
            run.thread.join(timeout=6.0)
            if run.thread.is_alive():  # the loop hangs (e.g. in a blocked speedL): ask it to end
                stop.set()
                run.thread.join(timeout=1.0)
                self._blocked = run.thread if run.thread.is_alive() else None
            time.sleep(self.settle_s)
        for box in (camera_box, detector_box):
            if box:
                box[0].clear()
        stops = [why.label for why in run.stops_since(t_fault)]
        transitions = [tr.reason for tr in run.sm.history if tr.t >= t_fault]
        end = run.end_reason("loop still blocked")
        first = stops[0] if stops else end
        if early:
            first = f"{EARLY_END}: {end}"
        reasons = [*stops, *transitions, f"end: {end}"]
        return self._result(name, probe, t_fault, run.sm.state.value, first, end, reasons, early)

    def _inject(self, name: str, cameras: list[FaultyCamera], detectors: list[FaultyDetector]) -> None:
        if name in CAMERA_FAULTS:
            cameras[0].inject(name)
        elif name in DETECTOR_FAULTS:
            detectors[0].inject(name)
        else:
            fault, kw = EMULATOR_FAULTS[name]
            self.link.inject(fault, **kw)

    def _result(self, name: str, probe: SpeedProbe, t_fault: float, final_state: str, reason: str,
                end_reason: str, reasons: list[str], ended_early: bool) -> FaultResult:
        rest = probe.rest_since(t_fault)
        latency = None if rest is None else max(0.0, rest - t_fault) * 1e3
        v0 = probe.speed_before(t_fault)
        bound = (self.reaction_bound_s + v0 / self.config.robot.stop_decel_m_s2) * 1e3
        braking = probe.braking_since(t_fault, self.config.robot.stop_decel_m_s2) if v0 > 0 else None
        reaction = None if braking is None else round(max(0.0, braking - t_fault) * 1e3, 1)
        return FaultResult(fault=name, stop_latency_ms=latency, final_state=final_state, reason=reason,
                           reaction_ms=reaction,
                           standstill=rest is not None, bound_ms=bound, speed_at_fault=round(v0, 4),
                           within_bound=latency is not None and latency <= bound, end_reason=end_reason,
                           reasons=reasons, ended_early=ended_early, t_fault=t_fault)

    # ------------------------------------------------------------ kill -9 of the daemon
    def _daemon_kill(self) -> FaultResult:
        """kill -9 of `vservo run` (the RTDE watchdog must stop the arm) or, supervised, of `vservo serve`
        started through its API (its robot-link child must stop the arm, before the watchdog)."""
        sets = [*(a for o in self.overrides for a in ("--set", o)),
                "--set", f"robot.host={self.config.robot.host}", "--set", "sim.emulator.start=false"]
        env = dict(os.environ)
        with tempfile.TemporaryDirectory(prefix="vservo-faults-") as tmp, SpeedProbe(self.link) as probe:
            if self.supervised:
                port, token = _free_port(), "fault-suite-token-0123456789"
                token_file = Path(tmp) / "token"
                token_file.write_text(token)
                token_file.chmod(0o600)
                cmd = module_command("vservo", "serve", "--config", self.config.source, *sets,
                                     "--api-port", str(port), "--api-token-file", str(token_file))
            else:
                cmd = module_command("vservo", "run", "--config", self.config.source, *sets,
                                     "--set", "loop.max_duration_s=30")
            log_path = Path(tmp) / "daemon.log"
            with open(log_path, "wb") as log_file:
                proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL,
                                        stdout=log_file, stderr=subprocess.STDOUT)
            try:
                if self.supervised:
                    _api_start(port, token, timeout=30.0)
                if probe.wait_moving(MOVING, timeout=30.0):
                    probe.wait_peak(1.0)
                t_fault = time.monotonic()
                early = proc.poll() is not None
                with contextlib.suppress(ProcessLookupError):  # it may end on its own meanwhile
                    os.kill(proc.pid, signal.SIGKILL)
                early = early or proc.wait(timeout=5.0) != -signal.SIGKILL
                time.sleep(self.settle_s + 1.0 / self.config.robot.watchdog_hz)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(timeout=5.0)
            last_line = (log_path.read_text(errors="replace").strip().splitlines() or [""])[-1]
        stop_reason = self.link.state().get("stop_reason") or "none"
        why = (f"{EARLY_END}: exit code {proc.returncode}: {last_line}" if early
               else f"controller: {stop_reason}")
        return self._result("daemon-kill", probe, t_fault, "killed", why, why, [why], early)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _api_start(port: int, token: str, timeout: float) -> None:
    """POST /start to a `vservo serve` once its API answers and the cell is ready."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        headers = {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}
        req = urllib.request.Request(f"http://127.0.0.1:{port}/start", data=b'{"target_id": 0}',
                                     method="POST", headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=2.0):
                return
        except (urllib.error.URLError, OSError):
            time.sleep(0.2)  # not listening yet, or still connecting (409)
    raise HardwareError(f"vservo serve on port {port} did not accept /start within {timeout:.0f} s")
