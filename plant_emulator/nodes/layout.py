"""The emulated nodes, derived from the bus description (DBC files + signal map,
``exo_rt.can.signalmap``): which frames each node sends, with which values, and which commands
each drive takes. Nothing here knows a robot or a message name.

- SYNC: the map's ``system.sync`` (its cycle time is the physics period unless ``dt_ms`` says).
- A drive per joint, named ``drive_<joint>``, speaking the joint's ``profile``:
  ``exo_rt`` (the project's drives): its feedback frames are the messages of its ``position``,
  ``velocity``, ``drive_status``, ``drive_fault`` and ``output`` entries; its command the message
  of ``command`` with ``drive_mode`` and ``drive_enable``; any other message its DBC sender sends
  (DriveDiag) goes out with constant plausible values. The drive answers SYNC.
  ``odrive_cansimple``: feedback Heartbeat (``drive_status`` = Axis_State, ``drive_fault`` =
  Axis_Error) and Get_Encoder_Estimates (``position``, ``velocity``) at the drive's own rate, no
  SYNC; commands ``command`` (Set_Input_Torque), ``drive_request`` (Set_Axis_State) and
  ``drive_reset`` (Clear_Errors); every frame of its node id feeds its watchdog.
- Sensor nodes, named after their DBC sender (lower case): the messages of the ``cuff`` entries
  (cuff sensors, f of those links) and of the ``user_angle``/``user_rate``/``user_accel``
  entries (motion sensors, q0 / dq0 / ddq0 of those joints). They answer SYNC.

A frame's period is the map's ``cycle_ms`` (else the DBC's GenMsgCycleTime) in physics steps,
its bus the map's ``bus_of`` (DBC Bus attribute, else the joint's ``bus``), its E2E protection the
map's ``e2e`` (default: detected from CRC + counter signals). Values are filled by index from
preallocated source lists, converted SI -> DBC by the entry's scale and offset (``si = dbc *
scale + offset``), so a step builds no dicts. A profile whose drive works at the motor
(``odrive_cansimple``: Set_Input_Torque in motor Nm, estimates in motor turns) gets its joint's
``gear_ratio`` N folded in (exo_rt.model.actuators: motor torque u / N, motor angle q N). A signal of a sent frame that no entry fills is sent
as 0 (ODrive's error flags), or as its DBC minimum when 0 is outside its range.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

from cantools.database.can import Message

from exo_rt.can.codec import Codec, Policy
from exo_rt.can.e2e import E2EProfile, E2EProtector, find_e2e_signals
from exo_rt.can.signalmap import SignalMap, SignalMapError, SignalRef

from .drive import DriveCodes
from .odrive import OdriveCodes

__all__ = ["LayoutError", "TxFrame", "NodeSpec", "CmdSpec", "DriveSpec", "Layout", "build_layout", "SOURCES"]

# Source lists a frame's data signals read from (the emulator's ``src``).
SOURCES = ("q", "v", "y", "f", "q0", "v0", "a0", "status", "fault")
# role -> (source, per-joint or per-link); drive_status/drive_fault carry the drive's own state
_FEEDBACK = {"position": "q", "velocity": "v", "output": "y", "drive_status": "status", "drive_fault": "fault"}
_MOTION = {"user_angle": "q0", "user_rate": "v0", "user_accel": "a0"}
_DATA_SOURCES = frozenset({"q", "v", "y", "f", "q0", "v0", "a0"})  # measured: frozen/invalid under faults
MOTOR_SIDE_PROFILES = frozenset({"odrive_cansimple"})  # the drive's bus values are the motor's
_ANGLE_SOURCES = frozenset({"q", "v"})  # motor = joint x N; torques ("y", commands): joint = motor x N


class LayoutError(ValueError):
    """The bus description does not describe a bus the emulator can play (names the entry)."""


@dataclass
class TxFrame:
    """One frame a node sends: codec, its id on the bus, E2E protector, fill plan, values."""

    codec: Codec
    frame_id: int
    bus_attr: str | None
    every: int  # steps (or SYNCs answered)
    fill: list[tuple[int, str, int, float, float]]  # (signal index, source, element, scale, offset)
    protector: E2EProtector | None
    data_idx: tuple[int, ...]  # signals carrying measured data (frozen/invalid under sensor faults)
    diag: bool = False  # no entry fills it: constant plausible values (DriveDiag)
    values: list[float] = field(default_factory=list)
    bound: list[tuple[int, list[float], int, bool, float, float]] = field(default_factory=list)
    identity: bool = True  # every fill is scale 1, offset 0: values copied as they are
    mux_pages: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        c = self.codec
        self.values = [0.0] * len(c.names)
        filled = {i for i, *_ in self.fill}
        e2e = set(find_e2e_signals(c)) if self.protector is not None else set()
        for s in c.signals:  # unfilled signals: 0, or the DBC minimum when 0 is outside the range
            if s.index not in filled and s.name not in e2e and not self.diag:
                self.values[s.index] = s.lo if s.lo > 0.0 else (s.hi if s.hi < 0.0 else 0.0)
        self.identity = all(sc == 1.0 and off == 0.0 for _, _, _, sc, off in self.fill)


@dataclass
class NodeSpec:
    name: str
    node_id: int
    kind: str  # "drive" | "cuff" | "imu"
    frames: list[TxFrame]
    trigger: str = "sync"  # "sync": answers SYNC (free mode); "periodic": the node's own rate, no SYNC


@dataclass
class CmdSpec:
    """A frame a drive receives: what it is for and where its values sit."""

    kind: str  # "exo_cmd" (Mode, Enable, Setpoint) | "torque" | "request" | "reset"
    frame_id: int
    codec: Codec
    e2e: E2EProfile | None
    idx: tuple[int, ...]  # signal indices, in the order of ``kind``
    scale: float = 1.0  # of the setpoint / torque: si = dbc * scale + offset
    offset: float = 0.0


@dataclass
class DriveSpec:
    node: NodeSpec
    joint: int
    profile: str
    codes: DriveCodes | OdriveCodes
    commands: list[CmdSpec]


@dataclass
class Layout:
    sync: Codec
    sync_profile: E2EProfile
    sync_ms: float
    sync_bus: str | None  # the bus(es) SYNC travels on (None: every bus)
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


class _Builder:
    def __init__(self, smap: SignalMap, joints: Sequence[str], links: Sequence[str],
                 gear: Sequence[float] | None) -> None:
        self.smap = smap
        self.gear = tuple(gear) if gear is not None else (1.0,) * len(joints)
        self.where = smap.where
        self.joints, self.links = tuple(joints), tuple(links)
        for kind, have, want in (("joints", smap.joints, self.joints), ("links", smap.links, self.links)):
            missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
            if missing or extra:
                raise LayoutError(f"{self.where}: {kind} of the map {sorted(have)} are not the robot's "
                                  f"{list(want)} (missing {missing}, not in the robot {extra})")
        sync = self._get("sync", "system")
        self.sync_ms = float(smap.cycle_ms(sync.message) or 1.0)
        self.sync = Codec(sync.message)
        self.nodes: dict[str, NodeSpec] = {}
        self.used: set[int] = {sync.frame_id}  # frame ids some entry (or command) owns

    def _get(self, role: str, owner: str) -> SignalRef:
        try:
            return self.smap.get(role, owner)
        except SignalMapError:
            section = "system" if owner == "system" else ("links" if owner in self.links else "joints")
            raise LayoutError(f"{self.where}: [{section}.{owner}] has no {role!r} entry; the emulator needs it") \
                from None

    def _every(self, msg: Message) -> int:
        ms = self.smap.cycle_ms(msg)
        return max(1, round(ms / self.sync_ms)) if ms else 1

    def _protector(self, codec: Codec, msg: Message, frame_id: int) -> E2EProtector | None:
        if self.smap.e2e(msg) != "crc8_counter":
            return None
        try:
            return E2EProtector(E2EProfile.from_codec(codec, frame_id=frame_id))
        except ValueError as e:
            raise LayoutError(f"{self.where}: message {msg.name}: e2e = crc8_counter but {e}") from None

    def frame(self, refs: Sequence[tuple[SignalRef, str, int]], gear: float = 1.0) -> TxFrame:
        """A frame filled from ``refs`` (entry, source, element), all of one frame id; ``gear``:
        the joint's reduction when the drive reports motor-side values."""
        ref0 = refs[0][0]
        codec = _codec(ref0.message)
        fill = []
        for r, src, e in refs:
            k = 1.0 if src not in _ANGLE_SOURCES | {"y"} else (1.0 / gear if src in _ANGLE_SOURCES else gear)
            fill.append((codec.index[r.signal], src, e, r.scale * k, r.offset * k))
        data = tuple(i for i, src, *_ in fill if src in _DATA_SOURCES)
        self.used.add(ref0.frame_id)
        return TxFrame(codec, ref0.frame_id, self.smap.bus_of(ref0), self._every(ref0.message), fill,
                       self._protector(codec, ref0.message, ref0.frame_id), data)

    def diag(self, msg: Message) -> TxFrame:
        codec = _codec(msg)
        pages = tuple(sorted({i for s in codec.signals for i in s.mux_ids}))
        self.used.add(msg.frame_id)
        return TxFrame(codec, msg.frame_id, self.smap.message_bus(msg), self._every(msg), [],
                       self._protector(codec, msg, msg.frame_id), (), diag=True, mux_pages=pages)

    def node(self, name: str, node_id: int, kind: str, trigger: str) -> NodeSpec:
        spec = self.nodes.get(name)
        if spec is None:
            spec = self.nodes[name] = NodeSpec(name, node_id, kind, [], trigger)
        elif spec.kind != kind:
            raise LayoutError(f"{self.where}: node {name} sends both {spec.kind} and {kind} frames")
        return spec

    def grouped(self, entries: list[tuple[SignalRef, str, int]]) -> list[list[tuple[SignalRef, str, int]]]:
        by_id: dict[int, list[tuple[SignalRef, str, int]]] = {}
        for ent in entries:
            by_id.setdefault(ent[0].frame_id, []).append(ent)
        return list(by_id.values())

    # ---- drives ---------------------------------------------------------------------------
    def drive(self, j: int) -> DriveSpec:
        jn = self.joints[j]
        profile = self.smap.profiles.get(jn, "exo_rt")
        fb = [(self._get(role, jn), src, j) for role, src in _FEEDBACK.items()
              if role != "output" or self.smap.has("output", jn)]
        node_id = fb[0][0].node_id if fb[0][0].node_id is not None else self.smap.node_of(fb[0][0].frame_id)
        trigger = "periodic" if profile == "odrive_cansimple" else "sync"
        node = self.node(f"drive_{jn}", node_id, "drive", trigger)
        gear = self.gear[j] if profile in MOTOR_SIDE_PROFILES else 1.0
        for group in self.grouped(fb):
            node.frames.append(self.frame(group, gear))
        status, fault = self._get("drive_status", jn), self._get("drive_fault", jn)
        if profile == "odrive_cansimple":
            codes: DriveCodes | OdriveCodes = OdriveCodes.from_tables(_choices(status), _choices(fault))
            commands = self._odrive_commands(jn, gear)
        else:
            commands = [self._exo_command(jn)]
            codes = DriveCodes.from_tables(_choices(status), _choices(fault),
                                           _choices(self._get("drive_mode", jn)), f"{self.where} [joints.{jn}]")
            senders = {s for r, _, _ in fb for s in (r.message.senders or [])}
            node.frames += [self.diag(m) for m in self.smap.db.messages
                            if m.frame_id not in self.used and set(m.senders or []) & senders]
        for c in commands:
            self.used.add(c.frame_id)
        return DriveSpec(node, j, profile, codes, commands)

    def _exo_command(self, jn: str) -> CmdSpec:
        cmd, mode, en = (self._get(r, jn) for r in ("command", "drive_mode", "drive_enable"))
        for r in (mode, en):
            if r.frame_id != cmd.frame_id:
                raise LayoutError(f"{r.key}: must be in the command's frame {cmd.message.name} "
                                  f"(profile exo_rt: Mode, Enable and Setpoint travel together)")
        codec = Codec(cmd.message, default_policy=Policy.CLAMP)
        e2e = E2EProfile.from_codec(codec, frame_id=cmd.frame_id) if self.smap.e2e(cmd.message) == "crc8_counter" \
            else None
        return CmdSpec("exo_cmd", cmd.frame_id, codec, e2e,
                       (codec.index[mode.signal], codec.index[en.signal], codec.index[cmd.signal]),
                       cmd.scale, cmd.offset)

    def _odrive_commands(self, jn: str, gear: float) -> list[CmdSpec]:
        out = []
        for role, kind in (("command", "torque"), ("drive_request", "request"), ("drive_reset", "reset")):
            r = self._get(role, jn)
            codec = Codec(r.message, default_policy=Policy.CLAMP)
            idx = () if r.signal is None else (codec.index[r.signal],)
            k = gear if kind == "torque" else 1.0  # motor Nm -> joint Nm
            out.append(CmdSpec(kind, r.frame_id, codec, None, idx, r.scale * k, r.offset * k))
        return out

    # ---- sensors --------------------------------------------------------------------------
    def sensors(self) -> None:
        entries: list[tuple[SignalRef, str, int]] = []
        for i, link in enumerate(self.links):
            if self.smap.has("cuff", link):
                entries.append((self.smap.get("cuff", link), "f", i))
        for j, jn in enumerate(self.joints):
            for role, src in _MOTION.items():
                if self.smap.has(role, jn):
                    entries.append((self.smap.get(role, jn), src, j))
        for group in self.grouped(entries):
            msg = group[0][0].message
            kinds = {"cuff" if src == "f" else "imu" for _, src, _ in group}
            if len(kinds) != 1:
                raise LayoutError(f"{self.where}: message {msg.name} mixes cuff and motion signals")
            sender = (msg.senders or [msg.name])[0].lower()
            self.node(sender, self.smap.node_of(group[0][0].frame_id), kinds.pop(), "sync").frames.append(
                self.frame(group))


def _choices(ref: SignalRef) -> Any:
    sig = ref.message.get_signal_by_name(ref.signal) if ref.signal else None
    return sig.choices if sig is not None else None


def build_layout(smap: SignalMap, joints: Sequence[str], links: Sequence[str],
                 gear: Sequence[float] | None = None) -> Layout:
    """Nodes and frames of the emulated bus from the bus description, for a robot's joints and
    links (``gear``: each joint's actuator gear_ratio, default 1)."""
    b = _Builder(smap, joints, links, gear)
    drives = [b.drive(j) for j in range(len(b.joints))]
    b.sensors()
    ordered = sorted(b.nodes.values(), key=lambda n: (n.node_id, n.name))
    sync_ref = smap.get("sync", "system")
    try:
        profile = E2EProfile.from_codec(b.sync, frame_id=sync_ref.frame_id)
    except ValueError as e:
        raise LayoutError(f"{sync_ref.key}: SYNC needs an E2E CRC and its Cycle counter: {e}") from None
    return Layout(b.sync, profile, b.sync_ms, smap.bus_of(sync_ref), ordered, drives, {n.name: n for n in ordered})
