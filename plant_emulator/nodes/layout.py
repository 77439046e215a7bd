"""The emulated nodes, derived from the DBC: which frames each node sends, with which values.

Nothing here is hard-wired to exo7 beyond the reference bus's naming rules (scripts/gen_exo7_dbc.py):

  SYNC                    controller cycle start (``Cycle`` = its E2E counter)
  DriveCmd_<joint>        command to a drive: Mode, Enable, Setpoint
  DriveFb_<joint>         drive feedback (its heartbeat): Status, Fault, Position, Velocity[, Output]
  DriveDiag_<joint>       multiplexed diagnostics (no E2E)
  any frame with Moment_<link> signals            cuff sensor (f of that link)
  any frame with Angle[_<joint>] / Rate / Accel   user-motion sensor (q0, dq0, ddq0)

A node is the DBC sender of its frames (lower case). Every frame is sent every
``round(cycle_time / SYNC cycle time)`` steps, so the classic layout's 4 ms sensor frames go out
on every second 2 ms SYNC. Values are filled by index into preallocated source arrays, so a
step builds no dicts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

from cantools.database.can import Database, Message

from exo_rt.can.codec import Codec, Policy
from exo_rt.can.dbcload import cycle_time_ms, message_bus
from exo_rt.can.e2e import E2EProfile, E2EProtector, find_e2e_signals

from .drive import DriveCodes

__all__ = ["LayoutError", "TxFrame", "NodeSpec", "DriveSpec", "Layout", "build_layout", "SOURCES"]

# Source arrays a frame's data signals read from (runner.Sources holds them).
SOURCES = ("q", "v", "y", "f", "q0", "v0", "a0", "status", "fault")


class LayoutError(ValueError):
    """The DBC does not describe a bus the emulator can play (names message and signal)."""


@dataclass
class TxFrame:
    """One periodic frame of a node: codec, E2E protector, fill plan, preallocated values."""

    codec: Codec
    bus_attr: str | None
    every: int  # steps
    fill: list[tuple[int, str, int]]  # (signal index, source name, element)
    protector: E2EProtector | None
    data_idx: tuple[int, ...]  # signals carrying measured data (frozen/invalid under sensor faults)
    values: list[float] = field(default_factory=list)
    bound: list[tuple[int, list[float], int, bool]] = field(default_factory=list)  # fill, bound to sources
    mux_pages: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        self.values = [0.0] * len(self.codec.names)


@dataclass
class NodeSpec:
    name: str
    node_id: int
    kind: str  # "drive" | "cuff" | "imu"
    frames: list[TxFrame]


@dataclass
class DriveSpec:
    node: NodeSpec
    joint: int
    cmd: Codec
    cmd_profile: E2EProfile
    i_mode: int
    i_enable: int
    i_setpoint: int
    codes: DriveCodes


@dataclass
class Layout:
    sync: Codec
    sync_profile: E2EProfile
    sync_ms: float
    nodes: list[NodeSpec]
    drives: list[DriveSpec]  # in joint order
    by_name: dict[str, NodeSpec]

    def node(self, name: str, where: str) -> NodeSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise LayoutError(f"{where}: unknown node {name!r}; nodes: {sorted(self.by_name)}") from None


def _codec(msg: Message) -> Codec:
    # Sensors saturate like real ones: encode clamps a value outside the DBC range.
    return Codec(msg, default_policy=Policy.CLAMP)


def _every(msg: Message, sync_ms: float) -> int:
    ms = cycle_time_ms(msg)
    return max(1, round(ms / sync_ms)) if ms else 1


def _e2e(codec: Codec) -> E2EProtector:
    return E2EProtector(E2EProfile.from_codec(codec))


def _index(names: Sequence[str], name: str, where: str) -> int:
    try:
        return list(names).index(name)
    except ValueError:
        raise LayoutError(f"{where}: unknown {name!r}; known: {list(names)}") from None


def _drive_fb(msg: Message, j: int, sync_ms: float) -> TxFrame:
    c = _codec(msg)
    src = {"Status": ("status", j), "Fault": ("fault", j), "Position": ("q", j), "Velocity": ("v", j),
           "Output": ("y", j)}
    crc, ctr = find_e2e_signals(c)
    fill = []
    for i, n in enumerate(c.names):
        if n in src:
            fill.append((i, *src[n]))
        elif n not in (crc, ctr):
            raise LayoutError(f"message {msg.name}: signal {n} has no source in the emulator")
    missing = {"Status", "Fault", "Position", "Velocity"} - set(c.names)
    if missing:
        raise LayoutError(f"message {msg.name}: missing signal(s) {sorted(missing)}")
    data = tuple(i for i, s, _ in fill if s in ("q", "v", "y"))
    return TxFrame(c, message_bus(msg), _every(msg, sync_ms), fill, _e2e(c), data)


def _sensor_frame(msg: Message, joints: Sequence[str], links: Sequence[str], sync_ms: float) -> tuple[str, TxFrame]:
    c = _codec(msg)
    crc, ctr = find_e2e_signals(c)
    fill: list[tuple[int, str, int]] = []
    kinds = set()
    motion = {"Angle": "q0", "Rate": "v0", "Accel": "a0"}
    for i, n in enumerate(c.names):
        if n in (crc, ctr):
            continue
        head, _, tail = n.partition("_")
        where = f"message {msg.name} signal {n}"
        if head == "Moment":
            fill.append((i, "f", _index(links, tail, f"{where}: link")))
            kinds.add("cuff")
        elif head in motion:
            joint = tail or msg.name.partition("_")[2]
            fill.append((i, motion[head], _index(joints, joint, f"{where}: joint")))
            kinds.add("imu")
        else:
            raise LayoutError(f"{where}: not a Moment_/Angle/Rate/Accel signal; the emulator has no source")
    if len(kinds) != 1:
        raise LayoutError(f"message {msg.name}: mixes cuff and motion signals ({sorted(kinds)})")
    return kinds.pop(), TxFrame(c, message_bus(msg), _every(msg, sync_ms), fill, _e2e(c),
                                tuple(i for i, _, _ in fill))


def _diag(msg: Message, sync_ms: float) -> TxFrame:
    c = _codec(msg)
    pages = tuple(sorted({i for s in c.signals for i in s.mux_ids}))
    # No source for temperature etc.: constant plausible values; page 1 carries rx error counts.
    return TxFrame(c, message_bus(msg), _every(msg, sync_ms), [], None, (), mux_pages=pages)


def build_layout(db: Database, joints: Sequence[str], links: Sequence[str]) -> Layout:
    """Nodes and frames of the emulated bus from ``db`` (the robot's joint and link names)."""
    try:
        sync_msg = db.get_message_by_name("SYNC")
    except KeyError:
        raise LayoutError("DBC has no SYNC message") from None
    sync_ms = float(cycle_time_ms(sync_msg) or 1)
    sync = Codec(sync_msg)
    nodes: dict[str, NodeSpec] = {}
    drives: dict[int, DriveSpec] = {}

    def node_of(msg: Message, kind: str) -> NodeSpec:
        sender = (msg.senders or [msg.name])[0].lower()
        spec = nodes.get(sender)
        if spec is None:
            spec = nodes[sender] = NodeSpec(sender, msg.frame_id >> 5, kind, [])
        elif spec.kind != kind:
            raise LayoutError(f"message {msg.name}: node {sender} sends both {spec.kind} and {kind} frames")
        return spec

    for msg in db.messages:
        name = msg.name
        if name.startswith("DriveFb_"):
            jn = name.removeprefix("DriveFb_")
            j = _index(joints, jn, f"message {name}: joint")
            node = node_of(msg, "drive")
            node.frames.insert(0, _drive_fb(msg, j, sync_ms))
            try:
                cmd_msg = db.get_message_by_name(f"DriveCmd_{jn}")
            except KeyError:
                raise LayoutError(f"message {name}: no DriveCmd_{jn} for the drive") from None
            cmd = Codec(cmd_msg, default_policy=Policy.CLAMP)
            where = f"message {cmd_msg.name}"
            fb = db.get_message_by_name(name)
            codes = DriveCodes.from_tables(fb.get_signal_by_name("Status").choices,
                                           fb.get_signal_by_name("Fault").choices,
                                           cmd_msg.get_signal_by_name("Mode").choices, f"message {name}")
            drives[j] = DriveSpec(node, j, cmd, E2EProfile.from_codec(cmd), _index(cmd.names, "Mode", where),
                                  _index(cmd.names, "Enable", where), _index(cmd.names, "Setpoint", where), codes)
        elif name.startswith("DriveDiag_"):
            node_of(msg, "drive").frames.append(_diag(msg, sync_ms))
        elif name in ("SYNC",) or name.startswith("DriveCmd_") or (msg.senders or [""])[0] in ("Controller", "Panel"):
            continue
        else:
            kind, frame = _sensor_frame(msg, joints, links, sync_ms)
            node_of(msg, kind).frames.append(frame)
    missing = [joints[j] for j in range(len(joints)) if j not in drives]
    if missing:
        raise LayoutError(f"DBC has no drive (DriveFb_/DriveCmd_) for joint(s) {missing}")
    ordered = sorted(nodes.values(), key=lambda n: n.node_id)
    return Layout(sync, E2EProfile.from_codec(sync), sync_ms, ordered,
                  [drives[j] for j in range(len(joints))], {n.name: n for n in ordered})
