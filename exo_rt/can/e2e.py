"""End-to-end protection: rolling counter + CRC-8 on send, verification and classification on receive.

Scheme (dbc/README.md): CRC-8 with the AUTOSAR CRC8H2F parameters (poly 0x2F, init 0xFF,
xor-out 0xFF, not reflected) over the data id (frame id, 2 bytes little endian; 4 for 29-bit ids)
followed by the payload with the CRC signal's bits zeroed. Mixing in the frame id makes a valid
payload received on the wrong id fail. The counter is the message's counter signal, any width
(4 bits classic, 8 bits FD, 16 bits for SYNC's cycle), incremented once per transmission.

Receive side classification, per frame id, counted per node (``node = frame_id >> 5`` by default):
  CORRUPTED  wrong length or CRC mismatch (data unusable)
  REPEATED   same counter as the last frame, within the frame's age budget (a duplicate)
  STALE      same counter while a new one was due (older than the age budget in SYNC cycles)
  SKIPPED    counter jumped by k > 1: k - 1 frames lost (data usable)
  OK         counter advanced by exactly 1, or the first frame seen (data usable)
"""

from __future__ import annotations

import enum
import re
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

from exo_rt.can.codec import Codec, CodecError, RawField

__all__ = [
    "CRC8H2F_POLY", "E2EChecker", "E2EError", "E2EProfile", "E2EProtector", "E2EStatus",
    "NodeCounters", "budgets_from_cycle_times", "crc8h2f", "find_e2e_signals",
]

CRC8H2F_POLY = 0x2F


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


_TABLE = _make_table(CRC8H2F_POLY)
# Two bytes per step, register kept shifted left by 8: with w = b0 << 8 | b1 (a big-endian word),
# _TABLE2S[(c << 8) ^ w] == _TABLE[_TABLE[c ^ b0] ^ b1] << 8, so a step is one XOR and one lookup.
_TABLE2S = tuple(_TABLE[_TABLE[i >> 8] ^ (i & 0xFF)] << 8 for i in range(1 << 16))


def crc8h2f(data: bytes | bytearray, skip: int = -1) -> int:
    """CRC8H2F of ``data``; the byte at index ``skip`` is taken as zero (the CRC's own byte)."""
    t = _TABLE
    c = 0xFF
    if skip < 0 or skip >= len(data):
        for b in data:
            c = t[c ^ b]
        return c ^ 0xFF
    for i, b in enumerate(data):
        c = t[c ^ (0 if i == skip else b)]
    return c ^ 0xFF


def _register_after(data: bytes, start: int) -> int:
    """CRC register (no final XOR) after feeding ``data`` from register value ``start``."""
    c = start
    for b in data:
        c = _TABLE[c ^ b]
    return c


def _compile_crc(data_id: bytes, length: int, crc_byte: int) -> Callable[[bytes | bytearray], int]:
    """CRC of data id + ``length``-byte payload with byte ``crc_byte`` zeroed, specialised.

    * the data id is constant per frame: its register value is computed once;
    * the payload goes two bytes per lookup (_TABLE2S), the words read by one struct call;
    * the CRC byte is not zeroed in a copy: the register update is linear over GF(2), so feeding
      byte b instead of 0 at position k changes the result by a value depending on b only
      (b followed by length - k - 1 zero bytes from register 0), tabulated per frame.
    """
    t, t2s = _TABLE, _TABLE2S
    start = _register_after(data_id, 0xFF)
    tail = bytes(length - crc_byte - 1)
    fix = tuple(_register_after(tail, t[b]) ^ 0xFF for b in range(256))  # final XOR folded in
    odd = length % 2
    words = struct.Struct(f">{length // 2}H").unpack_from

    if odd:
        def crc(data: bytes | bytearray) -> int:
            c = t[start ^ data[0]] << 8
            for w in words(data, 1):
                c = t2s[c ^ w]
            return (c >> 8) ^ fix[data[crc_byte]]
    else:
        def crc(data: bytes | bytearray) -> int:
            c = start << 8
            for w in words(data):
                c = t2s[c ^ w]
            return (c >> 8) ^ fix[data[crc_byte]]
    return crc


class E2EError(ValueError):
    """A message has no usable counter/CRC signals (names the message)."""


class E2EStatus(enum.IntEnum):
    OK = 0
    SKIPPED = 1
    REPEATED = 2
    STALE = 3
    CORRUPTED = 4
    UNKNOWN_ID = 5

    @property
    def usable(self) -> bool:
        """True if the payload is intact and newer than the last one accepted."""
        return self <= E2EStatus.SKIPPED


@dataclass
class NodeCounters:
    """Per-node receive statistics (one node may send several frame ids)."""

    ok: int = 0
    skipped: int = 0  # frames that arrived after a gap
    lost: int = 0  # frames missing inside the gaps
    repeated: int = 0
    stale: int = 0
    corrupted: int = 0
    overdue: int = 0  # cycles in which a frame of the node was overdue (see E2EChecker.overdue)


def find_e2e_signals(codec: Codec) -> tuple[str, str]:
    """(crc signal, counter signal) by name: '*crc*' and '*counter*' (or 'Cycle')."""
    crc = [n for n in codec.names if "crc" in n.lower()]
    ctr = [n for n in codec.names if "counter" in n.lower() or re.fullmatch(r"(?i)cycle", n)]
    if len(crc) != 1 or len(ctr) != 1:
        raise E2EError(f"message {codec.name} (0x{codec.frame_id:x}): expected one CRC and one counter "
                       f"signal, found crc={crc} counter={ctr}")
    return crc[0], ctr[0]


@dataclass(frozen=True)
class E2EProfile:
    """Where counter and CRC live in one message, and its data id."""

    name: str
    frame_id: int
    length: int
    crc: RawField
    counter: RawField
    data_id: bytes
    _fast_crc: Callable[[bytes | bytearray], int] | None = field(init=False, repr=False, compare=False,
                                                                  default=None)

    @classmethod
    def from_codec(cls, codec: Codec, crc_signal: str | None = None, counter_signal: str | None = None,
                   frame_id: int | None = None) -> E2EProfile:
        """``frame_id`` overrides the DBC id (a node-id templated frame sharing the layout)."""
        if crc_signal is None or counter_signal is None:
            found = find_e2e_signals(codec)
            crc_signal = crc_signal or found[0]
            counter_signal = counter_signal or found[1]
        try:
            crc, ctr = codec.raw_field(crc_signal), codec.raw_field(counter_signal)
        except CodecError as e:
            raise E2EError(str(e)) from None
        if crc.length != 8:
            raise E2EError(f"message {codec.name}: CRC signal {crc_signal} has {crc.length} bits, need 8")
        fid = codec.frame_id if frame_id is None else frame_id
        width = 2 if fid < 0x800 else 4
        return cls(codec.name, fid, codec.length, crc, ctr, fid.to_bytes(width, "little"))

    def __post_init__(self) -> None:
        k = self.crc.byte_index()
        fast = None if k is None else _compile_crc(self.data_id, self.length, k)
        object.__setattr__(self, "_fast_crc", fast)  # frozen dataclass: set once, here

    def compute_crc(self, data: bytes | bytearray) -> int:
        if self._fast_crc is not None and len(data) == self.length:
            return self._fast_crc(data)
        k = self.crc.byte_index()
        if k is not None:
            return crc8h2f(self.data_id + bytes(data), len(self.data_id) + k)
        buf = bytearray(data)
        self.crc.set(buf, 0)
        return crc8h2f(self.data_id + buf)


class E2EProtector:
    """Send side of one message: fills counter and CRC into an encoded payload."""

    def __init__(self, profile: E2EProfile, first_counter: int = 0) -> None:
        self.profile = profile
        self.counter = first_counter & profile.counter.mask

    def protect(self, payload: bytes | bytearray) -> bytes:
        """Return ``payload`` with the next counter and its CRC; advances the counter."""
        p = self.profile
        if len(payload) != p.length:
            raise E2EError(f"message {p.name}: payload of {len(payload)} bytes, DBC says {p.length}")
        buf = bytearray(payload)
        p.counter.set(buf, self.counter)
        self.counter = (self.counter + 1) & p.counter.mask
        k = p.crc.byte_index()
        crc = p.compute_crc(buf)
        if k is not None:
            buf[k] = crc
        else:
            p.crc.set(buf, crc)
        return bytes(buf)


@dataclass
class _Track:
    profile: E2EProfile
    node: int
    budget: int  # SYNC cycles within which a new counter is due
    counter: int = -1
    fresh_cycle: int = 0
    overdue: bool = False


@dataclass
class E2EChecker:
    """Receive side for a set of messages: verifies, classifies, counts per node.

    ``age_budget`` is in SYNC cycles, per frame id or one for all (a 4 ms frame under a 2 ms
    SYNC has budget 2; see ``budgets_from_cycle_times``).
    """

    profiles: Iterable[E2EProfile]
    age_budget: Mapping[int, int] | int = 1
    node_of: Callable[[int], int] = lambda frame_id: frame_id >> 5
    counters: dict[int, NodeCounters] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._tracks: dict[int, _Track] = {}
        for p in self.profiles:
            budget = self.age_budget if isinstance(self.age_budget, int) else self.age_budget.get(p.frame_id, 1)
            if budget < 1:
                raise E2EError(f"message {p.name}: age budget {budget} cycles, need >= 1")
            node = self.node_of(p.frame_id)
            self._tracks[p.frame_id] = _Track(p, node, budget)
            self.counters.setdefault(node, NodeCounters())

    def check(self, frame_id: int, data: bytes | bytearray, cycle: int) -> E2EStatus:
        """Classify one received frame in SYNC cycle ``cycle``; never raises on bus input."""
        t = self._tracks.get(frame_id)
        if t is None:
            return E2EStatus.UNKNOWN_ID
        n = self.counters[t.node]
        p = t.profile
        if len(data) != p.length or p.crc.get(data) != p.compute_crc(data):
            n.corrupted += 1
            return E2EStatus.CORRUPTED
        ctr = p.counter.get(data)
        if t.counter < 0:
            return self._fresh(t, n, ctr, cycle, 1)
        step = (ctr - t.counter) & p.counter.mask
        if step == 0:
            if cycle - t.fresh_cycle >= t.budget:
                n.stale += 1
                return E2EStatus.STALE
            n.repeated += 1
            return E2EStatus.REPEATED
        return self._fresh(t, n, ctr, cycle, step)

    def _fresh(self, t: _Track, n: NodeCounters, ctr: int, cycle: int, step: int) -> E2EStatus:
        t.counter, t.fresh_cycle, t.overdue = ctr, cycle, False
        if step == 1:
            n.ok += 1
            return E2EStatus.OK
        n.skipped += 1
        n.lost += step - 1
        return E2EStatus.SKIPPED

    def overdue(self, cycle: int) -> list[int]:
        """Frame ids (seen at least once) with no fresh counter within their budget; call once a cycle.

        Each cycle a node has an overdue frame counts once in its ``overdue`` counter.
        """
        late = [fid for fid, t in self._tracks.items() if t.counter >= 0 and cycle - t.fresh_cycle > t.budget]
        for node in {self._tracks[fid].node for fid in late}:
            self.counters[node].overdue += 1
        return late

    def last_counter(self, frame_id: int) -> int:
        return self._tracks[frame_id].counter


def budgets_from_cycle_times(cycle_ms: Mapping[int, float], sync_ms: float) -> dict[int, int]:
    """Age budget in SYNC cycles per frame id from the DBC's GenMsgCycleTime values."""
    return {fid: max(1, round(ms / sync_ms)) for fid, ms in cycle_ms.items() if ms}
