"""Soak run: random goals on the simulated cell for N minutes, one servo run after the
other on one connected cell, audited tick by tick against the safety limits by an independent check
(LimitAudit: not the filter's own code), with the process's memory and the loop's timing.

Figures: limit violations by kind (commanded twist over a speed, joint-speed or accel cap; measured TCP
outside the workspace box; a joint outside its limits), runs by end reason, faults, RSS growth, latency
(frame capture → command sent) and tick interval percentiles."""

from __future__ import annotations

import logging
import threading
import time
from array import array
from dataclasses import dataclass, field, replace

import numpy as np

from vservo.daemon.app.cell import Cell, law_from_config, make_safety, pipeline_settings, sim_initial_q
from vservo.daemon.app.run import make_loop
from vservo.daemon.config import Config
from vservo.daemon.loop import TickInfo
from vservo.daemon.state_machine import State, StateMachine
from vservo.drivers.interfaces import Robot, RobotState
from vservo.drivers.recording import channels as ch
from vservo.servo.errors import VservoError
from vservo.servo.kinematics import MODELS, URModel, get_model
from vservo.servo.safety.limits import SafetyLimits
from vservo.servo.se3 import pose_from_rotvec
from vservo.servo.stop_reason import StopCode
from vservo.sim_backends.ur_emulator.link import EmulatorLink

log = logging.getLogger(__name__)
REL_TOL = 1e-6  # rounding allowance on the caps
BOX_TOL_M = 1e-3  # the measured TCP may sit this far past a wall (the filter predicts, the arm integrates)


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def limits_of(config: Config) -> SafetyLimits:
    return make_safety(config).limits


@dataclass
class LimitAudit:
    """Checks every commanded twist and every measured state against the limits, from first principles:
    |v| and |ω| against the caps, q̇ = J⁺V against the joint-speed caps, |ΔV|/Δt against the accel caps
    (Δt as the filter counts it: the nominal period after a stop, at most max_dt), TCP in the box,
    joints inside their limits."""

    limits: SafetyLimits
    arm: URModel = field(default_factory=lambda: MODELS["ur5e"])  # the cell's arm (robot.model)
    violations: dict[str, int] = field(default_factory=dict)
    worst: dict[str, float] = field(default_factory=dict)  # largest ratio to its limit, per kind
    checked: int = 0
    _now: float | None = None
    _state: RobotState | None = None
    _V_prev: np.ndarray = field(default_factory=lambda: np.zeros(6))
    _t_prev: float | None = None

    def tap(self, channel: str, t: float, message: object) -> None:
        """A ServoLoop tap: TICK gives `now`, ROBOT_STATE the state, TWIST_CMD the command of the tick."""
        if channel == ch.TICK and isinstance(message, dict):
            self._now = float(message["now"])
        elif channel == ch.ROBOT_STATE and isinstance(message, RobotState):
            self._state = message
            self._check_state(message)
        elif channel == ch.TWIST_CMD and self._now is not None and self._state is not None:
            self._check_command(np.asarray(message, dtype=float), self._state, self._now)

    def _note(self, kind: str, value: float, limit: float) -> None:
        ratio = value / limit if limit > 0 else float("inf")
        self.worst[kind] = max(self.worst.get(kind, 0.0), ratio)
        if value > limit * (1.0 + REL_TOL):
            self.violations[kind] = self.violations.get(kind, 0) + 1

    def _check_command(self, V: np.ndarray, state: RobotState, now: float) -> None:
        lim = self.limits
        self.checked += 1
        self._note("linear-speed", float(np.linalg.norm(V[:3])), lim.max_linear_m_s)
        self._note("angular-speed", float(np.linalg.norm(V[3:])), lim.max_angular_rad_s)
        qd = np.linalg.pinv(self.arm.jacobian(state.q)) @ V
        self._note("joint-speed", float(np.max(np.abs(qd) / lim.qd_cap)), 1.0)
        if np.any(V):
            dt = lim.period_s if self._t_prev is None else min(max(now - self._t_prev, 0.0), lim.max_dt_s)
            if dt > 0:
                dV = V - self._V_prev
                self._note("linear-accel", float(np.linalg.norm(dV[:3])) / dt, lim.max_linear_accel_m_s2)
                self._note("angular-accel", float(np.linalg.norm(dV[3:])) / dt, lim.max_angular_accel_rad_s2)
            self._V_prev, self._t_prev = V.copy(), now
        else:  # a hold: the next command starts from rest, its dt from the nominal period
            self._V_prev, self._t_prev = np.zeros(6), None

    def _check_state(self, state: RobotState) -> None:
        lim = self.limits
        p = np.asarray(state.X_BE, dtype=float)[:3, 3]
        outside = float(np.max(np.maximum(lim.lower_box - p, p - lim.upper_box)))
        self._note("workspace", max(outside, 0.0), BOX_TOL_M)
        q = np.asarray(state.q, dtype=float)
        past = float(np.max(np.maximum(lim.q_lo - q, q - lim.q_hi)))
        if past > 0:
            self.violations["joint-limit"] = self.violations.get("joint-limit", 0) + 1

    def restart(self) -> None:
        """Between runs: the filter restarts from rest."""
        self._V_prev, self._t_prev, self._now, self._state = np.zeros(6), None, None, None


@dataclass
class Timing:
    """Per-tick figures in compact arrays (8 bytes a tick), so the soak's own bookkeeping barely shows
    in the memory growth it reports."""

    latencies_s: array = field(default_factory=lambda: array("d"))
    tick_times: array = field(default_factory=lambda: array("d"))

    def on_tick(self, info: TickInfo) -> None:
        if info.latency_s is not None:
            self.latencies_s.append(info.latency_s)
        self.tick_times.append(info.t)

    def figures(self) -> dict[str, float | None]:
        lat = np.asarray(self.latencies_s) * 1e3
        t = np.asarray(self.tick_times)
        gaps = np.diff(t) * 1e3 if t.size > 1 else np.zeros(0)
        gaps = gaps[gaps < 1000.0]  # between runs the loop is not ticking

        def pct(x: np.ndarray, q: float) -> float | None:
            return round(float(np.percentile(x, q)), 2) if x.size else None

        return {"latency_ms_p50": pct(lat, 50), "latency_ms_p99": pct(lat, 99),
                "latency_ms_max": round(float(lat.max()), 2) if lat.size else None,
                "tick_interval_ms_p50": pct(gaps, 50), "tick_interval_ms_p99": pct(gaps, 99)}


def random_goal(X_TD0: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A desired camera pose near the configured one: ±3 cm sideways, 25–38 cm from the tag, tilted up to
    8° and turned up to 30° about the optical axis."""
    t = X_TD0[:3, 3] + np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0])
    t[2] = rng.uniform(0.25, 0.38)
    rot = np.deg2rad([rng.uniform(-8, 8), rng.uniform(-8, 8), rng.uniform(-30, 30)])
    X = X_TD0 @ pose_from_rotvec(np.zeros(3), rot)
    X[:3, 3] = t
    return X


def soak(config: Config, minutes: float, seed: int = 0, run_timeout_s: float = 20.0,
         stop: threading.Event | None = None) -> dict[str, object]:
    """Random goals for `minutes` on the cell of `config` (sim: the emulator must be reachable at
    config.robot.host, or started by the cell). Returns the figures."""
    rng = np.random.default_rng(seed)
    stop = stop or threading.Event()
    audit, timing = LimitAudit(limits_of(config), get_model(config.robot.model)), Timing()
    ends: dict[str, int] = {}
    faults: dict[str, int] = {}
    rss: list[tuple[float, float]] = []
    runs = converged = returns_to_start = 0
    X_TD0 = config.goal.camera_in_target.matrix()
    link = EmulatorLink(config.robot.host) if config.sim is not None else None
    q0 = sim_initial_q(config, config.sim) if config.sim is not None else None
    t0 = time.monotonic()
    with Cell(config) as cell:
        parts = cell.parts
        sm = StateMachine()
        sm.transition(State.CONNECTING, "soak")
        sm.transition(State.READY, "connected")
        while time.monotonic() - t0 < minutes * 60.0 and not stop.is_set():
            settings = replace(pipeline_settings(config, parts.arm.X_EP), X_TD=random_goal(X_TD0, rng))
            safety = make_safety(config, parts.arm)
            pipeline = parts.pipeline_for(law_from_config(config), safety, settings)
            loop = make_loop(replace(parts, pipeline=pipeline), config, sm, stop, tap=audit.tap,
                             on_tick=timing.on_tick)
            loop.max_duration_s = run_timeout_s
            audit.restart()
            try:
                summary = loop.run()
                reason = summary.stop_reason
            except VservoError as exc:
                reason = exc.stop_reason.label
            runs += 1
            converged += reason == "converged"
            ends[reason] = ends.get(reason, 0) + 1
            rss.append((time.monotonic() - t0, rss_mb()))
            if sm.state is State.FAULT:
                faults[sm.fault_reason or "?"] = faults.get(sm.fault_reason or "?", 0) + 1
                _recover(sm, parts.robot)
            lost_view = reason in (StopCode.TAG_LOST, StopCode.DETECTION_OUTLIER)
            if lost_view and link is not None and q0 is not None:
                link.set_q(q0)  # the tag left the view: back to the start pose (sim only)
                returns_to_start += 1
    elapsed = time.monotonic() - t0
    warm = [m for t, m in rss if t >= min(60.0, elapsed / 4)] or [m for _, m in rss]
    growth = (warm[-1] - warm[0]) if len(warm) > 1 else 0.0
    return {
        "minutes": round(elapsed / 60.0, 2), "runs": runs, "converged": converged, "ends": ends,
        "faults": faults, "returns_to_start": returns_to_start, "ticks": audit.checked,
        "limit_violations": sum(audit.violations.values()), "violations_by_kind": audit.violations,
        "worst_ratio_to_limit": {k: round(v, 4) for k, v in sorted(audit.worst.items())},
        "rss_mb_start": round(warm[0], 1) if warm else None,
        "rss_mb_end": round(warm[-1], 1) if warm else None,
        "rss_growth_mb": round(growth, 2),
        **timing.figures(),
    }


def _recover(sm: StateMachine, robot: Robot) -> None:
    """As an operator would: reset, then re-upload the control script and re-arm the watchdog."""
    sm.reset("soak: automatic reset")
    sm.transition(State.CONNECTING, "soak: recovering")
    try:
        robot.restart_control_script()
        sm.transition(State.READY, "soak: recovered")
    except VservoError as exc:
        sm.fault(f"soak: recovery failed: {exc.message}", code=exc.stop_reason.code)
        raise
