"""The emulator's imperative shell: bus in, physics step, bus out; one thread, sleeping to deadlines.

Cycle protocol (identical ordering to the offline simulator, docs/ARCHITECTURE.md):

1. The controller sends SYNC k. On an E2E-valid SYNC the emulator ticks every drive (watchdog),
   steps the plant by exactly ``dt`` with the drives' held outputs (zero-order hold; disabled or
   faulted drives output zero), samples the sensors and sends that cycle's feedback, cuff and
   motion frames at once (counters and CRCs per the DBC).
2. Command frames received afterwards are latched by their drives for the next step.
3. No SYNC for ``free_run_after_periods`` periods: the emulator steps on its own clock (absolute
   deadlines, sleeping in ``recv``), so a dead controller still means a moving robot whose drive
   watchdogs expire and whose nodes keep sending heartbeats. A SYNC switches back at once.

Start (``[scenario] start``): ``power_on`` runs the physics and the user's gait from power-on,
drives enabled or not, so a controller that arms later finds the robot hanging limp on a walking
user. ``on_enable`` is the bench procedure: the user stands still, strapped in, until the operator
enables. Until every drive reports enabled, each step ticks the drives (watchdogs), sends every
frame (heartbeats, E2E counters) with the still sample of ``Plant.reset(0)`` and does not advance
physics time, the gait clock or the sensors' noise and latency lines; in the first step with all
drives enabled the actuators start at the drives' outputs (the offline simulator's warm start,
``exo_rt.sim.simulator.run_law``) and the plant steps from t = 0, so the controller arms exactly
on the offline run's t = 0 state. Fault times and durations are physics time: they stand still
while held. ``gait_start`` (status, DONE) is the step and SYNC cycle where the gait started.

``Emulator.on_frame`` and ``Emulator.step`` are the whole per-frame/per-step logic; ``run`` only
adds the clock. Tests drive the same object in-process over python-can ``virtual`` buses.
Bus input never raises out of ``on_frame``: bad frames are counted (``stats``).
"""

from __future__ import annotations

import collections
import gc
import heapq
import queue
import select
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import can
import numpy as np

from exo_rt.can.bus import CanPort, open_bus
from exo_rt.can.codec import CodecError
from exo_rt.can.dbcload import load_dbc
from exo_rt.can.e2e import E2EChecker, E2EStatus
from exo_rt.model import RobotModel, load_exo7
from plant_emulator.physics import Plant

from .config import EmulatorConfig
from .faults.model import ONE_SHOT, Fault, FaultError, FaultKind, parse_fault
from .nodes.drive import Drive
from .nodes.layout import Layout, NodeSpec, TxFrame, build_layout
from .scenario import load_changes, plant_config
from .truth import TruthRecorder

__all__ = ["Emulator", "EmulatorStats", "build_emulator"]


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


@dataclass
class _NodeRt:
    """A node at run time: its spec, its ports per frame, the fault flags of this step."""

    spec: NodeSpec
    ports: list[list[CanPort]]
    msgs: list[can.Message]
    silent: bool = False
    delay: float = 0.0
    counter_stuck: bool = False
    counter_skip: int = 0
    crc_xor: int = 0
    sensor_stuck: bool = False
    sensor_nan: bool = False
    nan_fields: list[list[tuple[Any, int]]] = field(default_factory=list)

    def clear(self) -> None:
        self.silent = self.counter_stuck = self.sensor_stuck = self.sensor_nan = False
        self.delay, self.counter_skip, self.crc_xor = 0.0, 0, 0


class _Inbox:
    """Frames of all ports, each port's in its arrival order, tagged with the port index.

    With file descriptors (udp_multicast, socketcan) one thread selects on all of them: two
    receive threads would hand SYNC copies of different buses over out of order and fight the
    main thread for the GIL. Ports without a descriptor (``virtual``) get a receive thread each.
    """

    def __init__(self, ports: Sequence[CanPort]) -> None:
        self.ports = list(ports)
        self._ready: collections.deque[tuple[int, can.Message]] = collections.deque()
        self._fds = _filenos(self.ports)
        self._q: queue.SimpleQueue[tuple[int, can.Message]] | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        if self._fds is None and len(self.ports) > 1:
            self._q = queue.SimpleQueue()
            for i, p in enumerate(self.ports):
                th = threading.Thread(target=self._pump, args=(i, p), daemon=True, name=f"rx-{p.config.name}")
                th.start()
                self._threads.append(th)

    def _pump(self, i: int, port: CanPort) -> None:
        assert self._q is not None
        while not self._stop.is_set():
            msg = port.recv(0.05)
            if msg is not None:
                self._q.put((i, msg))

    def get(self, timeout: float) -> tuple[int, can.Message] | None:
        if self._ready:
            return self._ready.popleft()
        if self._fds is not None:
            return self._select(timeout)
        if self._q is None:
            msg = self.ports[0].recv(timeout)
            return None if msg is None else (0, msg)
        try:
            return self._q.get(timeout=timeout) if timeout > 0 else self._q.get_nowait()
        except queue.Empty:
            return None

    def _select(self, timeout: float) -> tuple[int, can.Message] | None:
        assert self._fds is not None
        try:
            ready, _, _ = select.select(self._fds, (), (), max(timeout, 0.0))
        except (OSError, ValueError):  # a port closed under us: nothing to read
            return None
        batch = [(self._fds.index(fd), msg) for fd in ready for msg in self.ports[self._fds.index(fd)].drain()]
        if len(ready) > 1:
            # the kernel's receive stamps restore the arrival order across buses: a backlog must
            # not hand over one bus's SYNCs k, k+1, ... before the other bus's SYNC k
            batch.sort(key=_stamp)
        self._ready.extend(batch)
        return self._ready.popleft() if self._ready else None

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=1.0)


def _stamp(item: tuple[int, can.Message]) -> float:
    return item[1].timestamp


def _filenos(ports: Sequence[CanPort]) -> list[int] | None:
    fds = []
    for p in ports:
        try:
            fd = p.bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            return None
        if not isinstance(fd, int) or fd < 0:
            return None
        fds.append(fd)
    return fds


def _newer16(c: int, last: int) -> bool:
    """SYNC's 16-bit cycle ``c`` is after ``last`` (half-range compare: wraps at 65536)."""
    return 0 < ((c - last) & 0xFFFF) < 0x8000


def _carries(bus_attr: str | None, port_bus: str | None) -> bool:
    return port_bus is None or bus_attr in (None, "", "both") or bus_attr == port_bus


class Emulator:
    """Plant + nodes on the configured buses (module docstring)."""

    def __init__(self, cfg: EmulatorConfig, ports: Sequence[CanPort], robot: RobotModel | None = None,
                 truth_path: Path | None = None) -> None:
        self.cfg = cfg
        self.ports = list(ports)
        self.robot = robot or load_exo7()
        r = self.robot
        self.n, self.m = r.nv, len(r.link_names)
        self.layout: Layout = build_layout(load_dbc(cfg.dbc), r.joint_names, r.link_names)
        self.dt = (cfg.dt_ms if cfg.dt_ms is not None else self.layout.sync_ms) * 1e-3
        self.plant = Plant(r, plant_config(r, cfg.scenario), seed=cfg.seed)
        self.plant.reset(0.0)
        self._load_changes = list(load_changes(cfg.scenario))
        # start = "on_enable": held at the user's initial posture until every drive is enabled
        self.held = cfg.scenario.start == "on_enable"
        self.gait_start: dict[str, int] | None = None if self.held else {"step": 0, "cycle": -1}
        self.k = 0  # physics steps done
        self.stats = EmulatorStats()
        self.stop_requested = False
        self.free_running = False
        self._wd_steps = max(1, round(cfg.watchdog_ms * 1e-3 / self.dt))
        self.drives: list[Drive] = []
        for ds in self.layout.drives:
            jn = r.joint_names[ds.joint]
            limit = cfg.drive_limits.get(jn, r.actuators[ds.joint].limit)
            self.drives.append(Drive(ds.node.name, limit, self._wd_steps, ds.codes))
        unknown = sorted(set(cfg.drive_limits) - set(r.joint_names))
        if unknown:
            raise FaultError(f"{cfg.source} [drives] limits: unknown joint(s) {unknown}; joints: {list(r.joint_names)}")
        self._cmd: dict[int, tuple[Drive, Any, list[float], E2EChecker, int]] = {}
        for ds, d in zip(self.layout.drives, self.drives):
            self._cmd[ds.cmd.frame_id] = (d, ds, [0.0] * len(ds.cmd.names), E2EChecker([ds.cmd_profile]),
                                          len(self._cmd))
        self._sync_id = self.layout.sync.frame_id
        # one checker per bus: each bus's SYNC is its own counter sequence
        self._sync_chk = [E2EChecker([self.layout.sync_profile]) for _ in self.ports]
        self._sync_ports = frozenset(i for i, b in enumerate(cfg.dbc_bus) if _carries("both", b)) or frozenset({0})
        self._pending = -1  # cycle whose SYNC arrived on some but not yet every SYNC bus
        self._pending_from: set[int] = set()
        self._pending_since = 0.0
        # Copies of one SYNC on several buses arrive microseconds apart; a lost copy must not
        # stall the step for longer than a small part of the period.
        self.sync_wait = 0.2 * self.dt
        self._accept_any_cycle = True  # after free-running: a (re)started controller counts anew
        self._fresh = [False] * len(self.drives)
        self.stats.fresh_cmds_hist = [0] * (len(self.drives) + 1)
        self._sync_buf = [0.0] * len(self.layout.sync.names)
        self._i_cycle = self.layout.sync.index["Cycle"]
        self.last_cycle = -1
        # preallocated sources of the frames' values (lists: the codec wants Python floats)
        n, m = self.n, self.m
        self.src: dict[str, list[float]] = {k: [0.0] * (m if k == "f" else n) for k in
                                            ("q", "v", "y", "f", "q0", "v0", "a0", "status", "fault")}
        self._u = np.zeros(n)
        self._status = np.zeros(n)
        self._fault = np.zeros(n)
        self.nodes: list[_NodeRt] = [self._node_rt(spec) for spec in self.layout.nodes]
        self._by_name = {nr.spec.name: nr for nr in self.nodes}
        self._drive_of_node = {ds.node.name: d for ds, d in zip(self.layout.drives, self.drives)}
        self._sensor_frames = [(nr, i) for nr in self.nodes if nr.spec.kind != "drive" for i in range(len(nr.spec.frames))]
        self._stream = cfg.sensor_mode == "stream"
        self.faults: list[Fault] = []
        self._fault_q: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._delayed: list[tuple[float, int, CanPort, can.Message]] = []
        self._seq = 0
        self._rng = np.random.default_rng(cfg.seed + 7919)
        for f in cfg.faults:
            self._check_fault(f, cfg.source)
            self.faults.append(f)
        self._fired: set[int] = set()
        # first step each fault acted in (its SYNC cycle, -1 free-running): tests measure the
        # controller's reaction in cycles from here
        self.fault_log: list[dict[str, Any]] = []
        self._logged: dict[int, Fault] = {}  # holds the faults, so that their ids stay unique
        self._step_cycle = -1
        tp = truth_path or cfg.truth.path
        self.truth = None if tp is None else TruthRecorder(
            tp, n, m, int(self.plant.truth.p.size), cfg.truth.decimation, cfg.truth.max_rows)
        self._refresh_sources()
        # the drives' acceptance filter: SYNC and commands only, never our own feedback
        for port in self.ports:
            port.accept_only([self._sync_id, *self._cmd])

    # ---- construction ---------------------------------------------------------------------
    def _node_rt(self, spec: NodeSpec) -> _NodeRt:
        ports, msgs, nan_fields = [], [], []
        for fr in spec.frames:
            ps = [p for p, b in zip(self.ports, self.cfg.dbc_bus) if _carries(fr.bus_attr, b)]
            ports.append(ps)
            fd = fr.codec.is_fd
            msgs.append(can.Message(arbitration_id=fr.codec.frame_id, is_extended_id=False, is_fd=fd,
                                    bitrate_switch=fd, data=bytearray(fr.codec.length)))
            nan_fields.append([(fr.codec.raw_field(fr.codec.names[i]), 1 << (fr.codec.signals[i].length - 1))
                               for i in fr.data_idx if fr.codec.signals[i].signed])
            # bind the fill plan to the source lists once: no dict lookups per frame
            fr.bound = [(i, self.src[s], e, i in fr.data_idx) for i, s, e in fr.fill]
        return _NodeRt(spec, ports, msgs, nan_fields=nan_fields)

    def _check_fault(self, f: Fault, where: str) -> None:
        self.layout.node(f.node, where)
        if f.kind is FaultKind.DRIVE_FAULT:
            d = self._drive_of(f.node, where)
            d.codes.fault_code(f.params["code"], f"{where}: drive_fault {f.node}")

    def _drive_of(self, node: str, where: str) -> Drive:
        d = self._drive_of_node.get(node)
        if d is None:
            raise FaultError(f"{where}: node {node!r} is not a drive; drives: {sorted(self._drive_of_node)}")
        return d

    # ---- faults ---------------------------------------------------------------------------
    def submit(self, request: dict[str, Any]) -> dict[str, Any]:
        """Control-channel request (any thread): validate now, apply at the next step boundary."""
        where = "control"
        if "fault" in request:
            f = parse_fault(request, where, t_now=self.plant.t)
            self._check_fault(f, where)
            self._fault_q.put(("fault", f))
            return {"ok": True, "accepted": f.to_dict()}
        cmd = request.get("cmd")
        if cmd == "clear":
            node = request.get("node")
            if node is not None:
                self.layout.node(node, where)
            self._fault_q.put(("clear", node))
            return {"ok": True}
        if cmd == "stop":
            self.stop_requested = True
            return {"ok": True}
        if cmd == "status":
            return {"ok": True, **self.snapshot()}
        raise FaultError(f"{where}: request needs 'fault' or 'cmd' (status|clear|stop), got keys {sorted(request)}")

    def snapshot(self) -> dict[str, Any]:
        """State for the control channel; read from another thread (benign races on ints)."""
        return {
            "t": self.plant.t, "step": self.k, "cycle": self.last_cycle, "free_running": self.free_running,
            "held": self.held, "gait_start": self.gait_start,
            "drives": {d.name: {"status": d.status_name(), "fault": d.fault_name()} for d in self.drives},
            "faults": [f.to_dict() for f in self.faults], "fault_log": list(self.fault_log),
            "stats": dict(self.stats.__dict__)}

    def _apply_requests(self) -> None:
        while True:
            try:
                what, arg = self._fault_q.get_nowait()
            except queue.Empty:
                return
            if what == "fault":
                self.faults.append(arg)
            elif what == "clear":
                self.faults = [f for f in self.faults if arg is not None and f.node != arg]

    def _log_fault(self, f: Fault, t: float) -> None:
        if id(f) not in self._logged:
            self._logged[id(f)] = f
            self.fault_log.append({"fault": f.kind.value, "node": f.node, "cycle": self._step_cycle,
                                   "step": self.k, "t": t})

    def _update_faults(self, t: float) -> None:
        for nr in self.nodes:
            nr.clear()
        if not self.faults:
            return
        keep = []
        for f in self.faults:
            if f.kind in ONE_SHOT:
                if f.start <= t:
                    self._log_fault(f, t)
                    self._fire(f)
                else:
                    keep.append(f)
                continue
            if f.duration is not None and t >= f.start + f.duration:
                continue  # expired
            keep.append(f)
            if f.start > t:
                continue
            self._log_fault(f, t)
            nr = self._by_name[f.node]
            k = f.kind
            if k is FaultKind.SILENT:
                nr.silent = True
            elif k is FaultKind.DELAY:
                nr.delay = max(nr.delay, f.params["delay_ms"] * 1e-3)
            elif k is FaultKind.COUNTER_STUCK:
                nr.counter_stuck = True
            elif k is FaultKind.COUNTER_SKIP:
                nr.counter_skip = f.params["skip"]
            elif k is FaultKind.CRC_CORRUPT:
                nr.crc_xor = f.params["xor"] or 0xA5
            elif k is FaultKind.SENSOR_STUCK:
                nr.sensor_stuck = True
            elif k is FaultKind.SENSOR_NAN:
                nr.sensor_nan = True
        self.faults = keep

    def _fire(self, f: Fault) -> None:
        nr = self._by_name[f.node]
        ports = {id(p): p for ps in nr.ports for p in ps}.values()
        if f.kind is FaultKind.DRIVE_FAULT:
            d = self._drive_of(f.node, "fault")
            d.latch_fault(d.codes.fault_code(f.params["code"], "fault"))
        elif f.kind is FaultKind.ERROR_FRAME_BURST:
            for _ in range(f.params["count"]):
                for p in ports:
                    err = can.Message(arbitration_id=f.params["error_class"], is_error_frame=True,
                                      is_extended_id=False, data=bytes(8))
                    if p.send(err):
                        self.stats.error_frames_sent += 1
        elif f.kind is FaultKind.GARBAGE_BURST:
            rng = np.random.default_rng(f.params["seed"])
            for _ in range(f.params["count"]):
                fd = nr.msgs[0].is_fd
                size = int(rng.choice([0, 1, 3, 8, 12, 16, 64] if fd else [0, 1, 3, 5, 8]))
                msg = can.Message(arbitration_id=int(rng.integers(0, 0x800)), is_extended_id=False, is_fd=fd,
                                  bitrate_switch=fd, data=bytes(rng.integers(0, 256, size, dtype=np.uint8)))
                for p in ports:
                    if p.send(msg):
                        self.stats.garbage_sent += 1

    # ---- receive --------------------------------------------------------------------------
    def on_frame(self, msg: can.Message, port: int = 0) -> bool:
        """Handle one frame received on port index ``port``; True if a step was made. Never raises."""
        try:
            return self._on_frame(msg, port)
        except Exception as exc:  # bus input must never kill the bench
            self.stats.rx_exceptions += 1
            self.stats.last_rx_exception = f"id 0x{msg.arbitration_id:X}: {type(exc).__name__}: {exc}"
            return False

    def _on_frame(self, msg: can.Message, port: int = 0) -> bool:
        if msg.is_error_frame or msg.is_remote_frame:
            return False
        fid = msg.arbitration_id
        data = msg.data
        if fid == self._sync_id and not msg.is_extended_id:
            return self._on_sync(data, port)
        entry = self._cmd.get(fid)
        if entry is None or msg.is_extended_id:
            self.stats.unknown_frames += 1
            return False
        drive, ds, buf, chk, j = entry
        st = chk.check(fid, data, self.k)
        if not st.usable:
            self.stats.cmds_bad_e2e += 1
            if st == E2EStatus.CORRUPTED:
                drive.rx_crc_errors += 1
            else:
                drive.rx_counter_errors += 1
            return False
        ds.cmd.decode_into(data, buf)
        if drive.command(buf[ds.i_mode], buf[ds.i_enable], buf[ds.i_setpoint], self.k):
            self.stats.cmds_ok += 1
            self._fresh[j] = True
        else:
            self.stats.cmds_invalid += 1
        return False

    def _on_sync(self, data: bytes | bytearray, port: int) -> bool:
        """Step once per cycle: when every SYNC bus delivered it, so each bus's commands, sent
        before its SYNC, are latched (the order the offline simulator uses)."""
        chk = self._sync_chk[port] if port < len(self._sync_chk) else self._sync_chk[0]
        if not chk.check(self._sync_id, data, self.k).usable:
            self.stats.syncs_bad += 1
            return False
        self.layout.sync.decode_into(data, self._sync_buf)
        c = int(self._sync_buf[self._i_cycle])
        stepped = False
        if c == self._pending:
            self._pending_from.add(port)
        elif not self._accept_any_cycle and not _newer16(c, self.last_cycle):
            if c == self.last_cycle:
                self.stats.syncs_copies += 1
            else:
                self.stats.syncs_old += 1
            return False
        else:
            if self._pending >= 0:  # the previous cycle's other copy never came
                self.stats.syncs_partial += 1
                self._step_sync(self._pending)
                stepped = True
            self._pending, self._pending_from = c, {port}
            self._pending_since = time.monotonic()
        if self._sync_ports <= self._pending_from:
            self._step_sync(self._pending)
            return True
        return stepped

    def sync_overdue(self, now: float) -> bool:
        """A pending cycle waited ``sync_wait`` for its other copies: step it (counted partial)."""
        if self._pending >= 0 and now - self._pending_since >= self.sync_wait:
            self.stats.syncs_partial += 1
            self._step_sync(self._pending)
            return True
        return False

    def _step_sync(self, cycle: int) -> None:
        self._pending, self._pending_from = -1, set()
        self._accept_any_cycle = False
        self.last_cycle = cycle
        self.free_running = False
        fresh = self._fresh
        self.stats.fresh_cmds_hist[sum(fresh)] += 1
        for j in range(len(fresh)):
            fresh[j] = False
        self.step(cycle)

    # ---- step -----------------------------------------------------------------------------
    def step(self, cycle: int | None) -> None:
        """One physics period with the held drive outputs, then this cycle's frames."""
        t = self.plant.t
        self._step_cycle = -1 if cycle is None else cycle
        self._apply_requests()
        self._update_faults(t)
        u = self._u
        for j, d in enumerate(self.drives):
            u[j] = d.tick(self.k)
        if self.held and all(d.enabled for d in self.drives):
            self._release(u)
        if not self.held:
            while self._load_changes and t >= self._load_changes[0][0]:
                self.plant.set_load(self._load_changes.pop(0)[1])
            self.plant.step(u, self.dt)
        self.k += 1
        st = self.stats
        st.steps += 1
        if cycle is None:
            st.free_steps += 1
        else:
            st.sync_steps += 1
        self._refresh_sources()
        self._send_due(self.k)
        if self.truth is not None:
            self.truth.record(self.plant.t, -1 if cycle is None else cycle, self.plant.truth, u,
                              self._status, self._fault)

    def _release(self, u: np.ndarray) -> None:
        """First step with every drive enabled (start = "on_enable"): the gait starts at t = 0,
        the actuators at the drives' outputs (the offline warm start: no lag transient from 0)."""
        self.held = False
        self.plant.actuators.reset(u)
        self.gait_start = {"step": self.k, "cycle": self._step_cycle}

    def _refresh_sources(self) -> None:
        meas = self.plant.sense()
        s = self.src
        s["q"][:] = meas.q.tolist()
        s["v"][:] = meas.v.tolist()
        s["f"][:] = meas.f.tolist()
        s["q0"][:] = meas.q0.tolist()
        s["v0"][:] = meas.v0.tolist()
        s["a0"][:] = meas.a0.tolist()
        s["y"][:] = self.plant.actuators.y.tolist()
        for j, d in enumerate(self.drives):
            s["status"][j] = d.status
            s["fault"][j] = d.fault
            self._status[j] = d.status
            self._fault[j] = d.fault

    def _send_due(self, k: int) -> None:
        stream = self._stream
        for nr in self.nodes:
            sensor = nr.spec.kind != "drive"
            for i, fr in enumerate(nr.spec.frames):
                if k % fr.every:
                    continue
                if stream and sensor:
                    continue  # stream mode: sent by the stream timer
                self._send_frame(nr, i, fr, k)

    def send_stream(self) -> None:
        """Stream mode: every sensor frame once, with the latest sample."""
        for nr, i in self._sensor_frames:
            self._send_frame(nr, i, nr.spec.frames[i], self.k)

    def _send_frame(self, nr: _NodeRt, i: int, fr: TxFrame, k: int) -> None:
        if nr.silent:
            self.stats.frames_suppressed += 1
            return
        vals = fr.values
        if fr.protector is None:
            self._fill_diag(nr, fr, k)
        elif nr.sensor_stuck:
            for idx, src, e, is_data in fr.bound:
                if not is_data:
                    vals[idx] = src[e]
        else:
            for idx, src, e, _ in fr.bound:
                vals[idx] = src[e]
        try:
            payload = fr.codec.encode_seq(vals)
        except (CodecError, ValueError, TypeError):
            self.stats.encode_errors += 1
            return
        p = fr.protector
        if p is not None:
            if nr.sensor_nan and nr.nan_fields[i]:
                buf = bytearray(payload)
                for rf, raw in nr.nan_fields[i]:
                    rf.set(buf, raw)
                payload = bytes(buf)
            if nr.counter_skip:
                p.counter = (p.counter + nr.counter_skip) & p.profile.counter.mask
            payload = p.protect(payload)
            if nr.counter_stuck:
                p.counter = (p.counter - 1) & p.profile.counter.mask
            if nr.crc_xor:
                buf = bytearray(payload)
                rf = p.profile.crc
                rf.set(buf, rf.get(buf) ^ nr.crc_xor)
                payload = bytes(buf)
        msg = nr.msgs[i]
        msg.data = bytearray(payload)
        if nr.delay > 0.0:
            due = time.monotonic() + nr.delay
            for port in nr.ports[i]:
                self._seq += 1
                copy = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_fd=msg.is_fd,
                                   bitrate_switch=msg.bitrate_switch, data=bytes(payload))
                heapq.heappush(self._delayed, (due, self._seq, port, copy))
                self.stats.frames_delayed += 1
            return
        for port in nr.ports[i]:
            if port.send(msg):
                self.stats.frames_sent += 1

    def _fill_diag(self, nr: _NodeRt, fr: TxFrame, k: int) -> None:
        c = fr.codec
        page = fr.mux_pages[(k // fr.every) % len(fr.mux_pages)] if fr.mux_pages else 0
        d = self._drive_of_node.get(nr.spec.name)
        v = fr.values
        for s in c.signals:
            if s.mux_signal is None:
                v[s.index] = page
            elif s.name == "Temperature":
                v[s.index] = 40.0
            elif s.name == "SupplyVoltage":
                v[s.index] = 48.0
            elif s.name == "RxCrcErrors":
                v[s.index] = min(d.rx_crc_errors if d else 0, 65535)
            elif s.name == "RxCounterErrors":
                v[s.index] = min(d.rx_counter_errors if d else 0, 65535)
            else:
                v[s.index] = max(0.0, s.lo)

    def release_delayed(self, now: float) -> None:
        dq = self._delayed
        while dq and dq[0][0] <= now:
            _, _, port, msg = heapq.heappop(dq)
            if port.send(msg):
                self.stats.frames_sent += 1

    # ---- clock ----------------------------------------------------------------------------
    def run(self, on_step: Callable[[], None] | None = None) -> None:
        """Serve the bus until ``stop_requested`` or ``max_steps``; sleeps to deadlines."""
        inbox = _Inbox(self.ports)
        gc.collect()
        gc.freeze()  # the model and plant are long-lived: later collections skip them (no ms pauses)
        dt = self.dt
        wait_sync = self.cfg.free_run_after_periods * dt
        stream_dt = 1.0 / self.cfg.stream_hz
        now = time.monotonic()
        next_free = now + wait_sync
        next_stream = now + stream_dt
        max_steps = self.cfg.max_steps
        try:
            while not self.stop_requested and not (max_steps and self.k >= max_steps):
                now = time.monotonic()
                deadline = next_free
                if self._delayed and self._delayed[0][0] < deadline:
                    deadline = self._delayed[0][0]
                if self._stream and next_stream < deadline:
                    deadline = next_stream
                if self._pending >= 0 and self._pending_since + self.sync_wait < deadline:
                    deadline = self._pending_since + self.sync_wait
                got = inbox.get(min(max(deadline - now, 0.0), 0.05))
                stepped = False
                if got is not None:
                    stepped = self.on_frame(got[1], got[0])
                now = time.monotonic()
                if not stepped:
                    stepped = self.sync_overdue(now)
                if stepped:
                    next_free = now + wait_sync
                elif now >= next_free:
                    self.free_running = True
                    self._accept_any_cycle = True
                    self.step(None)
                    stepped = True
                    next_free += dt
                    if next_free < now - 5 * dt:
                        next_free = now + dt  # fell far behind (suspended?): no catch-up burst
                if self._delayed:
                    self.release_delayed(now)
                if self._stream and now >= next_stream:
                    self.send_stream()
                    next_stream += stream_dt
                    if next_stream < now - 5 * stream_dt:
                        next_stream = now + stream_dt
                if stepped and on_step is not None:
                    on_step()
        finally:
            inbox.close()

    def save_truth(self) -> Path | None:
        return None if self.truth is None else self.truth.save()


def build_emulator(cfg: EmulatorConfig, truth_path: Path | None = None,
                   allow_multicast_outside_netns: bool = False) -> Emulator:
    """Open the configured buses and build the emulator (buses closed again if that fails)."""
    ports: list[CanPort] = []
    try:
        for b in cfg.buses:
            ports.append(open_bus(b, allow_multicast_outside_netns=allow_multicast_outside_netns))
        return Emulator(cfg, ports, truth_path=truth_path)
    except BaseException:
        for p in ports:
            p.shutdown()
        raise


def install_stop_signals(emu: Emulator) -> None:
    """SIGTERM/SIGINT end ``run`` at the next wake-up (≤ 50 ms); the caller then saves truth."""

    def handler(signum: int, frame: object) -> None:
        emu.stop_requested = True

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


