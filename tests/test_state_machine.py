"""State machine: the allowed graph, the latched fault, reset, the log and the listener hook."""

from __future__ import annotations

import threading

import pytest

from vservo.daemon.state_machine import ALLOWED, State, StateMachine, Transition, TransitionError


def run_to(sm: StateMachine, *states: State) -> None:
    for i, s in enumerate(states):
        sm.transition(s, f"step {i}", now=float(i))


def test_nominal_run_is_logged_with_times_and_reasons() -> None:
    sm = StateMachine()
    run_to(sm, State.CONNECTING, State.READY, State.SERVOING, State.HOLDING, State.SERVOING, State.CONVERGED,
           State.READY)
    h = sm.history
    assert [t.dst for t in h] == [State.CONNECTING, State.READY, State.SERVOING, State.HOLDING,
                                  State.SERVOING, State.CONVERGED, State.READY]
    assert [t.src for t in h[1:]] == [t.dst for t in h[:-1]]
    assert [t.t for t in h] == [float(i) for i in range(7)] and h[2].reason == "step 2"


def test_every_disallowed_transition_raises_and_changes_nothing() -> None:
    for src in State:
        for dst in State:
            if dst in ALLOWED[src] or dst is State.FAULT:
                continue
            sm = StateMachine()
            sm._state = src  # place it directly: the graph, not the path, is under test
            with pytest.raises(TransitionError, match=f"from {src} to {dst}"):
                sm.transition(dst, "x")
            assert sm.state is src and sm.history == []


def test_no_motion_state_is_reachable_without_ready() -> None:
    # SERVOING is only entered from READY, CONVERGED or HOLDING; IDLE can only start connecting
    into_servoing = {src for src, dsts in ALLOWED.items() if State.SERVOING in dsts}
    assert into_servoing == {State.READY, State.CONVERGED, State.HOLDING}
    assert ALLOWED[State.IDLE] == {State.CONNECTING}


def test_fault_latches_the_first_reason_until_reset() -> None:
    sm = StateMachine(clock=lambda: 42.0)
    run_to(sm, State.CONNECTING, State.READY, State.SERVOING)
    sm.transition(State.FAULT, "protective-stop")
    sm.fault("robot-state-stale")
    assert sm.state is State.FAULT and sm.fault_reason == "protective-stop"
    for dst in (State.READY, State.SERVOING, State.IDLE, State.CONNECTING):
        with pytest.raises(TransitionError, match="latched: protective-stop"):
            sm.transition(dst, "try")
    last = sm.reset("operator reset")
    assert (last.src, last.dst, last.t) == (State.FAULT, State.IDLE, 42.0)
    assert sm.fault_reason is None
    assert [t.reason for t in sm.history[-3:]] == ["protective-stop", "also: robot-state-stale",
                                                   "operator reset"]


def test_reset_outside_fault_is_refused() -> None:
    sm = StateMachine()
    with pytest.raises(TransitionError, match="nothing to reset"):
        sm.reset()


def test_listeners_see_every_transition_in_order_and_a_broken_one_is_contained() -> None:
    sm = StateMachine()
    seen: list[Transition] = []

    def broken(_: Transition) -> None:
        raise RuntimeError("recorder disk full")

    sm.add_listener(broken)
    sm.add_listener(seen.append)
    run_to(sm, State.CONNECTING, State.READY)
    sm.fault("camera-unplugged")
    assert [t.dst for t in seen] == [State.CONNECTING, State.READY, State.FAULT]
    assert seen == sm.history


def test_concurrent_faults_latch_exactly_one_reason() -> None:
    sm = StateMachine()
    run_to(sm, State.CONNECTING, State.READY, State.SERVOING)
    threads = [threading.Thread(target=sm.fault, args=(f"reason-{i}",)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    into_fault = [t for t in sm.history if t.src is not State.FAULT and t.dst is State.FAULT]
    assert len(into_fault) == 1 and into_fault[0].reason == sm.fault_reason
    assert sum(t.reason.startswith("also: ") for t in sm.history) == 7
