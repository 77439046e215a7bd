"""Signal map: which DBC message/signal carries each joint's and link's quantities, and how each
message is protected. A robot's bus is DBC files plus this map, so a lab brings its own drives'
DBC without code changes (format: docs/daemon.md, "Signal map")::

    dbc = ["exo7_fd.dbc"]                     # one or more, relative to the map file
    node_of = "id >> 5"                       # optional: the sending node of a frame id (default)
    [joints.knee_l]
    node_id = 4
    bus = "left"                              # optional: the [[bus]] whose dbc_bus is "left"
    profile = "exo_rt"                        # drive protocol: "exo_rt" (default), "odrive_cansimple"
    position = { message = "DriveFb_knee_l", signal = "Position" }
    command  = { id = "node_id << 5 | 0x08", signal = "Setpoint" }
    [links.shank_l]
    cuff = { message = "CuffL", signal = "Moment_shank_l" }
    [system]
    sync = { message = "SYNC", signal = "Cycle" }
    [messages.DriveDiag_knee_l]
    e2e = "none"                              # or "crc8_counter"; default: detected (CRC + counter)
    cycle_ms = 100                            # when the DBC has no GenMsgCycleTime
    bus = "left"

An entry names a ``message`` (``{joint}``/``{link}``/``{node_id}`` are substituted), an ``id``
template (an expression of ``node_id``, integer literals, ``<< >> | & + -``), or both: the
message's layout under the templated id (a vendor DBC whose ids collide with another file's). ``scale`` and
``offset`` convert the DBC's physical value to SI: ``si = dbc * scale + offset`` (ODrive turns to
rad: scale = 2 pi). If the DBC has no message with the templated id but has one with the same
command bits for node 0 (``id & 0x1F``, ODrive-style DBCs list only some axes), that layout is
used under the templated id. A role that is a frame without data (ODrive's Clear_Errors) names
no signal.
"""

from __future__ import annotations

import ast
import math
import tomllib
from collections.abc import Mapping, MutableSequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cantools.database.can import Database, Message

from exo_rt.can.codec import Codec, DecodeStatus, Policy
from exo_rt.can.dbcload import load_dbc

__all__ = ["E2E_KINDS", "JOINT_ROLES", "LINK_ROLES", "MapDecoder", "MessageFacts", "PROFILES",
           "SYSTEM_ROLES", "SignalMap", "SignalMapError", "SignalRef", "eval_id_template", "load_databases"]

JOINT_ROLES = ("position", "velocity", "command", "output", "drive_status", "drive_fault", "drive_enable",
               "drive_mode", "drive_request", "drive_reset", "user_angle", "user_rate", "user_accel")
LINK_ROLES = ("cuff",)
SYSTEM_ROLES = ("sync", "ctrl_state", "ctrl_fault", "ctrl_enabled", "panel_enable", "panel_disable",
                "panel_reset", "panel_estop")
PROFILES = ("exo_rt", "odrive_cansimple")
E2E_KINDS = ("crc8_counter", "none")
NO_SIGNAL_ROLES = ("drive_reset",)  # a data-less frame is the whole command
_ENTRY_KEYS = {"message", "id", "signal", "scale", "offset", "clamp"}
_OWNER_KEYS = ("node_id", "bus", "profile")
_MESSAGE_KEYS = {"e2e", "cycle_ms", "bus"}
_OPS = {ast.LShift: lambda a, b: a << b, ast.RShift: lambda a, b: a >> b, ast.BitOr: lambda a, b: a | b,
        ast.BitAnd: lambda a, b: a & b, ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b}


class SignalMapError(ValueError):
    """A signal-map entry that is malformed or does not match the DBC (names the key)."""


def eval_id_template(template: str, node_id: int, where: str = "id", var: str = "node_id") -> int:
    """Evaluate e.g. ``"node_id << 5 | 0x09"`` without ``eval``: only the operators listed above
    (``var``: the one variable name, ``id`` for ``node_of``)."""
    try:
        tree = ast.parse(template, mode="eval")
    except SyntaxError as e:
        raise SignalMapError(f"{where}: cannot parse id template {template!r}: {e.msg}") from None

    def ev(node: ast.AST) -> int:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int) and not isinstance(node.value, bool):
            return node.value
        if isinstance(node, ast.Name) and node.id == var:
            return node_id
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        raise SignalMapError(f"{where}: id template {template!r}: only {var}, integers and << >> | & + - allowed")

    value = ev(tree)
    if not 0 <= value < 1 << 29:
        raise SignalMapError(f"{where}: id template {template!r} gives {value}, not a CAN id")
    return value


@dataclass(frozen=True)
class SignalRef:
    """One resolved entry: where a quantity lives on the bus and how to convert it to SI."""

    key: str  # e.g. "joints.knee_l.position"
    role: str
    owner: str  # joint, link or "system"
    frame_id: int  # the id on the bus (may differ from the layout message's id, see module doc)
    message: Message  # the DBC layout
    signal: str | None  # None: a data-less frame (NO_SIGNAL_ROLES)
    scale: float = 1.0
    offset: float = 0.0
    clamp: bool = False  # encode policy for commands: clamp (True) or refuse
    node_id: int | None = None
    bus: str | None = None

    @property
    def identity(self) -> bool:
        """scale 1, offset 0: the DBC value is SI already (no arithmetic, bit for bit)."""
        return self.scale == 1.0 and self.offset == 0.0

    def to_si(self, dbc_value: float) -> float:
        return dbc_value * self.scale + self.offset

    def from_si(self, si_value: float) -> float:
        return (si_value - self.offset) / self.scale

    def si_range(self) -> tuple[float, float]:
        """The signal's DBC [min|max] in SI (±inf where the DBC gives none)."""
        sig = self.message.get_signal_by_name(self.signal) if self.signal else None
        if sig is None or sig.minimum is None or sig.maximum is None or sig.minimum == sig.maximum:
            return -math.inf, math.inf
        a, b = self.to_si(sig.minimum), self.to_si(sig.maximum)
        return min(a, b), max(a, b)


@dataclass(frozen=True)
class MessageFacts:
    """``[messages.<name>]``: what the DBC does not say (or the map overrides)."""

    e2e: str | None = None  # None: detected from the CRC/counter signals
    cycle_ms: float | None = None  # None: the DBC's GenMsgCycleTime
    bus: str | None = None


class Databases:
    """The messages of several DBC files, looked up like one cantools Database: by name (a name in
    two files is an error) or by frame id (the first file that has it: a vendor DBC listing every
    axis may reuse another file's ids, and a map entry then names its layout by ``message``)."""

    def __init__(self, dbs: list[Database]) -> None:
        self.dbs = dbs
        self.messages: list[Message] = [m for db in dbs for m in db.messages]
        self._by_name = {m.name: m for m in self.messages}

    def get_message_by_name(self, name: str) -> Message:
        return self._by_name[name]

    def get_message_by_frame_id(self, frame_id: int) -> Message:
        for db in self.dbs:
            try:
                return db.get_message_by_frame_id(frame_id)
            except KeyError:
                continue
        raise KeyError(frame_id)


def load_databases(paths: list[Path], where: str) -> tuple[Databases, dict[str, Path]]:
    """The messages of every file (``Databases``) and each message's file."""
    from exo_rt.can.dbcload import DbcError

    dbs: list[Database] = []
    origin: dict[str, Path] = {}
    for p in paths:
        try:
            db = load_dbc(p)
        except DbcError as e:
            raise SignalMapError(f"{where}: {e}") from None
        for m in db.messages:
            if m.name in origin:
                raise SignalMapError(f"{where}: message {m.name!r} is in both {origin[m.name]} and {p}")
            origin[m.name] = p
        dbs.append(db)
    return Databases(dbs), origin


@dataclass
class SignalMap:
    joints: tuple[str, ...]
    links: tuple[str, ...]
    refs: dict[str, SignalRef]
    db: Database
    profiles: dict[str, str] = field(default_factory=dict)  # joint -> drive protocol
    messages: dict[str, MessageFacts] = field(default_factory=dict)  # [messages.<name>]
    node_of_template: str = "id >> 5"
    dbc_paths: tuple[Path, ...] = ()
    path: Path | None = None
    where: str = "signalmap"
    _codecs: dict[tuple[int, str], Codec] = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any], db: Database, where: str = "signalmap") -> SignalMap:
        unknown = set(cfg) - {"dbc", "joints", "links", "system", "messages", "node_of"}
        if unknown:
            raise SignalMapError(f"{where}: unknown key(s) {sorted(unknown)}")
        refs: dict[str, SignalRef] = {}
        joints = _section(cfg, "joints", where)
        links = _section(cfg, "links", where)
        for sect, roles, owners in (("joints", JOINT_ROLES, joints), ("links", LINK_ROLES, links)):
            for owner, table in owners.items():
                _owner_refs(refs, db, f"{where}.{sect}.{owner}", f"{sect}.{owner}", owner, table, roles, sect[:-1])
        system = cfg.get("system", {})
        if not isinstance(system, Mapping):
            raise SignalMapError(f"{where}.system: must be a table")
        _owner_refs(refs, db, f"{where}.system", "system", "system", {"node_id": None, **system},
                    SYSTEM_ROLES, "system")
        profiles = {}
        for j, table in joints.items():
            prof = table.get("profile", "exo_rt")
            if prof not in PROFILES:
                raise SignalMapError(f"{where}.joints.{j}.profile: must be one of {list(PROFILES)}, got {prof!r}")
            profiles[j] = prof
        node_of = cfg.get("node_of", "id >> 5")
        if not isinstance(node_of, str):
            raise SignalMapError(f"{where}.node_of: must be an id expression such as 'id >> 5', got {node_of!r}")
        eval_id_template(node_of, 0x7FF, f"{where}.node_of", var="id")
        smap = cls(tuple(joints), tuple(links), refs, db, profiles,
                   _messages(cfg.get("messages", {}), db, where), node_of, where=where)
        return smap

    @classmethod
    def from_toml(cls, path: str | Path, db: Database | None = None,
                  dbc_paths: list[Path] | None = None) -> SignalMap:
        """``dbc_paths`` (e.g. a lab pointing at the vendor's file) replace the map's own ``dbc``."""
        p = Path(path)
        try:
            cfg = tomllib.loads(p.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise SignalMapError(f"{p}: cannot read signal map: {e}") from None
        paths: list[Path] = []
        if db is None:
            if dbc_paths is None:
                names = cfg.get("dbc")
                if names is None:
                    raise SignalMapError(f"{p}: dbc: missing (required): the DBC file(s), relative to the map")
                names = [names] if isinstance(names, str) else names
                if not isinstance(names, list) or not names or not all(isinstance(x, str) for x in names):
                    raise SignalMapError(f"{p}: dbc: must be a file name or a list of them, got {names!r}")
                dbc_paths = [(p.parent / x).resolve() for x in names]
            paths = list(dbc_paths)
            db, _ = load_databases(paths, f"{p}: dbc")
        try:
            smap = cls.from_dict(cfg, db, where=str(p))
        except SignalMapError as e:  # "<file>: <key>: ..." as every config error reads
            msg = str(e)
            raise SignalMapError(f"{p}: {msg[len(str(p)) + 1:]}" if msg.startswith(f"{p}.") else msg) from None
        smap.dbc_paths, smap.path = tuple(paths), p
        return smap

    # ---- facts of one message ------------------------------------------------------------------
    def node_of(self, frame_id: int) -> int:
        """The sending (or addressed) node of a frame id, by the map's ``node_of`` rule."""
        return eval_id_template(self.node_of_template, frame_id, "node_of", var="id")

    def e2e(self, message: Message) -> str:
        """'crc8_counter' or 'none': the map's ``[messages.<name>] e2e``, else detected."""
        facts = self.messages.get(message.name)
        if facts is not None and facts.e2e is not None:
            return facts.e2e
        names = [s.name.lower() for s in message.signals]
        has_crc = sum("crc" in n for n in names) == 1
        has_ctr = sum("counter" in n or n == "cycle" for n in names) == 1
        return "crc8_counter" if has_crc and has_ctr else "none"

    def cycle_ms(self, message: Message) -> float | None:
        facts = self.messages.get(message.name)
        if facts is not None and facts.cycle_ms is not None:
            return facts.cycle_ms
        return float(message.cycle_time) if message.cycle_time else None

    def bus_of(self, ref: SignalRef) -> str | None:
        """Which bus a frame travels on: ``[messages.<name>] bus``, else the DBC's ``Bus``
        attribute, else the owner's ``bus`` (a templated id has no DBC message of its own);
        None: every bus ("both", or nothing said)."""
        facts = self.messages.get(ref.message.name)
        if facts is not None and facts.bus is not None:
            return facts.bus
        attr = (ref.message.dbc.attributes if ref.message.dbc else {}).get("Bus")
        if attr is not None and attr.value:
            return None if attr.value == "both" else str(attr.value)
        return ref.bus

    def message_bus(self, message: Message) -> str | None:
        """``bus_of`` for a message no role uses (its load still counts on its bus)."""
        facts = self.messages.get(message.name)
        if facts is not None and facts.bus is not None:
            return facts.bus
        return message_bus_attr(message)

    def get(self, role: str, owner: str) -> SignalRef:
        keys = ("system." + role,) if owner == "system" else (f"joints.{owner}.{role}", f"links.{owner}.{role}")
        for key in keys:
            if key in self.refs:
                return self.refs[key]
        raise SignalMapError(f"signal map has no {role!r} for {owner!r}")

    def has(self, role: str, owner: str) -> bool:
        key = "system." + role if owner == "system" else None
        if key is not None:
            return key in self.refs
        return f"joints.{owner}.{role}" in self.refs or f"links.{owner}.{role}" in self.refs

    def role(self, role: str) -> tuple[SignalRef, ...]:
        """Entries of a role in joint (or link) order; raises if any joint/link lacks it."""
        owners = self.links if role in LINK_ROLES else self.joints
        return tuple(self.get(role, o) for o in owners)

    def codec(self, ref: SignalRef) -> Codec:
        """The compiled codec of the entry's message (shared by entries of the same frame)."""
        k = (ref.frame_id, ref.message.name)
        c = self._codecs.get(k)
        if c is None:
            policies = {r.signal: Policy.CLAMP for r in self.refs.values()
                        if r.clamp and (r.frame_id, r.message.name) == k}
            c = self._codecs[k] = Codec(ref.message, policies=policies)
        return c

    def encode(self, ref: SignalRef, si_value: float, others: Mapping[str, float] | None = None) -> bytes:
        """Encode one frame with ``ref``'s signal set from an SI value; other signals from ``others``
        (missing ones 0). Not the hot path: see Codec.encode_seq for that."""
        codec = self.codec(ref)
        values = {n: 0 for n in codec.names if not codec.signals[codec.index[n]].mux_signal}
        values.update(others or {})
        values[ref.signal] = ref.from_si(si_value)
        return codec.encode(values)


def message_bus_attr(msg: Message) -> str | None:
    """The DBC ``Bus`` attribute ("left", "right"); None for "both", "" or absent."""
    attr = (msg.dbc.attributes if msg.dbc else {}).get("Bus")
    value = attr.value if attr is not None else None
    return None if value in (None, "", "both") else str(value)


def _messages(table: Any, db: Database, where: str) -> dict[str, MessageFacts]:
    if not isinstance(table, Mapping) or not all(isinstance(v, Mapping) for v in table.values()):
        raise SignalMapError(f"{where}.messages: must be a table of [messages.<name>] tables")
    out = {}
    names = {m.name for m in db.messages}
    for name, t in table.items():
        w = f"{where}.messages.{name}"
        if name not in names:
            raise SignalMapError(f"{w}: message {name!r} not in any DBC of the map")
        unknown = set(t) - _MESSAGE_KEYS
        if unknown:
            raise SignalMapError(f"{w}: unknown key(s) {sorted(unknown)}; known: {sorted(_MESSAGE_KEYS)}")
        e2e = t.get("e2e")
        if e2e is not None and e2e not in E2E_KINDS:
            raise SignalMapError(f"{w}.e2e: must be one of {list(E2E_KINDS)}, got {e2e!r}")
        cyc = t.get("cycle_ms")
        if cyc is not None and (isinstance(cyc, bool) or not isinstance(cyc, (int, float))
                                or not math.isfinite(cyc) or cyc <= 0):
            raise SignalMapError(f"{w}.cycle_ms: must be a positive number of milliseconds, got {cyc!r}")
        bus = t.get("bus")
        if bus is not None and (not isinstance(bus, str) or not bus):
            raise SignalMapError(f"{w}.bus: must be a bus name, got {bus!r}")
        out[name] = MessageFacts(e2e, float(cyc) if cyc is not None else None, bus)
    return out


def _section(cfg: Mapping[str, Any], name: str, where: str) -> dict[str, Mapping[str, Any]]:
    sect = cfg.get(name, {})
    if not isinstance(sect, Mapping) or not all(isinstance(v, Mapping) for v in sect.values()):
        raise SignalMapError(f"{where}.{name}: must be a table of tables")
    return dict(sect)


def _owner_refs(refs: dict[str, SignalRef], db: Database, where: str, prefix: str, owner: str,
                table: Mapping[str, Any], roles: tuple[str, ...], kind: str) -> None:
    node_id = table.get("node_id")
    if node_id is not None and (not isinstance(node_id, int) or isinstance(node_id, bool) or node_id < 0):
        raise SignalMapError(f"{where}.node_id: must be a non-negative integer, got {node_id!r}")
    bus = table.get("bus")
    if bus is not None and (not isinstance(bus, str) or not bus):
        raise SignalMapError(f"{where}.bus: must be a bus name, got {bus!r}")
    for role, entry in table.items():
        if role in _OWNER_KEYS:
            continue
        if role not in roles:
            raise SignalMapError(f"{where}.{role}: unknown role for a {kind}; known: {', '.join(roles)}")
        refs[f"{prefix}.{role}"] = _entry(
            db, f"{where}.{role}", role, owner, entry, node_id, bus)


def _entry(db: Database, where: str, role: str, owner: str, entry: Any, node_id: int | None,
           bus: str | None) -> SignalRef:
    if not isinstance(entry, Mapping):
        raise SignalMapError(f"{where}: must be a table with message/id and signal")
    unknown = set(entry) - _ENTRY_KEYS
    if unknown:
        raise SignalMapError(f"{where}: unknown key(s) {sorted(unknown)}")
    if "message" not in entry and "id" not in entry:
        raise SignalMapError(f"{where}: give 'message' (the DBC layout), 'id' (the frame id), or both")
    subst = {"joint": owner, "link": owner, "node_id": node_id}
    if "id" in entry and node_id is None:
        raise SignalMapError(f"{where}: an id template needs node_id")
    if "message" in entry:
        name = str(entry["message"]).format(**subst)
        try:
            msg = db.get_message_by_name(name)
        except KeyError:
            raise SignalMapError(f"{where}: message {name!r} not in the DBC files of the map") from None
        frame_id = msg.frame_id
        if "id" in entry:  # the layout of that message under this node's id
            frame_id = eval_id_template(str(entry["id"]), node_id, where)
    else:
        frame_id = eval_id_template(str(entry["id"]), node_id, where)
        msg = _layout_for(db, frame_id, where)
    signal = entry.get("signal")
    if signal is None and role in NO_SIGNAL_ROLES:
        pass  # the frame itself is the command
    elif not isinstance(signal, str) or signal.format(**subst) not in {s.name for s in msg.signals}:
        raise SignalMapError(f"{where}: signal {signal!r} not in message {msg.name} "
                             f"(has {', '.join(s.name for s in msg.signals) or 'no signals'})")
    else:
        signal = signal.format(**subst)
    scale, offset = entry.get("scale", 1.0), entry.get("offset", 0.0)
    for k, v in (("scale", scale), ("offset", offset)):
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise SignalMapError(f"{where}.{k}: must be a finite number, got {v!r}")
    if scale == 0:
        raise SignalMapError(f"{where}.scale: must not be zero")
    clamp = entry.get("clamp", role == "command")
    if not isinstance(clamp, bool):
        raise SignalMapError(f"{where}.clamp: must be true or false")
    return SignalRef(where, role, owner, frame_id, msg, signal, float(scale), float(offset), clamp, node_id, bus)


def _layout_for(db: Database, frame_id: int, where: str) -> Message:
    for fid in (frame_id, frame_id & 0x1F):
        try:
            return db.get_message_by_frame_id(fid)
        except KeyError:
            continue
    raise SignalMapError(f"{where}: no message with id 0x{frame_id:x} (nor command 0x{frame_id & 0x1F:x}) in the DBC")


class MapDecoder:
    """Receive path: route frames to per-role SI arrays; never raises on bus input.

    ``values[role]`` is a preallocated list (joint or link order) updated in place by ``feed``.
    """

    def __init__(self, smap: SignalMap, roles: tuple[str, ...]) -> None:
        self.values: dict[str, MutableSequence[float]] = {}
        routes: dict[int, tuple[Codec, list[float], list[tuple[MutableSequence[float], int, int, float, float]]]] = {}
        for role in roles:
            refs = smap.role(role)
            arr: list[float] = [math.nan] * len(refs)
            self.values[role] = arr
            for i, ref in enumerate(refs):
                codec = smap.codec(ref)
                entry = routes.setdefault(ref.frame_id, (codec, [0.0] * len(codec.names), []))
                entry[2].append((arr, i, codec.index[ref.signal], ref.scale, ref.offset))
        self._routes = routes

    @property
    def frame_ids(self) -> tuple[int, ...]:
        return tuple(self._routes)

    def feed(self, frame_id: int, data: bytes | bytearray) -> DecodeStatus | None:
        """Decode one frame into ``values``; None if no role uses this id."""
        r = self._routes.get(frame_id)
        if r is None:
            return None
        codec, scratch, targets = r
        status = codec.decode_into(data, scratch)
        if status == DecodeStatus.OK:
            for arr, i, k, scale, offset in targets:
                arr[i] = scratch[k] * scale + offset
        return status
