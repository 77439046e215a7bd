"""Load and validate DBC files; locate the shipped reference-bus files.

``load_dbc`` turns every loader failure into ``DbcError`` naming the file. ``validate`` lists
inconsistencies cantools accepts but the exo7 bus must not have (each entry names message and
signal), e.g. a value table entry outside the signal's range.
"""

from __future__ import annotations

from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from exo_rt.resources import dbc_dir

__all__ = ["DbcError", "REFERENCE_DBC", "cycle_time_ms", "load_dbc", "message_bus", "reference_dbc",
           "validate"]

_DBC_DIR = dbc_dir()
REFERENCE_DBC = {"fd": _DBC_DIR / "exo7_fd.dbc", "classic": _DBC_DIR / "exo7_classic.dbc"}


class DbcError(ValueError):
    """A DBC file that cannot be loaded or breaks a project rule (names file, message, signal)."""


def load_dbc(path: str | Path, strict: bool = True) -> Database:
    """Load a DBC with cantools; ``strict`` rejects overlapping signals and oversize layouts."""
    p = Path(path)
    if not p.is_file():
        raise DbcError(f"{p}: DBC file not found")
    try:
        db = cantools.database.load_file(str(p), database_format="dbc", strict=strict)
    except Exception as e:  # cantools raises several unrelated types for bad files
        raise DbcError(f"{p}: cannot load DBC: {e}") from e
    if not isinstance(db, Database):
        raise DbcError(f"{p}: not a CAN database")
    return db


def reference_dbc(layout: str = "fd") -> Database:
    """The shipped exo7 reference bus: layout 'fd' (default) or 'classic'."""
    try:
        return load_dbc(REFERENCE_DBC[layout])
    except KeyError:
        raise DbcError(f"unknown layout {layout!r}; choose one of {sorted(REFERENCE_DBC)}") from None


def cycle_time_ms(msg: Message) -> int | None:
    """GenMsgCycleTime of a message (None if not periodic or not given)."""
    return msg.cycle_time or None


def message_bus(msg: Message) -> str | None:
    """The exo7 'Bus' attribute (left, right, both) or None if the DBC has none."""
    attr = (msg.dbc.attributes if msg.dbc else {}).get("Bus")
    return attr.value if attr is not None and attr.value else None


def validate(db: Database, fd_allowed: bool = True) -> list[str]:
    """Problems the codec would trip over or a safety review would flag; [] when clean."""
    problems: list[str] = []
    for m in db.messages:
        where = f"message {m.name} (0x{m.frame_id:x})"
        if m.is_fd and not fd_allowed:
            problems.append(f"{where}: CAN FD frame on a classic bus")
        if not m.is_fd and m.length > 8:
            problems.append(f"{where}: {m.length} bytes in a classic frame")
        for s in m.signals:
            sw = f"{where} signal {s.name}"
            if s.choices and s.maximum is not None and s.minimum is not None and (s.minimum, s.maximum) != (0, 0):
                outside = [k for k in s.choices if not s.minimum <= int(k) * s.scale + s.offset <= s.maximum]
                if outside:
                    problems.append(f"{sw}: value table entries {outside} outside [{s.minimum}|{s.maximum}]")
            if s.is_float and s.length not in (32, 64):
                problems.append(f"{sw}: float of {s.length} bits")
    return problems
