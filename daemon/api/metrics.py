"""The daemon's metrics and their Prometheus text exposition (format 0.0.4): loop rate, latency
histogram, faults by reason, safety-filter reasons, state. Thread-safe; times are explicit."""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from vservo.servo.stop_reason import StopCode

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
LATENCY_BUCKETS_S = (0.005, 0.01, 0.02, 0.033, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0)


def _number(x: float) -> str:
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "+Inf" if x > 0 else "-Inf"
    return repr(float(x))


def _label_value(v: str) -> str:
    return v.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _labels(labels: Sequence[tuple[str, str]]) -> str:
    if not labels:
        return ""
    return "{" + ",".join(f'{k}="{_label_value(v)}"' for k, v in labels) + "}"


UNCLASSIFIED = "unclassified"  # a fault latched without a stop code
_FAULT_LABELS = frozenset(code.value for code in StopCode)


@dataclass
class Family:
    """One metric family: samples are (suffix, labels, value)."""

    name: str
    kind: str  # counter | gauge | histogram
    help: str
    samples: list[tuple[str, tuple[tuple[str, str], ...], float]] = field(default_factory=list)

    def add(self, value: float, suffix: str = "", **labels: str) -> Family:
        self.samples.append((suffix, tuple(labels.items()), value))
        return self


def render(families: Iterable[Family]) -> str:
    lines: list[str] = []
    for f in families:
        help_text = f.help.replace("\\", "\\\\").replace("\n", "\\n")
        lines.append(f"# HELP {f.name} {help_text}")
        lines.append(f"# TYPE {f.name} {f.kind}")
        lines.extend(f"{f.name}{suffix}{_labels(labels)} {_number(value)}"
                     for suffix, labels, value in f.samples)
    return "\n".join(lines) + "\n"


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

    def family(self, name: str, help: str) -> Family:
        f = Family(name, "histogram", help)
        running = 0
        for b, c in zip(self.bounds, self.counts, strict=True):
            running += c
            f.add(running, "_bucket", le=_number(b))
        f.add(self.total, "_bucket", le="+Inf")
        f.add(self.sum, "_sum").add(self.total, "_count")
        return f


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

    def observe_tick(self, t_tick: float, latency_s: float | None = None, overrun: bool = False,
                     frames_dropped: int = 0) -> None:
        """One loop tick at host time t_tick; latency = command sent − frame capture; frames the camera
        made since the previous tick that the loop never got."""
        with self._lock:
            self._ticks.append(t_tick)
            self.ticks_total += 1
            self.overruns_total += int(overrun)
            self.frames_dropped_total += int(frames_dropped)
            if latency_s is not None:
                self._latency.observe(latency_s)

    def count_fault(self, code: str | None) -> None:
        """One latched fault, by its StopCode value (servo/stop_reason.py); anything else counts as
        "unclassified", so the label set stays bounded whatever the messages say."""
        label = code if code in _FAULT_LABELS else UNCLASSIFIED
        with self._lock:
            self._faults[label] = self._faults.get(label, 0) + 1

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

    def families(self) -> list[Family]:
        with self._lock:
            faults = Family("vservo_faults_total", "counter", "Faults latched, by stop code.")
            for code, n in sorted(self._faults.items()):
                faults.add(n, reason=code)
            safety = Family("vservo_safety_interventions_total", "counter",
                            "Ticks in which the safety filter acted, by status.")
            for status, n in sorted(self._safety.items()):
                safety.add(n, status=status)
            state = Family("vservo_state", "gauge", "1 for the daemon's current state.")
            for s in self._states:
                state.add(1.0 if s == self._state else 0.0, state=s)
            return [
                Family("vservo_loop_rate_hz", "gauge", "Servo loop rate over the recent ticks.")
                .add(self._rate()),
                Family("vservo_ticks_total", "counter", "Servo loop ticks.").add(self.ticks_total),
                Family("vservo_loop_overruns_total", "counter", "Ticks over their time budget.")
                .add(self.overruns_total),
                Family("vservo_frames_dropped_total", "counter",
                       "Camera frames made while the loop was busy, never used.")
                .add(self.frames_dropped_total),
                self._latency.family("vservo_loop_latency_seconds", "Frame capture to command sent."),
                faults, safety, state,
            ]

    def render(self) -> str:
        return render(self.families())
