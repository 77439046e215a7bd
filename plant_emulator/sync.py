"""SYNC merge: one step per controller cycle, whatever number of buses carry the cycle's SYNC.

The controller sends SYNC k on every bus (DBC Bus "both"). Each bus's SYNC is its own E2E counter
sequence (one checker per bus). Cycle k is stepped once every SYNC bus delivered it, so each bus's
commands, sent before its SYNC, are latched first (the order the offline simulator uses); copies of
one SYNC arrive microseconds apart, so a lost copy stalls the step by at most ``wait`` seconds
(then the step is made without it, counted ``syncs_partial``). A cycle not newer than the last
stepped one (16-bit half-range compare) is a late copy (``syncs_copies``) or reordered
(``syncs_old``); after the emulator ran on its own clock (``accept_any``) any cycle counts anew, so
a restarted controller is followed at once.
"""

from __future__ import annotations

import time
from typing import Callable, Collection

from exo_rt.can.codec import Codec
from exo_rt.can.e2e import E2EChecker, E2EProfile

from .stats import EmulatorStats

__all__ = ["SyncMerge", "newer16"]


def newer16(c: int, last: int) -> bool:
    """SYNC's 16-bit cycle ``c`` is after ``last`` (half-range compare: wraps at 65536)."""
    return 0 < ((c - last) & 0xFFFF) < 0x8000


class SyncMerge:
    """Per-bus SYNC checks and the merge of their copies into one step call per cycle."""

    def __init__(self, codec: Codec, profile: E2EProfile, n_ports: int, sync_ports: Collection[int],
                 wait: float, stats: EmulatorStats, step: Callable[[int], None]) -> None:
        self.codec = codec
        self.frame_id = codec.frame_id
        self._chk = [E2EChecker([profile]) for _ in range(max(1, n_ports))]
        self._ports = frozenset(sync_ports) or frozenset({0})
        self.wait = wait
        self._stats = stats
        self._step = step
        self._buf = [0.0] * len(codec.names)
        self._i_cycle = codec.index["Cycle"]
        self.pending = -1  # cycle whose SYNC arrived on some but not yet every SYNC bus
        self._pending_from: set[int] = set()
        self.pending_since = 0.0
        self.accept_any = True  # after free-running: a (re)started controller counts anew
        self.last_cycle = -1

    def check(self, data: bytes | bytearray, port: int, k: int) -> int:
        """The SYNC's cycle if it passes its bus's E2E check, else -1 (counted ``syncs_bad``)."""
        chk = self._chk[port] if port < len(self._chk) else self._chk[0]
        if not chk.check(self.frame_id, data, k).usable:
            self._stats.syncs_bad += 1
            return -1
        self.codec.decode_into(data, self._buf)
        return int(self._buf[self._i_cycle])

    def on_sync(self, data: bytes | bytearray, port: int, k: int) -> bool:
        """One SYNC frame from port ``port`` (``k``: steps done); True if a step was made."""
        c = self.check(data, port, k)
        if c < 0:
            return False
        st = self._stats
        stepped = False
        if c == self.pending:
            self._pending_from.add(port)
        elif not self.accept_any and not newer16(c, self.last_cycle):
            if c == self.last_cycle:
                st.syncs_copies += 1
            else:
                st.syncs_old += 1
            return False
        else:
            if self.pending >= 0:  # the previous cycle's other copy never came
                st.syncs_partial += 1
                self._step_pending()
                stepped = True
            self.pending, self._pending_from = c, {port}
            self.pending_since = time.monotonic()
        if self._ports <= self._pending_from:
            self._step_pending()
            return True
        return stepped

    def overdue(self, now: float) -> bool:
        """A pending cycle waited ``wait`` for its other copies: step it (counted partial)."""
        if self.pending >= 0 and now - self.pending_since >= self.wait:
            self._stats.syncs_partial += 1
            self._step_pending()
            return True
        return False

    def deadline(self) -> float | None:
        """When a pending cycle stops waiting for its other copies (monotonic s), or None."""
        return self.pending_since + self.wait if self.pending >= 0 else None

    def _step_pending(self) -> None:
        cycle = self.pending
        self.pending, self._pending_from = -1, set()
        self.accept_any = False
        self.last_cycle = cycle
        self._step(cycle)
