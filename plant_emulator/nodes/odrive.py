"""An ODrive axis as it behaves on the bus with CAN Simple (firmware 0.5.x). Pure: no I/O, no clock.

What is emulated, from ODrive's published protocol (docs/can-protocol, firmware can_simple.cpp
of 0.5.x; the numbers are the DBC's value tables, ``odrive_cansimple.dbc``):

- ``Axis_State`` starts IDLE. ``Set_Axis_State`` CLOSED_LOOP_CONTROL enters closed loop (torque
  control here) when the axis has no error; with an error the request is refused and the axis
  stays IDLE (ODrive's state machine does not leave IDLE while ``Axis_Error`` is set). IDLE
  leaves closed loop. The calibration and homing states complete at once (the emulated axis is
  calibrated) and return to IDLE; a number that is no axis state sets INVALID_STATE.
- ``Set_Input_Torque`` (Nm at the motor; the signal map's scale makes it the joint's Nm) sets the
  torque input, applied only in closed loop, clamped to the drive's own limit (ODrive clamps
  silently: no error, counted here).
- ``Clear_Errors`` clears ``Axis_Error``; the state stays what it is (IDLE after a fault).
- The axis watchdog: every frame addressed to the axis's node id feeds it (ODrive calls
  ``watchdog_feed`` for each of them); ``watchdog_steps`` steps without one, counted from power-on
  as on the project's own drives, set WATCHDOG_TIMER_EXPIRED and drop to IDLE, torque off.
- An injected fault (``drive_fault``, an ``Axis_Error`` name such as ``motor_failed``) does the
  same with its own bit.

``status`` is the Heartbeat's ``Axis_State``, ``fault`` its ``Axis_Error``: the emulator's
truth records both as they go on the bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

__all__ = ["OdriveCodes", "OdriveAxis", "OdriveError"]

# ODrive's published numbers (AxisState, AxisError of 0.5.x), used where the DBC has no table
IDLE, CLOSED_LOOP = 1, 8
INVALID_STATE, WATCHDOG = 0x1, 0x800
_NAMES = {"idle": IDLE, "closed_loop_control": CLOSED_LOOP}


class OdriveError(ValueError):
    """A bad fault code or drive parameter (names the drive)."""


def _table(table: Mapping[int, object] | None) -> dict[str, int]:
    return {str(v).lower(): int(k) for k, v in (table or {}).items()}


@dataclass(frozen=True)
class OdriveCodes:
    """Axis states and errors by name, from the DBC's value tables of Axis_State / Axis_Error."""

    states: Mapping[str, int]
    errors: Mapping[str, int]

    @classmethod
    def from_tables(cls, states: Mapping[int, object] | None, errors: Mapping[int, object] | None) -> "OdriveCodes":
        st = {**_NAMES, **_table(states)}
        er = {"invalid_state": INVALID_STATE, "watchdog_timer_expired": WATCHDOG, **_table(errors)}
        return cls(st, er)

    def fault_code(self, name_or_code: str | int, where: str) -> int:
        """An ``Axis_Error`` bit by name (case-insensitive) or number; "internal" (the project's
        generic fault name) is CONTROLLER_FAILED."""
        if isinstance(name_or_code, bool):
            raise OdriveError(f"{where}: fault code must be a name or an integer, got {name_or_code!r}")
        if isinstance(name_or_code, int):
            if name_or_code <= 0:
                raise OdriveError(f"{where}: an Axis_Error code is a non-zero bit mask, got {name_or_code}")
            return name_or_code
        key = str(name_or_code).lower()
        if key == "internal":
            key = "controller_failed"
        code = self.errors.get(key)
        if not code:
            raise OdriveError(f"{where}: unknown fault {name_or_code!r}; Axis_Error names: "
                              f"{sorted(k for k, v in self.errors.items() if v)}")
        return code


class OdriveAxis:
    """One axis's state (module docstring). ``output`` is the torque handed to the actuator (SI)."""

    def __init__(self, name: str, limit: float, watchdog_steps: int, codes: OdriveCodes) -> None:
        if not limit > 0.0:
            raise OdriveError(f"drive {name}: limit must be > 0, got {limit}")
        if watchdog_steps < 1:
            raise OdriveError(f"drive {name}: watchdog must be at least one step, got {watchdog_steps}")
        self.name = name
        self.limit = float(limit)
        self.watchdog_steps = int(watchdog_steps)
        self.codes = codes
        self._idle = codes.states.get("idle", IDLE)
        self._closed = codes.states.get("closed_loop_control", CLOSED_LOOP)
        self._states = frozenset(codes.states.values())
        self._wd_bit = codes.errors.get("watchdog_timer_expired", WATCHDOG)
        self._invalid_bit = codes.errors.get("invalid_state", INVALID_STATE)
        self.status = self._idle  # Axis_State
        self.fault = 0  # Axis_Error
        self.input_torque = 0.0  # the last (clamped) Set_Input_Torque, SI
        self.output = 0.0
        self.last_feed_step = 0
        self.clamped = 0  # torque inputs beyond the limit
        self.rejected = 0  # frames that decoded but were no valid input (not finite)
        self.refused = 0  # CLOSED_LOOP requests while an error was set
        self.faults_latched = 0
        self.rx_crc_errors = self.rx_counter_errors = 0  # no E2E on CAN Simple: always 0

    # ---- frames ---------------------------------------------------------------------------
    def feed(self, step: int) -> None:
        """Any frame to this axis's node id (ODrive feeds its watchdog on each)."""
        self.last_feed_step = step

    def set_input_torque(self, torque: float, step: int) -> bool:
        self.feed(step)
        if not math.isfinite(torque):
            self.rejected += 1
            return False
        lim = self.limit
        if not -lim <= torque <= lim:
            self.clamped += 1
            torque = lim if torque > lim else -lim
        self.input_torque = torque
        self._update_output()
        return True

    def request_state(self, state: float, step: int) -> bool:
        """A Set_Axis_State frame; False only if the number is no axis state (a refused closed
        loop is a valid frame: counted in ``refused``)."""
        self.feed(step)
        s = int(state) if math.isfinite(state) else -1
        if s != state or s not in self._states:
            self._latch(self._invalid_bit)
            return False
        if s == self._closed:
            if self.fault:
                self.refused += 1
                return True
            self.status = self._closed
        else:
            self.status = self._idle  # IDLE, or a calibration/homing that completes at once
        self._update_output()
        return True

    def clear_errors(self, step: int) -> None:
        self.feed(step)
        self.fault = 0

    # ---- faults and the step --------------------------------------------------------------
    def latch_fault(self, code: int) -> None:
        self._latch(code)

    def _latch(self, bit: int) -> None:
        if not self.fault & bit:
            self.faults_latched += 1
        self.fault |= bit
        self.status = self._idle
        self.output = 0.0

    def tick(self, step: int) -> float:
        """Called at the start of each physics step; returns the torque to apply for it."""
        if not self.fault & self._wd_bit and step - self.last_feed_step >= self.watchdog_steps:
            self._latch(self._wd_bit)
        return self.output

    def _update_output(self) -> None:
        self.output = self.input_torque if self.status == self._closed and not self.fault else 0.0

    @property
    def enabled(self) -> bool:
        return self.status == self._closed

    @property
    def faulted(self) -> bool:
        return self.fault != 0

    def status_name(self) -> str:
        return next((k for k, v in self.codes.states.items() if v == self.status), str(self.status)).upper()

    def fault_name(self) -> str:
        if not self.fault:
            return "NONE"
        bits = [k.upper() for k, v in self.codes.errors.items() if v and self.fault & v]
        return "|".join(sorted(bits)) or str(self.fault)
