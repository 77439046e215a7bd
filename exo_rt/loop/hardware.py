"""The daemon's hardware interface (ros2_control's "hardware" part): bus I/O and counting only.

The daemon sees its hardware through the small ``Hardware`` protocol::

    open() / close()                 lifecycle: nothing is sent before open; close flushes recorders
    read(k, deadline_ns) -> Measurement
                                     start cycle k (SYNC k where the bus has one), then the
                                     cycle's feedback until complete or the deadline
    write(cmd: Command) -> int       every frame of the cycle, one call: the drives' commands, then
                                     the controller's state frame when it is due; returns failed sends
    health: HardwareHealth           counts (per node: cycles since its last usable frame, this
                                     cycle's E2E errors; bus-off, error frames): no decisions
    bus_counts(...)                  per bus: cumulative frames rx/tx, E2E errors, error frames,
                                     wire seconds (for the measured load)
    report() -> dict                 receive accounting for --stats-json (off the loop)

``CanHardware`` is the CAN implementation: ``CanPort``s, compiled codecs, E2E protectors (send)
and the E2E checker (receive). It classifies and counts, it decides nothing: which counts are a
fault is the fault monitor's (``exo_rt.loop.faults``). Bus input never raises: a frame with a
wrong length, an unknown id, a bad CRC or a repeated counter is counted, its data is not used.
Drive fault reset is encoded as Mode = off with Enable = 1 (the DriveCmd layout has no spare bit
on classic CAN; docs/daemon.md).

Two paths through a cycle, pinned bit for bit to each other by tests/test_cycle_table.py: the
generic one (per frame in Python: ``_on_frame``, ``E2EChecker.check``, ``Codec.decode_into``,
``_store``; ``TxFrame.queue``) and, by default, the compiled cycle tables (``exo_rt.can.cycletable``):
each port's queued frames go into a preallocated batch, and one numba call decodes, checks and
stores the batch (``cycle_kernels.rx_batch``); one call encodes and protects the cycle's frames
(``tx_encode``). Both read and send through ``CanPort`` on any python-can interface.
``CanHardware(fast=False)`` or ``EXO_RT_FAST_CAN=0`` keeps the generic path; so does a bus
description the tables cannot carry (``fast_refused`` says why).

On exo_mcast the compiled path also skips the per-frame Python around the sockets (the datagram
path, ``_build_datagrams``): one ``select`` per wake-up and only the ports it reports are read,
each datagram read into one preallocated buffer and parsed, checked, decoded and stored by one
kernel call; SYNC and the commands encoded straight into one datagram a port by one call and
sent as they are. ``EXO_RT_FAST_DG=0`` keeps the compiled tables without it.
"""

from __future__ import annotations

import array
import enum
import os
import select
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np

from exo_rt.can.bus import CanPort, open_bus
from exo_rt.can.codec import Codec, DecodeStatus, Policy
from exo_rt.can.cycletable import CRC_TABLE, MAX_DLC, RxEntry, RxTable, TxTable, Unsupported, kernels
from exo_rt.can.mcast import HEADER as _MCAST_HEADER, MAX_DATAGRAM, decode_datagram, frame_header
from exo_rt.can.e2e import E2EChecker, E2EProfile, E2EStatus, NodeCounters
from exo_rt.can.recording import CanRecorder
from exo_rt.control.compiled import entry
from exo_rt.loop.busdesc import BusDescription
from exo_rt.loop.config import DaemonConfig
from exo_rt.loop.drives import ExoRtDrives, OdriveDrives, TxFrame, wire_seconds
from exo_rt.loop.feedback import NEVER

__all__ = ["CanHardware", "Command", "DriveMode", "Hardware", "HardwareHealth", "Measurement",
           "PANEL_BUTTONS"]

PANEL_BUTTONS = ("Enable", "Disable", "Reset", "EStop")  # Measurement.panel, in this order
HEADER_SIZE = _MCAST_HEADER.size
_MAX_ROUNDS = 256  # the datagram path's reads without waiting, at most, per look (a socket that
# stays readable but fails must not hold the loop)


def _fast_default() -> bool:
    """The compiled cycle tables are the default where the compiled path is (``EXO_RT_COMPILED``);
    ``EXO_RT_FAST_CAN=0`` turns off only these."""
    if os.environ.get("EXO_RT_FAST_CAN", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    from exo_rt.control.compiled import enabled

    return enabled()


class DriveMode(enum.IntEnum):
    """What the daemon asks of a drive (the reference DBC's DriveCmd.Mode table)."""

    OFF = 0
    FORCE = 1
    HOLD = 2
    SAFE_STOP = 3


# measurement array code -> the feedback policy's value kind (exo_rt.loop.feedback.SLOT_KINDS)
_KIND = {0: "q", 1: "v", 5: "f", 6: "q0", 7: "v0", 8: "a0"}


@dataclass
class Measurement:
    """One cycle's inputs, preallocated; arrays are overwritten by each read."""

    n: int
    m: int
    cycle: int = 0
    q: np.ndarray = field(init=False)
    v: np.ndarray = field(init=False)
    output: np.ndarray = field(init=False)
    f: np.ndarray = field(init=False)
    q0: np.ndarray = field(init=False)
    v0: np.ndarray = field(init=False)
    a0: np.ndarray = field(init=False)
    drive_status: np.ndarray = field(init=False)
    drive_fault: np.ndarray = field(init=False)
    drive_faulted: np.ndarray = field(init=False)  # per joint, as the drive's profile reads it
    panel: np.ndarray = field(init=False)  # Enable, Disable, Reset, EStop (last usable frame)
    complete: bool = False
    frames: int = 0
    enable_edge: bool = False
    disable_edge: bool = False
    reset_edge: bool = False

    def __post_init__(self) -> None:
        n, m = self.n, self.m
        self.q, self.v, self.output = np.zeros(n), np.zeros(n), np.zeros(n)
        self.f = np.zeros(m)
        self.q0, self.v0, self.a0 = np.zeros(n), np.zeros(n), np.zeros(n)
        self.drive_status = np.zeros(n, dtype=np.int64)
        self.drive_fault = np.zeros(n, dtype=np.int64)
        self.drive_faulted = np.zeros(n, dtype=bool)
        self.panel = np.zeros(4)

    @property
    def estop(self) -> bool:
        return bool(self.panel[3] > 0.5)


@dataclass
class Command:
    """One cycle's output: gated setpoints (actuator units) and what the drives must do.

    ``state``/``fault`` are the lifecycle's codes for the controller's state frame."""

    n: int
    cycle: int = 0
    u: np.ndarray = field(init=False)
    mode: DriveMode = DriveMode.OFF
    enable: bool = False
    reset: bool = False
    state: int = 0
    fault: int = 0

    def __post_init__(self) -> None:
        self.u = np.zeros(self.n)


@dataclass
class HardwareHealth:
    """What the hardware counted, per node (``node_ids``) and per bus; the fault monitor decides.

    Ages count executed cycles (reads), not cycle numbers: a stalled daemon (its cycle number
    jumps over skipped deadlines) asked nothing of the nodes meanwhile."""

    node_ids: tuple[int, ...]
    node_budget: np.ndarray  # cycles between a node's frames (its slowest message, >= 1)
    node_age: np.ndarray  # executed cycles since the node's last usable frame (huge: never heard)
    e2e_errors: np.ndarray  # this cycle's rejected frames per node (CRC, length, repeated, stale)
    e2e_total: np.ndarray  # the same, cumulative
    panel: int = -1  # index of the operator panel in node_ids, -1 if the bus has none
    # frames without E2E (no counter to tell a repeat): judged by their own age
    unprotected: tuple[str, ...] = ()
    unprotected_age: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    unprotected_budget: np.ndarray = field(default_factory=lambda: np.ones(0, dtype=np.int64))
    bus_off: bool = False
    error_frames: int = 0
    send_failed: int = 0

    def silent(self, timeout_cycles: int) -> np.ndarray:
        """Per node: no usable frame for more than ``timeout_cycles`` × its own budget."""
        return self.node_age > timeout_cycles * self.node_budget

    def silent_ids(self, timeout_cycles: int) -> list[int]:
        return [self.node_ids[i] for i in np.flatnonzero(self.silent(timeout_cycles))]

    def stale(self, timeout_cycles: int) -> list[str]:
        """Frames without E2E whose last one is older than ``timeout_cycles`` × their budget."""
        late = self.unprotected_age > timeout_cycles * self.unprotected_budget
        return [self.unprotected[i] for i in np.flatnonzero(late)]


class Hardware(Protocol):
    """The daemon's view of its hardware (module docstring)."""

    health: HardwareHealth
    n_buses: int

    def open(self) -> None: ...

    def close(self) -> None: ...

    def read(self, k: int, deadline_ns: int) -> Measurement: ...

    def write(self, cmd: Command) -> int: ...

    def bus_counts(self, rx: np.ndarray, tx: np.ndarray, e2e: np.ndarray, error_frames: np.ndarray,
                   wire_s: np.ndarray) -> None: ...

    def report(self) -> dict[str, Any]: ...


class _Rx:
    """One received frame: codec, value buffer, targets (signal index, array code, index) and the
    scaled ones (+ scale, offset), its node, its per-cycle slot (-1: slower than the cycle)."""

    __slots__ = ("codec", "vals", "targets", "scaled", "node_idx", "slot", "wire", "e2e", "age_idx")

    def __init__(self, codec: Codec, targets: list[tuple[int, int, int]],
                 scaled: list[tuple[int, int, int, float, float]], node_idx: int, slot: int,
                 e2e: bool, age_idx: int) -> None:
        self.codec = codec
        self.vals: list[float] = [0.0] * len(codec.names)
        self.targets = tuple(targets)
        self.scaled = tuple(scaled)
        self.node_idx = node_idx
        self.slot = slot
        self.e2e = e2e
        self.age_idx = age_idx  # index into the unprotected-frame ages, -1 if E2E protected
        self.wire: tuple[float, ...] = ()  # worst-case seconds on the wire, per port


class CanHardware:
    """``Hardware`` on CAN (module docstring), built from the config's bus description
    (``exo_rt.loop.busdesc``). ``open()`` opens the buses; nothing is sent before it."""

    def __init__(self, cfg: DaemonConfig, robot: Any, allow_multicast_outside_netns: bool = False,
                 fast: bool | None = None) -> None:
        self.cfg = cfg
        # the compiled cycle tables (exo_rt.can.cycletable) unless asked not to, or unavailable
        self._want_fast = _fast_default() if fast is None else bool(fast)
        self.fast = False  # set by open(): whether the tables carry this bus description
        self.fast_refused = ""  # why not (the first message that the tables cannot carry)
        self.desc: BusDescription = cfg.bus
        self.joints: tuple[str, ...] = tuple(robot.joint_names)
        self.links: tuple[str, ...] = tuple(robot.link_names)
        self.n, self.m = len(self.joints), len(self.links)
        self.meas = Measurement(self.n, self.m)
        self._meas_blocks()
        self.n_buses = len(cfg.buses)
        self._allow = allow_multicast_outside_netns
        self.ports: list[CanPort] = []
        self.recorders: list[CanRecorder] = []
        self.period_ms = 1000.0 / cfg.loop.rate_hz
        self.wait_ns = 0  # this cycle's time waiting for feedback in select (read)
        self.slot_cycle = np.full(1, NEVER, dtype=np.int64)
        self.slot_values: list[list[tuple[str, int]]] = []
        self._wire: list[float] = []
        self._port_e2e: list[int] = []
        self._dg_ok = self._dg_ready = self._tx_dg_ok = self._x_ok = False  # _build_datagrams
        self.health = HardwareHealth((), np.ones(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                                     np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))

    # ---- set-up ---------------------------------------------------------------------------
    def _meas_blocks(self) -> None:
        """The measurement's arrays as views of two blocks (floats; the drives' int words), so
        that the compiled receive path stores into them by one index (``_dest``)."""
        n, m, ms = self.n, self.m, self.meas
        self._fblock = np.zeros(6 * n + m + 4)
        self._iblock = np.zeros(2 * n, dtype=np.int64)
        fb, ib = self._fblock, self._iblock
        ms.q, ms.v, ms.output = fb[0:n], fb[n:2 * n], fb[2 * n:3 * n]
        ms.f = fb[3 * n:3 * n + m]
        ms.q0, ms.v0, ms.a0 = (fb[3 * n + m + i * n:3 * n + m + (i + 1) * n] for i in range(3))
        ms.panel = fb[6 * n + m:6 * n + m + 4]
        ms.drive_status, ms.drive_fault = ib[0:n], ib[n:2 * n]
        n0 = 3 * n + m
        # array code (``_store``'s order) -> (into the int block, first position)
        self._dest_base = ((False, 0), (False, n), (False, 2 * n), (True, 0), (True, n), (False, 3 * n),
                           (False, n0), (False, n0 + n), (False, n0 + 2 * n), (False, 6 * n + m))

    def _dest(self, code: int, idx: int) -> tuple[bool, int]:
        is_int, base = self._dest_base[code]
        return is_int, base + idx

    def _ports_for(self, bus: str | None) -> list[int]:
        """The ports that carry frames of ``bus`` (None: every port)."""
        return [i for i, e in enumerate(self.cfg.buses) if bus is None or e.dbc_bus in (None, bus)]

    def open(self) -> None:
        """Open every bus (and recorder); builds the rx/tx tables."""
        try:
            for e in self.cfg.buses:
                rec = None
                if self.cfg.recording is not None:
                    path = self.cfg.recording
                    path = path.with_name(f"{path.stem}-{e.bus.name}{path.suffix}")
                    rec = CanRecorder(path, channel=e.bus.name)
                    self.recorders.append(rec)
                self.ports.append(open_bus(e.bus, self._allow, recorder=rec))
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        desc = self.desc
        self._rx: dict[int, _Rx] = {}
        node_ids: list[int] = []
        profiles, budgets = [], {}
        unprotected: list[str] = []
        unprotected_budget: list[int] = []
        slots = 0
        panel_node = -1
        rx_bus: dict[int, str | None] = {}
        for fid, m in desc.rx_messages().items():
            codec = Codec(m.layout)
            targets, scaled = [], []
            for t in m.targets:
                si = codec.index[t.signal]
                if t.identity:
                    targets.append((si, t.code, t.index))
                else:
                    scaled.append((si, t.code, t.index, t.scale, t.offset))
            if m.node not in node_ids:
                node_ids.append(m.node)
            if m.is_panel:
                panel_node = m.node
            cyc = m.cycle_ms or self.period_ms
            budget = max(1, round(cyc / self.period_ms))
            budgets[fid] = budget
            every = m.cycle_ms is not None and m.cycle_ms <= self.period_ms + 1e-9
            age_idx = -1
            if m.e2e:
                profiles.append(E2EProfile.from_codec(codec, frame_id=fid))
            else:
                age_idx = len(unprotected)
                unprotected.append(m.name if fid == m.layout.frame_id else f"{m.name}@0x{fid:X}")
                unprotected_budget.append(budget)
            self._rx[fid] = _Rx(codec, targets, scaled, node_ids.index(m.node), slots if every else -1,
                                m.e2e, age_idx)
            rx_bus[fid] = m.bus
            slots += 1 if every else 0
        self.node_ids = node_ids
        self.n_expected = slots
        self._seen = np.full(max(slots, 1), -1, dtype=np.int64)
        # per-cycle accounting (reported, never used for decisions): frames of the cycle that
        # arrived within its window, per slot the cycles it missed / its frames that came late
        self.frames_hist = np.zeros(slots + 2, dtype=np.int64)
        self.slot_missing = np.zeros(max(slots, 1), dtype=np.int64)
        # misses before every node was alive are nodes still starting, not lost frames
        self.slot_missing_at_alive = np.zeros(max(slots, 1), dtype=np.int64)
        self.slot_late = np.zeros(max(slots, 1), dtype=np.int64)
        self.slot_names = [""] * max(slots, 1)
        # the late/incomplete-feedback policy (exo_rt.loop.feedback): per slot the cycle of the
        # sample it holds (late frames: the cycle before) and the values its frame carries
        self.slot_cycle = np.full(max(slots, 1), NEVER, dtype=np.int64)
        self.slot_values: list[list[tuple[str, int]]] = [[] for _ in range(slots)]
        for rx in self._rx.values():
            if rx.slot >= 0:
                self.slot_values[rx.slot] = [(_KIND[code], idx) for _si, code, idx, *_ in
                                             (*rx.targets, *rx.scaled) if code in _KIND]
        for fid, rx in self._rx.items():
            if rx.slot >= 0:
                self.slot_names[rx.slot] = rx.codec.name
        self.late_frames = 0
        self.checker = E2EChecker(profiles, budgets, node_of=desc.smap.node_of)
        nn = len(node_ids)
        node_budget = np.ones(nn, dtype=np.int64)
        for fid, rx in self._rx.items():
            node_budget[rx.node_idx] = max(node_budget[rx.node_idx], budgets[fid])
        self.n_reads = 0
        self._node_last = np.full(nn, -(10**9), dtype=np.int64)
        self._msg_last = np.full(len(unprotected), -(10**9), dtype=np.int64)
        self.health = HardwareHealth(
            tuple(node_ids), node_budget, np.zeros(nn, dtype=np.int64), np.zeros(nn, dtype=np.int64),
            np.zeros(nn, dtype=np.int64), panel=node_ids.index(panel_node) if panel_node in node_ids else -1,
            unprotected=tuple(unprotected), unprotected_age=np.zeros(len(unprotected), dtype=np.int64),
            unprotected_budget=np.array(unprotected_budget, dtype=np.int64))
        self._panel_prev = np.zeros(4)
        self._fault_code = np.array(desc.fault_codes(), dtype=np.int64)
        self._fault_nonzero = self._fault_code < 0
        self._any_fault_nonzero = bool(self._fault_nonzero.any())
        # tx
        self._wire = [0.0] * len(self.ports)
        self._port_e2e = [0] * len(self.ports)
        for fid, rx in self._rx.items():
            # only on the ports of its own bus: an FD frame has no wire time on a classic bus
            mine = self._ports_for(rx_bus[fid])
            rx.wire = tuple(wire_seconds(rx.codec, p.config) if i in mine else 0.0 for i, p in enumerate(self.ports))
        acc = self._wire
        self._out: list[list[TxFrame]] = [[] for _ in self.ports]

        def frames(ref: Any, policy: Policy | None = None) -> list[TxFrame]:
            codec = Codec(ref.message, default_policy=policy) if policy is not None else Codec(ref.message)
            return [TxFrame(codec, self.ports[i], i, acc, desc.e2e(ref), ref.frame_id)
                    for i in self._ports_for(desc.smap.bus_of(ref))]

        sync = desc.sync
        self._sync = frames(sync) if sync is not None else []
        # what the loop read, per executed cycle and port (``read_record``): the port's count of
        # frames read since open before the cycle's start, before its collect, after it. Exact
        # replay of a recording made outside the daemon (exo_rt.loop.replay), which cannot tell
        # from bus order alone which cycle read a frame. A ring of ``stats_window`` cycles.
        cap = max(1, int(self.cfg.loop.stats_window))
        self.read_cycle = np.full(cap, -1, dtype=np.int64)
        self.read_pos = np.zeros((cap, len(self.ports), 3), dtype=np.int64)
        self._n_read = [0] * len(self.ports)
        self._first_read: list[tuple[int, bytes] | None] = [None] * len(self.ports)
        self._sync_sent = [False] * len(self._sync)
        # per port its recorder, if the run records (start_cycle logs SYNC after the late frames)
        self._recs = [p.recorder for p in self.ports] if any(p.recorder for p in self.ports) else []
        self._i_cycle = self._sync[0].codec.index[sync.signal] if self._sync else 0
        ctrl = desc.ctrl()
        self._state_tx = frames(ctrl["ctrl_state"]) if ctrl else []
        self.state_every = desc.state_every()
        if self._state_tx:
            c = self._state_tx[0].codec
            self._i_state, self._i_sfault, self._i_jen = (c.index[ctrl[r].signal] for r in
                                                          ("ctrl_state", "ctrl_fault", "ctrl_enabled"))
        exo, odrive = [], []
        for i, (j, prof) in enumerate(zip(self.joints, desc.profiles)):
            (exo if prof == "exo_rt" else odrive).append((i, desc.drive_refs(j)))
        self._exo = ExoRtDrives([i for i, _ in exo],
                                [frames(r["command"], Policy.REFUSE)[0] for _, r in exo], [r for _, r in exo])
        self._odrive = (OdriveDrives([i for i, _ in odrive],
                                     [frames(r["command"], Policy.REFUSE)[0] for _, r in odrive],
                                     [frames(r["drive_request"])[0] for _, r in odrive],
                                     [frames(r["drive_reset"])[0] for _, r in odrive],
                                     [r for _, r in odrive], self.cfg.loop.rate_hz) if odrive else None)
        self._all_enabled = (1 << self.n) - 1
        self._fds = self._filenos()
        # Like a CAN controller's acceptance filter: on udp_multicast every process would
        # otherwise receive (and pay Python time for) its own SYNC/commands too.
        self.filtered = [p.accept_only(self._rx) for p in self.ports]
        self._state_block(profiles, budgets)
        self.fast = False
        if self._want_fast:
            try:
                self._build_fast(profiles, budgets)
                self.fast = True
            except Unsupported as exc:
                self.fast_refused = str(exc)

    def _state_block(self, profiles: list[E2EProfile], budgets: dict[int, int]) -> None:
        """Every per-frame count and age as a view of one int64 block (the compiled path's
        state: ``exo_rt.can.cycle_kernels`` offsets ``O_*``, in ``parts``' order); the generic path
        uses the same views. Nothing here imports the kernels: their import compiles them, which
        the generic path (``EXO_RT_COMPILED=0``) must not wait for once its sockets are open."""
        h = self.health
        nm, nn, ns, npo = len(self._rx), len(self.node_ids), len(self._seen), len(self.ports)
        self._e2e_nodes = list(dict.fromkeys(self.desc.smap.node_of(p.frame_id) for p in profiles))
        parts = [("trk_ctr", nm, -1), ("trk_fresh", nm, 0), ("nodecnt", 6 * len(self._e2e_nodes), 0),
                 ("node_last", nn, None), ("msg_last", len(self._msg_last), None), ("slot_cycle", ns, None),
                 ("slot_late", ns, None), ("seen", ns, None), ("port_e2e", npo, 0), ("e2e_err", nn, None),
                 ("e2e_tot", nn, None)]
        self._st = np.zeros(sum(n for _, n, _ in parts), dtype=np.int64)
        self._off = np.zeros(len(parts), dtype=np.int64)
        views = {}
        pos = 0
        for i, (name, n, init) in enumerate(parts):
            self._off[i] = pos
            views[name] = v = self._st[pos:pos + n]
            if init is not None:
                v.fill(init)
            pos += n
        olds = {"node_last": self._node_last, "msg_last": self._msg_last, "slot_cycle": self.slot_cycle,
                "slot_late": self.slot_late, "seen": self._seen, "e2e_err": h.e2e_errors, "e2e_tot": h.e2e_total}
        for name, old in olds.items():
            np.copyto(views[name], old)
        self._node_last, self._msg_last, self.slot_cycle = views["node_last"], views["msg_last"], views["slot_cycle"]
        self.slot_late, self._seen = views["slot_late"], views["seen"]
        h.e2e_errors, h.e2e_total = views["e2e_err"], views["e2e_tot"]
        self._port_e2e = views["port_e2e"]
        self._nodecnt = views["nodecnt"].reshape(-1, 6) if self._e2e_nodes else views["nodecnt"].reshape(0, 6)
        self._wire = np.zeros(max(npo, 1))
        for tx in self._tx_frames():
            tx.acc = self._wire

    def _tx_frames(self) -> list[TxFrame]:
        """Every frame this hardware may send (SYNC, CtrlState, the drives' frames)."""
        out = [*self._sync, *self._state_tx, *self._exo.frames]
        if self._odrive is not None:
            out += [*self._odrive.torque, *self._odrive.request, *self._odrive.clear]
        return out

    def _build_fast(self, profiles: list[E2EProfile], budgets: dict[int, int]) -> None:
        """The compiled receive and transmit tables (``exo_rt.can.cycletable``); raises
        ``Unsupported`` if the bus description has a message they cannot carry bit for bit."""
        from exo_rt.can import cycle_kernels as K

        if self._off.size != K.N_OFF:  # _state_block's parts and the kernels' O_* offsets
            raise Unsupported(f"state block of {self._off.size} parts, the kernels expect {K.N_OFF}")
        prof = {p.frame_id: p for p in profiles}
        enode = {n: i for i, n in enumerate(self._e2e_nodes)}
        fids = list(self._rx)
        entries = [RxEntry(rx.codec, rx.targets, rx.scaled, rx.node_idx, rx.slot, rx.age_idx,
                           prof.get(fid) if rx.e2e else None, budgets[fid],
                           enode[self.desc.smap.node_of(fid)] if rx.e2e else -1, rx.wire)
                   for fid, rx in self._rx.items()]
        self._rxt = RxTable(entries, len(self.ports), self._dest)
        txs = self._tx_frames()
        self._txt = TxTable([(tx.codec, tx.prot.profile if tx.prot is not None else None) for tx in txs])
        k = kernels()
        # the native entries: every argument is this object's own preallocated array or an int
        self._rx_batch, self._tx_encode = entry(k.rx_batch), entry(k.tx_encode)
        cap = 256
        self._fidx = {fid: i for i, fid in enumerate(fids)}
        self._fext = [self._rx[f].codec.is_extended for f in fids]
        self._cap = cap
        self._b_mi, self._b_len, self._b_pi = (array.array("q", bytes(8 * cap)) for _ in range(3))
        self._b_np = [np.frombuffer(a, dtype=np.int64) for a in (self._b_mi, self._b_len, self._b_pi)]
        self._b_raw = bytearray(cap * MAX_DLC)
        self._b_data = np.frombuffer(self._b_raw, dtype=np.uint8)
        self._nb = 0
        self._b_out = np.zeros(2, dtype=np.int64)
        t = self._txt
        self._tx_row = {id(tx): i for i, tx in enumerate(txs)}
        for i, tx in enumerate(txs):
            n = len(tx.codec.names)
            tx.vals = t.vals[t.first[i]:t.first[i] + n]  # the drives write straight into the table
            if tx.prot is not None:
                t.counters[i] = tx.prot.counter
        self._tx_rows = array.array("q", bytes(8 * max(len(txs), 1)))
        self._tx_rows_np = np.frombuffer(self._tx_rows, dtype=np.int64)
        self._tx_buf = memoryview(t.buf.data)
        self._tx_len = [tx.codec.length for tx in txs]
        # exo_mcast ports: the datagrams themselves into the batch (no can.Message per frame)
        from exo_rt.can.mcast import McastBus

        order = sorted(range(len(fids)), key=lambda i: fids[i])
        self._acc_ids = np.array([fids[i] for i in order], dtype=np.int64)
        self._acc_mi = np.array(order, dtype=np.int64)
        self._ext_of = np.array(self._fext, dtype=np.int64)
        self._raw_ok = [isinstance(p.bus, McastBus) and p.bus.accepted == frozenset(fids) for p in self.ports]
        # per tx row: its record header, and whether it may be staged as a record (exo_mcast,
        # and a frame the bus takes: an FD frame on a classic bus is the generic path's failure)
        self._tx_head = []
        self._tx_raw = []
        for i, tx in enumerate(txs):
            m = tx.msg  # its data is codec.length bytes from the start: the header's length
            self._tx_head.append(frame_header(m))
            self._tx_raw.append(isinstance(tx.port.bus, McastBus) and (not m.is_fd or tx.port.bus.fd_ok))
        self._parse = entry(k.parse_datagram)
        self._p_res = np.zeros(5, dtype=np.int64)
        self._build_datagrams(txs, k)

    def _build_datagrams(self, txs: list[TxFrame], k: Any) -> None:
        """The datagram path of exo_mcast ports (``_dg_now``): a receive buffer that each
        queued datagram is read into (``McastBus.recv_into``) and that one kernel call parses,
        checks, decodes and stores (``cycle_kernels.rx_datagram``); per port a datagram buffer
        that one call per cycle encodes the port's frames into as Cannelloni records
        (``tx_datagrams``), sent as it is (``CanPort.send_records``). Only where every port is
        exo_mcast with its acceptance filter, select-able, and nothing is recorded in process."""
        from exo_rt.can.mcast import McastBus

        npo = len(self.ports)
        off = os.environ.get("EXO_RT_FAST_DG", "1").strip().lower() in ("0", "false", "no", "off")
        self._dg_ok = (not off and bool(self.ports) and all(self._raw_ok) and self._fds is not None and not self._recs
                       and all(p.bus.filters is None for p in self.ports))
        self._dg_ready = False
        self._tx_dg_ok = (not off and bool(self.ports) and all(self._tx_raw) and not self._recs
                          and all(isinstance(p.bus, McastBus) for p in self.ports))
        self._fd_port = {fd: i for i, fd in enumerate(self._fds or ())}
        self._rbufs = [bytearray(MAX_DATAGRAM + 1)]
        self._rbuf_np = np.frombuffer(self._rbufs[0], dtype=np.uint8)
        self._rres = array.array("q", bytes(8 * k.N_RES))
        self._rres_np = np.frombuffer(self._rres, dtype=np.int64)
        self._fd_ok = [1 if getattr(p.bus, "fd_ok", True) else 0 for p in self.ports]
        self._rx_dg = entry(k.rx_datagram)
        self._rx_finish = entry(k.rx_finish)
        self._edges = array.array("q", bytes(8 * 3))
        self._edges_np = np.frombuffer(self._edges, dtype=np.int64)
        self._tx_dgk = entry(k.tx_datagrams)
        width = max([int(getattr(p.bus, "_max_payload", 0)) for p in self.ports] + [HEADER_SIZE + 74])
        self._maxpay = np.array([int(getattr(p.bus, "_max_payload", 0)) for p in self.ports] or [0], dtype=np.int64)
        self._dg_raw = bytearray(max(npo, 1) * width)
        self._dg = np.frombuffer(self._dg_raw, dtype=np.uint8).reshape(max(npo, 1), width)
        whole = memoryview(self._dg_raw)
        self._dg_views = [whole[i * width:(i + 1) * width] for i in range(npo)]
        self._dglen = array.array("q", bytes(8 * max(npo, 1)))
        self._dgcnt = array.array("q", bytes(8 * max(npo, 1)))
        self._dglen_np = np.frombuffer(self._dglen, dtype=np.int64)
        self._dgcnt_np = np.frombuffer(self._dgcnt, dtype=np.int64)
        nt = max(len(txs), 1)
        self._heads = np.zeros((nt, 8), dtype=np.uint8)
        self._hlen = np.zeros(nt, dtype=np.int64)
        self._rport = np.zeros(nt, dtype=np.int64)
        self._wire_row = np.zeros(nt)
        for i, tx in enumerate(txs):
            h = self._tx_head[i]
            self._heads[i, :len(h)] = np.frombuffer(h, dtype=np.uint8)
            self._hlen[i], self._rport[i], self._wire_row[i] = len(h), tx.pi, tx.wire
        self._build_exo_rows()

    def _build_exo_rows(self) -> None:
        """Where every drive is ``exo_rt`` (no ODrive): ``ExoRtDrives.encode``'s value writes as
        index arrays into the tx table's values (``_write_exo``) and the cycle's frames as two
        fixed row lists, port by port as ``write`` flushes them, without and with the state frame."""
        ex, t = self._exo, self._txt
        self._x_ok = self._odrive is None and bool(ex.joints)
        if not self._x_ok:
            return
        gm, ge, sp_i, j_i, sp_s, j_s, scale, offset = [], [], [], [], [], [], [], []
        for j, tx, (im, ie, isp), sc in zip(ex.joints, ex.frames, ex._idx, ex._scale):
            f = t.first[self._tx_row[id(tx)]]
            gm.append(f + im)
            ge.append(f + ie)
            if sc is None:
                sp_i.append(f + isp)
                j_i.append(j)
            else:
                sp_s.append(f + isp)
                j_s.append(j)
                scale.append(sc[0])
                offset.append(sc[1])
        i64 = np.int64
        self._x_m, self._x_e = np.array(gm, dtype=i64), np.array(ge, dtype=i64)
        self._x_sp = np.array(sp_i + sp_s, dtype=i64)
        self._x_spi, self._x_ji = np.array(sp_i, dtype=i64), np.array(j_i, dtype=i64)
        self._x_sps, self._x_js = np.array(sp_s, dtype=i64), np.array(j_s, dtype=i64)
        self._x_scale, self._x_off = np.array(scale or [1.0]), np.array(offset or [0.0])
        self._x_frames: list[list[TxFrame]] = []
        self._x_rows: list[np.ndarray] = []
        for with_state in (False, True):
            frames = [[tx for tx in ex.frames if tx.pi == pi] + ([tx for tx in self._state_tx if tx.pi == pi]
                                                                  if with_state else [])
                      for pi in range(len(self.ports))]
            self._x_frames.append(frames)
            self._x_rows.append(np.array([self._tx_row[id(tx)] for fr in frames for tx in fr] or [0], dtype=i64))
        self._x_n = [sum(len(fr) for fr in frames) for frames in self._x_frames]

    def _write_exo(self, cmd: Command) -> list[list[TxFrame]]:
        """``ExoRtDrives.encode`` and the state frame's values written into the tx table as
        numpy index assignments (the same floats: ``(u - offset) / scale`` element by element);
        the cycle's frames per port (``_build_exo_rows``)."""
        ex = self._exo
        vals = self._txt.vals
        vals[self._x_m] = float(ex.modes[0] if cmd.reset else ex.modes[int(cmd.mode)])
        vals[self._x_e] = 1.0 if (cmd.enable or cmd.reset) else 0.0
        if not cmd.enable:
            vals[self._x_sp] = 0.0
        else:
            u = cmd.u
            if self._x_spi.size:
                vals[self._x_spi] = u[self._x_ji]
            if self._x_sps.size:
                vals[self._x_sps] = (u[self._x_js] - self._x_off) / self._x_scale
        return self._x_frames[1 if self._fill_state(cmd) else 0]

    def _fill_state(self, cmd: Command) -> bool:
        """The controller's state frames' values, when due (every ``state_every`` cycles): True
        if they are (both write paths then send them)."""
        if not self._state_tx or cmd.cycle % self.state_every:
            return False
        mask = float(self._all_enabled if cmd.enable else 0)
        for tx in self._state_tx:
            v = tx.vals
            v[self._i_state] = float(min(cmd.state, 5))
            v[self._i_sfault] = float(cmd.fault)
            v[self._i_jen] = mask
        return True

    def _filenos(self) -> list[int] | None:
        fds = []
        for p in self.ports:
            try:
                fd = p.bus.fileno()
            except (NotImplementedError, AttributeError, OSError):
                return None
            if not isinstance(fd, int) or fd < 0:
                return None
            fds.append(fd)
        return fds

    def close(self) -> None:
        """Shut the buses, then close the recorders (which flush everything queued)."""
        for p in self.ports:
            try:
                p.shutdown()
            except Exception:  # a failing shutdown must not keep the recorders from flushing
                pass
        for r in self.recorders:
            r.close()

    # ---- per cycle: read ----------------------------------------------------------------------
    def read(self, k: int, deadline_ns: int) -> Measurement:
        """SYNC k, then the cycle's feedback until complete or ``deadline_ns`` (the time spent
        waiting for it in ``select`` is ``wait_ns``)."""
        self.wait_ns = 0
        self.start_cycle(k)
        return self.collect(k, deadline_ns)

    def start_cycle(self, k: int) -> bool:
        """SYNC k on every bus, then takes in what is already queued: late answers to earlier
        cycles, because the nodes answer SYNC k only after a physics step (hundreds of us).
        Taken after the sends; the daemon's CAN log shows them before SYNC k all the same
        (``_sync_recorded``), so that replay (``exo_rt.loop.replay``) can tell the frames this
        drain took in as late from those ``collect`` took in for cycle k: their order after
        SYNC k would be the same."""
        ok = True
        ports = self.ports
        recs = self._recs
        if recs:
            for p in ports:
                p.recorder = None
        sent = self._sync_sent
        if self._dg_now():
            return self._start_cycle_dg(k)
        if self.fast and self._sync:
            rows, t = self._tx_rows, self._txt
            for i, tx in enumerate(self._sync):
                tx.vals[self._i_cycle] = k & 0xFFFF
                r = rows[i] = self._tx_row[id(tx)]
                if tx.prot is not None:
                    t.counters[r] = k & tx.prot.profile.counter.mask  # the cycle is SYNC's counter
            self._encode(len(self._sync))
            for i, tx in enumerate(self._sync):
                sent[i] = self._queue_fast(tx, rows[i])
                ok = sent[i] and ok
        for i, tx in enumerate(self._sync if not self.fast else ()):
            tx.vals[self._i_cycle] = k & 0xFFFF
            if tx.prot is not None:
                tx.prot.counter = k & tx.prot.profile.counter.mask  # the cycle is SYNC's counter
            sent[i] = tx.queue()
            ok = sent[i] and ok
        for p in ports:  # SYNC goes out now: the nodes answer it
            ok = p.flush() == 0 and ok
        if recs:
            for p, r in zip(ports, recs):
                p.recorder = r
        self.n_reads += 1
        self.health.e2e_errors.fill(0)  # this cycle's count starts with the late frames
        i = (self.n_reads - 1) % len(self.read_cycle)
        self.read_cycle[i] = k
        row = self.read_pos[i]
        nr = self._n_read
        n = 0
        if self.fast:
            for pi, p in enumerate(ports):
                row[pi, 0] = nr[pi]
                take = self._take_datagrams if self._raw_ok[pi] else self._take
                nr[pi] = take(p, pi, nr[pi], k - 1, 1)
                row[pi, 1] = nr[pi]
            self._run(k - 1, 1)  # counts its usable frames into late_frames
            ports = ()  # taken in above
        for pi, p in enumerate(ports):
            row[pi, 0] = c = nr[pi]
            while True:
                msg = p.recv(0.0)
                if msg is None:
                    break
                if c == 0 and self._first_read[pi] is None:
                    self._first_read[pi] = (msg.arbitration_id, bytes(msg.data))
                c += 1
                if self._on_frame(msg, k - 1, pi, late=True) >= 0:
                    n += 1
            nr[pi] = c
            row[pi, 1] = c
        self.late_frames += n
        if recs:
            self._sync_recorded()
        return ok

    def _dg_now(self) -> bool:
        """Whether this cycle takes the datagram path (``_build_datagrams``): once every port
        has noted its first frame (``read_record``), which the generic ``_take`` does."""
        if self._dg_ready:
            return True
        if not self._dg_ok or not self.fast or any(f is None for f in self._first_read):
            return False
        self._dg_ready = True
        return True

    def _start_cycle_dg(self, k: int) -> bool:
        """``start_cycle`` on the datagram path: SYNC k as one datagram a port, then one
        ``select`` tells which ports hold late frames, and only those are read."""
        ok = True
        if self._sync:
            rows, t = self._tx_rows, self._txt
            for i, tx in enumerate(self._sync):
                tx.vals[self._i_cycle] = k & 0xFFFF
                r = rows[i] = self._tx_row[id(tx)]
                if tx.prot is not None:
                    t.counters[r] = k & tx.prot.profile.counter.mask  # the cycle is SYNC's counter
            failed = self._send_rows(len(self._sync))
            sent = self._sync_sent
            if failed is None:  # encoded, but not one datagram a port: frame by frame
                for i, tx in enumerate(self._sync):
                    sent[i] = self._queue_fast(tx, rows[i])
                    ok = sent[i] and ok
                for p in self.ports:
                    ok = p.flush() == 0 and ok
            else:
                for i in range(len(sent)):
                    sent[i] = True
                ok = failed == 0
        self.n_reads += 1
        self.health.e2e_errors.fill(0)  # this cycle's count starts with the late frames
        i = (self.n_reads - 1) % len(self.read_cycle)
        self.read_cycle[i] = k
        row = self.read_pos[i]
        nr = self._n_read
        for pi in range(len(self.ports)):
            row[pi, 0] = nr[pi]
        fds, port = self._fds, self._fd_port
        for _ in range(_MAX_ROUNDS):  # a datagram from each ready port, until none is queued
            ready = select.select(fds, (), (), 0.0)[0]
            if not ready:
                break
            for fd in ready:
                self._take_dg(port[fd], k - 1, 1)
        for pi in range(len(self.ports)):
            row[pi, 1] = nr[pi]
        return ok

    def _send_rows(self, n: int, rows: np.ndarray | None = None) -> int | None:
        """Frames ``_tx_rows[:n]`` encoded and protected (one call, as ``_encode``) and, on the
        datagram path, built into one datagram a port and sent: the failed count. None where the
        frames were encoded but must be staged one by one (``_queue_fast``: a value the kernel
        refused, a datagram over ``max_payload``, frames already staged, no datagram path)."""
        t = self._txt
        if rows is None:
            rows = self._tx_rows_np
        if not self._tx_dg_ok:
            self._tx_encode(rows[:n], t.tm, t.sig_i, t.sig_f, t.vals, t.buf, t.counters, t.keep, CRC_TABLE,
                            t.status)
            return None
        ports = self.ports
        for p in ports:
            if p.bus.staged:
                self._tx_encode(rows[:n], t.tm, t.sig_i, t.sig_f, t.vals, t.buf, t.counters, t.keep, CRC_TABLE,
                                t.status)
                return None
        r = self._tx_dgk(rows, n, t.tm, t.sig_i, t.sig_f, t.vals, t.buf, t.counters, t.keep,
                         CRC_TABLE, t.status, self._rport, self._heads, self._hlen, self._dg, self._dglen_np,
                         self._dgcnt_np, self._maxpay, self._wire_row, self._wire)
        if r != 0:
            return None
        failed = 0
        cnt, ln, views = self._dgcnt, self._dglen, self._dg_views
        for pi in range(len(ports)):
            c = cnt[pi]
            if c:
                failed += ports[pi].send_records(views[pi], ln[pi], c)
        return failed

    def _take_dg(self, pi: int, k: int, late: int) -> int:
        """The next datagram queued on port ``pi`` (the caller's ``select`` said there is one)
        read into the receive buffer and through ``rx_datagram`` (one call), with
        ``_take_datagrams``' accounting; returns the slots completed (``_run``'s)."""
        p = self.ports[pi]
        bus = p.bus
        if p._rxq or bus.held:  # frames a generic read left in Python first, in order
            self._n_read[pi] = self._take(p, pi, self._n_read[pi], k, late)
            return self._run(k, late)
        bufs = self._rbufs
        try:
            n = bus.recv_into(bufs)
        except can.CanOperationError as exc:
            p._recv_failed(exc)
            return 0
        if n < 0:
            return 0  # none after all, or not Cannelloni v2 DATA (counted bad by recv_into)
        res, t = self._rres, self._rxt
        mi, ln, bpi = self._b_np
        self._rx_dg(self._rbuf_np, n, self._acc_ids, self._acc_mi, self._ext_of, self._fd_ok[pi], pi,
                    self._cap, mi, ln, bpi, self._b_data, self._rres_np, k, late, self.n_reads, t.mt,
                    t.sig_i, t.sig_f, t.tgt_i, t.tgt_f, t.keep, t.wire, self._st, self._off, self._fblock,
                    self._iblock, self._wire, CRC_TABLE)
        bst = bus.stats
        read = res[10]
        bst.frames_filtered += res[11]
        bst.frames_bad += res[12]
        if res[13]:  # error frames: bus events, as CanPort makes them
            for msg in decode_datagram(bytes(bufs[0][:n]), bus.last_timestamp()):
                if msg.is_error_frame:
                    p._on_error_frame(msg)
        self._n_read[pi] += read
        st = p.stats
        st.received += read
        st.datagrams_received = bst.datagrams_received
        st.datagrams_lost = bst.datagrams_lost
        if late:
            self.late_frames += res[15]
        else:
            self.meas.frames += res[15]
        return res[14]

    def _sync_recorded(self) -> None:
        """SYNC k into the CAN log after the frames the cycle's start took in as late (its
        timestamp stays the send time; a frame whose send failed is not recorded, as elsewhere)."""
        for tx, sent in zip(self._sync, self._sync_sent):
            r = self._recs[tx.pi]
            if sent and r is not None:
                r.put(tx.msg, is_rx=False)

    def collect(self, k: int, deadline_ns: int) -> Measurement:
        """Receive until every per-cycle frame of cycle ``k`` arrived or ``deadline_ns``."""
        ms = self.meas
        ms.cycle = k
        ms.frames = 0
        got = 0
        need = self.n_expected
        ports = self.ports
        np_ = len(ports)
        nr = self._n_read
        fast = self.fast
        dg = self._dg_now()
        if dg:
            got = self._collect_dg(deadline_ns, need)
        while not dg:
            if fast:
                for pi, p in enumerate(ports):
                    take = self._take_datagrams if self._raw_ok[pi] else self._take
                    nr[pi] = take(p, pi, nr[pi], k, 0)
                got += self._run(k, 0)
            for pi, p in enumerate(ports if not fast else ()):
                while True:
                    msg = p.recv(0.0)
                    if msg is None:
                        break
                    if nr[pi] == 0 and self._first_read[pi] is None:
                        self._first_read[pi] = (msg.arbitration_id, bytes(msg.data))
                    nr[pi] += 1
                    got += self._on_frame(msg, k, pi) > 0
            if got >= need:
                break
            now = time.monotonic_ns()
            left = deadline_ns - now
            if left <= 0:
                break
            if self._fds is not None:
                select.select(self._fds, (), (), left * 1e-9)
                self.wait_ns += time.monotonic_ns() - now
            elif np_ == 1:
                msg = ports[0].recv(left * 1e-9)
                if msg is not None:
                    if nr[0] == 0 and self._first_read[0] is None:
                        self._first_read[0] = (msg.arbitration_id, bytes(msg.data))
                    nr[0] += 1
                    if fast:
                        self._add(msg, 0, k, 0)
                        got += self._run(k, 0)
                    else:
                        got += self._on_frame(msg, k, 0) > 0
            else:
                time.sleep(min(left * 1e-9, 100e-6))
        row = self.read_pos[(self.n_reads - 1) % len(self.read_cycle)]
        for pi in range(np_):
            row[pi, 2] = nr[pi]
        h = self.health
        if fast:  # the numpy below in one call (cycle_kernels.rx_finish)
            ms.complete = self._rx_finish(got, need, k, self.n_reads, self.frames_hist, self._seen,
                                          self.slot_missing, ms.drive_status, self._fault_code, ms.drive_faulted,
                                          self._fault_nonzero, ms.drive_fault, ms.panel, self._panel_prev,
                                          self._edges_np, self._node_last, h.node_age, self._msg_last,
                                          h.unprotected_age) == 1
            e = self._edges
            ms.enable_edge, ms.disable_edge, ms.reset_edge = e[0] == 1, e[1] == 1, e[2] == 1
            self._bus_events()
            return ms
        ms.complete = got >= need
        self.frames_hist[min(got, len(self.frames_hist) - 1)] += 1
        if not ms.complete:
            self.slot_missing += self._seen != k
        np.equal(ms.drive_status, self._fault_code, out=ms.drive_faulted)
        if self._any_fault_nonzero:  # profiles whose fault is a non-zero error word (ODrive)
            ms.drive_faulted |= self._fault_nonzero & (ms.drive_fault != 0)
        self._panel_edges()
        self._bus_events()
        np.subtract(self.n_reads, self._node_last, out=h.node_age)
        if self._msg_last.size:
            np.subtract(self.n_reads, self._msg_last, out=h.unprotected_age)
        return ms

    def _collect_dg(self, deadline_ns: int, need: int) -> int:
        """``collect``'s receive loop on the datagram path: one ``select`` per wake-up, and a
        datagram from each port it reports (in port order); the loop's first look at the
        sockets is the wait itself. Once the cycle is complete or late, ``select`` without
        waiting until nothing is queued, so that it takes in what the generic loop's last pass
        over every port would. (Frames of two ports queued at once are taken a datagram from
        each in turn rather than port by port: the same frames, in another order across ports
        only, which no state depends on while a frame id and the values it stores are one
        port's.)"""
        k = self.meas.cycle
        fds, port = self._fds, self._fd_port
        got = 0
        rounds = 0
        while True:
            now = time.monotonic_ns()
            left = deadline_ns - now
            if left > 0 and got < need:
                ready = select.select(fds, (), (), left * 1e-9)[0]
                self.wait_ns += time.monotonic_ns() - now
                if not ready:
                    continue  # the deadline: one more look below
            else:  # complete or late: what is still queued, as the generic loop's last pass
                rounds += 1
                if rounds > _MAX_ROUNDS:
                    return got
                ready = select.select(fds, (), (), 0.0)[0]
                if not ready:
                    return got
            for fd in ready:
                got += self._take_dg(port[fd], k, 0)

    def read_record(self) -> dict[str, Any]:
        """What the loop read (off the loop; ``--stats-json`` ``reads``): per port its name, the
        first frame it read (id, data hex: where the count starts in a recording of that bus),
        whether its receive filter held back frames the daemon has no use for, and per executed
        cycle (oldest first, the last ``stats_window``) the cycle number and per port how many
        frames its start took in (late) and its collect; ``start``: per port the frames read
        before the oldest of those cycles (exo_rt.loop.replay)."""
        n = min(self.n_reads, len(self.read_cycle))
        idx = np.arange(self.n_reads - n, self.n_reads, dtype=np.int64) % len(self.read_cycle)
        pos = self.read_pos[idx]
        return {
            "ports": [{"bus": p.config.name, "filtered": bool(f),
                       "first": None if fr is None else [fr[0], fr[1].hex()]}
                      for p, f, fr in zip(self.ports, self.filtered, self._first_read)],
            "start": pos[0, :, 0].tolist() if n else [0] * len(self.ports),
            "cycles": self.read_cycle[idx].tolist(),
            "counts": np.stack([pos[:, :, 1] - pos[:, :, 0], pos[:, :, 2] - pos[:, :, 1]], axis=2).tolist(),
        }

    def accepted_ids(self) -> frozenset[int]:
        """The ids this hardware reads (its receive filter's)."""
        return frozenset(self._rx)

    def per_cycle_ids(self) -> frozenset[int]:
        """The frames expected every cycle: when all have come, ``collect`` stops reading (a
        recorder outside the daemon needs this to tell which cycle read a frame)."""
        return frozenset(fid for fid, rx in self._rx.items() if rx.slot >= 0)

    def mark_nodes_alive(self) -> None:
        """Every node has been heard: feedback missing from now on counts as lost."""
        np.copyto(self.slot_missing_at_alive, self.slot_missing)

    # ---- the compiled receive path (exo_rt.can.cycle_kernels.rx_batch) -------------------------
    def _take(self, p: CanPort, pi: int, c: int, k: int, late: int) -> int:
        """Every frame queued on port ``pi`` into the batch (what ``_on_frame`` ignores, an
        unknown id or the wrong id type, is only counted as read); returns the port's read count."""
        recv = p.recv
        idx, ext = self._fidx, self._fext
        while True:
            msg = recv(0.0)
            if msg is None:
                return c
            if c == 0 and self._first_read[pi] is None:
                self._first_read[pi] = (msg.arbitration_id, bytes(msg.data))
            c += 1
            mi = idx.get(msg.arbitration_id, -1)
            if mi < 0 or msg.is_extended_id != ext[mi]:
                continue
            b = self._nb
            if b == self._cap:
                self._run(k, late)  # a full batch goes through first, in order
                b = 0
            d = msg.data
            ln = len(d)
            self._b_mi[b], self._b_len[b], self._b_pi[b] = mi, ln, pi
            o = b * MAX_DLC
            if ln <= MAX_DLC:
                self._b_raw[o:o + ln] = d
            else:  # longer than any frame: the kernel rejects it on its length
                self._b_raw[o:o + MAX_DLC] = d[:MAX_DLC]
            self._nb = b + 1

    def _take_datagrams(self, p: CanPort, pi: int, c: int, k: int, late: int) -> int:
        """``_take`` on an exo_mcast port: its queued datagrams parsed into the batch by
        ``cycle_kernels.parse_datagram``, with the accounting ``CanPort.recv`` does (frames
        received, datagram sequence, error frames as bus events). Where that path could differ
        (a recorder, frames the port already holds, python-can filters, the port's first frame
        still to note) the generic ``_take`` runs instead."""
        bus = p.bus
        if (p.recorder is not None or getattr(p, "_rxq", None) or bus.filters is not None
                or bus.held or self._first_read[pi] is None):
            return self._take(p, pi, c, k, late)
        got = bus.recv_datagrams(0.0)
        if got:
            res = self._p_res
            fd_ok = 1 if bus.fd_ok else 0
            bst = bus.stats
            for data, ts in got:
                if len(data) < HEADER_SIZE or data[0] != 2 or data[1] != 0:
                    continue  # counted bad by recv_datagrams, as recv_batch drops it
                dg = np.frombuffer(data, dtype=np.uint8)
                pos, errors = 0, 0
                while True:
                    self._nb = self._parse(dg, pos, self._acc_ids, self._acc_mi, self._ext_of, fd_ok, pi,
                                           self._nb, self._cap, *self._b_np, self._b_data, res)
                    c += int(res[1])
                    p.stats.received += int(res[1])
                    bst.frames_filtered += int(res[2])
                    bst.frames_bad += int(res[3])
                    errors += int(res[4])
                    if res[0] < 0:
                        break
                    self._run(k, late)  # a full batch goes through first, in order
                    pos = int(res[0])
                if errors:
                    for msg in decode_datagram(data, ts):
                        if msg.is_error_frame:
                            p._on_error_frame(msg)
        p.stats.datagrams_received = bus.stats.datagrams_received
        p.stats.datagrams_lost = bus.stats.datagrams_lost
        return c

    def _add(self, msg: can.Message, pi: int, k: int, late: int) -> None:
        """One frame into the batch (the blocking single-port receive)."""
        mi = self._fidx.get(msg.arbitration_id, -1)
        if mi < 0 or msg.is_extended_id != self._fext[mi]:
            return
        if self._nb == self._cap:
            self._run(k, late)
        b = self._nb
        d = bytes(msg.data)[:MAX_DLC]
        self._b_mi[b], self._b_len[b], self._b_pi[b] = mi, len(msg.data), pi
        self._b_raw[b * MAX_DLC:b * MAX_DLC + len(d)] = d
        self._nb = b + 1

    def _run(self, k: int, late: int) -> int:
        """The batch through the kernel (decode, E2E, store, counts); the slots it completed."""
        n = self._nb
        if n == 0:
            self._b_out[:] = 0
            return 0
        self._nb = 0
        t = self._rxt
        mi, ln, pi = self._b_np
        self._rx_batch(n, mi, ln, pi, self._b_data, k, late, self.n_reads, t.mt, t.sig_i, t.sig_f,
                         t.tgt_i, t.tgt_f, t.keep, t.wire, self._st, self._off, self._fblock, self._iblock,
                         self._wire, CRC_TABLE, self._b_out)
        out = self._b_out
        if late:
            self.late_frames += int(out[1])
        else:
            self.meas.frames += int(out[1])
        return int(out[0])

    def _e2e_counters(self) -> dict[int, NodeCounters]:
        """Per E2E node its receive counts (the generic path's ``E2EChecker.counters``)."""
        if not self.fast:
            return self.checker.counters
        return {node: NodeCounters(*(int(x) for x in self._nodecnt[i]))
                for i, node in enumerate(self._e2e_nodes)}

    def _on_frame(self, msg: can.Message, k: int, pi: int, late: bool = False) -> int:
        """1 if the frame completes one more per-cycle slot of cycle ``k``, 0 if usable otherwise,
        -1 if not usable. ``late``: stored (newest data) but counts for no cycle's completeness.
        ``pi``: the port it came from."""
        fid = msg.arbitration_id
        rx = self._rx.get(fid)
        if rx is None or msg.is_extended_id != rx.codec.is_extended:
            return -1
        self._wire[pi] += rx.wire[pi]
        data = msg.data
        if rx.e2e:
            st = self.checker.check(fid, data, k)
            if not st.usable:
                if st is not E2EStatus.UNKNOWN_ID:
                    self._count_e2e_error(rx.node_idx, pi)
                return -1
        if rx.codec.decode_into(data, rx.vals) != DecodeStatus.OK:  # may be a plain int
            self._count_e2e_error(rx.node_idx, pi)
            return -1
        self._store(rx)
        if rx.slot >= 0:
            self.slot_cycle[rx.slot] = k
        self._node_last[rx.node_idx] = self.n_reads
        if rx.age_idx >= 0:
            self._msg_last[rx.age_idx] = self.n_reads
        if late:
            if rx.slot >= 0:
                self.slot_late[rx.slot] += 1
            return 0
        self.meas.frames += 1
        if rx.slot >= 0 and self._seen[rx.slot] != k:
            self._seen[rx.slot] = k
            return 1
        return 0

    def _count_e2e_error(self, node: int, pi: int) -> None:
        self._port_e2e[pi] += 1
        self.health.e2e_errors[node] += 1
        self.health.e2e_total[node] += 1

    def _store(self, rx: _Rx) -> None:
        ms = self.meas
        vals = rx.vals
        arrays = (ms.q, ms.v, ms.output, ms.drive_status, ms.drive_fault, ms.f, ms.q0, ms.v0, ms.a0,
                  ms.panel)
        for si, code, idx in rx.targets:
            arrays[code][idx] = vals[si]
        for si, code, idx, scale, offset in rx.scaled:
            arrays[code][idx] = vals[si] * scale + offset

    def _panel_edges(self) -> None:
        ms = self.meas
        p, prev = ms.panel, self._panel_prev
        ms.enable_edge = bool(p[0] > 0.5 and prev[0] <= 0.5)
        ms.disable_edge = bool(p[1] > 0.5 and prev[1] <= 0.5)
        ms.reset_edge = bool(p[2] > 0.5 and prev[2] <= 0.5)
        np.copyto(prev, p)

    def _bus_events(self) -> None:
        h = self.health
        bus_off = False
        failed = ef = 0
        for p in self.ports:
            bus_off = bus_off or p.bus_off
            failed += p.stats.send_failed
            ef += p.stats.error_frames
        h.bus_off, h.send_failed, h.error_frames = bus_off, failed, ef

    # ---- per cycle: write ------------------------------------------------------------------------
    def write(self, cmd: Command) -> int:
        """Every frame of the cycle: the drives' commands (their profiles), then the controller's
        state frame when due (every ``state_every`` cycles), flushed one port at a time; returns
        how many sends failed. ``cmd.u`` is already gated."""
        if self.fast and self._x_ok and self._tx_dg_ok:
            return self._write_fast(cmd)
        out = self._out
        for frames in out:
            frames.clear()
        self._exo.encode(cmd.u, int(cmd.mode), cmd.enable, cmd.reset, out)
        if self._odrive is not None:
            self._odrive.encode(cmd.u, cmd.enable, cmd.reset, self.meas.drive_status, out)
        if self._fill_state(cmd):
            for tx in self._state_tx:
                out[tx.pi].append(tx)
        failed = 0
        if self.fast:
            rows, row_of = self._tx_rows, self._tx_row
            n = 0
            for frames in out:
                for tx in frames:
                    rows[n] = row_of[id(tx)]
                    n += 1
            failed = self._send_rows(n)
            return self._stage_rows(out, rows) if failed is None else failed
        for pi, frames in enumerate(out):
            if frames:
                failed += self._flush(pi, frames)
        return failed

    def _write_fast(self, cmd: Command) -> int:
        """``write`` where every drive is ``exo_rt`` and the ports take datagrams: values by
        ``_write_exo``, the fixed rows through ``tx_datagrams``; the per-frame staging of the
        compiled path where the kernel did not build the datagrams."""
        out = self._write_exo(cmd)
        v = 1 if out is self._x_frames[1] else 0
        rows = self._x_rows[v]
        failed = self._send_rows(self._x_n[v], rows)
        return self._stage_rows(out, rows) if failed is None else failed

    def _stage_rows(self, out: list[list[TxFrame]], rows: Any) -> int:
        """The compiled path's per-frame staging where ``tx_datagrams`` did not build the
        datagrams: each port's frames (``rows``: their table rows, in ``out``'s order) staged,
        then one flush a port; the frames that failed."""
        failed = 0
        r = 0
        for pi, frames in enumerate(out):
            if frames:
                for tx in frames:
                    if not self._queue_fast(tx, int(rows[r])):
                        failed += 1
                    r += 1
                failed += self.ports[pi].flush()
        return failed

    def _encode(self, n: int) -> None:
        """Frames ``_tx_rows[:n]`` encoded and protected into the tx table's buffer (one call)."""
        t = self._txt
        self._tx_encode(self._tx_rows_np[:n], t.tm, t.sig_i, t.sig_f, t.vals, t.buf, t.counters, t.keep,
                          CRC_TABLE, t.status)

    def _queue_fast(self, tx: TxFrame, r: int) -> bool:
        """``TxFrame.queue`` with the payload the kernel encoded; a frame it did not encode (a
        value out of range or not finite) takes the generic path, which clamps or refuses it."""
        t = self._txt
        if t.status[r]:
            if tx.prot is not None:
                tx.prot.counter = int(t.counters[r])
                try:
                    return tx.queue()
                finally:
                    t.counters[r] = tx.prot.counter
            return tx.queue()
        o = r * MAX_DLC
        n = self._tx_len[r]
        data = bytes(self._tx_buf[o:o + n])
        bus = tx.port.bus
        if self._tx_raw[r] and tx.port.recorder is None and not self._recs and bus.fits(n):
            # exo_mcast: the record straight into the datagram (what CanPort.queue -> stage does)
            bus.stage_record(self._tx_head[r], data)
            self._wire[tx.pi] += tx.wire
            return True
        msg = tx.msg
        msg.data = data
        msg.timestamp = time.time()
        if tx.port.queue(msg):
            self._wire[tx.pi] += tx.wire
            return True
        return False

    def _flush(self, pi: int, frames: list[TxFrame]) -> int:
        """One port's frames of the cycle, in order, then the port's flush (one datagram on a
        batching transport such as exo_mcast); the failed count."""
        failed = 0
        for tx in frames:
            if not tx.queue():
                failed += 1
        return failed + self.ports[pi].flush()

    # ---- reporting (off the loop) -------------------------------------------------------------
    def bus_counts(self, rx: np.ndarray, tx: np.ndarray, e2e: np.ndarray, error_frames: np.ndarray,
                   wire_s: np.ndarray) -> None:
        """Per bus, cumulative: frames received, sent, rejected (E2E/length), error frames, and
        the worst-case wire seconds of the frames sent and received (the measured load's base)."""
        for i, p in enumerate(self.ports):
            s = p.stats
            rx[i], tx[i], e2e[i], error_frames[i] = s.received, s.sent, self._port_e2e[i], s.error_frames
            wire_s[i] = self._wire[i]

    def report(self) -> dict[str, Any]:
        """Per-cycle receive accounting and port counters, for --stats-json (off the loop)."""
        return {
            "frames_per_cycle_hist": self.frames_hist.tolist(),
            "expected_per_cycle": self.n_expected,
            "late_frames": self.late_frames,
            "missing_per_slot": dict(zip(self.slot_names, self.slot_missing.tolist())),
            "missing_per_slot_since_alive": dict(zip(
                self.slot_names, (self.slot_missing - self.slot_missing_at_alive).tolist())),
            "late_per_slot": dict(zip(self.slot_names, self.slot_late.tolist())),
            "kernel_filter": self.filtered,
            "reads": self.read_record(),
            "rx_accounting": {"recv_failed": {p.config.name: p.stats.recv_failed for p in self.ports},
                              "e2e_nodes": {str(n): vars(c) for n, c in self._e2e_counters().items()}},
            "ports": {p.config.name: {"sent": p.stats.sent, "received": p.stats.received,
                                      "send_failed": p.stats.send_failed,
                                      "error_frames": p.stats.error_frames,
                                      "prefilter_dropped": p.stats.prefilter_dropped} for p in self.ports},
        }

    def pop_events(self) -> list[Any]:
        """Bus events of every port (call off the hot path, e.g. when counters changed)."""
        out = []
        for p in self.ports:
            out.extend(p.pop_events())
        return out
