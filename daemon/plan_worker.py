"""Where the `planned` law's plans are made, so that planning never stalls the control loop.

A plan takes 0.2–0.7 s (more with many waypoints), several command timeouts. The pipeline
(daemon/pipeline.py) hands each plan request to a worker and holds the arm (stop code `plan-pending`)
until the plan is there; it switches the plan in at a tick boundary, the first tick at which the worker
has it. Two workers:

- `ProcessPlanWorker`: a process of its own (multiprocessing spawn), so that the planner's Python loop
  shares neither the loop's interpreter lock nor its time slices. Started ahead by the cell, so that its
  imports are done before the first request.
- `ReplayPlanWorker`: plans at the request, in the caller's thread, and hands the result over at the tick
  the recording says the live run switched it in (`/vservo/tick` "plan"): replay decides as the run did.

A result is `PlanResult`: the plan with its recording (the /vservo/plan message, built and JSON-encoded
by the worker: for thousands of waypoints that is 0.1–0.5 s of the interpreter's time, which the loop's
thread must not spend), or the refusal (PlanningError; any other VservoError of the planner,
a view it cannot take a partial pose from, is a refusal too, reason `unplannable`); a planner bug (any
other exception) is raised in the loop's thread as RuntimeError.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Protocol

from vservo.drivers.recording import codec
from vservo.servo.errors import VservoError
from vservo.servo.laws.base import Goal, Observation
from vservo.servo.laws.planned import PlannedIBVS, plan_from, plan_record
from vservo.servo.planning.planner import Plan, PlanningError

log = logging.getLogger(__name__)

CHILD_NICENESS = 5  # the planner yields the CPU to the loop (and the camera) it runs beside


@dataclass(frozen=True)
class PlanRequest:
    """Everything plan_from needs (picklable): the law's settings, the observation and the goal."""

    law: PlannedIBVS
    observation: Observation
    goal: Goal

    def arguments(self) -> tuple:
        """plan_from's arguments."""
        law = self.law
        return law.config, law.robot, law.limits, self.observation, self.goal


@dataclass(frozen=True)
class PlanResult:
    plan: Plan | None
    refusal: PlanningError | None = None
    record: bytes | None = None  # the plan's /vservo/plan message, codec.dumps(plan_record(...))
    unrecordable: str | None = None  # why the plan has no record (too many values for one message)


class PlanWorker(Protocol):
    def submit(self, request: PlanRequest) -> None:
        """Starts planning; a request still pending is cancelled (its result is never handed over)."""
        ...

    def poll(self, frame_seq: int) -> PlanResult | None:
        """The result, if it is to be switched in at the tick of this frame; None while pending."""
        ...

    def cancel(self) -> None:
        """Forget the pending request (a run that ended, a reset pipeline)."""
        ...

    def close(self) -> None: ...


def _plan(arguments: tuple, replans: int) -> tuple:
    """("plan", Plan, its recording or why it has none) | ("refused", message, reason) | ("bug", type
    name, message). `replans`: the law's re-plan count, for the plan's recording."""
    try:
        plan = plan_from(*arguments)
    except VservoError as exc:  # the planner cannot plan from this view: a refusal, never a fault
        return ("refused", exc.message, exc.reason if isinstance(exc, PlanningError) else "unplannable")
    except Exception as exc:
        return ("bug", type(exc).__name__, str(exc))
    try:
        record: bytes | str = codec.dumps(plan_record(plan, replans, arguments[1]))
    except ValueError as exc:  # more values than one message may hold: the plan is tracked, not recorded
        record = str(exc)
    except Exception as exc:
        return ("bug", type(exc).__name__, str(exc))
    return ("plan", plan, record)


def _result(reply: tuple) -> PlanResult:
    kind = reply[0]
    if kind == "plan":
        record = reply[2]
        return (PlanResult(reply[1], record=record) if isinstance(record, bytes)
                else PlanResult(reply[1], unrecordable=record))
    if kind == "refused":
        return PlanResult(None, PlanningError(reply[1], reason=reply[2]))
    raise RuntimeError(f"planner failed: {reply[1]}: {reply[2]}")


def child_main(conn: Connection) -> None:
    """Entry point of the worker process: (id, arguments, replans) in, (id, reply) out, one at a time,
    until the pipe closes or None comes."""
    with contextlib.suppress(OSError):
        os.nice(CHILD_NICENESS)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if message is None:
            return
        request_id, arguments, replans = message
        reply = _plan(arguments, replans)
        try:
            conn.send((request_id, reply))
        except OSError:  # the parent closed the pipe while this plan was being made
            return


class ProcessPlanWorker:
    """Plans in a spawned process; start() ahead of the first request (its imports take a while). A
    request submitted while another is being made waits for it in the process (its result is dropped)."""

    def __init__(self) -> None:
        self._proc: multiprocessing.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._sent = 0  # requests sent
        self._pending: int | None = None  # the id whose result the pipeline waits for
        self._lock = threading.Lock()

    def start(self) -> None:
        with self._lock:
            if self._proc is not None and self._proc.is_alive():
                return
            ctx = multiprocessing.get_context("spawn")
            parent, child = ctx.Pipe(duplex=True)
            self._proc = ctx.Process(target=child_main, args=(child,), name="vservo-planner", daemon=True)
            self._proc.start()
            child.close()
            self._conn, self._pending = parent, None

    def submit(self, request: PlanRequest) -> None:
        self.start()
        self._sent += 1
        try:
            self._conn.send((self._sent, request.arguments(), request.law.replans))
        except (OSError, ValueError) as exc:
            raise RuntimeError(f"planner process: cannot send the request ({exc})") from None
        self._pending = self._sent

    def poll(self, frame_seq: int) -> PlanResult | None:
        while self._pending is not None:
            try:
                if not self._conn.poll(0):
                    if not self._proc.is_alive():
                        raise EOFError
                    return None
                request_id, reply = self._conn.recv()
            except (EOFError, OSError):
                code = self._proc.exitcode if self._proc is not None else None
                self._pending = None
                raise RuntimeError(f"planner process exited (code {code}) while planning") from None
            if request_id == self._pending:
                self._pending = None
                return _result(reply)
        return None

    def cancel(self) -> None:
        self._pending = None

    def close(self) -> None:
        """Stops the process (at once if it is planning); never raises."""
        with self._lock:
            proc, conn = self._proc, self._conn
            self._proc = self._conn = None
            self._pending = None
        if conn is not None:
            with contextlib.suppress(OSError, ValueError):
                conn.send(None)
            conn.close()
        if proc is not None:
            proc.join(timeout=0.5)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)


class ReplayPlanWorker:
    """Plans synchronously at the request and hands the i-th result over at the i-th recorded switch
    (the frame seq of the tick at which the live run's worker had it)."""

    def __init__(self, switches: Sequence[int]) -> None:
        self.switches = list(switches)
        self._requests = 0
        self._result: tuple | None = None

    def submit(self, request: PlanRequest) -> None:
        self._result = _plan(request.arguments(), request.law.replans)
        self._requests += 1

    def poll(self, frame_seq: int) -> PlanResult | None:
        i = self._requests - 1
        if self._result is None or i >= len(self.switches) or frame_seq < self.switches[i]:
            return None  # the live run had no plan yet at this tick (or never: it ended first)
        reply, self._result = self._result, None
        return _result(reply)

    def cancel(self) -> None:
        self._result = None

    def close(self) -> None:
        pass
