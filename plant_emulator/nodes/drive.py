"""CiA 402-like joint drive: state machine, own watchdog, own limit. Pure: no I/O, no clock.

States and fault codes are the DBC's value tables (``DriveFb_*.Status`` / ``.Fault``); the codes
are passed in (``DriveCodes.from_dbc``) so a DBC that renumbers them keeps working.

Transitions (``DriveCmd_*`` has Mode, Enable and Setpoint; there is no reset bit, and the classic
4-byte frame has no spare bit for one, so the reset is the CiA 402 "fault reset" folded into the
enable edge):

    DISABLED --valid cmd, Enable=1, Mode force_torque|hold--> ENABLED
    DISABLED --valid cmd, Enable=1, Mode safe_stop--> QUICK_STOP
    ENABLED/QUICK_STOP --valid cmd, Enable=0 or Mode off--> DISABLED
    ENABLED --valid cmd, Mode safe_stop--> QUICK_STOP
    any --watchdog expired or injected fault--> FAULT (latched, output zero)
    FAULT --valid cmd with Mode off and Enable=1 (the reset)--> DISABLED, then an Enable=1
          command in force_torque enables. A plain disabled command (Enable=0) keeps the fault
          latched: the controller sends those every cycle and may reset only on an operator reset.

Only ENABLED with Mode force_torque applies the setpoint; hold and quick stop output zero force
(the emulated actuators have no position loop to hold with). A setpoint beyond the drive's own
limit is clamped and reported as Fault=limit while Status stays enabled (a warning, not a latch).

Watchdog: counted in physics steps so that it is exact and repeatable: a drive that has had no
valid command for ``watchdog_steps`` steps (from power-on) latches WATCHDOG.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

__all__ = ["DriveCodes", "DriveError", "Drive"]

STATUS_NAMES = ("not_ready", "disabled", "ready", "enabled", "fault", "quick_stop")
FAULT_NAMES = ("none", "watchdog", "limit", "internal")
MODE_NAMES = ("off", "force_torque", "hold", "safe_stop")


class DriveError(ValueError):
    """The DBC lacks a state, fault or mode a drive needs (names the message and signal)."""


def _codes(table: Mapping[int, object] | None, names: tuple[str, ...], where: str) -> dict[str, int]:
    by_name = {str(v): int(k) for k, v in (table or {}).items()}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise DriveError(f"{where}: value table lacks {missing} (has {sorted(by_name)})")
    return by_name


@dataclass(frozen=True)
class DriveCodes:
    """Numeric codes of the states, faults and modes, from the DBC value tables."""

    status: Mapping[str, int]
    fault: Mapping[str, int]
    mode: Mapping[str, int]

    @classmethod
    def from_tables(cls, status: Mapping[int, object] | None, fault: Mapping[int, object] | None,
                    mode: Mapping[int, object] | None, where: str) -> "DriveCodes":
        return cls(_codes(status, STATUS_NAMES, f"{where} signal Status"),
                   _codes(fault, FAULT_NAMES, f"{where} signal Fault"),
                   _codes(mode, MODE_NAMES, f"{where} signal Mode"))

    def fault_code(self, name_or_code: str | int, where: str) -> int:
        if isinstance(name_or_code, bool):
            raise DriveError(f"{where}: fault code must be a name or an integer, got {name_or_code!r}")
        if isinstance(name_or_code, int):
            if name_or_code <= 0 or name_or_code not in self.fault.values():
                raise DriveError(f"{where}: fault code {name_or_code} is not a fault of the DBC "
                                 f"({sorted(v for v in self.fault.values() if v)})")
            return name_or_code
        if name_or_code not in self.fault or self.fault[name_or_code] == 0:
            raise DriveError(f"{where}: unknown fault {name_or_code!r}; known: "
                             f"{sorted(k for k, v in self.fault.items() if v)}")
        return self.fault[name_or_code]


class Drive:
    """One drive's state (module docstring). ``output`` is the setpoint handed to the actuator."""

    def __init__(self, name: str, limit: float, watchdog_steps: int, codes: DriveCodes) -> None:
        if not limit > 0.0:
            raise DriveError(f"drive {name}: limit must be > 0, got {limit}")
        if watchdog_steps < 1:
            raise DriveError(f"drive {name}: watchdog must be at least one step, got {watchdog_steps}")
        self.name = name
        self.limit = float(limit)
        self.watchdog_steps = int(watchdog_steps)
        self.codes = codes
        s, m = codes.status, codes.mode
        self._DISABLED, self._ENABLED = s["disabled"], s["enabled"]
        self._FAULT, self._QSTOP = s["fault"], s["quick_stop"]
        self._OFF, self._FT, self._HOLD, self._SAFE = m["off"], m["force_torque"], m["hold"], m["safe_stop"]
        self._WATCHDOG, self._LIMIT = codes.fault["watchdog"], codes.fault["limit"]
        self._valid_modes = frozenset(m.values())
        self.status = self._DISABLED
        self.fault = 0  # latched fault code (status FAULT) or the limit warning
        self.mode = self._OFF
        self.setpoint = 0.0  # last commanded (clamped) setpoint
        self.output = 0.0
        self.last_valid_step = 0
        self.clamped = False
        self.rejected = 0  # frames that decoded but were not a valid command (mode, not finite)
        self.faults_latched = 0
        self.rx_crc_errors = 0  # E2E-rejected command frames (DriveDiag page e2e_errors)
        self.rx_counter_errors = 0

    def command(self, mode: float, enable: float, setpoint: float, step: int) -> bool:
        """Apply one E2E-correct command frame received during ``step``; False if not valid."""
        m = int(mode)
        if m != mode or m not in self._valid_modes or enable not in (0, 1) or setpoint != setpoint:
            self.rejected += 1
            return False
        self.last_valid_step = step
        self.mode = m
        lim = self.limit
        self.clamped = not (-lim <= setpoint <= lim)
        self.setpoint = lim if setpoint > lim else (-lim if setpoint < -lim else setpoint)
        st = self.status
        if st == self._FAULT:
            if enable == 1 and m == self._OFF:
                self.status, self.fault = self._DISABLED, 0
        elif enable == 0 or m == self._OFF:
            self.status = self._DISABLED
        elif m == self._SAFE:
            self.status = self._QSTOP
        elif st == self._DISABLED or st == self._ENABLED:
            self.status = self._ENABLED
        self._update_output()
        return True

    def latch_fault(self, code: int) -> None:
        if self.status != self._FAULT:
            self.faults_latched += 1
        self.status, self.fault = self._FAULT, code
        self.output = 0.0

    def tick(self, step: int) -> float:
        """Called at the start of each physics step; returns the output to apply for it."""
        if self.status != self._FAULT and step - self.last_valid_step >= self.watchdog_steps:
            self.latch_fault(self._WATCHDOG)
        return self.output

    def _update_output(self) -> None:
        if self.status == self._ENABLED and self.mode == self._FT:
            self.output = self.setpoint
            self.fault = self._LIMIT if self.clamped else 0
        else:
            self.output = 0.0
            if self.status != self._FAULT:
                self.fault = 0

    @property
    def enabled(self) -> bool:
        return self.status == self._ENABLED

    @property
    def faulted(self) -> bool:
        return self.status == self._FAULT

    def status_name(self) -> str:
        return next(k for k, v in self.codes.status.items() if v == self.status)

    def fault_name(self) -> str:
        return next((k for k, v in self.codes.fault.items() if v == self.fault), str(self.fault))
