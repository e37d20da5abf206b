"""The daemon's metrics (loop rate, latency histogram, faults by stop code, safety-filter interventions,
state) with `vservo_build_info` and prometheus_client's process collector (CPU seconds, memory, open
file descriptors), rendered by prometheus_client in the Prometheus text format 0.0.4. Thread-safe;
times are explicit."""

from __future__ import annotations

import math
import platform
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version

from prometheus_client import CollectorRegistry, ProcessCollector, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_PLAIN_0_0_4
from prometheus_client.utils import floatToGoString

from vservo.servo.stop_reason import StopCode

CONTENT_TYPE = CONTENT_TYPE_PLAIN_0_0_4  # what generate_latest writes
LATENCY_BUCKETS_S = (0.005, 0.01, 0.02, 0.033, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0)
UNCLASSIFIED = "unclassified"  # a fault latched without a stop code
_FAULT_LABELS = frozenset(code.value for code in StopCode)


def build_labels() -> dict[str, str]:
    """vservo_build_info's labels: this vservo, the Python it runs on, the ur-rtde client it drives the
    arm with."""

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "unknown"

    return {"version": installed("vservo"), "python": platform.python_version(),
            "ur_rtde": installed("ur-rtde")}


class Histogram:
    def __init__(self, buckets: Sequence[float]) -> None:
        self.bounds = tuple(sorted(buckets))
        self.counts = [0] * len(self.bounds)  # per bucket, not cumulative
        self.total = 0
        self.sum = 0.0

    def observe(self, x: float) -> None:
        if not math.isfinite(x):
            return
        for i, b in enumerate(self.bounds):
            if x <= b:
                self.counts[i] += 1
                break
        self.total += 1
        self.sum += x

    def family(self, name: str, help: str) -> HistogramMetricFamily:
        cumulative, running = [], 0
        for b, c in zip(self.bounds, self.counts, strict=True):
            running += c
            cumulative.append((floatToGoString(b), running))
        return HistogramMetricFamily(name, help, buckets=[*cumulative, ("+Inf", self.total)],
                                     sum_value=self.sum)


class ServoMetrics:
    """What the loop reports each tick and each fault; `render()` is the /metrics body."""

    def __init__(self, states: Iterable[str] = (), rate_window: int = 60,
                 latency_buckets_s: Sequence[float] = LATENCY_BUCKETS_S, idle_after_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        # no tick for idle_after_s (the longest frame timeout): the loop is not running, its rate is 0
        self._idle_after_s, self._clock = idle_after_s, clock
        self._lock = threading.Lock()
        self._ticks: deque[float] = deque(maxlen=rate_window)
        self._latency = Histogram(latency_buckets_s)
        self._faults: dict[str, int] = {}
        self._safety: dict[str, int] = {}
        self._states = list(states)
        self._state = ""
        self.ticks_total = 0
        self.overruns_total = 0
        self.frames_dropped_total = 0
        self._run = [0, 0, 0]  # ticks, overruns, frames dropped since start_run()
        self._last_error: dict[str, str | None] | None = None
        self._build = build_labels()
        self.registry = CollectorRegistry(auto_describe=False)
        self.registry.register(self)
        ProcessCollector(registry=self.registry)

    def observe_tick(self, t_tick: float, latency_s: float | None = None, overrun: bool = False,
                     frames_dropped: int = 0) -> None:
        """One loop tick at host time t_tick; latency = command sent − frame capture; frames the camera
        made since the previous tick that the loop never got."""
        with self._lock:
            self._ticks.append(t_tick)
            self.ticks_total += 1
            self.overruns_total += int(overrun)
            self.frames_dropped_total += int(frames_dropped)
            run = self._run
            run[0] += 1
            run[1] += int(overrun)
            run[2] += int(frames_dropped)
            if latency_s is not None:
                self._latency.observe(latency_s)

    def count_fault(self, code: str | None, reason: str | None = None) -> None:
        """One latched fault, by its StopCode value (servo/stop_reason.py); anything else counts as
        "unclassified", so the label set stays bounded whatever the messages say. Its reason is the
        last error of figures() until the next fault, a reset does not clear it."""
        label = code if code in _FAULT_LABELS else UNCLASSIFIED
        at = datetime.now(UTC).isoformat(timespec="seconds")
        with self._lock:
            self._faults[label] = self._faults.get(label, 0) + 1
            self._last_error = {"reason": reason, "code": code, "at_utc": at}

    def start_run(self) -> None:
        """A run starts: figures() counts its ticks from here, and the rate is of its ticks alone (the
        last run's, before the idle time between, would lower it for a window's length)."""
        with self._lock:
            self._run = [0, 0, 0]
            self._ticks.clear()

    def end_run(self, iterations: int, frames_dropped: int) -> None:
        """The run ended: its summary's counts (they include its last tick, which sent no command and so
        was never observed) become the figures."""
        with self._lock:
            self._run[0], self._run[2] = int(iterations), int(frames_dropped)

    def figures(self) -> dict[str, object]:
        """The loop figures of GET /status: the rate now, the current (or last) run's iterations,
        overruns and dropped frames, and the last fault (None before any)."""
        with self._lock:
            ticks, overruns, dropped = self._run
            return {"rate_hz": self._rate(), "iterations": ticks, "overruns": overruns,
                    "frames_dropped": dropped, "last_error": self._last_error}

    def count_safety(self, status: str) -> None:
        with self._lock:
            self._safety[status] = self._safety.get(status, 0) + 1

    def set_state(self, state: str) -> None:
        with self._lock:
            if state not in self._states:
                self._states.append(state)
            self._state = state

    def loop_rate_hz(self) -> float:
        """Ticks per second over the window (0 with fewer than two ticks)."""
        with self._lock:
            return self._rate()

    def _rate(self) -> float:
        if len(self._ticks) < 2 or self._ticks[-1] <= self._ticks[0]:
            return 0.0
        if self._clock() - self._ticks[-1] > self._idle_after_s:
            return 0.0
        return (len(self._ticks) - 1) / (self._ticks[-1] - self._ticks[0])

    def collect(self) -> Iterator[Metric]:
        """The families of one scrape (prometheus_client's Collector protocol)."""
        with self._lock:
            faults = CounterMetricFamily("vservo_faults", "Faults latched, by stop code.", labels=["reason"])
            for code, n in sorted(self._faults.items()):
                faults.add_metric([code], n)
            safety = CounterMetricFamily("vservo_safety_interventions",
                                         "Ticks in which the safety filter acted, by status.",
                                         labels=["status"])
            for status, n in sorted(self._safety.items()):
                safety.add_metric([status], n)
            state = GaugeMetricFamily("vservo_state", "1 for the daemon's current state.", labels=["state"])
            for s in self._states:
                state.add_metric([s], 1.0 if s == self._state else 0.0)
            build = GaugeMetricFamily("vservo_build_info", "The vservo build: always 1.",
                                      labels=list(self._build))
            build.add_metric(list(self._build.values()), 1.0)
            yield from (
                GaugeMetricFamily("vservo_loop_rate_hz", "Servo loop rate over the recent ticks.",
                                  value=self._rate()),
                CounterMetricFamily("vservo_ticks", "Servo loop ticks.", value=self.ticks_total),
                CounterMetricFamily("vservo_loop_overruns", "Ticks over their time budget.",
                                    value=self.overruns_total),
                CounterMetricFamily("vservo_frames_dropped",
                                    "Camera frames made while the loop was busy, never used.",
                                    value=self.frames_dropped_total),
                self._latency.family("vservo_loop_latency_seconds", "Frame capture to command sent."),
                faults, safety, state, build,
            )

    def render(self) -> str:
        """The /metrics body: these families and the process collector's."""
        return generate_latest(self.registry).decode()
