"""The daemon's reading of a bus description (DBC files + signal map): which frames it receives
and where each signal goes, which frames it sends and with which drive protocol, how each is
protected, and every reason the description cannot work (``problems``), each naming the map file
and key. The hardware (``exo_rt.loop.hardware.CanHardware``), ``exo-rt check``, ``exo-rt busload``
and the bus-load budget are built from it; no message or signal name is known to the code.
Format: docs/daemon.md, "Signal map".
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from cantools.database.can import Message

from exo_rt.can.busload import FrameSpec
from exo_rt.can.signalmap import SignalMap, SignalRef
from exo_rt.loop.drives import DRIVE_ROLES, fault_status_code

__all__ = ["BusDescription", "RxMessage", "RxTarget", "TARGETS", "UNITS"]

# measurement array codes (exo_rt.loop.hardware.Measurement, in this order)
Q, V, OUT, STATUS, DFAULT, F, Q0, V0, A0, PANEL = range(10)
TARGETS = {"position": Q, "velocity": V, "output": OUT, "drive_status": STATUS, "drive_fault": DFAULT,
           "cuff": F, "user_angle": Q0, "user_rate": V0, "user_accel": A0}
PANEL_ROLES = ("panel_enable", "panel_disable", "panel_reset", "panel_estop")
CTRL_ROLES = ("ctrl_state", "ctrl_fault", "ctrl_enabled")
USER_MOTION_ROLES = ("user_angle", "user_rate", "user_accel")

# DBC unit -> (SI unit, factor): si = dbc_value * factor; the map's scale must be that factor
UNITS: dict[str, tuple[str, float]] = {
    "rad": ("rad", 1.0), "deg": ("rad", math.pi / 180), "rev": ("rad", 2 * math.pi),
    "turn": ("rad", 2 * math.pi), "turns": ("rad", 2 * math.pi),
    "rad/s": ("rad/s", 1.0), "deg/s": ("rad/s", math.pi / 180), "rev/s": ("rad/s", 2 * math.pi),
    "turn/s": ("rad/s", 2 * math.pi), "turns/s": ("rad/s", 2 * math.pi), "rpm": ("rad/s", math.pi / 30),
    "rad/s^2": ("rad/s^2", 1.0), "rad/s2": ("rad/s^2", 1.0), "deg/s^2": ("rad/s^2", math.pi / 180),
    "Nm": ("Nm", 1.0), "N.m": ("Nm", 1.0), "N m": ("Nm", 1.0), "mNm": ("Nm", 1e-3),
    "N": ("N", 1.0), "kN": ("N", 1e3),
}
ROLE_UNITS = {"position": "rad", "velocity": "rad/s", "cuff": "Nm", "user_angle": "rad",
              "user_rate": "rad/s", "user_accel": "rad/s^2"}
ACTUATOR_UNITS = {"motor": "Nm", "cylinder": "N"}
RESOLUTION_FRACTION = 0.01  # a command step coarser than 1 % of the actuator limit is refused
# Profiles whose drive works at the motor (ODrive: Set_Input_Torque in motor Nm, encoder estimates
# in motor turns): the map's scales give the drive's own SI quantities, the robot's gear_ratio N
# takes them to the joint (exo_rt.model.actuators: motor torque = u / N, motor angle = q N), as
# the emulator does (plant_emulator.nodes.layout). Exponent of N per role: joint = motor x N^e.
MOTOR_SIDE_PROFILES = frozenset({"odrive_cansimple"})
GEARED_ROLES = {"position": -1, "velocity": -1, "command": 1}


@dataclass(frozen=True)
class RxTarget:
    signal: str
    code: int  # measurement array (TARGETS, PANEL)
    index: int  # joint, link or panel button
    scale: float
    offset: float

    @property
    def identity(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0


@dataclass
class RxMessage:
    """One frame the daemon receives, with every signal of it that some role reads."""

    frame_id: int
    layout: Message
    e2e: bool
    cycle_ms: float | None
    bus: str | None
    node: int
    is_panel: bool = False
    targets: list[RxTarget] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.layout.name


class BusDescription:
    """See the module docstring. ``smap``: the signal map; the robot gives joints, links, actuators."""

    def __init__(self, smap: SignalMap, robot: Any, rate_hz: float, q0_source: str = "imu",
                 panel_required: bool = True) -> None:
        self.smap = smap
        self.joints = tuple(robot.joint_names)
        self.links = tuple(robot.link_names)
        self.actuators = tuple(robot.actuators)
        self.rate_hz = rate_hz
        self.period_ms = 1000.0 / rate_hz
        self.q0_source = q0_source
        self.panel_required = panel_required
        self.where = str(smap.path) if smap.path is not None else smap.where
        self.profiles = tuple(smap.profiles.get(j, "exo_rt") for j in self.joints)
        self.gear = {j: float(getattr(a, "gear_ratio", 1.0)) for j, a, prof in
                     zip(self.joints, self.actuators, self.profiles) if prof in MOTOR_SIDE_PROFILES}

    # ---- lookups ---------------------------------------------------------------------------------
    def ref(self, role: str, owner: str) -> SignalRef | None:
        """The entry at the joint: a motor-side drive's position, velocity and command with the
        joint's gear ratio folded into scale and offset (``raw_ref``: as the map says)."""
        r = self.raw_ref(role, owner)
        n = self.gear.get(owner)
        if r is None or n is None or n == 1.0 or role not in GEARED_ROLES:
            return r
        k = n ** GEARED_ROLES[role]
        return dataclasses.replace(r, scale=r.scale * k, offset=r.offset * k)

    def raw_ref(self, role: str, owner: str) -> SignalRef | None:
        return self.smap.get(role, owner) if self.smap.has(role, owner) else None

    def drive_refs(self, j: str) -> dict[str, SignalRef]:
        """The joint's drive roles that the map gives."""
        prof = self.smap.profiles.get(j, "exo_rt")
        cmd, fb = DRIVE_ROLES[prof]
        out = {}
        for role in (*cmd, *fb, "output"):
            r = self.ref(role, j)
            if r is not None:
                out[role] = r
        return out

    @property
    def sync(self) -> SignalRef | None:
        return self.ref("sync", "system")

    def ctrl(self) -> dict[str, SignalRef]:
        return {r: self.smap.get(r, "system") for r in CTRL_ROLES if self.smap.has(r, "system")}

    def panel(self) -> dict[str, SignalRef]:
        return {r: self.smap.get(r, "system") for r in PANEL_ROLES if self.smap.has(r, "system")}

    def e2e(self, ref: SignalRef) -> bool:
        return self.smap.e2e(ref.message) == "crc8_counter"

    def cycle_ms(self, message: Message) -> float | None:
        return self.smap.cycle_ms(message)

    def state_every(self) -> int:
        """Cycles between CtrlState frames (its cycle time; 10 ms when none is given)."""
        ctrl = self.ctrl()
        ms = self.cycle_ms(next(iter(ctrl.values())).message) if ctrl else None
        return max(1, round((ms or 10.0) / self.period_ms))

    def fault_codes(self) -> list[int]:
        """Per joint: the drive_status value meaning fault (-1: the profile reads drive_fault)."""
        out = []
        for j, prof in zip(self.joints, self.profiles):
            st = self.ref("drive_status", j)
            out.append(fault_status_code(prof, st) if st is not None else -1)
        return out

    # ---- receive side ------------------------------------------------------------------------------
    def rx_messages(self) -> dict[int, RxMessage]:
        """frame id -> the frame and every signal that a feedback, sensor or panel role reads."""
        out: dict[int, RxMessage] = {}

        def add(ref: SignalRef, code: int, index: int, panel: bool = False) -> None:
            rx = out.get(ref.frame_id)
            if rx is None:
                rx = out[ref.frame_id] = RxMessage(ref.frame_id, ref.message, self.e2e(ref),
                                                   self.cycle_ms(ref.message), self.smap.bus_of(ref),
                                                   self.smap.node_of(ref.frame_id), panel)
            rx.targets.append(RxTarget(ref.signal or "", code, index, ref.scale, ref.offset))

        for i, j in enumerate(self.joints):
            for role in (*PROFILE_FEEDBACK_ROLES, *(USER_MOTION_ROLES if self.q0_source == "imu" else ())):
                r = self.ref(role, j)
                if r is not None:
                    add(r, TARGETS[role], i)
        for k, link in enumerate(self.links):
            r = self.ref("cuff", link)
            if r is not None:
                add(r, F, k)
        for b, role in enumerate(PANEL_ROLES):
            r = self.ref(role, "system")
            if r is not None:
                add(r, PANEL, b, panel=True)
        return out

    # ---- ranges (gate and plausibility) ----------------------------------------------------------------
    def command_range(self) -> list[float]:
        """Per joint: the largest |setpoint| (SI) its command signal can carry."""
        out = []
        for j in self.joints:
            r = self.ref("command", j)
            lo, hi = r.si_range() if r is not None else (-math.inf, math.inf)
            out.append(min(abs(lo), abs(hi)))
        return out

    def measurement_ranges(self) -> tuple[Any, Any]:
        """Plausible [q, v, f, q0, v0, a0] from each signal's DBC [min|max] in SI (±inf: none)."""
        import numpy as np

        n, m = len(self.joints), len(self.links)
        lo = np.full(5 * n + m, -np.inf)
        hi = np.full_like(lo, np.inf)
        for i, j in enumerate(self.joints):
            for role, off in (("position", 0), ("velocity", n)):
                r = self.ref(role, j)
                if r is not None:
                    lo[off + i], hi[off + i] = r.si_range()
        for k, link in enumerate(self.links):
            r = self.ref("cuff", link)
            if r is not None:
                lo[2 * n + k], hi[2 * n + k] = r.si_range()
        return lo, hi

    # ---- bus load ---------------------------------------------------------------------------------------
    def frames_on(self, bus: str | None, only_bus: bool) -> list[FrameSpec]:
        """Every frame on the bus that carries ``bus`` (the config's dbc_bus; None with
        ``only_bus`` False: the one bus of the config), with its rate: the daemon's commands and
        SYNC every cycle, every other frame a role uses at its cycle time (map or DBC), and the
        frames listed under ``[messages]``; frames sent on events only (a drive state request,
        Clear_Errors) are not periodic and not counted."""
        seen: dict[int, FrameSpec] = {}

        def on_bus(b: str | None) -> bool:
            return not only_bus or b is None or b == bus

        def add(frame_id: int, msg: Message, per_second: float) -> None:
            if frame_id in seen or per_second <= 0:
                return
            seen[frame_id] = FrameSpec(msg.name if frame_id == msg.frame_id else f"{msg.name}@0x{frame_id:X}",
                                       frame_id, msg.length, bool(msg.is_extended_frame), bool(msg.is_fd),
                                       bool(msg.is_fd), per_second)

        every_cycle = []
        if self.sync is not None:
            every_cycle.append(self.sync)
        every_cycle += [r for j in self.joints if (r := self.ref("command", j)) is not None]
        for r in every_cycle:
            if on_bus(self.smap.bus_of(r)):
                add(r.frame_id, r.message, self.rate_hz)
        for r in self.smap.refs.values():
            if r.role in ("drive_request", "drive_reset") or not on_bus(self.smap.bus_of(r)):
                continue
            ms = self.cycle_ms(r.message)
            if ms is not None:
                add(r.frame_id, r.message, 1000.0 / ms)
        # frames no role reads but the map lists under [messages] (the drives' diagnostics): on
        # the wire all the same
        # (a message that roles use as the layout of other ids is not itself on the bus)
        layouts = {r.message.name for r in self.smap.refs.values() if r.frame_id != r.message.frame_id}
        for name in self.smap.messages:
            msg = self.smap.db.get_message_by_name(name)
            ms = self.cycle_ms(msg)
            if ms is not None and name not in layouts and on_bus(self.smap.message_bus(msg)):
                add(msg.frame_id, msg, 1000.0 / ms)
        return list(seen.values())

    # ---- protections (exo-rt check) -------------------------------------------------------------------------
    def protections(self, feedback_timeout_cycles: int) -> list[dict[str, Any]]:
        """Per frame the daemon sends or reads: id, name, bus, direction and how it is protected."""
        rows = []
        for fid, rx in sorted(self.rx_messages().items()):
            budget = max(1, round((rx.cycle_ms or self.period_ms) / self.period_ms))
            rule = ("crc8_counter: CRC-8 + rolling counter, repeated/stale counters rejected"
                    if rx.e2e else
                    f"none: judged by age (> {feedback_timeout_cycles * budget} cycles without a "
                    "frame = fault) and the node's heartbeat")
            rows.append({"id": fid, "name": rx.name, "bus": rx.bus or "all", "dir": "rx",
                         "e2e": "crc8_counter" if rx.e2e else "none", "protection": rule})
        tx = []
        if self.sync is not None:
            tx.append(self.sync)
        tx += list(self.ctrl().values())[:1]
        for j in self.joints:
            for role in ("command", "drive_request", "drive_reset"):
                r = self.ref(role, j)
                if r is not None:
                    tx.append(r)
        for r in tx:
            e2e = self.e2e(r)
            rows.append({"id": r.frame_id, "name": r.message.name, "bus": self.smap.bus_of(r) or "all",
                         "dir": "tx", "e2e": "crc8_counter" if e2e else "none",
                         "protection": "crc8_counter: CRC-8 + rolling counter" if e2e else
                         "none: the receiver's own timeout (drive watchdog)"})
        return rows

    # ---- what cannot work --------------------------------------------------------------------------------------
    def problems(self, bus_names: Sequence[str | None], fraction: float = 1.0) -> list[str]:
        """Every reason this description cannot run the robot; each names the map file and key."""
        w = self.where
        out: list[str] = []
        mj, rj = set(self.smap.joints), set(self.joints)
        for j in sorted(mj - rj):
            out.append(f"{w}: joints.{j}: not a joint of the robot (URDF joints: {list(self.joints)})")
        for j in self.joints:
            if j not in mj:
                out.append(f"{w}: joints.{j}: missing: the robot's actuated joint {j!r} has no entry")
        for link in sorted(set(self.smap.links) - set(self.links)):
            out.append(f"{w}: links.{link}: not a cuff link of the robot (links: {list(self.links)})")
        for i, j in enumerate(self.joints):
            if j not in mj:
                continue
            prof = self.smap.profiles.get(j, "exo_rt")
            cmd_roles, fb_roles = DRIVE_ROLES[prof]
            for role in (*cmd_roles, *fb_roles):
                if not self.smap.has(role, j):
                    side = "command" if role in cmd_roles else "feedback"
                    out.append(f"{w}: joints.{j}.{role}: missing: the {prof} drive needs a {side} signal "
                               f"for {role}")
            refs = self.drive_refs(j)
            if prof == "exo_rt" and {"command", "drive_mode", "drive_enable"} <= set(refs):
                names = {refs[r].frame_id for r in ("command", "drive_mode", "drive_enable")}
                if len(names) != 1:
                    out.append(f"{w}: joints.{j}: command, drive_mode and drive_enable must be one frame "
                               "(the exo_rt drive command)")
            if self.q0_source == "imu":
                for role in USER_MOTION_ROLES:
                    if not self.smap.has(role, j):
                        out.append(f"{w}: joints.{j}.{role}: missing: controller.q0_source = \"imu\" needs "
                                   "the user's angle, rate and acceleration of every joint")
            act = self.actuators[i]
            for role in ("command", "output"):
                if role in refs:
                    out += self._unit(refs[role], f"joints.{j}.{role}", ACTUATOR_UNITS.get(act.kind))
            if "command" in refs:
                out += self._command_fits(refs["command"], f"joints.{j}.command", act, fraction)
            for role in ("position", "velocity", *USER_MOTION_ROLES):
                r = self.ref(role, j)
                if r is not None:
                    out += self._unit(r, f"joints.{j}.{role}", ROLE_UNITS[role])
        for link in self.links:
            r = self.ref("cuff", link)
            if r is None:
                out.append(f"{w}: links.{link}.cuff: missing: no cuff moment signal for link {link!r}")
            else:
                out += self._unit(r, f"links.{link}.cuff", "Nm")
        ctrl = self.ctrl()
        if ctrl and len(ctrl) != len(CTRL_ROLES):
            out.append(f"{w}: system: ctrl_state, ctrl_fault and ctrl_enabled go together (has {sorted(ctrl)})")
        if ctrl and len({r.frame_id for r in ctrl.values()}) != 1:
            out.append(f"{w}: system: ctrl_state, ctrl_fault and ctrl_enabled must be one frame")
        panel = self.panel()
        if panel and len(panel) != len(PANEL_ROLES):
            out.append(f"{w}: system: the panel needs all of {list(PANEL_ROLES)} (has {sorted(panel)})")
        if self.panel_required and not panel:
            out.append(f"{w}: system.panel_estop: missing, but lifecycle.panel_required = true "
                       "(a silent panel is the e-stop)")
        out += self._shared_signals()
        out += self._buses(bus_names)
        out += self._e2e_signals()
        for fid, rx in self.rx_messages().items():
            if rx.cycle_ms is None and not rx.is_panel:
                out.append(f"{w}: messages.{rx.name}.cycle_ms: missing: the DBC gives no cycle time for "
                           f"0x{fid:X}; say how often its node sends it")
        return out

    def _unit(self, ref: SignalRef, key: str, want: str | None) -> list[str]:
        if want is None or not ref.signal:
            return []
        ref = self.raw_ref(ref.role, ref.owner) or ref  # the unit is the drive's, before the gear
        sig = ref.message.get_signal_by_name(ref.signal)
        unit = (sig.unit or "").strip()
        if unit in ("", "-"):
            return []
        w = self.where
        known = UNITS.get(unit)
        if known is None or known[0] != want:
            return [f"{w}: {key}: signal {ref.message.name}.{ref.signal} is in {unit!r}, which does not "
                    f"convert to {want!r}"]
        if not math.isclose(ref.scale, known[1], rel_tol=1e-6):
            return [f"{w}: {key}.scale: signal {ref.message.name}.{ref.signal} is in {unit!r}: scale must be "
                    f"{known[1]:.9g} to give {want}, got {ref.scale:g}"]
        return []

    def _command_fits(self, ref: SignalRef, key: str, act: Any, fraction: float) -> list[str]:
        w = self.where
        need = act.limit * fraction
        lo, hi = ref.si_range()
        reach = min(abs(lo), abs(hi))
        out = []
        if reach < need * (1 - 1e-9):
            out.append(f"{w}: {key}: signal {ref.message.name}.{ref.signal} reaches ±{reach:g} "
                       f"(DBC range x scale), the actuator {act.name} needs ±{need:g}")
        sig = ref.message.get_signal_by_name(ref.signal)
        step = abs(sig.scale * ref.scale) if not sig.is_float else 0.0
        if step > need * RESOLUTION_FRACTION:
            out.append(f"{w}: {key}: signal {ref.message.name}.{ref.signal} steps by {step:g}, coarser than "
                       f"{RESOLUTION_FRACTION:.0%} of the actuator limit {need:g}")
        return out

    def _e2e_signals(self) -> list[str]:
        """A frame said to be crc8_counter protected must have its CRC and counter signals."""
        from exo_rt.can.codec import Codec
        from exo_rt.can.e2e import E2EError, E2EProfile

        out, done = [], set()
        for key, r in self.smap.refs.items():
            if r.message.name in done or not self.e2e(r):
                continue
            done.add(r.message.name)
            try:
                E2EProfile.from_codec(Codec(r.message), frame_id=r.frame_id)
            except E2EError as exc:
                out.append(f"{self.where}: messages.{r.message.name}.e2e: \"crc8_counter\" but {exc}")
        return out

    def _shared_signals(self) -> list[str]:
        seen: dict[tuple[int, str], str] = {}
        out = []
        for key, r in self.smap.refs.items():
            if not r.signal:
                continue
            k = (r.frame_id, r.signal)
            if k in seen:
                out.append(f"{self.where}: {key}: signal {r.message.name}.{r.signal} (0x{r.frame_id:X}) is "
                           f"already {seen[k]}: one signal carries one quantity")
            else:
                seen[k] = key
        return out

    def _buses(self, bus_names: Sequence[str | None]) -> list[str]:
        """Every bus a frame names must be a configured bus (its dbc_bus)."""
        have = {b for b in bus_names if b is not None}
        if None in bus_names:  # one bus without dbc_bus carries everything
            return []
        out = []
        for name, facts in self.smap.messages.items():
            if facts.bus is not None and facts.bus not in have:
                out.append(f"{self.where}: messages.{name}.bus: {facts.bus!r}, but no [[bus]] has dbc_bus = "
                           f"{facts.bus!r} (configured: {sorted(have)})")
        for key, r in self.smap.refs.items():
            b = self.smap.bus_of(r)
            if b is not None and b not in have and not (r.message.name in self.smap.messages
                                                        and self.smap.messages[r.message.name].bus == b):
                out.append(f"{self.where}: {key}: travels on bus {b!r}, but no [[bus]] has dbc_bus = {b!r} "
                           f"(configured: {sorted(have)})")
        return out


PROFILE_FEEDBACK_ROLES = ("position", "velocity", "output", "drive_status", "drive_fault")
