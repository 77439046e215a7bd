"""Lifecycle state machine: pure, exhaustive over states x inputs, plus the key sequences."""

from __future__ import annotations

import itertools

import pytest

from exo_rt.loop.lifecycle import CycleFlags, Fault, Lifecycle, Output, State

RAMP = 4


def _at(state: State) -> Lifecycle:
    lc = Lifecycle(RAMP)
    steps = {
        State.CONFIGURING: [],
        State.WAITING: [CycleFlags()],
        State.READY: [CycleFlags(), CycleFlags(nodes_alive=True)],
        State.RUNNING: [CycleFlags(), CycleFlags(nodes_alive=True), CycleFlags(nodes_alive=True, enable=True)],
        State.FAULT: [CycleFlags(), CycleFlags(nodes_alive=True), CycleFlags(nodes_alive=True, fault=Fault.E2E)],
        State.STOPPED: [CycleFlags(shutdown=True)],
    }
    if state is State.SAFE_STOP:
        _ = [lc.step(f) for f in steps[State.RUNNING]]
        lc.step(CycleFlags(nodes_alive=True, disable=True))
    else:
        _ = [lc.step(f) for f in steps[state]]
    assert lc.state is state
    return lc


FLAG_SETS = [CycleFlags(fault=f, nodes_alive=a, enable=e, disable=d, reset=r, estop=s, shutdown=x)
             for f, a, e, d, r, s, x in itertools.product(
                 (Fault.NONE, Fault.BUS_TIMEOUT, Fault.DRIVE_FAULT), (False, True), (False, True),
                 (False, True), (False, True), (False, True), (False, True))]


@pytest.mark.parametrize("state", list(State))
def test_every_input_in_every_state_keeps_the_invariants(state: State) -> None:
    for flags in FLAG_SETS:
        lc = _at(state)
        act = lc.step(flags)
        # drives are enabled only while running or ramping down
        assert act.drive_enable == (act.state in (State.RUNNING, State.SAFE_STOP))
        assert (act.output is Output.CONTROL) == (act.state is State.RUNNING)
        # running is entered only from ready, on an enable, without fault or e-stop
        if act.state is State.RUNNING and state is not State.RUNNING:
            assert state is State.READY and flags.enable and not flags.estop
            assert flags.fault is Fault.NONE and act.rearm
        # a fault or e-stop while running starts the safe output in the same cycle
        if state is State.RUNNING and (flags.fault is not Fault.NONE or flags.estop):
            assert act.state is State.SAFE_STOP and act.output is Output.SAFE
        # leaving fault takes a reset, and never goes straight to running
        if state is State.FAULT and act.state is not State.FAULT:
            assert act.state in (State.READY, State.STOPPED)
            if act.state is State.READY:
                assert flags.reset and flags.fault is Fault.NONE and not flags.estop and act.drive_reset
        if state is State.STOPPED:
            assert act.state is State.STOPPED


def test_fault_ramp_then_fault_then_reset_and_fresh_enable() -> None:
    lc = _at(State.RUNNING)
    act = lc.step(CycleFlags(nodes_alive=True, fault=Fault.DRIVE_FAULT))
    assert act.state is State.SAFE_STOP and act.safe_cycle == 0
    states = [lc.step(CycleFlags(nodes_alive=True)).state for _ in range(RAMP)]
    assert states[:RAMP - 1] == [State.SAFE_STOP] * (RAMP - 1) and states[-1] is State.FAULT
    assert lc.fault is Fault.DRIVE_FAULT
    assert lc.step(CycleFlags(nodes_alive=True, enable=True)).state is State.FAULT  # enable ignored
    act = lc.step(CycleFlags(nodes_alive=True, reset=True))
    assert act.state is State.READY and act.drive_reset and lc.fault is Fault.NONE
    act = lc.step(CycleFlags(nodes_alive=True, enable=True))
    assert act.state is State.RUNNING and act.rearm


def test_shutdown_while_running_ramps_then_stops() -> None:
    lc = _at(State.RUNNING)
    assert lc.step(CycleFlags(nodes_alive=True, shutdown=True)).state is State.SAFE_STOP
    seq = [lc.step(CycleFlags(nodes_alive=True, shutdown=True)) for _ in range(RAMP)]
    assert seq[-1].state is State.STOPPED and not seq[-1].drive_enable


def test_the_safe_output_counts_periods_not_cycles() -> None:
    """A loop that overran (deadlines skipped) still ends the ramp RAMP periods after it began:
    a person waits in wall-clock time. Each cycle's safe_cycle is the periods elapsed."""
    lc = _at(State.RUNNING)
    assert lc.step(CycleFlags(nodes_alive=True, shutdown=True, periods=1)).safe_cycle == 0
    act = lc.step(CycleFlags(nodes_alive=True, shutdown=True, periods=3))
    assert act.state is State.SAFE_STOP and act.safe_cycle == 3 and act.drive_enable
    act = lc.step(CycleFlags(nodes_alive=True, shutdown=True, periods=2))  # 5 >= RAMP periods
    assert act.state is State.STOPPED and not act.drive_enable


def test_fault_during_disable_ramp_ends_in_fault() -> None:
    lc = _at(State.SAFE_STOP)
    lc.step(CycleFlags(nodes_alive=True, fault=Fault.E2E))
    for _ in range(RAMP):
        act = lc.step(CycleFlags(nodes_alive=True))
    assert act.state is State.FAULT


def test_waiting_ignores_silent_nodes_but_not_drive_faults() -> None:
    lc = _at(State.WAITING)
    assert lc.step(CycleFlags(fault=Fault.BUS_TIMEOUT)).state is State.WAITING
    assert lc.step(CycleFlags(fault=Fault.DRIVE_FAULT)).state is State.FAULT
