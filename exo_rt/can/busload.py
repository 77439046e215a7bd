"""Bus-load budget: worst-case frame times (classic and CAN FD) times frame rates, per bus.

Classic CAN (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis:
refuted, revisited and revised", Real-Time Systems 35, 2007, eq. 1), worst-case bit stuffing, the
3-bit inter-frame space included::

    C = g + 8n + 13 + floor((g + 8n - 1) / 4)      g = 34 (11-bit id), 54 (29-bit id)

CAN FD (ISO 11898-1:2015 frame layout; stuffing bound in the same style as Davis et al.)::

    arbitration phase, at the nominal bitrate:
        A = 17 (SOF, 11-bit id, RRS, IDE, FDF, res, BRS)  or  36 (SOF, 11+18-bit id, SRR, IDE,
            RRS, FDF, res, BRS);  dynamic stuff bits there: floor((A - 1) / 4)
        tail: CRC delimiter, ACK slot, ACK delimiter, EOF (7), IFS (3) = 13 bits
    data phase, at the data bitrate when BRS is set (else nominal):
        D = 1 (ESI) + 4 (DLC) + 8n;  dynamic stuff bits: ceil(D / 4) (a run may continue across
            the switch, so the bound does not subtract the first bit)
        stuff count 4 bits + CRC 17 (n <= 16) or 21 (n > 16), with fixed stuff bits before the
            stuff count and after every 4th bit: fsb = ceil((4 + crc) / 4) = 6 (CRC-17) or 7 (CRC-21)

    T = (A + floor((A-1)/4) + 13) / nominal + (D + ceil(D/4) + 4 + crc + fsb) / data

The CRC delimiter is counted at the slower nominal rate (the switch back happens inside it),
which keeps the figure an upper bound. Payload lengths round up to the next valid FD length
(0-8, 12, 16, 20, 24, 32, 48, 64). 8 bytes classic, 11-bit: 135 bits; 64 bytes FD at 1/5 Mbit/s:
34 nominal + 679 data bits = 169.8 us.

Frame rates come from the config (``every_cycle`` at the bus's ``rate_hz``, ``period_ms`` or
``hz``; ``count`` instances) or the DBC attribute ``GenMsgCycleTime`` (ms).

Config (TOML; bus keys as in ``exo_rt.can.bus.BusConfig``)::

    [[bus]]
    name = "legs"; interface = "socketcan"; channel = "can0"
    bitrate = 1000000; data_bitrate = 5000000; fd = true
    rate_hz = 1000          # control cycle, for every_cycle frames
    limit = 0.70            # refuse to start above this utilisation (default 0.70)
    dbc = ["../dbc/x.dbc"]  # relative to the config file
    dbc_bus = "left"        # only messages whose DBC attribute Bus is "left", "both" or unset
    use_dbc_cycle_times = true
    [[bus.frame]]
    name = "Set_Input_Torque"   # a DBC message, or give id + length for an ad-hoc frame
    every_cycle = true
    count = 1
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from exo_rt.can.bus import BusConfig, BusConfigError

DEFAULT_LIMIT = 0.70
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
BUS_BUDGET_KEYS = frozenset({"rate_hz", "limit", "dbc", "dbc_bus", "use_dbc_cycle_times", "frame"})
FRAME_KEYS = ("name", "id", "length", "extended", "fd", "brs", "every_cycle", "period_ms", "hz",
              "count")


class BusLoadError(ValueError):
    """A bus is over its load limit, or the budget config is malformed."""


# ---- frame times --------------------------------------------------------------------------

def classic_frame_bits(n_bytes: int, extended: bool = False) -> int:
    """Worst-case bits of a classic data frame incl. stuffing and IFS (Davis et al. 2007, eq. 1)."""
    if not 0 <= n_bytes <= 8:
        raise BusLoadError(f"classic CAN payload must be 0..8 bytes, got {n_bytes}")
    g = 54 if extended else 34
    return g + 8 * n_bytes + 13 + (g + 8 * n_bytes - 1) // 4


def fd_payload_length(n_bytes: int) -> int:
    """The FD payload a message of ``n_bytes`` occupies (next valid DLC length)."""
    for length in FD_LENGTHS:
        if length >= n_bytes:
            return length
    raise BusLoadError(f"CAN FD payload must be at most 64 bytes, got {n_bytes}")


def fd_frame_bits(n_bytes: int, extended: bool = False) -> tuple[int, int]:
    """Worst-case (arbitration-phase bits, data-phase bits) of a CAN FD frame (module doc)."""
    n = fd_payload_length(n_bytes)
    a = 36 if extended else 17
    nominal = a + (a - 1) // 4 + 13
    d = 1 + 4 + 8 * n
    crc = 17 if n <= 16 else 21
    fixed_stuff = math.ceil((4 + crc) / 4)  # one before the stuff count, one after each 4 bits
    data = d + math.ceil(d / 4) + 4 + crc + fixed_stuff
    return nominal, data


@dataclass(frozen=True)
class FrameSpec:
    name: str
    id: int
    length: int
    extended: bool
    fd: bool
    brs: bool
    per_second: float


def frame_bits_and_time(f: FrameSpec, bitrate: int, data_bitrate: int | None) -> tuple[int, float]:
    """(total worst-case bits, seconds on the wire) of one frame."""
    if not f.fd:
        bits = classic_frame_bits(f.length, f.extended)
        return bits, bits / bitrate
    nominal, data = fd_frame_bits(f.length, f.extended)
    rate = data_bitrate if (f.brs and data_bitrate) else bitrate
    return nominal + data, nominal / bitrate + data / rate


# ---- results ------------------------------------------------------------------------------

@dataclass(frozen=True)
class FrameLoad:
    name: str
    id: int
    bits: int
    per_second: float
    share: float  # fraction of the bus's time this frame takes (the shares sum to the load)
    time_us: float


@dataclass(frozen=True)
class BusLoad:
    name: str
    fd: bool
    bitrate: int
    data_bitrate: int | None
    rate_hz: float
    load: float
    limit: float
    frames: list[FrameLoad]

    @property
    def over_limit(self) -> bool:
        return self.load > self.limit

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class BusBudget:
    bus: BusConfig
    rate_hz: float
    limit: float
    frames: list[FrameSpec] = field(default_factory=list)


def compute_load(b: BusBudget) -> BusLoad:
    frames = []
    for f in b.frames:
        bits, t = frame_bits_and_time(f, b.bus.bitrate, b.bus.data_bitrate)
        frames.append(FrameLoad(f.name, f.id, bits, f.per_second, t * f.per_second, t * 1e6))
    frames.sort(key=lambda fl: fl.share, reverse=True)
    return BusLoad(b.bus.name, b.bus.fd, b.bus.bitrate, b.bus.data_bitrate, b.rate_hz,
                   sum(fl.share for fl in frames), b.limit, frames)


def check_budget(buses: Sequence[BusBudget], top: int = 5) -> list[BusLoad]:
    """Loads of all buses; raises BusLoadError naming each bus over its limit and its costliest
    frames (the daemon calls this before opening any bus)."""
    loads = [compute_load(b) for b in buses]
    over = [bl for bl in loads if bl.over_limit]
    if over:
        parts = []
        for bl in over:
            costly = ", ".join(f"{f.name} (0x{f.id:X}) {f.share:.1%} [{f.per_second:g}/s x "
                               f"{f.time_us:.1f} us]" for f in bl.frames[:top])
            parts.append(f"bus {bl.name!r} load {bl.load:.1%} > limit {bl.limit:.0%}; "
                         f"costliest: {costly}")
        raise BusLoadError("bus load over budget: " + "; ".join(parts))
    return loads


# ---- config -------------------------------------------------------------------------------

def _num(d: Mapping[str, Any], key: str, where: str, default: float | None) -> float | None:
    if key not in d:
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0:
        raise BusLoadError(f"{where}: key {key!r} must be a positive number, got {v!r}")
    return float(v)


def _load_dbcs(paths: Any, base: Path, where: str) -> list[Any]:
    import cantools

    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        raise BusLoadError(f"{where}: key 'dbc' must be a list of paths, got {paths!r}")
    dbs = []
    for p in paths:
        path = (base / p).resolve()
        if not path.is_file():
            raise BusLoadError(f"{where}: dbc file not found: {path}")
        try:
            dbs.append(cantools.database.load_file(str(path), strict=False))
        except Exception as exc:
            raise BusLoadError(f"{where}: cannot load dbc {path}: {exc}") from exc
    return dbs


def _dbc_cycle_ms(msg: Any) -> float | None:
    ms = getattr(msg, "cycle_time", None)
    return float(ms) if ms else None


def _message_bus(msg: Any) -> str:
    """The message's ``Bus`` attribute (reference DBCs: "left", "right", "both"), "" if none."""
    attrs = getattr(getattr(msg, "dbc", None), "attributes", None) or {}
    attr = attrs.get("Bus")
    return str(attr.value) if attr is not None else ""


def _frame_from_table(t: Mapping[str, Any], where: str, messages: dict[str, Any],
                      bus: BusConfig, rate_hz: float) -> FrameSpec:
    if not isinstance(t, Mapping):
        raise BusLoadError(f"{where}: expected a table")
    unknown = sorted(set(t) - set(FRAME_KEYS))
    if unknown:
        raise BusLoadError(f"{where}: unknown key(s) {unknown}; known: {list(FRAME_KEYS)}")
    name = t.get("name")
    if not isinstance(name, str) or not name:
        raise BusLoadError(f"{where}: missing key 'name'")
    where = f"{where} {name!r}"
    msg = messages.get(name)
    if msg is None and ("id" not in t or "length" not in t):
        raise BusLoadError(f"{where}: not a message of the bus's DBC files; give 'id' and "
                           "'length' for an ad-hoc frame")
    fid = t.get("id", msg.frame_id if msg is not None else 0)
    length = t.get("length", msg.length if msg is not None else 0)
    extended = t.get("extended", bool(msg.is_extended_frame) if msg is not None else fid > 0x7FF)
    for key, v, typ in (("id", fid, int), ("length", length, int), ("extended", extended, bool)):
        if not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
            raise BusLoadError(f"{where}: key {key!r} must be {typ.__name__}, got {v!r}")
    if fid < 0 or fid > (0x1FFFFFFF if extended else 0x7FF):
        raise BusLoadError(f"{where}: id 0x{fid:X} out of range for a "
                           f"{'29' if extended else '11'}-bit identifier")
    # a DBC message counts as FD only if the DBC says so (VFrameFormat) or it cannot be classic
    fd = t.get("fd", bus.fd and (msg is None or bool(msg.is_fd) or length > 8))
    brs = t.get("brs", fd and bus.data_bitrate is not None)
    if fd and not bus.fd:
        raise BusLoadError(f"{where}: an FD frame on bus {bus.name!r}, which is not fd = true")
    if not fd and length > 8:
        raise BusLoadError(f"{where}: {length} bytes need a CAN FD bus (classic carries 8)")
    if length > 64 or length < 0:
        raise BusLoadError(f"{where}: length {length} outside 0..64")
    count = t.get("count", 1)
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise BusLoadError(f"{where}: key 'count' must be a positive integer, got {count!r}")
    rates = [k for k in ("every_cycle", "period_ms", "hz") if k in t]
    if len(rates) > 1:
        raise BusLoadError(f"{where}: give only one of every_cycle, period_ms, hz (got {rates})")
    if rates == ["every_cycle"]:
        if t["every_cycle"] is not True:
            raise BusLoadError(f"{where}: key 'every_cycle' must be true when given")
        per_second = rate_hz
    elif rates == ["period_ms"]:
        per_second = 1000.0 / _num(t, "period_ms", where, None)
    elif rates == ["hz"]:
        per_second = _num(t, "hz", where, None)
    else:
        cycle = _dbc_cycle_ms(msg) if msg is not None else None
        if cycle is None:
            raise BusLoadError(f"{where}: no rate: give every_cycle, period_ms or hz "
                               "(the DBC has no GenMsgCycleTime for it)")
        per_second = 1000.0 / cycle
    return FrameSpec(name, fid, length, extended, bool(fd), bool(brs), per_second * count)


def parse_budget(table: Mapping[str, Any], where: str, base: Path) -> BusBudget:
    try:
        bus = BusConfig.from_dict(table, where, extra_keys=BUS_BUDGET_KEYS)
    except BusConfigError as exc:
        raise BusLoadError(str(exc)) from exc
    where = f"{where} {bus.name!r}"
    rate_hz = _num(table, "rate_hz", where, 1000.0)
    limit = _num(table, "limit", where, DEFAULT_LIMIT)
    if limit > 1.0:
        raise BusLoadError(f"{where}: key 'limit' is a fraction (0.70 = 70 %), got {limit}")
    dbc_bus = table.get("dbc_bus")
    if dbc_bus is not None and not isinstance(dbc_bus, str):
        raise BusLoadError(f"{where}: key 'dbc_bus' must be a string, got {dbc_bus!r}")
    messages: dict[str, Any] = {}
    for db in _load_dbcs(table.get("dbc", []), base, where):
        for m in db.messages:
            if dbc_bus is None or _message_bus(m) in (dbc_bus, "both", ""):
                messages.setdefault(m.name, m)
    frame_tables = table.get("frame", [])
    if not isinstance(frame_tables, list):
        raise BusLoadError(f"{where}: 'frame' must be [[bus.frame]] tables")
    frames = [_frame_from_table(ft, f"{where} [[bus.frame]] #{i + 1}", messages, bus, rate_hz)
              for i, ft in enumerate(frame_tables)]
    named = {f.name for f in frames}
    use_cycle = table.get("use_dbc_cycle_times", True)
    if not isinstance(use_cycle, bool):
        raise BusLoadError(f"{where}: key 'use_dbc_cycle_times' must be true or false")
    if use_cycle:
        for m in messages.values():
            if m.name not in named and _dbc_cycle_ms(m) is not None:
                frames.append(_frame_from_table({"name": m.name}, f"{where} dbc", messages, bus,
                                                rate_hz))
    return BusBudget(bus, rate_hz, limit, frames)


def load_budget_config(path: str | Path) -> list[BusBudget]:
    """Every ``[[bus]]`` of a TOML file (or shipped config name) as a budget; errors name the
    file, bus and key."""
    from exo_rt.resources import ResourceError, resolve_config

    try:
        p = resolve_config(path)
    except ResourceError as exc:
        raise BusLoadError(str(exc)) from None
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as exc:
        raise BusLoadError(f"{p}: cannot read: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise BusLoadError(f"{p}: invalid TOML: {exc}") from exc
    tables = doc.get("bus")
    if not isinstance(tables, list) or not tables:
        raise BusLoadError(f"{p}: no [[bus]] tables")
    budgets = [parse_budget(t, f"{p} [[bus]] #{i + 1}", p.parent) for i, t in enumerate(tables)]
    names = [b.bus.name for b in budgets]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise BusLoadError(f"{p}: bus name(s) {dup} used more than once")
    return budgets
