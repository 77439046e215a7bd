"""The daemon's lifecycle: a pure state machine, one ``step`` per control cycle.

Inputs (``CycleFlags``): the cycle's fault (first detected, ``Fault`` code, ``Fault.NONE`` if
none), whether every node is alive, the operator's edges (enable, disable, reset), the e-stop
level and a shutdown request. Output (``Actions``): the state and what the cycle must command.

    CONFIGURING -> WAITING            first step (the config was validated before the loop)
    WAITING     -> READY              every node alive (drives stay disabled)
    READY       -> RUNNING            operator enable, no fault, no e-stop; ``rearm`` this cycle
    RUNNING     -> SAFE_STOP          any fault / e-stop (then FAULT), disable (then READY),
                                      shutdown (then STOPPED); the safe output starts this cycle
    SAFE_STOP   -> FAULT|READY|STOPPED  after ``ramp_cycles`` periods; a fault during a disable
                                      ramp makes the target FAULT
    any but RUNNING/SAFE_STOP: a fault -> FAULT (WAITING ignores silent nodes: it waits for them)
    FAULT       -> READY              operator reset with the fault gone and no e-stop;
                                      ``drive_reset`` this cycle. Enable is ignored in FAULT.
    any         -> STOPPED            shutdown (from RUNNING through SAFE_STOP)

Drives are commanded enabled only in RUNNING and SAFE_STOP. No I/O, no clock: the safe output
advances by ``CycleFlags.periods``, the loop periods since the previous cycle (1, or more after an
overrun skipped deadlines), so it ends ``ramp_cycles`` periods after it started however many
cycles the loop managed to run meanwhile (a person waits in wall-clock time, not in cycles).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class State(enum.IntEnum):
    # values are the DBC's CtrlState.State table; STOPPED is reported as SAFE_STOP on the bus
    CONFIGURING = 0
    WAITING = 1
    READY = 2
    RUNNING = 3
    FAULT = 4
    SAFE_STOP = 5
    STOPPED = 6


class Fault(enum.IntEnum):
    # values 0..8 are the DBC's CtrlState.Fault table; the rest are the daemon's own
    NONE = 0
    BUS_TIMEOUT = 1  # a node silent for N cycles
    E2E = 2
    LIMIT = 3  # joint beyond its limit
    OVERRUN = 4
    ESTOP = 5
    CONFIG = 6
    DRIVE_FAULT = 7
    SENSOR_FAULT = 8  # non-finite measurement
    BUS_OFF = 9
    ADAPTATION = 10  # adaptation diverged / non-finite controller output
    SEND_FAILED = 11
    SENSOR_STUCK = 12  # a sensor frozen while an independent one of the same motion moves

    @property
    def bus_code(self) -> int:
        """The code carried in CtrlState.Fault (5 bits, DBC table 0..8)."""
        return _BUS_CODE[self]


# Fault -> CtrlState.Fault: the daemon's own faults carried as a DBC code (read every cycle)
_BUS_CODE = {f: {Fault.BUS_OFF: 1, Fault.ADAPTATION: 8, Fault.SEND_FAILED: 1,
                 Fault.SENSOR_STUCK: 8}.get(f, int(f)) for f in Fault}


class Output(enum.IntEnum):
    DISABLED = 0  # drives disabled, zero setpoint
    CONTROL = 1  # the controller's (limited) setpoints
    SAFE = 2  # the configured safe output: ramp to zero or damping only


@dataclass
class CycleFlags:
    fault: Fault = Fault.NONE
    nodes_alive: bool = False
    enable: bool = False
    disable: bool = False
    reset: bool = False
    estop: bool = False
    shutdown: bool = False
    periods: int = 1  # loop periods since the previous cycle (> 1 after skipped deadlines)


@dataclass
class Actions:
    state: State
    output: Output
    drive_enable: bool
    rearm: bool = False  # reset controller/filters/limiter from the measured state, this cycle
    drive_reset: bool = False  # send the drives' fault reset, this cycle
    safe_cycle: int = 0  # periods since the safe output started (0 = its first cycle)
    transition: tuple[State, State] | None = None
    reason: str = ""


class Lifecycle:
    """See the module docstring. ``fault`` keeps the first fault since the last reset."""

    def __init__(self, ramp_cycles: int) -> None:
        if ramp_cycles < 1:
            raise ValueError(f"Lifecycle: ramp_cycles must be >= 1, got {ramp_cycles}")
        self.ramp_cycles = ramp_cycles
        self.state = State.CONFIGURING
        self.fault = Fault.NONE
        self._target = State.FAULT
        self._safe_k = 0
        self.transitions = 0

    def _go(self, new: State, reason: str) -> tuple[State, State]:
        old = self.state
        self.state = new
        self.transitions += 1
        if new is State.SAFE_STOP:
            self._safe_k = 0
        return (old, new), reason

    def step(self, f: CycleFlags) -> Actions:
        s = self.state
        tr: tuple[State, State] | None = None
        reason = ""
        rearm = drive_reset = False
        fault = Fault.ESTOP if f.estop and f.fault is Fault.NONE else f.fault
        if fault is not Fault.NONE and s is State.WAITING and fault is Fault.BUS_TIMEOUT:
            fault = Fault.NONE  # waiting is for silent nodes to appear
        if fault is not Fault.NONE and self.fault is Fault.NONE and s is not State.STOPPED:
            self.fault = fault
        if s is State.CONFIGURING:
            tr, reason = self._go(State.STOPPED if f.shutdown else State.WAITING, "configured")
        elif s is State.STOPPED:
            pass
        elif s is State.RUNNING:
            if fault is not Fault.NONE:
                self._target = State.FAULT
                tr, reason = self._go(State.SAFE_STOP, f"fault {fault.name.lower()}")
            elif f.shutdown:
                self._target = State.STOPPED
                tr, reason = self._go(State.SAFE_STOP, "shutdown")
            elif f.disable:
                self._target = State.READY
                tr, reason = self._go(State.SAFE_STOP, "operator disable")
        elif s is State.SAFE_STOP:
            if fault is not Fault.NONE and self._target is State.READY:
                self._target = State.FAULT
            if f.shutdown and self._target is State.READY:
                self._target = State.STOPPED
            self._safe_k += max(1, f.periods)
            if self._safe_k >= self.ramp_cycles:
                tr, reason = self._go(self._target, "safe output done")
        elif f.shutdown:
            tr, reason = self._go(State.STOPPED, "shutdown")
        elif s is State.FAULT:
            if f.reset and fault is Fault.NONE and not f.estop:
                self.fault = Fault.NONE
                drive_reset = True
                tr, reason = self._go(State.READY, "operator reset")
        elif fault is not Fault.NONE:
            tr, reason = self._go(State.FAULT, f"fault {fault.name.lower()}")
        elif s is State.WAITING:
            if f.nodes_alive:
                tr, reason = self._go(State.READY, "all nodes alive")
        elif s is State.READY:
            if f.enable and not f.estop:
                rearm = True
                tr, reason = self._go(State.RUNNING, "operator enable")
        st = self.state
        if st is State.RUNNING:
            out = Output.CONTROL
        elif st is State.SAFE_STOP:
            out = Output.SAFE
        else:
            out = Output.DISABLED
        # the cycle that finishes the safe output already disables the drives
        return Actions(st, out, out is not Output.DISABLED, rearm, drive_reset,
                       self._safe_k if st is State.SAFE_STOP else 0, tr, reason)
