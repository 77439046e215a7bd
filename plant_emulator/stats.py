"""The emulator's counters: one record shared by the SYNC merge, the fault injector, the frame
builder and the clock; ``DONE {json}`` and the control channel's ``status`` print it whole."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["EmulatorStats"]


@dataclass
class EmulatorStats:
    steps: int = 0
    sync_steps: int = 0
    free_steps: int = 0
    syncs_bad: int = 0  # SYNC frames failing E2E or repeating a counter on their own bus
    syncs_copies: int = 0  # the same cycle's SYNC on another bus (expected: SYNC goes on both)
    syncs_old: int = 0  # a cycle not newer than the last stepped one (reordered or late copy)
    syncs_partial: int = 0  # steps made after sync_wait without every bus's SYNC (a copy lost)
    # per SYNC step: how many drives latched a fresh command since the previous step (index 0..n)
    fresh_cmds_hist: list[int] = field(default_factory=list)
    cmds_ok: int = 0
    cmds_bad_e2e: int = 0
    cmds_invalid: int = 0
    unknown_frames: int = 0
    rx_exceptions: int = 0
    last_rx_exception: str = ""
    encode_errors: int = 0
    frames_sent: int = 0
    frames_suppressed: int = 0
    frames_delayed: int = 0
    error_frames_sent: int = 0
    garbage_sent: int = 0
