"""Signal map: which DBC message/signal carries each joint's and link's quantities.

Built from a dict (a TOML table of the daemon config) and validated against a loaded DBC, so a
lab brings its own drives' DBC without code changes::

    dbc = "exo7_fd.dbc"                       # relative to the map file (from_toml only)
    [joints.knee_l]
    node_id = 4
    bus = "left"                              # optional, free text the bus layer interprets
    position = { message = "DriveFb_knee_l", signal = "Position" }
    command  = { id = "node_id << 5 | 0x08", signal = "Setpoint" }
    [links.shank_l]
    cuff = { message = "CuffL", signal = "Moment_shank_l" }
    [system]
    sync = { message = "SYNC", signal = "Cycle" }

An entry names a ``message`` (``{joint}``/``{link}``/``{node_id}`` are substituted) or an ``id``
template (an expression of ``node_id``, integer literals, ``<< >> | & + -``). ``scale`` and
``offset`` convert the DBC's physical value to SI: ``si = dbc * scale + offset`` (ODrive turns to
rad: scale = 2 pi). If the DBC has no message with the templated id but has one with the same
command bits for node 0 (``id & 0x1F``, ODrive-style DBCs list only some axes), that layout is
used under the templated id.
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

__all__ = ["JOINT_ROLES", "LINK_ROLES", "MapDecoder", "SYSTEM_ROLES", "SignalMap", "SignalMapError",
           "SignalRef", "eval_id_template"]

JOINT_ROLES = ("position", "velocity", "command", "output", "drive_status", "drive_fault", "drive_enable",
               "drive_mode", "user_angle", "user_rate", "user_accel")
LINK_ROLES = ("cuff",)
SYSTEM_ROLES = ("sync", "ctrl_state", "ctrl_fault", "panel_enable", "panel_disable", "panel_reset", "panel_estop")
_ENTRY_KEYS = {"message", "id", "signal", "scale", "offset", "clamp"}
_OPS = {ast.LShift: lambda a, b: a << b, ast.RShift: lambda a, b: a >> b, ast.BitOr: lambda a, b: a | b,
        ast.BitAnd: lambda a, b: a & b, ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b}


class SignalMapError(ValueError):
    """A signal-map entry that is malformed or does not match the DBC (names the key)."""


def eval_id_template(template: str, node_id: int, where: str = "id") -> int:
    """Evaluate e.g. ``"node_id << 5 | 0x09"`` without ``eval``: only the operators listed above."""
    try:
        tree = ast.parse(template, mode="eval")
    except SyntaxError as e:
        raise SignalMapError(f"{where}: cannot parse id template {template!r}: {e.msg}") from None

    def ev(node: ast.AST) -> int:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int) and not isinstance(node.value, bool):
            return node.value
        if isinstance(node, ast.Name) and node.id == "node_id":
            return node_id
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        raise SignalMapError(f"{where}: id template {template!r}: only node_id, integers and << >> | & + - allowed")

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
    signal: str
    scale: float = 1.0
    offset: float = 0.0
    clamp: bool = False  # encode policy for commands: clamp (True) or refuse
    node_id: int | None = None
    bus: str | None = None

    def to_si(self, dbc_value: float) -> float:
        return dbc_value * self.scale + self.offset

    def from_si(self, si_value: float) -> float:
        return (si_value - self.offset) / self.scale


@dataclass
class SignalMap:
    joints: tuple[str, ...]
    links: tuple[str, ...]
    refs: dict[str, SignalRef]
    db: Database
    _codecs: dict[tuple[int, str], Codec] = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any], db: Database, where: str = "signalmap") -> SignalMap:
        unknown = set(cfg) - {"dbc", "joints", "links", "system"}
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
        return cls(tuple(joints), tuple(links), refs, db)

    @classmethod
    def from_toml(cls, path: str | Path, db: Database | None = None) -> SignalMap:
        p = Path(path)
        try:
            cfg = tomllib.loads(p.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise SignalMapError(f"{p}: cannot read signal map: {e}") from None
        if db is None:
            if "dbc" not in cfg:
                raise SignalMapError(f"{p}: no 'dbc' key and no database given")
            db = load_dbc(p.parent / cfg["dbc"])
        return cls.from_dict(cfg, db, where=str(p))

    def get(self, role: str, owner: str) -> SignalRef:
        keys = ("system." + role,) if owner == "system" else (f"joints.{owner}.{role}", f"links.{owner}.{role}")
        for key in keys:
            if key in self.refs:
                return self.refs[key]
        raise SignalMapError(f"signal map has no {role!r} for {owner!r}")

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
    for role, entry in table.items():
        if role in ("node_id", "bus"):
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
    if ("message" in entry) == ("id" in entry):
        raise SignalMapError(f"{where}: give exactly one of 'message' or 'id'")
    subst = {"joint": owner, "link": owner, "node_id": node_id}
    if "message" in entry:
        name = str(entry["message"]).format(**subst)
        try:
            msg = db.get_message_by_name(name)
        except KeyError:
            raise SignalMapError(f"{where}: message {name!r} not in the DBC") from None
        frame_id = msg.frame_id
    else:
        if node_id is None:
            raise SignalMapError(f"{where}: an id template needs node_id")
        frame_id = eval_id_template(str(entry["id"]), node_id, where)
        msg = _layout_for(db, frame_id, where)
    signal = entry.get("signal")
    if not isinstance(signal, str) or signal.format(**subst) not in {s.name for s in msg.signals}:
        raise SignalMapError(f"{where}: signal {signal!r} not in message {msg.name} "
                             f"(has {', '.join(s.name for s in msg.signals)})")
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
