"""The emulator: plant + bus nodes, one object whose ``on_frame`` and ``step`` are the whole logic.

Its jobs live in their own modules: the SYNC merge (``sync``), fault injection
(``faults.inject``), frame building (``nodes.tx``) and the clock that wakes it up (``clock``);
this module composes them around the plant and the drives.

Clock (``[emulator] clock``):

- ``free`` (the default, real time): the physics advances on the wall clock, one step of ``dt``
  per period of the emulator's own absolute-deadline clock (``clock.serve_free``), whatever the
  controller does, as the legs of a real exoskeleton do. A drive latches each command it receives
  and its output acts from the next step on (zero-order hold; disabled or faulted drives output
  zero). The project's nodes answer each SYNC on its bus at once with their newest sample (the
  state after the last step), as a CANopen-style synchronous node answers SYNC; they never wait
  for a step, and a step never waits for a SYNC. Nodes on their own rate (ODrive axes) send from
  the steps, SYNC or not. Like a synchronous drive (CANopen SYNC, DS402 cyclic synchronous
  modes), the own clock's phase is disciplined to the SYNCs it sees (``[emulator] sync_phase =
  "lock"``, ``plant_emulator.phase``): the step's deadline settles ``sync_lead`` of a period
  before the SYNC's arrival, moved by at most ``sync_slew`` of a period per period, so a command
  answering the state of step j acts in step j + 1, the offline simulator's ordering; the clock
  never waits for a SYNC and keeps its phase without them. Frames are taken in their arrival
  order around a deadline (receive stamps): one received before the deadline is handled before
  the step, even when the thread got to it late. Commands are counted per step: fresh (latched
  since the previous step), missed (none since the previous step) and late (replaced by a newer
  one before any step used it); ``cmd_age_hist`` counts the steps by the age of the command
  they applied (0: it answered the state of the step before, as offline; 1: a period older).
  The physics never loses wall time to a stall of the emulator (descheduled, the VM's steal
  time) or to a step that ends after the next deadline: the deadlines missed meanwhile are
  caught up, one ``step`` each, back to back, sending nothing but the last (the step at the
  current deadline; ``clock.CatchUp``), at most ``[emulator] max_catchup_periods`` of them
  (default: the periods of 100 ms; 0: none), the rest skipped (``deadlines_caught_up``,
  ``deadlines_skipped``, ``plant_wall_ratio`` < 1 only for what was skipped).
- ``lockstep`` (deterministic debugging; the physics waits for the controller, so this is a
  co-simulation, not real time): the controller sends SYNC k; on an E2E-valid SYNC (every SYNC
  bus's copy, ``sync``) the emulator ticks every drive (watchdog), steps the plant by exactly
  ``dt`` with the drives' held outputs, samples the sensors and sends that cycle's feedback, cuff
  and motion frames at once (counters and CRCs per the DBC). Command frames received afterwards
  are latched for the next step: the offline simulator's ordering (docs/ARCHITECTURE.md).

No SYNC for ``free_run_after_periods`` periods means no controller: lockstep steps on its own
clock then; in both modes every node sends after each step, so a dead controller still means a
moving robot whose drive watchdogs expire and whose nodes keep sending heartbeats. A SYNC
switches back at once.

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

Tests drive the same object in-process over python-can ``virtual`` buses.
Bus input never raises out of ``on_frame``: bad frames are counted (``stats``).
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import can
import numpy as np

from exo_rt.can.bus import CanPort, open_bus
from exo_rt.can.codec import DecodeStatus
from exo_rt.can.e2e import E2EChecker, E2EStatus
from exo_rt.can.signalmap import SignalMap
from exo_rt.model import RobotModel, load_robot
from plant_emulator.physics import Plant

from .clock import serve, serve_free
from .config import ConfigError, EmulatorConfig
from .faults.inject import FaultInjector
from .faults.model import FaultError
from .nodes.drive import Drive
from .nodes.layout import SOURCES, CmdSpec, Layout, build_layout
from .nodes.odrive import OdriveAxis
from .nodes.tx import NodeTx, Transmitter, carries
from .scenario import load_changes, plant_config
from .stats import LATE_EDGES_US, EmulatorStats
from .sync import SyncMerge, newer16
from .truth import TruthRecorder

__all__ = ["Emulator", "EmulatorStats", "build_emulator", "install_stop_signals", "DEFAULT_CATCHUP_S"]

DEFAULT_CATCHUP_S = 0.1  # [emulator] max_catchup_periods when absent: the periods of this long


class Emulator:
    """Plant + nodes on the configured buses (module docstring)."""

    def __init__(self, cfg: EmulatorConfig, ports: Sequence[CanPort], robot: RobotModel | None = None,
                 truth_path: Path | None = None) -> None:
        self.cfg = cfg
        self.ports = list(ports)
        self.robot = robot or load_robot(cfg.robot)
        r = self.robot
        self.n, self.m = r.nv, len(r.link_names)
        self.signal_map = SignalMap.from_toml(cfg.signal_map)
        self.layout: Layout = build_layout(self.signal_map, r.joint_names, r.link_names,
                                           [a.gear_ratio for a in r.actuators])
        self.dt = (cfg.dt_ms if cfg.dt_ms is not None else self.layout.sync_ms) * 1e-3
        self.plant = Plant(r, _plant_config(cfg, r), seed=cfg.seed)
        self.plant.reset(0.0)
        self._load_changes = list(load_changes(cfg.scenario, r))
        # start = "on_enable": held at the user's initial posture until every drive is enabled
        self.held = cfg.scenario.start == "on_enable"
        self.gait_start: dict[str, int] | None = None if self.held else {"step": 0, "cycle": -1}
        self.k = 0  # physics steps done
        self.mode = cfg.clock
        self.stats = EmulatorStats(mode=self.mode)
        # free mode: missed deadlines caught up per catch-up (clock.CatchUp); default 100 ms of periods
        self.max_catchup_periods = (cfg.max_catchup_periods if cfg.max_catchup_periods is not None
                                    else math.ceil(DEFAULT_CATCHUP_S / self.dt - 1e-9))
        self._sent_k = 0  # the step whose frames went out last (catch-up steps send none)
        self.stop_requested = False
        self.free_running = False
        self._absent_after = cfg.free_run_after_periods * self.dt  # no SYNC for this long: no controller
        self._last_sync_t = -math.inf
        self._answered = [0] * len(self.ports)  # free mode: SYNCs answered per port
        self._late = 0  # commands replaced before a step used them, since the previous step
        self._answer_k = -1  # free mode: the step whose state the newest SYNC answer carried
        self.sync_arrival = 0.0  # free mode: the newest new-cycle SYNC's receive stamp (s), 0: none since read
        self._wall_first = self._wall_release = self._wall_last = math.nan
        self.drives = self._build_drives(cfg, r)
        # every frame a drive takes: (its spec, the drive, decode buffer, E2E checker or None, joint)
        self._cmd: dict[int, tuple[CmdSpec, Drive | OdriveAxis, list[float], E2EChecker | None, int]] = {}
        for ds, d in zip(self.layout.drives, self.drives):
            for c in ds.commands:
                self._cmd[c.frame_id] = (c, d, [0.0] * len(c.codec.names),
                                         None if c.e2e is None else E2EChecker([c.e2e]), ds.joint)
        # Copies of one SYNC on several buses arrive microseconds apart; a lost copy must not
        # stall the step for longer than a small part of the period.
        sync_ports = [i for i, b in enumerate(cfg.dbc_bus) if carries(self.layout.sync_bus, b)]
        self.sync = SyncMerge(self.layout.sync, self.layout.sync_profile, len(self.ports), sync_ports,
                              0.2 * self.dt, self.stats, self._step_sync)
        self._fresh = [False] * len(self.drives)
        self._cmd_k = [-1] * len(self.drives)  # per joint: _answer_k when its command was latched
        self.stats.fresh_cmds_hist = [0] * (len(self.drives) + 1)
        # preallocated sources of the frames' values (lists: the codec wants Python floats)
        n, m = self.n, self.m
        self.src: dict[str, list[float]] = {k: [0.0] * (m if k == "f" else n) for k in SOURCES}
        self._u = np.zeros(n)
        self._status = np.zeros(n)
        self._fault = np.zeros(n)
        drive_of_node = {ds.node.name: d for ds, d in zip(self.layout.drives, self.drives)}
        self.tx = Transmitter(self.layout.nodes, self.ports, cfg.dbc_bus, self.src, drive_of_node, self.stats,
                              stream=cfg.sensor_mode == "stream")
        self.injector = FaultInjector(self.layout, self.tx.by_name, drive_of_node, self.stats, cfg.faults,
                                    cfg.source)
        self._step_cycle = -1
        tp = truth_path or cfg.truth.path
        self.truth = None if tp is None else TruthRecorder(
            tp, n, m, int(self.plant.truth.p.size), cfg.truth.decimation, cfg.truth.max_rows, self.mode)
        self._refresh_sources()
        # the drives' acceptance filter: SYNC and commands only, never our own feedback
        for port in self.ports:
            port.accept_only([self.sync.frame_id, *self._cmd])

    def _build_drives(self, cfg: EmulatorConfig, r: RobotModel) -> list[Drive | OdriveAxis]:
        wd_steps = max(1, round(cfg.watchdog_ms * 1e-3 / self.dt))
        unknown = sorted(set(cfg.drive_limits) - set(r.joint_names))
        if unknown:
            raise FaultError(f"{cfg.source} [drives] limits: unknown joint(s) {unknown}; joints: {list(r.joint_names)}")
        drives = []
        for ds in self.layout.drives:
            jn = r.joint_names[ds.joint]
            limit = cfg.drive_limits.get(jn, r.actuators[ds.joint].limit)
            kind = OdriveAxis if ds.profile == "odrive_cansimple" else Drive
            drives.append(kind(ds.node.name, limit, wd_steps, ds.codes))  # type: ignore[arg-type]
        return drives

    @property
    def nodes(self) -> list[NodeTx]:
        return self.tx.nodes

    @property
    def last_cycle(self) -> int:
        return self.sync.last_cycle

    @property
    def fault_log(self) -> list[dict[str, Any]]:
        return self.injector.log

    # ---- control channel ------------------------------------------------------------------
    def submit(self, request: dict[str, Any]) -> dict[str, Any]:
        """Control-channel request (any thread): validate now, apply at the next step boundary."""
        where = "control"
        if "fault" in request:
            f = self.injector.request_fault(request, self.plant.t, where)
            return {"ok": True, "accepted": f.to_dict()}
        cmd = request.get("cmd")
        if cmd == "clear":
            self.injector.request_clear(request.get("node"), where)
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
            "faults": [f.to_dict() for f in self.injector.faults], "fault_log": list(self.fault_log),
            "stats": dict(self.stats.__dict__)}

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
        if fid == self.sync.frame_id and not msg.is_extended_id:
            if self.mode == "lockstep":
                return self.sync.on_sync(data, port, self.k)
            return self._answer_sync(data, port, msg.timestamp)
        entry = self._cmd.get(fid)
        if entry is None or msg.is_extended_id:
            self.stats.unknown_frames += 1
            return False
        spec, drive, buf, chk, j = entry
        if chk is not None:
            st = chk.check(fid, data, self.k)
            if not st.usable:
                self.stats.cmds_bad_e2e += 1
                if st == E2EStatus.CORRUPTED:
                    drive.rx_crc_errors += 1
                else:
                    drive.rx_counter_errors += 1
                return False
        kind = spec.kind
        if kind == "reset":  # Clear_Errors: the frame is the command, whatever it carries
            drive.clear_errors(self.k)  # type: ignore[union-attr]
            self.stats.cmds_ok += 1
            return False
        if spec.codec.decode_into(data, buf) != DecodeStatus.OK:
            self.stats.cmds_invalid += 1
            if isinstance(drive, OdriveAxis):
                drive.feed(self.k)  # ODrive feeds its watchdog on any frame of its node
            return False
        if kind == "exo_cmd":
            im, ie, isp = spec.idx
            ok = drive.command(buf[im], buf[ie], buf[isp] * spec.scale + spec.offset, self.k)  # type: ignore[union-attr]
        elif kind == "torque":
            ok = drive.set_input_torque(buf[spec.idx[0]] * spec.scale + spec.offset, self.k)  # type: ignore[union-attr]
        else:  # "request": Set_Axis_State
            ok = drive.request_state(buf[spec.idx[0]], self.k)  # type: ignore[union-attr]
        if not ok:
            self.stats.cmds_invalid += 1
            return False
        self.stats.cmds_ok += 1
        if kind != "request":  # the frames that carry the output
            if self._fresh[j]:
                self._late += 1
            self._fresh[j] = True
            self._cmd_k[j] = self._answer_k
        return False

    def _step_sync(self, cycle: int) -> None:
        """Lockstep: the SYNC merge completed ``cycle``."""
        self.free_running = False
        self._last_sync_t = time.monotonic()
        self.stats.sync_cycles += 1
        self.step(cycle)

    def _answer_sync(self, data: bytes | bytearray, port: int, stamp: float = 0.0) -> bool:
        """Free mode: a SYNC on ``port`` is answered there at once with the newest sample; it never
        steps the physics (returns False). The first copy of a new cycle leaves its receive stamp
        in ``sync_arrival`` for the clock's phase discipline (``clock.serve_free``)."""
        c = self.sync.check(data, port, self.k)
        if c < 0:
            return False
        st = self.stats
        if self.sync.last_cycle < 0 or newer16(c, self.sync.last_cycle):
            self.sync.last_cycle = c
            st.sync_cycles += 1
            self.sync_arrival = stamp if stamp > 0 else time.time()
        self._answer_k = self.k
        self._last_sync_t = time.monotonic()
        self.free_running = False
        self._answered[port] += 1
        st.syncs_answered += 1
        self._refresh_drive_state()  # the drives' state as of now: commands since the step count
        self.tx.send_answer(port, self._answered[port])
        return False

    def controller_present(self, now: float) -> bool:
        """A SYNC came within ``free_run_after_periods`` periods."""
        return now - self._last_sync_t < self._absent_after

    # ---- step -----------------------------------------------------------------------------
    def clock_step(self, now: float, late_s: float, send: bool = True) -> None:
        """Free mode: the step of one own-clock deadline (``late_s`` after it); ``send`` False:
        a catch-up step, physics only (``clock.serve_free``)."""
        present = self.controller_present(now)
        self.free_running = not present
        st = self.stats
        late_us = late_s * 1e6
        if late_us > st.step_late_max_us:
            st.step_late_max_us = late_us
        b = 0
        while b < len(LATE_EDGES_US) and late_us >= LATE_EDGES_US[b]:
            b += 1
        st.step_late_hist[b] += 1
        self.step(self.sync.last_cycle if present else None, by_sync=False, sync_nodes=not present, now=now,
                  send=send)

    def step(self, cycle: int | None, by_sync: bool | None = None, sync_nodes: bool = True,
             now: float | None = None, send: bool = True) -> None:
        """One physics period with the held drive outputs, then this step's frames: the nodes on
        their own rate always, the SYNC-answering nodes too when ``sync_nodes`` (lockstep, or no
        controller on the bus).

        ``cycle``: the SYNC cycle this step belongs to (None: no controller); ``by_sync``: a SYNC
        triggered it (default: ``cycle is not None``); ``now``: its wall-clock start (monotonic);
        ``send`` False: no frames (a free-mode catch-up step: the next step that sends also sends
        what fell due meanwhile)."""
        if by_sync is None:
            by_sync = cycle is not None
        if now is None:
            now = time.monotonic()
        t = self.plant.t
        self._step_cycle = -1 if cycle is None else cycle
        self.injector.update(t, self.k, self._step_cycle)
        u = self._u
        for j, d in enumerate(self.drives):
            u[j] = d.tick(self.k)
        if self.held and all(d.enabled for d in self.drives):
            self._release(u, now)
        if not self.held:
            while self._load_changes and t >= self._load_changes[0][0]:
                self.plant.set_load(self._load_changes.pop(0)[1])
            self.plant.step(u, self.dt)
        self.k += 1
        st = self.stats
        st.steps += 1
        if by_sync:
            st.sync_steps += 1
        else:
            st.free_steps += 1
        fresh = self._fresh
        n_fresh = sum(fresh)
        late = self._late
        if cycle is not None:  # a controller is on the bus: account for its commands
            st.fresh_cmds_hist[n_fresh] += 1
            st.cmds_missed += len(fresh) - n_fresh
            st.cmds_late += late
            if not by_sync:
                oldest = min(self._cmd_k)
                if oldest >= 0:
                    age = self.k - 1 - oldest
                    st.cmd_age_hist[age if 0 <= age < 3 else 3] += 1
        for j in range(len(fresh)):
            fresh[j] = False
        self._late = 0
        self._refresh_sources()
        if send:
            self.tx.send_due(self.k, periodic_only=not sync_nodes, since=self._sent_k)
            self._sent_k = self.k
        if self._wall_first != self._wall_first:  # NaN: the first step
            self._wall_first = now
            if not self.held and self._wall_release != self._wall_release:
                self._wall_release = now  # start = "power_on": the gait runs from the first step
        self._wall_last = now
        st.wall_s = now - self._wall_first
        if self.truth is not None:
            self.truth.record(self.plant.t, self._step_cycle, self.plant.truth, u, self._status, self._fault,
                              now, n_fresh, late)

    def plant_wall_ratio(self) -> float | None:
        """Physics seconds over wall seconds from the gait start to the end of the last step
        (1.0: the physics kept up with the wall clock; None: the gait has not started)."""
        if self._wall_release != self._wall_release:
            return None
        wall = self._wall_last + self.dt - self._wall_release
        return self.plant.t / wall if wall > 0 else None

    def _release(self, u: np.ndarray, now: float) -> None:
        """First step with every drive enabled (start = "on_enable"): the gait starts at t = 0,
        the actuators at the drives' outputs (the offline warm start: no lag transient from 0)."""
        self.held = False
        self._wall_release = now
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
        self._refresh_drive_state()

    def _refresh_drive_state(self) -> None:
        s = self.src
        for j, d in enumerate(self.drives):
            s["status"][j] = d.status
            s["fault"][j] = d.fault
            self._status[j] = d.status
            self._fault[j] = d.fault

    # ---- clock ----------------------------------------------------------------------------
    def run(self, on_step: Callable[[], None] | None = None) -> None:
        """Serve the bus until ``stop_requested`` or ``max_steps`` (``clock.serve_free`` in free
        mode, ``clock.serve`` in lockstep)."""
        try:
            (serve_free if self.mode == "free" else serve)(self, on_step)
        finally:
            self.stats.plant_wall_ratio = self.plant_wall_ratio()

    def save_truth(self) -> Path | None:
        return None if self.truth is None else self.truth.save()


def _plant_config(cfg: EmulatorConfig, robot: RobotModel) -> Any:
    """The [scenario] on this robot; a name or vector the robot has not: ConfigError naming the key."""
    where = f"{cfg.source} [scenario]"
    sc = cfg.scenario
    for key in ("cuff_k", "cuff_c"):
        v = getattr(sc, key)
        if v is not None and len(v) != len(robot.link_names):
            raise ConfigError(f"{where}: key {key!r} must be a list of {len(robot.link_names)} finite numbers "
                              f"(one per link of {robot.name}: {list(robot.link_names)}), got {len(v)}")
    try:
        return plant_config(robot, sc)
    except ValueError as e:
        raise ConfigError(f"{where}: key 'name': {e}") from None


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
