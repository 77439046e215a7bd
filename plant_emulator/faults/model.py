"""Fault model: what can go wrong on the bench, when, and for how long.

A ``Fault`` names a target node (the DBC sender, lower case: ``drive_knee_l``, ``cuffsensor_l``,
``imu_l``), a kind, a start time and a duration in PHYSICS time (so a run is repeatable), and
kind-specific parameters. Faults act on the node's transmit path (``plant_emulator.nodes.tx``),
except ``drive_fault`` (latched in the drive's state machine) and the bursts (extra frames on the
node's bus). "The whole emulator killed" is no fault here: the test kills the process.

Kinds and parameters:
  silent             the node transmits nothing (it still receives and acts)
  delay              every frame leaves ``delay_ms`` later (wall clock)
  counter_stuck      the E2E counter stops advancing
  counter_skip       the E2E counter jumps by 1 + ``skip`` (default 1) per frame
  crc_corrupt        the CRC byte is wrong (xor ``xor``, default 0xA5)
  sensor_stuck       data signals frozen at their last value (status/fault still live)
  sensor_nan         data signals carry the raw "invalid" pattern (most negative raw value,
                     outside the DBC range): integer signals cannot carry a NaN
  error_frame_burst  ``count`` error frames (default 10, class ``error_class``, default 0x004)
  garbage_burst      ``count`` frames (default 20) with random ids and payloads (seeded)
  drive_fault        the drive latches ``code`` (name or number, default "internal")
Bursts and drive_fault happen once, at ``start``; the others last ``duration`` (None: forever).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

__all__ = ["FaultError", "FaultKind", "Fault", "ONE_SHOT", "parse_fault"]


class FaultError(ValueError):
    """A fault description is malformed (names the field and where it came from)."""


class FaultKind(enum.Enum):
    SILENT = "silent"
    DELAY = "delay"
    COUNTER_STUCK = "counter_stuck"
    COUNTER_SKIP = "counter_skip"
    CRC_CORRUPT = "crc_corrupt"
    SENSOR_STUCK = "sensor_stuck"
    SENSOR_NAN = "sensor_nan"
    ERROR_FRAME_BURST = "error_frame_burst"
    GARBAGE_BURST = "garbage_burst"
    DRIVE_FAULT = "drive_fault"


ONE_SHOT = frozenset({FaultKind.ERROR_FRAME_BURST, FaultKind.GARBAGE_BURST, FaultKind.DRIVE_FAULT})

# kind -> {param: (type, default)}
_PARAMS: dict[FaultKind, dict[str, tuple[type, Any]]] = {
    FaultKind.DELAY: {"delay_ms": (float, None)},
    FaultKind.COUNTER_SKIP: {"skip": (int, 1)},
    FaultKind.CRC_CORRUPT: {"xor": (int, 0xA5)},
    FaultKind.ERROR_FRAME_BURST: {"count": (int, 10), "error_class": (int, 0x004)},
    FaultKind.GARBAGE_BURST: {"count": (int, 20), "seed": (int, 0)},
    FaultKind.DRIVE_FAULT: {"code": (object, "internal")},
}
_COMMON = ("fault", "kind", "node", "start_ms", "duration_ms")


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    node: str
    start: float  # s, physics time
    duration: float | None  # s; None = until cleared
    params: Mapping[str, Any] = field(default_factory=dict)

    def active(self, t: float) -> bool:
        return self.start <= t and (self.duration is None or t < self.start + self.duration)

    def to_dict(self) -> dict[str, Any]:
        return {"fault": self.kind.value, "node": self.node, "start_ms": self.start * 1e3,
                "duration_ms": None if self.duration is None else self.duration * 1e3, **self.params}


def _number(d: Mapping[str, Any], key: str, where: str, default: float | None) -> float | None:
    if key not in d or d[key] is None:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise FaultError(f"{where}: {key!r} must be a finite number >= 0, got {v!r}")
    return float(v)


def parse_fault(d: Mapping[str, Any], where: str, t_now: float = 0.0) -> Fault:
    """A fault from a config table or control-channel JSON; ``start_ms`` counts from ``t_now``.

    The kind is under ``fault`` (control channel) or ``kind`` (config). Node names are checked
    by the emulator against its node list, not here.
    """
    if not isinstance(d, Mapping):
        raise FaultError(f"{where}: a fault must be a table/object, got {type(d).__name__}")
    name = d.get("fault", d.get("kind"))
    if not isinstance(name, str):
        raise FaultError(f"{where}: missing fault kind ('fault' or 'kind'); one of {[k.value for k in FaultKind]}")
    name = {"delay_ms": "delay"}.get(name, name)
    try:
        kind = FaultKind(name)
    except ValueError:
        raise FaultError(f"{where}: unknown fault kind {name!r}; one of {[k.value for k in FaultKind]}") from None
    node = d.get("node")
    if not isinstance(node, str) or not node:
        raise FaultError(f"{where}: fault {name!r} needs 'node' (a node name string)")
    spec = _PARAMS.get(kind, {})
    unknown = sorted(set(d) - set(_COMMON) - set(spec))
    if unknown:
        raise FaultError(f"{where}: unknown key(s) {unknown} for fault {name!r}; "
                         f"known: {list(_COMMON) + list(spec)}")
    start = t_now + (_number(d, "start_ms", where, 0.0) or 0.0) * 1e-3
    dur_ms = _number(d, "duration_ms", where, None)
    params: dict[str, Any] = {}
    for key, (typ, default) in spec.items():
        v = d.get(key, default)
        if v is None:
            raise FaultError(f"{where}: fault {name!r} needs {key!r}")
        if typ is int and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise FaultError(f"{where}: {key!r} must be an integer >= 0, got {v!r}")
        if typ is float:
            v = _number({key: v}, key, where, None)
        params[key] = v
    if kind is FaultKind.COUNTER_SKIP and params["skip"] < 1:
        raise FaultError(f"{where}: 'skip' must be >= 1, got {params['skip']}")
    if kind in (FaultKind.ERROR_FRAME_BURST, FaultKind.GARBAGE_BURST) and not 1 <= params["count"] <= 10000:
        raise FaultError(f"{where}: 'count' must be in [1, 10000], got {params['count']}")
    return Fault(kind, node, start, None if dur_ms is None else dur_ms * 1e-3, params)
